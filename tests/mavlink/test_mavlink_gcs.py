"""Real clients over loopback UDP against a fleet run in real time: a pymavlink ground station in another
process, and MAVSDK (skipped when it is not installed)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mavlink_helpers import FRAME, HOME3, free_udp_port

from benchmarks.mavlink_demo import KinematicSim
from cosim.mavlink import Control, Fleet

HERE = Path(__file__).parent


def policy_east(t: float, pos: np.ndarray) -> np.ndarray:
    v = np.zeros_like(pos)
    v[:, 0] = 1.0
    v[:, 2] = np.clip(5.0 - pos[:, 2], -1.0, 1.0)
    return v


def test_pymavlink_ground_station_in_another_process() -> None:
    port = free_udp_port()
    fleet = Fleet(FRAME, HOME3, endpoints=[f"gcs=udpout:127.0.0.1:{port}"])
    sim = KinematicSim(fleet, policy=policy_east, engage=[0, 2])  # the policy flies UAVs 1 and 3
    th, stop = sim.start(45.0)
    try:
        proc = subprocess.run([sys.executable, str(HERE / "gcs_pymavlink_script.py"), str(port), "3", "2"],
                              capture_output=True, text=True, timeout=40)
        with sim.lock:
            cmds = sim.last
            history = dict(sim.history)
            policy_vel = sim.policy_vel.copy()
            stats = fleet.stats
    finally:
        stop.set()
        th.join(5)
        fleet.close()
    assert proc.returncode == 0, proc.stdout + proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["steps"] == ["heartbeats", "armed", "took off", "offboard", "hold other"]
    assert all(v[:2] == [2, 12] for v in out["hb"].values())  # quadrotor, PX4
    assert out["n_params"] >= 10 and out["mission_count"] == 0
    # positions read by the GCS are the published state at that sim time
    checked = 0
    for sysid, t_ms, lat, lon, alt, rel in out["positions"]:
        pos = history.get(t_ms)
        if pos is None:
            continue
        p = pos[sysid - 1]
        elon, elat = FRAME.to_wgs84(p[0], p[1])
        assert abs(lat / 1e7 - float(elat)) < 1e-6 and abs(lon / 1e7 - float(elon)) < 1e-6
        assert abs(alt - round((650.0 + p[2]) * 1000)) <= 1
        assert abs(rel - round((p[2] - HOME3[sysid - 1, 2]) * 1000)) <= 1
        checked += 1
    assert checked > 50
    assert out["mode_in_offboard"] == 393216
    assert 3.0 < out["offboard_north_m"] < 5.5 and abs(out["offboard_vx"] - 2.0) < 0.05
    # the policy kept flying UAV 1 while the GCS flew UAV 2 and took UAV 3
    assert cmds.controller[0] is Control.POLICY and np.allclose(cmds.vel_enu[0], policy_vel[0], atol=1e-6)
    assert cmds.controller[1] is Control.OFFBOARD and cmds.owner[1] == "gcs:255/190"
    assert cmds.controller[2] is Control.HOLD
    assert stats["gcs"]["rx_frames"] > 40 and stats["gcs"]["malformed"] == 0


def wait_for(cond, timeout_s: float) -> bool:
    t_end = time.time() + timeout_s
    while not cond():
        if time.time() > t_end:
            return False
        time.sleep(0.05)
    return True


def test_mavsdk_client() -> None:
    mavsdk = pytest.importorskip("mavsdk", reason="MAVSDK not installed (pip install 'mavsdk>=4')")
    if tuple(int(x) for x in mavsdk.__version__.split(".")[:1]) < (4,):
        pytest.skip(f"needs mavsdk>=4 (the native binding), found {mavsdk.__version__}")
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import Offboard, VelocityNedYaw
    from mavsdk.plugins.telemetry import FlightMode, Telemetry

    port = free_udp_port()
    fleet = Fleet(FRAME, HOME3, endpoints=[f"api=udpout:127.0.0.1:{port}"])
    sim = KinematicSim(fleet)
    th, stop = sim.start(45.0)
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        assert m.add_any_connection(f"udpin://127.0.0.1:{port}").name == "SUCCESS"
        assert m.first_autopilot(5.0) is not None
        assert wait_for(lambda: m.system_count() == 3, 5.0)
        system = next(s for s in m.get_systems() if s.get_system_id() == 1)
        tel, act, off = Telemetry(system), Action(system), Offboard(system)
        # every health flag comes from SYS_STATUS / HOME_POSITION / GPS telemetry: wait (bounded) for all of them
        wait_for(lambda: all(vars(tel.health()).values()), 10.0)
        h = tel.health()
        assert all(vars(h).values()), vars(h)
        p = tel.position()
        lon, lat = FRAME.to_wgs84(HOME3[0, 0], HOME3[0, 1])
        assert abs(p.latitude_deg - float(lat)) < 1e-6 and abs(p.longitude_deg - float(lon)) < 1e-6
        assert abs(p.absolute_altitude_m - 650.0) < 0.01
        assert int(act.arm()) == 1  # ActionResult.SUCCESS
        assert wait_for(tel.armed, 2.0)  # from the next HEARTBEAT
        assert int(act.takeoff()) == 1
        assert wait_for(lambda: tel.flight_mode() == FlightMode.HOLD and tel.position().relative_altitude_m > 2.3,
                        8.0)
        assert tel.in_air()
        off.set_velocity_ned(VelocityNedYaw(2.0, 0.0, 0.0, 0.0))
        north0 = tel.position_velocity_ned().position.north_m
        assert int(off.start()) == 1  # OffboardResult.SUCCESS
        time.sleep(3.0)
        north = tel.position_velocity_ned().position.north_m - north0
        assert 4.0 < north < 7.5, north
        assert tel.flight_mode() == FlightMode.OFFBOARD
        time.sleep(2.0)
        assert off.is_active()  # MAVSDK stops streaming if the HEARTBEAT does not show OFFBOARD
        with sim.lock:
            assert sim.last.controller[0] is Control.OFFBOARD and sim.last.owner[0].startswith("api:245/")
        assert int(off.stop()) == 1
        assert wait_for(lambda: tel.flight_mode() == FlightMode.HOLD, 2.0)
    finally:
        stop.set()
        th.join(5)
        m.destroy()
        fleet.close()
