"""The policy commands the vehicles through MAVLink over the in-process link; outside clients can take over."""

from __future__ import annotations

import time

import numpy as np
import pytest
from mavlink_helpers import FRAME, HOME3, Client, Clock, make_fleet
from pymavlink.dialects.v20 import common as mavlink2

from cosim.mavlink import Control, Fleet, power_split_payloads
from cosim.mavlink.px4 import MAIN_AUTO, MAIN_OFFBOARD, SUB_AUTO_LOITER, TUNNEL_POWER_SPLIT

ACC = mavlink2.MAV_RESULT_ACCEPTED


def f32(a: np.ndarray) -> np.ndarray:
    return np.asarray(a, dtype=np.float32).astype(float)


def start(n_power: int = 0, clock: Clock | None = None, n: int = 3) -> tuple[Fleet, object]:
    f = make_fleet(n, clock=clock or Clock(), n_power=n_power)
    link = f.policy_link()
    f.publish_state(0.0, f.state.home, np.zeros((n, 3)), np.ones(n))
    assert link.engage().all()
    return f, link


def test_engage_needs_a_state_first() -> None:
    with Fleet(FRAME, HOME3) as f:
        link = f.policy_link()
        assert not link.engage().any()
        f.publish_state(0.0, HOME3, np.zeros((3, 3)), np.ones(3))
        ok = link.engage([0, 2])
        assert ok.tolist() == [True, False, True]
        c = f.commands()
        assert c.controller == (Control.POLICY, Control.DISARMED, Control.POLICY)
        assert c.owner[0] == "policy:190/191" and c.policy.tolist() == [True, False, True]
        with pytest.raises(RuntimeError):
            f.policy_link()


def test_actions_arrive_as_float32_velocity_and_power_split() -> None:
    f, link = start(n_power=5)
    with f:
        rng = np.random.default_rng(1)
        for k in range(1, 20):
            vel = rng.normal(size=(3, 3)) * 4
            split = rng.dirichlet(np.ones(5), size=3)
            f.publish_state(k * 0.5, HOME3 + k, np.zeros((3, 3)), np.ones(3))
            link.send_actions(vel, split)
            f.poll()
            c = f.commands()
            assert np.array_equal(c.vel_enu, f32(vel))
            assert np.array_equal(c.power_split, f32(split))
            assert all(x is Control.POLICY for x in c.controller)
        with pytest.raises(ValueError):
            link.send_actions(np.full((3, 3), np.nan))
        with pytest.raises(ValueError):
            link.send_actions(np.zeros((3, 3)), np.zeros((3, 4)))


def test_wide_power_split_is_chunked() -> None:
    assert len(power_split_payloads(5, np.zeros(70))) == 3
    assert all(len(p) <= 128 for p in power_split_payloads(5, np.zeros(70)))
    f, link = start(n_power=70)
    with f:
        split = np.random.default_rng(2).random((3, 70))
        link.send_actions(np.zeros((3, 3)), split)
        f.poll()
        assert np.array_equal(f.commands().power_split, f32(split))


def test_policy_setpoints_time_out_on_sim_time_only() -> None:
    clock = Clock()
    f, link = start(clock=clock)
    with f:
        link.send_actions(np.ones((3, 3)))
        f.poll()
        clock.advance(30.0)  # wall time passes, the sim is paused: the policy keeps control
        f.poll()
        assert all(x is Control.POLICY for x in f.commands().controller)
        f.publish_state(0.9, HOME3, np.zeros((3, 3)), np.ones(3))
        f.poll()
        assert all(x is Control.POLICY for x in f.commands().controller)
        f.publish_state(1.2, HOME3, np.zeros((3, 3)), np.ones(3))  # 1.2 s of sim time without a setpoint
        f.poll()
        c = f.commands()
        assert all(x is Control.HOLD for x in c.controller) and np.all(c.vel_enu == 0.0)


def test_policy_keeps_control_over_long_sim_steps() -> None:
    """With 2 s sim steps, a poll between publish_state and send_actions must not time the policy out."""
    f, link = start()
    with f:
        for k in range(1, 6):
            f.publish_state(2.0 * k, HOME3, np.zeros((3, 3)), np.ones(3))
            f.poll()  # e.g. the loop serving the links while it waits
            assert all(x is Control.POLICY for x in f.commands().controller), k
            link.send_actions(np.ones((3, 3)))
            f.poll()
        f.publish_state(12.0, HOME3, np.zeros((3, 3)), np.ones(3))  # last action one step old: still fresh
        f.poll()
        assert all(x is Control.POLICY for x in f.commands().controller)
        f.publish_state(14.0, HOME3, np.zeros((3, 3)), np.ones(3))  # a whole step without an action
        f.poll()
        assert all(x is Control.HOLD for x in f.commands().controller)


def test_outside_takeover_and_hand_back() -> None:
    clock = Clock()
    f, link = start(clock=clock)
    gcs = Client(f)
    try:
        act = np.tile([1.0, 2.0, 0.5], (3, 1))

        def tick(t: float) -> None:
            f.publish_state(t, HOME3, np.zeros((3, 3)), np.ones(3))
            link.send_actions(act)
            f.poll()

        tick(0.1)
        # a ground station switches UAV 2 to HOLD: the policy keeps flying 1 and 3
        assert gcs.set_mode(2, MAIN_AUTO, SUB_AUTO_LOITER) == ACC
        tick(0.2)
        c = f.commands()
        assert c.controller == (Control.POLICY, Control.HOLD, Control.POLICY)
        assert np.array_equal(c.vel_enu[1], [0, 0, 0]) and np.array_equal(c.vel_enu[0], act[0])
        # ... then flies it with its own setpoints
        gcs.exchange(gcs.setpoint_vel_ned(2, 0.0, 3.0, 0.0))
        assert gcs.set_mode(2, MAIN_OFFBOARD) == ACC
        tick(0.3)
        gcs.exchange(gcs.setpoint_vel_ned(2, 0.0, 3.0, 0.0))
        c = f.commands()
        assert c.controller[1] is Control.OFFBOARD and c.owner[1] == "gcs:255/190"
        assert np.array_equal(c.vel_enu[1], [3.0, 0.0, 0.0])  # the policy's stream is ignored
        assert f.stats["fleet"]["setpoints_ignored"] > 0
        # the policy cannot take it back with setpoints alone
        tick(0.4)
        gcs.exchange(gcs.setpoint_vel_ned(2, 0.0, 3.0, 0.0))
        assert f.commands().controller[1] is Control.OFFBOARD
        # the GCS hands it back: HOLD, stop streaming, OFFBOARD -> the fresh setpoint source is the policy's
        assert gcs.set_mode(2, MAIN_AUTO, SUB_AUTO_LOITER) == ACC
        clock.advance(1.0)  # its own setpoints are now stale
        tick(0.5)
        assert gcs.set_mode(2, MAIN_OFFBOARD) == ACC
        c = f.commands()
        assert c.controller[1] is Control.POLICY and c.owner[1] == "policy:190/191"
        # an outside client cannot set the power split
        before = f.stats["fleet"]["splits_rejected"]
        payload = power_split_payloads(0, np.zeros(0))
        gcs.exchange(mavlink2.MAVLink_tunnel_message(2, 1, TUNNEL_POWER_SPLIT, 6, list(b"\0" * 128)))
        assert payload == [] and f.stats["fleet"]["splits_rejected"] == before + 1
    finally:
        gcs.close()
        f.close()


def test_policy_commands_and_retake() -> None:
    f, link = start()
    with f:
        f.publish_state(0.0, HOME3 + [0, 0, 10], np.zeros((3, 3)), np.ones(3))
        assert link.command(1, mavlink2.MAV_CMD_NAV_LAND) == ACC
        assert f.commands().controller[1] is Control.LAND
        f.publish_state(0.1, HOME3, np.zeros((3, 3)), np.ones(3))  # touched down: auto-disarm
        f.poll()
        assert f.commands().controller[1] is Control.DISARMED
        link.send_actions(np.zeros((3, 3)))
        assert link.engage([1]).tolist() == [False, True, False]
        assert f.commands().controller[1] is Control.POLICY
        assert link.command(0, 31999) == mavlink2.MAV_RESULT_UNSUPPORTED
        link.command(0, mavlink2.MAV_CMD_REQUEST_MESSAGE, 148)
        assert [m.get_type() for m in link.receive()] == ["AUTOPILOT_VERSION"]


def _run(n_ticks: int) -> tuple[list[bytes], list[np.ndarray]]:
    f, link = start(n_power=4, n=4)
    with f:
        rng = np.random.default_rng(7)
        pos = f.state.home.copy()
        vel = np.zeros((4, 3))
        cmds = []
        for k in range(1, n_ticks):
            f.publish_state(k * 0.25, pos, vel, np.ones(4))
            link.send_actions(rng.normal(size=(4, 3)), rng.random((4, 4)))
            f.poll()
            c = f.commands()
            vel = c.vel_enu
            pos = pos + vel * 0.25
            cmds.append(np.concatenate([c.vel_enu.ravel(), c.power_split.ravel()]))
        return [fr.data for fr in f.drain_frames()], cmds


def test_in_process_runs_are_deterministic_byte_for_byte() -> None:
    frames1, cmds1 = _run(40)
    time.sleep(0.01)
    frames2, cmds2 = _run(40)
    assert frames1 == frames2 and len(frames1) > 40 * 8
    assert all(np.array_equal(a, b) for a, b in zip(cmds1, cmds2, strict=True))


def test_frames_are_recorded_with_direction_and_sysid() -> None:
    f, link = start(n_power=2)
    with f:
        f.drain_frames()
        link.send_actions(np.zeros((3, 3)), np.zeros((3, 2)))
        f.poll()
        frames = f.drain_frames()
        assert len(frames) == 6 and {fr.direction for fr in frames} == {"in"}
        assert sorted({fr.sysid for fr in frames}) == [1, 2, 3] and frames[0].transport == "policy"
        assert f.drain_frames() == []
        link.command(0, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        out = [fr for fr in f.drain_frames() if fr.direction == "out"]
        assert len(out) == 1 and out[0].sysid == 1
    with Fleet(FRAME, HOME3, record_frames=False) as f2:
        f2.policy_link().send_actions(np.zeros((3, 3)))
        f2.poll()
        assert f2.drain_frames() == []


def test_many_in_process_ticks_apply_every_action() -> None:
    """300 ticks of publish -> send -> poll -> commands: every tick's velocities and split arrive as sent (rounded
    to float32), every frame is counted, none dropped. (Its speed is measured in benchmarks/tick.py.)"""
    f, link = start(n_power=4, n=4)
    rng = np.random.default_rng(5)
    with f:
        pos = f.state.home.copy()
        rx0, dg0 = f.stats["policy"]["rx_frames"], f.stats["policy"]["rx_datagrams"]  # (the engage's before)
        for k in range(1, 301):
            f.publish_state(k * 0.1, pos, np.zeros((4, 3)), np.ones(4))
            act, split = rng.uniform(-5, 5, (4, 3)), rng.dirichlet(np.ones(4), 4)
            link.send_actions(act, split)
            f.poll()
            cmds = f.commands()
            assert cmds.policy.all() and cmds.mode == ("OFFBOARD",) * 4
            assert cmds.vel_enu.tolist() == act.astype(np.float32).astype(float).tolist()
            assert cmds.power_split.tolist() == split.astype(np.float32).astype(float).tolist()
            f.drain_frames()
        st = f.stats["policy"]
        assert st["rx_frames"] - rx0 == 300 * 8 and st["rx_datagrams"] - dg0 == 300  # one datagram a tick
        assert st["malformed"] == st["bad_crc"] == st["wrong_target"] == 0


def _tick_frames(n_power: int, seed: int) -> list[list[bytes]]:
    """Five ticks of the policy's frames (as the frame log keeps them), per tick a list of frames."""
    f, link = start(n_power=n_power)
    rng = np.random.default_rng(seed)
    ticks = []
    with f:
        f.drain_frames()
        for _ in range(5):
            f.publish_state(f.t_sim_s + 1.0, HOME3 + [0, 0, 10], np.zeros((3, 3)), np.ones(3))
            link.send_actions(rng.normal(size=(3, 3)), rng.dirichlet(np.ones(n_power), size=3))
            f.poll()
            ticks.append([fr.data for fr in f.drain_frames() if fr.direction == "in"])
    return ticks


def test_a_tick_in_one_datagram_acts_as_its_frames_one_by_one() -> None:
    """The policy's frames batched in one datagram and the same frames one per datagram leave the fleet in the
    same state with the same counters; a corrupted frame in a batch is dropped (bad CRC), the others applied."""
    ticks = _tick_frames(4, seed=5)
    assert all(len(t) == 6 for t in ticks)

    def run(split_frames: bool, corrupt: int | None = None):
        f, _ = start(n_power=4)
        for k, frames in enumerate(ticks):
            f.publish_state(k + 1.0, HOME3 + [0, 0, 10], np.zeros((3, 3)), np.ones(3))
            if corrupt is not None:
                bad = bytearray(frames[corrupt])
                bad[-1] ^= 0xFF
                frames = [*frames[:corrupt], bytes(bad), *frames[corrupt + 1:]]
            for data in frames if split_frames else [b"".join(frames)]:
                f.feed_datagram("policy", data)
            f.poll()
        st = {k: v for k, v in f.stats["policy"].items() if k != "rx_datagrams"}
        c = f.commands()
        out = (tuple(v.snapshot() for v in f.vehicles), c.vel_enu.tobytes(), c.power_split.tobytes(), st,
               [(fr.sysid, fr.data) for fr in f.drain_frames() if fr.direction == "in"][-30:])
        f.close()
        return out

    assert run(False) == run(True)
    batched, single = run(False, corrupt=3), run(True, corrupt=3)
    assert batched == single and batched[3]["bad_crc"] == 5 and batched[3]["rx_frames"] == 5 * 5 + 9
    assert batched[2] != run(False)[2]  # UAV 2's split (frame 3) was not applied


def test_a_large_fleet_gets_datagrams_the_parser_takes() -> None:
    """40 UAVs with a split: 80 frames a tick, sent as datagrams of at most 64 frames; every UAV gets its
    setpoint and split, nothing counted as overflow."""
    n = 40
    home = np.column_stack([np.arange(n) * 10.0, np.zeros(n), np.zeros(n)])
    f = make_fleet(n, clock=Clock(), n_power=3, home=home)
    link = f.policy_link()
    with f:
        f.publish_state(0.0, home, np.zeros((n, 3)), np.ones(n))
        assert link.engage().all()
        f.publish_state(1.0, home + [0, 0, 10], np.zeros((n, 3)), np.ones(n))
        vel = np.random.default_rng(2).normal(size=(n, 3))
        split = np.full((n, 3), 0.25)
        before = f.stats["policy"]
        link.send_actions(vel, split)
        f.poll()
        after = f.stats["policy"]
        assert after["rx_datagrams"] - before["rx_datagrams"] == 2  # 64 + 16 frames
        assert after["rx_frames"] - before["rx_frames"] == 2 * n and after["overflow"] == 0
        c = f.commands()
        assert np.array_equal(c.vel_enu, f32(vel)) and np.array_equal(c.power_split, split)


def test_commands_report_what_each_vehicle_says() -> None:
    """``Fleet.commands`` agrees with each vehicle's own accessors in every state a vehicle can be put in through
    MAVLink: policy offboard, an outside offboard owner, a policy position setpoint, hold, takeoff, land, RTL,
    disarmed."""
    from cosim.mavlink.px4 import Mode

    clock = Clock()
    f, link = start(n_power=2, n=3, clock=clock)
    gcs, policy = mavlink2.MAVLink(None, 255, 190), mavlink2.MAVLink(None, 190, 191)
    with f:
        rng = np.random.default_rng(5)
        seen = set()
        for k in range(1, 40):
            clock.advance(0.1)
            f.publish_state(k * 0.5, f.state.home + [0, 0, 10 + k], rng.normal(size=(3, 3)), np.ones(3))
            link.send_actions(rng.normal(size=(3, 3)), rng.random((3, 2)))
            f.poll()
            i, case = k % 3, k % 8
            sysid = f.sysids[i]
            if case == 1:  # an outside client takes it over
                sp = mavlink2.MAVLink_set_position_target_local_ned_message(0, sysid, 1, 1, 3527, 0, 0, 0, 1.0, 2.0,
                                                                            -0.5, 0, 0, 0, 0, 0)
                f.feed_datagram("gcs", sp.pack(gcs))
                f.feed_datagram("gcs", mavlink2.MAVLink_command_long_message(sysid, 1, 176, 0, 1, 6, 0, 0, 0, 0,
                                                                             0).pack(gcs))
            elif case == 2:  # the policy flies it to a position
                f.feed_datagram("policy", mavlink2.MAVLink_set_position_target_local_ned_message(
                    0, sysid, 1, 1, 2552, 5.0, 3.0, -20.0, 0, 0, 0, 0, 0, 0, 0, 0).pack(policy))
            elif case == 4:  # to 500 m above the origin's altitude
                assert link.command(i, mavlink2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, np.nan, np.nan, np.nan, 1150.0) == ACC
            elif case in (3, 5, 6):
                assert link.set_mode(i, {3: Mode.HOLD, 5: Mode.LAND, 6: Mode.RTL}[case]) == ACC
            elif case == 7:
                assert link.command(i, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0) == ACC
            c = f.commands()
            for j, veh in enumerate(f.vehicles):
                assert np.array_equal(c.vel_enu[j], veh.velocity_enu())
                assert c.controller[j] is veh.control
                assert c.policy[j] == (veh.control is Control.POLICY)
                assert c.armed[j] == veh.armed and c.mode[j] == veh.mode.px4_name
                assert c.owner[j] == (None if veh.owner is None else str(veh.owner))
                assert np.array_equal(c.power_split[j], veh.power_split)
            seen |= set(c.controller)
            if case == 2:  # P control towards the position: capped at MPC_XY_CRUISE
                assert c.controller[i] is Control.POLICY and np.hypot(*c.vel_enu[i, :2]) == pytest.approx(5.0)
            link.engage()  # back to policy OFFBOARD for the next case
    assert seen == set(Control)


def test_publish_state_copies_checks_and_takes_the_course() -> None:
    f = make_fleet(3, clock=Clock())
    with f:
        rng = np.random.default_rng(9)
        heading = f.state.heading.copy()
        for k in range(1, 30):
            pos, vel = rng.normal(size=(3, 3)) * 100, rng.normal(size=(3, 3)) * rng.choice([0.1, 1.0, 5.0])
            bat, ground = rng.random(3), rng.normal(size=3)
            f.publish_state(k * 0.5, pos, vel, bat, ground_z_m=ground)
            st = f.state
            moving = np.hypot(vel[:, 0], vel[:, 1]) > 0.3
            heading = np.where(moving, np.arctan2(vel[:, 0], vel[:, 1]), heading)
            np.testing.assert_allclose(st.heading, heading, rtol=0, atol=1e-15)
            heading = st.heading.copy()
            for mine, theirs in ((st.pos, pos), (st.vel, vel), (st.battery, bat), (st.ground_z, ground)):
                assert np.array_equal(mine, theirs) and not np.shares_memory(mine, theirs)
            assert st.t_sim == k * 0.5 and st.dt_last == 0.5 or k == 1
        given = np.array([0.1, 0.2, 0.3])
        f.publish_state(20.0, pos, vel * 10, bat, heading_rad=given)
        assert np.array_equal(f.state.heading, given)
        for kw, what in (({"pos_enu": np.full((3, 3), np.nan)}, "state"),
                         ({"vel_enu": np.full((3, 3), np.inf)}, "state"),
                         ({"battery_frac": np.array([1.0, np.nan, 1.0])}, "state"),
                         ({"ground_z_m": np.array([0.0, 0.0, np.nan])}, "ground_z_m"),
                         ({"heading_rad": np.array([np.nan, 0.0, 0.0])}, "heading_rad"),
                         ({"battery_voltage_v": np.array([np.nan, 0.0, 0.0])}, "battery_voltage_v")):
            args = {"pos_enu": pos * 2, "vel_enu": vel * 2, "battery_frac": bat / 2, "ground_z_m": ground * 2,
                    "heading_rad": given * 2, **kw}
            st = f.state
            before = [a.copy() for a in (st.pos, st.vel, st.battery, st.ground_z, st.heading)]
            with pytest.raises(ValueError, match=what):
                f.publish_state(21.0, **args)
            after = (st.pos, st.vel, st.battery, st.ground_z, st.heading)
            assert all(np.array_equal(a, b) for a, b in zip(after, before, strict=True)) and st.t_sim == 20.0


def test_the_frame_log_keeps_every_frame_but_our_own_echo() -> None:
    """A datagram of policy frames is logged frame by frame, in order; a frame from one of our own sysids in it is
    dropped and counted, not logged; a full log counts the frames it drops."""
    f, link = start(n_power=2)
    with f:
        f.drain_frames()
        link.send_actions(np.ones((3, 3)), np.full((3, 2), 0.5))
        f.poll()
        frames = f.drain_frames()
        assert [fr.sysid for fr in frames] == [1, 1, 2, 2, 3, 3] and {fr.direction for fr in frames} == {"in"}
        echo = mavlink2.MAVLink_set_position_target_local_ned_message(
            0, 2, 1, 1, 3527, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0).pack(mavlink2.MAVLink(None, 1, 1))
        sp = frames[0].data
        f.feed_datagram("policy", sp + echo + sp)
        assert [r.data for r in f.drain_frames()] == [sp, sp]
        assert f.stats["policy"]["own_echo"] == 1
    f2 = Fleet(FRAME, HOME3, n_power=2, record_limit=2)
    with f2:
        link2 = f2.policy_link()
        f2.publish_state(0.0, HOME3, np.zeros((3, 3)), np.ones(3))
        for _ in range(3):
            link2.send_actions(np.ones((3, 3)), np.full((3, 2), 0.5))
            f2.poll()
        assert f2.counters["frames_overflow"] == 16 and len(f2.drain_frames()) == 2


def test_a_ground_function_is_asked_only_when_landing_detection_needs_it() -> None:
    """``publish_state(ground_z_m=fn)`` (the loop's DSM lookup): ``fn`` runs at the published positions the first
    time the ground is read after the publish, not at all on a tick that does not need it; landing works as with
    the heights given; a non-finite ground from it is refused when read."""
    calls = []

    def ground(x, y):
        calls.append((x.copy(), y.copy()))
        return 0.5 * np.asarray(x) + 1.0

    f, link = start()
    with f:
        pos = f.state.home + [[3.0, 0, 40], [5.0, 1, 60], [7.0, 2, 80]]
        f.publish_state(1.0, pos, np.zeros((3, 3)), np.ones(3), ground_z_m=ground)
        link.send_actions(np.zeros((3, 3)))
        f.poll()
        f.commands()
        assert calls == []  # all in OFFBOARD under the policy: nothing asked for the ground
        assert np.array_equal(f.state.ground_z, 0.5 * pos[:, 0] + 1.0) and len(calls) == 1
        assert np.array_equal(calls[0][0], pos[:, 0]) and np.array_equal(calls[0][1], pos[:, 1])
        f.state.ground_z  # noqa: B018 - evaluated once per publish
        assert len(calls) == 1
        low = pos.copy()
        low[0, 2] = 0.5 * low[0, 0] + 1.0 + 0.05  # UAV 0 just above its ground
        f.publish_state(2.0, low, np.zeros((3, 3)), np.ones(3), ground_z_m=ground)
        assert f.vehicles[0].landed and not f.vehicles[1].landed and len(calls) == 2
        f.publish_state(3.0, low, np.zeros((3, 3)), np.ones(3), ground_z_m=lambda x, y: np.full(3, np.nan))
        with pytest.raises(ValueError, match="ground_z_m"):
            f.state.ground_z  # noqa: B018
