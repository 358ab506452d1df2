"""The vehicles' PX4-like protocol over a loopback UDP endpoint, one thread, a hand-moved clock."""

from __future__ import annotations

import json
import math
import socket
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mavlink_helpers import FRAME, HOME3, Client, Clock, free_udp_port, make_fleet, types
from pymavlink.dialects.v20 import common as mavlink2

from cosim.errors import CosimError
from cosim.mavlink import Control, Endpoint, Fleet, Mode, Signing
from cosim.mavlink.px4 import MAIN_AUTO, MAIN_MANUAL, MAIN_OFFBOARD, SUB_AUTO_LOITER

ACC, DEN, TMP, UNS = (mavlink2.MAV_RESULT_ACCEPTED, mavlink2.MAV_RESULT_DENIED,
                      mavlink2.MAV_RESULT_TEMPORARILY_REJECTED, mavlink2.MAV_RESULT_UNSUPPORTED)
ARM = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM


@pytest.fixture
def clock() -> Clock:
    return Clock()


@pytest.fixture
def fleet(clock: Clock):
    f = make_fleet(3, clock=clock)
    f.publish_state(0.0, HOME3, np.zeros((3, 3)), np.ones(3))
    yield f
    f.close()


@pytest.fixture
def gcs(fleet: Fleet):
    c = Client(fleet)
    c.exchange(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))  # makes the client known
    yield c
    c.close()


def publish(fleet: Fleet, t: float, pos: np.ndarray, vel: np.ndarray | None = None) -> None:
    fleet.publish_state(t, pos, np.zeros((fleet.n, 3)) if vel is None else vel, np.full(fleet.n, 0.8))


def test_modes_encode_as_px4() -> None:
    assert Mode.OFFBOARD.custom_mode == 393216
    assert Mode.HOLD.custom_mode == 50593792
    assert Mode.from_custom_mode(50593792) is Mode.HOLD
    assert Mode.from_px4(MAIN_MANUAL, 0) is None


def test_heartbeats_identify_px4_quadrotors_at_1hz_wall(fleet: Fleet, gcs: Client, clock: Clock) -> None:
    got = []
    for k in range(50):  # 5 s of wall time while sim time runs 10x faster
        clock.advance(0.1)
        publish(fleet, k * 1.0, HOME3)
        got += gcs.exchange(polls=1)
    hbs = types(got, "HEARTBEAT")
    per = {s: sum(1 for h in hbs if h.get_srcSystem() == s) for s in (1, 2, 3)}
    assert all(5 <= c <= 6 for c in per.values()), per
    h = hbs[-1]
    assert h.get_srcComponent() == 1
    assert (h.type, h.autopilot) == (mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4)
    assert h.base_mode == 1 | 8 | 16 and h.custom_mode == Mode.HOLD.custom_mode
    assert h.system_status == mavlink2.MAV_STATE_STANDBY
    names = {m.get_type() for m in got}
    assert {"GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "ATTITUDE", "SYS_STATUS", "BATTERY_STATUS",
            "HOME_POSITION", "EXTENDED_SYS_STATE", "GPS_RAW_INT", "VFR_HUD", "SYSTEM_TIME"} <= names
    gp = types(got, "GLOBAL_POSITION_INT")
    assert 140 <= len(gp) <= 160  # 10 Hz x 3 vehicles x 5 s


def test_positions_match_published_state(fleet: Fleet, gcs: Client) -> None:
    pos = np.array([[100.0, -50.0, 30.0], [-20.0, 300.0, 12.5], [5.0, 5.0, 2.0]])
    vel = np.array([[1.0, 2.0, -0.5], [0.0, 0.0, 0.0], [3.0, -4.0, 1.0]])
    fleet.publish_state(12.345, pos, vel, np.array([0.9, 0.5, 0.1]))
    for i, sysid in enumerate(fleet.sysids):
        got = []
        for mid in (33, 32, 242, 147):
            got += gcs.exchange(mavlink2.MAVLink_command_long_message(sysid, 1, 512, 0, mid, 0, 0, 0, 0, 0, 0))
        g = types(got, "GLOBAL_POSITION_INT")[-1]
        lon, lat = FRAME.to_wgs84(pos[i, 0], pos[i, 1])
        assert abs(g.lat / 1e7 - float(lat)) < 1e-7 and abs(g.lon / 1e7 - float(lon)) < 1e-7
        assert g.alt == round((650.0 + pos[i, 2]) * 1000)
        assert g.relative_alt == round((pos[i, 2] - HOME3[i, 2]) * 1000)
        assert (g.vx, g.vy, g.vz) == (round(vel[i, 1] * 100), round(vel[i, 0] * 100), round(-vel[i, 2] * 100))
        assert g.time_boot_ms == 12345  # sim time, not wall time
        loc = types(got, "LOCAL_POSITION_NED")[-1]
        assert np.allclose([loc.x, loc.y, loc.z], [pos[i, 1], pos[i, 0], -pos[i, 2]], atol=1e-4)
        home = types(got, "HOME_POSITION")[-1]
        hlon, hlat = FRAME.to_wgs84(HOME3[i, 0], HOME3[i, 1])
        assert abs(home.latitude / 1e7 - float(hlat)) < 1e-7 and abs(home.longitude / 1e7 - float(hlon)) < 1e-7
        assert np.allclose([home.x, home.y, home.z], [HOME3[i, 1], HOME3[i, 0], -HOME3[i, 2]])
        bat = types(got, "BATTERY_STATUS")[-1]
        assert bat.battery_remaining == round([90, 50, 10][i])
        assert all(a.target_system == 255 for a in types(got, "COMMAND_ACK"))


def test_extreme_states_do_not_break_telemetry(fleet: Fleet, gcs: Client, clock: Clock) -> None:
    fleet.publish_state(5.0, np.array([[1e39, -1e39, 1e39], [1e12, 1e12, -1e12], [0, 0, 0]]),
                        np.array([[1e39, 0, 0], [0, 0, 0], [0, 0, 0]]), np.array([2.0, -1.0, 0.5]),
                        battery_voltage_v=np.array([1e9, -5, 15]))
    for _ in range(20):
        clock.advance(0.1)
        got = gcs.exchange(polls=1)
    assert any(m.get_srcSystem() == 3 for m in got)
    assert fleet.stats["fleet"]["encode_errors"] > 0  # 1e39 fits no float32 field: that frame is skipped
    assert np.all(np.isfinite(fleet.commands().vel_enu))
    with pytest.raises(ValueError):
        fleet.publish_state(6.0, HOME3, np.zeros((3, 3)), np.ones(3), heading_rad=np.array([0, np.nan, 0]))
    with pytest.raises(ValueError):
        fleet.publish_state(-1.0, HOME3, np.zeros((3, 3)), np.ones(3))


def test_commands_are_acked_to_the_sender(fleet: Fleet, gcs: Client) -> None:
    other = Client(fleet, sysid=245, compid=190)
    try:
        assert other.command(2, ARM, 1.0) == ACC  # Client.command asserts the ACK targets its sender
        assert gcs.command(2, 31999) == UNS
        assert fleet.commands().armed.tolist() == [False, True, False]
        hb = [m for m in gcs.exchange(mavlink2.MAVLink_command_long_message(2, 1, 512, 0, 0, 0, 0, 0, 0, 0, 0))
              if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 2]
        assert hb and hb[-1].base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb[-1].system_status == mavlink2.MAV_STATE_ACTIVE
    finally:
        other.close()


def test_arm_needs_a_state_and_disarm_in_air_needs_force(clock: Clock) -> None:
    with make_fleet(1, clock=clock) as f:
        c = Client(f)
        assert c.command(1, ARM, 1.0) == TMP  # no state published yet
        publish(f, 0.0, np.array([[0.0, 0.0, 20.0]]))
        assert c.command(1, ARM, 1.0) == ACC
        assert c.command(1, ARM, 0.0) == DEN  # in the air
        assert c.command(1, ARM, 0.0, 21196.0) == ACC
        assert f.commands().controller == (Control.DISARMED,)
        c.close()


def test_offboard_needs_a_fresh_setpoint_and_holds_when_they_stop(fleet: Fleet, gcs: Client, clock: Clock) -> None:
    assert gcs.command(1, ARM, 1.0) == ACC
    assert gcs.set_mode(1, MAIN_OFFBOARD) == TMP  # no setpoint yet
    gcs.exchange(gcs.setpoint_vel_ned(1, 2.0, -1.0, -0.5))
    clock.advance(0.6)
    assert gcs.set_mode(1, MAIN_OFFBOARD) == TMP  # setpoint 0.6 s old
    gcs.exchange(gcs.setpoint_vel_ned(1, 2.0, -1.0, -0.5))
    assert gcs.set_mode(1, MAIN_OFFBOARD) == ACC
    cmds = fleet.commands()
    assert cmds.controller[0] is Control.OFFBOARD and cmds.owner[0] == "gcs:255/190"
    assert cmds.vel_enu[0].tolist() == [-1.0, 2.0, 0.5]  # NED -> ENU
    assert cmds.mode[0] == "OFFBOARD"
    clock.advance(0.9)
    fleet.poll()
    assert fleet.commands().controller[0] is Control.OFFBOARD
    clock.advance(0.2)  # 1.1 s without setpoints > COM_OF_LOSS_T
    fleet.poll()
    cmds = fleet.commands()
    assert cmds.controller[0] is Control.HOLD and cmds.mode[0] == "AUTO.LOITER"
    assert np.all(cmds.vel_enu[0] == 0.0)
    text = [m.text for m in gcs.exchange() if m.get_type() == "STATUSTEXT"]
    assert any("lost" in t for t in text)


def test_outside_setpoints_are_limited_and_frames_converted(fleet: Fleet, gcs: Client) -> None:
    assert gcs.command(1, ARM, 1.0) == ACC
    gcs.exchange(gcs.setpoint_vel_ned(1, 300.0, 0.0, -50.0))
    assert gcs.set_mode(1, MAIN_OFFBOARD) == ACC
    v = fleet.commands().vel_enu[0]
    assert math.isclose(math.hypot(v[0], v[1]), 12.0) and v[2] == 3.0  # MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP
    # body frame: forward 2 m/s with heading east -> ENU (2, 0, 0)
    publish(fleet, 1.0, HOME3, np.array([[1.0, 0.0, 0.0], [0, 0, 0], [0, 0, 0]]))
    gcs.exchange(gcs.setpoint_vel_ned(1, 2.0, 0.0, 0.0, frame=mavlink2.MAV_FRAME_BODY_OFFSET_NED))
    assert np.allclose(fleet.commands().vel_enu[0], [2.0, 0.0, 0.0])
    # position setpoint (mask 2552): P control towards NED (10, 0, -5), capped at MPC_XY_CRUISE
    m = mavlink2.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 2552, 10.0, 0.0, -5.0, 0, 0, 0, 0, 0, 0,
                                                               0, 0)
    gcs.exchange(m)
    v = fleet.commands().vel_enu[0]
    assert math.isclose(math.hypot(v[0], v[1]), 5.0) and v[1] > 0 and v[2] == 3.0
    rejected = fleet.stats["fleet"]["setpoints_rejected"]
    gcs.exchange(mavlink2.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1,
                                                                        0, 0))  # acceleration: refused
    gcs.exchange(gcs.setpoint_vel_ned(1, float("nan"), 0.0, 0.0))
    assert fleet.stats["fleet"]["setpoints_rejected"] == rejected + 2
    assert np.all(np.isfinite(fleet.commands().vel_enu))


def test_takeoff_hold_land_disarm(fleet: Fleet, gcs: Client) -> None:
    pv = gcs.exchange(mavlink2.MAVLink_param_set_message(3, 1, b"MIS_TAKEOFF_ALT", 5.0, 9))
    assert types(pv, "PARAM_VALUE")[-1].param_value == 5.0
    assert gcs.command(3, 22, 0, 0, 0, float("nan"), float("nan"), float("nan"), float("nan")) == ACC
    assert fleet.commands().controller[2] is Control.DISARMED  # PX4: takeoff mode while disarmed waits
    assert gcs.command(3, ARM, 1.0) == ACC
    pos = HOME3.copy()
    t, dt = 0.0, 0.1
    states = set()
    for _ in range(200):
        cmds = fleet.commands()
        pos = pos + cmds.vel_enu * dt
        t += dt
        publish(fleet, t, pos)
        got = gcs.exchange(mavlink2.MAVLink_command_long_message(3, 1, 512, 0, 245, 0, 0, 0, 0, 0, 0), polls=1)
        states |= {m.landed_state for m in types(got, "EXTENDED_SYS_STATE") if m.get_srcSystem() == 3}
        if fleet.commands().controller[2] is Control.HOLD:
            break
    assert fleet.commands().controller[2] is Control.HOLD
    assert abs(pos[2, 2] - (HOME3[2, 2] + 5.0)) < 0.15
    assert np.all(fleet.commands().vel_enu[2] == 0.0) or np.abs(fleet.commands().vel_enu[2]).max() < 0.1
    assert mavlink2.MAV_LANDED_STATE_TAKEOFF in states
    assert gcs.command(3, 21) == ACC
    assert fleet.commands().vel_enu[2].tolist() == pytest.approx([0.0, 0.0, -0.7])
    for _ in range(200):
        pos = pos + fleet.commands().vel_enu * dt
        pos[:, 2] = np.maximum(pos[:, 2], HOME3[:, 2])
        t += dt
        publish(fleet, t, pos)
        fleet.poll()
        if not fleet.commands().armed[2]:
            break
    assert not fleet.commands().armed[2] and fleet.commands().controller[2] is Control.DISARMED


def test_rtl_climbs_returns_and_lands(fleet: Fleet, gcs: Client) -> None:
    gcs.exchange(mavlink2.MAVLink_param_set_message(1, 1, b"RTL_RETURN_ALT", 8.0, 9))
    pos = HOME3.copy()
    pos[0] = [40.0, 30.0, 3.0]
    publish(fleet, 0.0, pos)
    assert gcs.command(1, ARM, 1.0) == ACC
    assert gcs.command(1, mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH) == ACC
    t, phases = 0.0, []
    for _ in range(2000):
        c = fleet.commands()
        phases.append(fleet.vehicles[0].rtl_phase)
        pos = pos + c.vel_enu * 0.1
        pos[:, 2] = np.maximum(pos[:, 2], HOME3[:, 2])
        t += 0.1
        publish(fleet, t, pos)
        fleet.poll()
        if not fleet.commands().armed[0]:
            break
    assert not fleet.commands().armed[0]
    assert np.hypot(*pos[0, :2]) < 1.0 and pos[0, 2] <= 0.15
    assert [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]][:3] == ["climb", "return", "land"]


def test_parameters_missions_and_ftp(fleet: Fleet, gcs: Client) -> None:
    got = gcs.exchange(mavlink2.MAVLink_param_request_list_message(2, 1))
    pv = [m for m in types(got, "PARAM_VALUE") if m.get_srcSystem() == 2]
    names = {m.param_id for m in pv}
    assert {"MIS_TAKEOFF_ALT", "COM_OF_LOSS_T", "MAV_SYS_ID"} <= names and len(pv) == pv[0].param_count
    sysid = next(m for m in pv if m.param_id == "MAV_SYS_ID")
    assert sysid.param_type == mavlink2.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", sysid.param_value))[0] == 2  # PX4's byte-wise encoding
    got = gcs.exchange(mavlink2.MAVLink_param_request_read_message(2, 1, b"COM_OF_LOSS_T", -1))
    assert types(got, "PARAM_VALUE")[-1].param_value == pytest.approx(1.0)
    # out of range and read-only: refused, current value echoed
    got = gcs.exchange(mavlink2.MAVLink_param_set_message(2, 1, b"COM_OF_LOSS_T", -3.0, 9))
    assert types(got, "PARAM_VALUE")[-1].param_value == pytest.approx(1.0)
    got = gcs.exchange(mavlink2.MAVLink_param_set_message(2, 1, b"MAV_SYS_ID", struct.unpack("<f", struct.pack(
        "<i", 9))[0], 6))
    assert struct.unpack("<i", struct.pack("<f", types(got, "PARAM_VALUE")[-1].param_value))[0] == 2
    for mtype in (0, 1, 2):
        got = gcs.exchange(mavlink2.MAVLink_mission_request_list_message(2, 1, mtype))
        mc = types(got, "MISSION_COUNT")[-1]
        assert (mc.count, mc.mission_type, mc.target_system) == (0, mtype, 255)
    got = gcs.exchange(mavlink2.MAVLink_mission_count_message(2, 1, 3, 0))
    assert types(got, "MISSION_ACK")[-1].type == mavlink2.MAV_MISSION_UNSUPPORTED
    req = bytearray(251)
    req[0:2] = (41).to_bytes(2, "little")
    req[3] = 3  # ListDirectory
    got = gcs.exchange(mavlink2.MAVLink_file_transfer_protocol_message(0, 2, 1, list(req)))
    nak = bytes(types(got, "FILE_TRANSFER_PROTOCOL")[-1].payload)
    assert int.from_bytes(nak[0:2], "little") == 42 and nak[3] == 129 and nak[5] == 3 and nak[12] == 10


def test_message_intervals_and_requests(fleet: Fleet, gcs: Client, clock: Clock) -> None:
    assert gcs.command(1, 511, 33, 500_000) == ACC  # GLOBAL_POSITION_INT at 2 Hz on this link
    assert gcs.command(1, 511, 30, -1) == ACC  # ATTITUDE off
    assert gcs.command(1, 511, 0, 100_000) == DEN  # HEARTBEAT stays 1 Hz
    assert gcs.command(1, 511, 9999, 100_000) == UNS
    got = []
    for _ in range(40):
        clock.advance(0.1)
        got += gcs.exchange(polls=1)
    n_gp = sum(1 for m in types(got, "GLOBAL_POSITION_INT") if m.get_srcSystem() == 1)
    assert 7 <= n_gp <= 9
    assert not [m for m in types(got, "ATTITUDE") if m.get_srcSystem() == 1]
    assert sum(1 for m in types(got, "ATTITUDE") if m.get_srcSystem() == 2) >= 35  # others keep 10 Hz
    reply = gcs.exchange(mavlink2.MAVLink_command_long_message(1, 1, 510, 0, 33, 0, 0, 0, 0, 0, 0))
    assert types(reply, "MESSAGE_INTERVAL")[-1].interval_us == 500_000
    assert gcs.command(1, 511, 33, 0) == ACC  # back to the default
    reply = gcs.exchange(mavlink2.MAVLink_command_long_message(1, 1, 510, 0, 33, 0, 0, 0, 0, 0, 0))
    assert types(reply, "MESSAGE_INTERVAL")[-1].interval_us == 100_000
    # AUTOPILOT_VERSION: broadcast 520 is answered by every vehicle
    got = gcs.exchange(mavlink2.MAVLink_command_long_message(0, 0, 520, 0, 1, 0, 0, 0, 0, 0, 0))
    av = types(got, "AUTOPILOT_VERSION")
    assert sorted(m.get_srcSystem() for m in av) == [1, 2, 3]
    assert av[0].capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert av[0].capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED


def test_protocol_version_is_answered(fleet: Fleet, gcs: Client) -> None:
    gcs.send(mavlink2.MAVLink_command_long_message(2, 1, 519, 0, 0, 0, 0, 0, 0, 0, 0))
    fleet.poll()
    raw = None
    for _ in range(50):
        try:
            data, _ = gcs.sock.recvfrom(65535)
        except BlockingIOError:
            break
        if data[0] == 0xFD and data[7] | data[8] << 8 | data[9] << 16 == 300:
            raw = data
    assert raw is not None and raw[5] == 2  # from sysid 2
    crc = mavlink2.x25crc(raw[1:-2])
    crc.accumulate(bytes([217]))
    assert crc.crc == int.from_bytes(raw[-2:], "little")
    version, lo, hi = struct.unpack("<HHH", raw[10:-2].ljust(22, b"\0")[:6])  # MAVLink 2 trims trailing zeros
    assert (version, lo, hi) == (200, 100, 200)


def test_timesync_and_ping(fleet: Fleet, gcs: Client) -> None:
    got = gcs.exchange(mavlink2.MAVLink_timesync_message(0, 123456))
    ts = types(got, "TIMESYNC")
    assert len(ts) == 3 and all(m.ts1 == 123456 and m.tc1 > 0 for m in ts)
    got = gcs.exchange(mavlink2.MAVLink_ping_message(777, 5, 0, 0))
    pings = types(got, "PING")
    assert len(pings) == 3 and all((p.seq, p.target_system, p.target_component) == (5, 255, 190) for p in pings)


def test_set_mode_message_and_unknown_modes(fleet: Fleet, gcs: Client) -> None:
    got = gcs.exchange(mavlink2.MAVLink_set_mode_message(1, 1, Mode.LAND.custom_mode))
    assert types(got, "COMMAND_ACK")[-1].result == ACC and fleet.commands().mode[0] == "AUTO.LAND"
    assert gcs.set_mode(1, MAIN_MANUAL) == DEN  # no RC: PX4 would refuse too
    assert gcs.set_mode(1, MAIN_AUTO, SUB_AUTO_LOITER) == ACC
    assert gcs.command(1, 176, 0.0, 4.0, 3.0) == DEN  # custom-mode flag missing


def test_truncated_datagram_does_not_swallow_the_next(fleet: Fleet, gcs: Client) -> None:
    good = gcs.pack(mavlink2.MAVLink_command_long_message(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0))
    gcs.send_raw(good[:20])
    assert gcs.command(1, ARM, 1.0) == ACC
    st = fleet.stats["gcs"]
    assert st["truncated"] == 1
    assert fleet.commands().armed[0]


def test_reset_starts_a_new_episode(fleet: Fleet, gcs: Client) -> None:
    assert gcs.command(1, ARM, 1.0) == ACC
    gcs.exchange(mavlink2.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 7.0, 9))
    assert gcs.command(1, 511, 33, 1_000_000) == ACC
    fleet.reset(HOME3 + 1.0)
    assert not fleet.commands().armed.any() and fleet.t_sim_s == 0.0
    assert np.allclose(fleet.state.home, HOME3 + 1.0)
    assert fleet.vehicles[0].params["MIS_TAKEOFF_ALT"] == 7.0  # kept, and so is the message interval
    reply = gcs.exchange(mavlink2.MAVLink_command_long_message(1, 1, 510, 0, 33, 0, 0, 0, 0, 0, 0))
    assert types(reply, "MESSAGE_INTERVAL")[-1].interval_us == 1_000_000


def test_demo_server_runs_and_reports_bad_endpoints() -> None:
    demo = Path(__file__).resolve().parents[2] / "benchmarks" / "mavlink_demo.py"
    cmd = [sys.executable, str(demo), "--uavs", "2", "--duration", "1", "--policy", "circle"]
    ok = subprocess.run(cmd + ["--endpoint", "gcs=udpin:127.0.0.1:0"], capture_output=True, text=True, timeout=30)
    assert ok.returncode == 0, ok.stderr
    lines = [json.loads(x) for x in ok.stdout.splitlines()]
    assert lines[0]["ready"] and lines[0]["sysids"] == [1, 2] and lines[-1]["stats"]["policy"]["rx_frames"] > 50
    bad = subprocess.run(cmd + ["--endpoint", "gcs=udp:nowhere"], capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2 and "mavlink.endpoints" in bad.stderr


def test_endpoint_strings() -> None:
    e = Endpoint.parse("gcs=udpout:127.0.0.1:14550")
    assert (e.name, e.mode, e.host, e.port, e.bind_host, e.bind_port) == ("gcs", "udpout", "127.0.0.1", 14550,
                                                                       "127.0.0.1", 0)
    e = Endpoint.parse("udpout:localhost:14540@127.0.0.1:14580", name="api")
    assert (e.name, e.bind_port) == ("api", 14580)
    assert Endpoint.parse("x=udpin:127.0.0.1:0").mode == "udpin"
    for bad in ("udp:127.0.0.1:14550", "udpout:127.0.0.1", "udpout:host.example:1", "udpout:127.0.0.1:0",
                "udpout:127.0.0.1:99999", "udpin:127.0.0.1:5@1.2.3.4:5", "=udpout:127.0.0.1:5", "udpout:::1:5"):
        with pytest.raises(CosimError, match="mavlink.endpoints"):
            Endpoint.parse(bad)
    with pytest.raises(CosimError, match="not on loopback"):
        Fleet(FRAME, HOME3, endpoints=["udpin:0.0.0.0:0"])
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    try:
        with pytest.raises(CosimError, match="cannot bind"):
            Fleet(FRAME, HOME3, endpoints=[f"udpin:127.0.0.1:{s.getsockname()[1]}"])
    finally:
        s.close()
    with pytest.raises(CosimError, match="duplicate"):
        port = free_udp_port()
        Fleet(FRAME, HOME3, endpoints=[f"a=udpout:127.0.0.1:{port}", f"a=udpout:127.0.0.1:{port}"])


def test_fleet_arguments_are_checked() -> None:
    with pytest.raises(CosimError, match="sysid_base"):
        Fleet(FRAME, np.zeros((3, 3)), sysid_base=244)  # would include 245 (MAVSDK)
    with pytest.raises(CosimError, match="sysid_base"):
        Fleet(FRAME, np.zeros((2, 3)), sysid_base=189)  # would include the policy's 190
    with pytest.raises(CosimError, match="mavlink.rates"):
        Fleet(FRAME, HOME3, rates={"NOT_A_STREAM": 1.0})
    with pytest.raises(CosimError, match="mavlink.rates"):
        Fleet(FRAME, HOME3, rates={"ATTITUDE": 500.0})
    with pytest.raises(ValueError):
        Fleet(FRAME, np.zeros((3, 2)))


def test_signing_keys(tmp_path) -> None:
    assert Signing.from_passphrase("fleet-pass").key == __import__("hashlib").sha256(b"fleet-pass").digest()
    raw = tmp_path / "raw.key"
    raw.write_bytes(bytes(range(32)))
    assert Signing.from_file(raw).key == bytes(range(32))
    hexf = tmp_path / "hex.key"
    hexf.write_text(bytes(range(32)).hex() + "\n")
    assert Signing.from_file(hexf).key == bytes(range(32))
    bad = tmp_path / "bad.key"
    bad.write_text("short")
    with pytest.raises(CosimError, match="bad.key"):
        Signing.from_file(bad)
    with pytest.raises(CosimError, match="missing.key"):
        Signing.from_file(tmp_path / "missing.key")
    with pytest.raises(CosimError, match="passphrase"):
        Signing.from_passphrase("")
