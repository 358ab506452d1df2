"""What the policy link puts on the wire: ordinary MAVLink 2 frames that any pymavlink client decodes back to
the action, and the power split's TUNNEL payload (cosim.mavlink.wire)."""

from __future__ import annotations

import struct

import numpy as np
from mavlink_helpers import FRAME, HOME3
from pymavlink.dialects.v20 import common as mavlink2

from cosim.mavlink import Fleet, power_split_payloads
from cosim.mavlink.px4 import MASK_VELOCITY, TUNNEL_POWER_SPLIT
from cosim.mavlink.wire import read_power_split


def test_policy_frames_are_ordinary_mavlink2() -> None:
    with Fleet(FRAME, HOME3, n_power=5) as f:
        link = f.policy_link()
        f.publish_state(12.5, HOME3, np.zeros((3, 3)), np.ones(3))
        rng = np.random.default_rng(4)
        vel, split = rng.normal(size=(3, 3)) * 7, rng.dirichlet(np.ones(5), size=3)
        link.send_actions(vel, split)
        f.poll()
        frames = [fr for fr in f.drain_frames() if fr.direction == "in"]
    parser = mavlink2.MAVLink(None, 0, 0)
    msgs = [parser.decode(bytearray(fr.data)) for fr in frames]
    assert [m.get_type() for m in msgs] == ["SET_POSITION_TARGET_LOCAL_NED", "TUNNEL"] * 3
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in msgs} == {(190, 191)}
    assert all(m.get_header().incompat_flags == 0 and fr.data[0] == 0xFD for m, fr in zip(msgs, frames, strict=True))
    seqs = [m.get_seq() for m in msgs]
    assert seqs == [(seqs[0] + k) & 0xFF for k in range(6)]
    v32, s32 = vel.astype(np.float32), split.astype(np.float32)
    for i in range(3):
        sp, tun = msgs[2 * i], msgs[2 * i + 1]
        assert (sp.target_system, sp.target_component, sp.coordinate_frame, sp.type_mask) == (i + 1, 1, 1,
                                                                                               MASK_VELOCITY)
        assert (sp.vx, sp.vy, sp.vz) == (v32[i, 1], v32[i, 0], -v32[i, 2]) and sp.time_boot_ms == 12500  # NED
        assert (tun.target_system, tun.payload_type, tun.payload_length) == (i + 1, TUNNEL_POWER_SPLIT, 6 + 4 * 5)
        t_ms, first, values = read_power_split(bytes(tun.payload[:tun.payload_length]), 5)
        assert (t_ms, first) == (12500, 0) and np.array_equal(values, s32[i])


def test_power_split_payloads_round_trip_and_refusals() -> None:
    values = np.random.default_rng(1).random(70)
    payloads = power_split_payloads(2**32 + 7, values)
    assert [len(p) for p in payloads] == [126, 126, 46]
    got = np.zeros(70)
    for p in payloads:
        t_ms, first, vals = read_power_split(p, 70)
        assert t_ms == 7
        got[first:first + len(vals)] = vals
    assert np.array_equal(got, values.astype(np.float32))
    good = power_split_payloads(0, [0.25, 0.75])[0]
    assert read_power_split(good, 2)[2].tolist() == [0.25, 0.75]
    head = struct.pack("<IBB", 0, 0, 2)
    for bad, m in ((good, 3), (good[:-1], 2), (head, 2), (good[:5], 2), (struct.pack("<IBB", 0, 1, 2) + good[6:], 2),
                   (head + struct.pack("<2f", 0.5, float("nan")), 2), (head + struct.pack("<2f", float("inf"), 0), 2)):
        assert read_power_split(bad, m) is None
