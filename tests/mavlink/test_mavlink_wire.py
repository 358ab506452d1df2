"""cosim.mavlink.wire gives pymavlink's bytes and pymavlink's decoded messages."""

from __future__ import annotations

import random

from pymavlink.dialects.v20 import common as mavlink2

from cosim.mavlink import wire


def _fields_equal(a: object, b: object) -> bool:
    for f in a.get_fieldnames():
        x, y = getattr(a, f), getattr(b, f)
        if not (x == y or (x != x and y != y)):  # NaN == NaN
            return False
    return True


def test_pack_and_decode_match_pymavlink() -> None:
    rng = random.Random(7)
    enc = mavlink2.MAVLink(None, 190, 191)
    ref = mavlink2.MAVLink(None, 0, 0)
    fast = wire.FastDecoder()
    for _ in range(500):
        enc.seq = rng.randrange(256)
        v = [rng.choice([0.0, -0.0, rng.uniform(-30, 30), float("nan"), float("inf")]) for _ in range(3)]
        t_ms = rng.randrange(2**32)
        sp = mavlink2.MAVLink_set_position_target_local_ned_message(t_ms, 3, 1, 1, 3527, 0.0, 0.0, 0.0, *v,
                                                                    0.0, 0.0, 0.0, 0.0, 0.0)
        data = bytes(rng.randrange(256) if rng.random() < 0.7 else 0 for _ in range(rng.randrange(129)))
        tun = mavlink2.MAVLink_tunnel_message(3, 1, 0xC051, len(data), list(data.ljust(128, b"\0")))
        frames = [(sp.pack(enc), wire.pack_v2(84, 143, wire.setpoint_velocity_payload(t_ms, 3, 1, 1, 3527, *v),
                                              enc.seq, 190, 191)),
                  (tun.pack(enc), wire.pack_v2(385, 147, wire.tunnel_payload(3, 1, 0xC051, data), enc.seq, 190, 191))]
        for theirs, ours in frames:
            assert ours == theirs
            a, b = ref.decode(bytearray(theirs)), fast.decode(theirs)
            assert type(a) is type(b) and _fields_equal(a, b)
            assert (a.get_msgbuf(), a.get_payload(), a.get_crc(), a._signed) == \
                (b.get_msgbuf(), b.get_payload(), b.get_crc(), b._signed)
            assert vars(a.get_header()) == vars(b.get_header())
            lean = wire.decode_lean(theirs)
            assert (lean.sysid, lean.compid, lean.name) == (190, 191, a.get_type())
            for name in a.get_fieldnames():  # the same values under the same names (TUNNEL's array as bytes)
                x, y = getattr(a, name), getattr(lean.fields, name)
                assert (bytes(x) == y) if name == "payload" else (x == y or (x != x and y != y)), name
            corrupt = bytearray(theirs)
            corrupt[-1] ^= 0x01
            assert fast.decode(bytes(corrupt)) is None  # left to pymavlink, which reports the bad CRC
            assert fast.decode(theirs[:-3]) is None
            assert wire.decode_lean(bytes(corrupt)) is None and wire.decode_lean(theirs[:-3]) is None
            assert wire.decode_lean(theirs + b"\0") is None  # not exactly one frame


def test_fast_decoder_leaves_other_frames_to_pymavlink() -> None:
    enc = mavlink2.MAVLink(None, 255, 190)
    hb = mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(enc)
    assert wire.FastDecoder().decode(hb) is None
    assert wire.FastDecoder().decode(b"\xfe" + hb[1:]) is None  # MAVLink 1
    assert wire.decode_lean(hb) is None and wire.decode_lean(b"\xfe" + hb[1:]) is None
    enc = mavlink2.MAVLink(None, 190, 191)
    sp = mavlink2.MAVLink_set_position_target_local_ned_message(0, 3, 1, 1, 3527, *[0.0] * 11).pack(enc)
    flagged = bytearray(sp)
    flagged[2] = 0x02  # an unknown incompat flag: for the parser to count as malformed
    assert wire.decode_lean(bytes(flagged)) is None


def test_policy_tick_packer_gives_pack_v2s_frames_and_scan_finds_them() -> None:
    import numpy as np

    from cosim.mavlink.policy import power_split_payloads

    rng = np.random.default_rng(3)
    for trial in range(200):
        n, m = int(rng.integers(1, 6)), int(rng.integers(0, 31))
        vel = rng.normal(size=(n, 3)) * 10
        if trial % 5 == 0:
            vel[0] = [0.0, -0.0, 0.0]
        split = rng.random((n, m)) if m else None
        if split is not None and trial % 3 == 0:
            split[:, -1] = 0.0  # trailing zero bytes: MAVLink 2 cuts them
        sysids = [int(s) for s in rng.choice(np.arange(1, 200), n, replace=False)]
        seq, t_ms = int(rng.integers(0, 256)), int(rng.integers(0, 2**32))
        packer = wire.PolicyTickPacker(sysids, 190, 191, 1, 1, 3527, 0xC051)
        data, ends = packer.pack(t_ms, seq, vel, split)
        enu = np.stack((vel[:, 1], vel[:, 0], -vel[:, 2]), axis=1)  # the same velocities in ENU
        assert packer.pack_enu(t_ms, seq, enu, split) == (data, len(ends))
        ref = []
        for i, sysid in enumerate(sysids):
            ref.append(wire.pack_v2(84, 143, wire.setpoint_velocity_payload(t_ms, sysid, 1, 1, 3527, *vel[i].tolist()),
                                    seq + len(ref), 190, 191))
            for p in ([] if split is None else power_split_payloads(t_ms, split[i])):
                ref.append(wire.pack_v2(385, 147, wire.tunnel_payload(sysid, 1, 0xC051, p), seq + len(ref), 190, 191))
        assert data == b"".join(ref)
        assert ends == np.cumsum([len(r) for r in ref]).tolist()
        if len(ref) >= 2:
            assert wire.scan_frames(data) == ends
            got = wire.decode_lean_many(data)
            assert [raw for raw, _ in got] == ref
            assert [f for _, f in got] == [wire.decode_lean(r) for r in ref]
            bad = bytearray(data)
            bad[int(rng.integers(0, len(bad)))] ^= 0x10
            assert wire.scan_frames(bytes(bad)) is None and wire.decode_lean_many(bytes(bad)) is None
            assert wire.scan_frames(data[:-1]) is None and wire.scan_frames(data + b"\0") is None
    hb = mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mavlink2.MAVLink(None, 255, 190))
    assert wire.scan_frames(ref[0] + hb) is None  # another message type: the full parser's
    with __import__("pytest").raises(ValueError, match="float32"), np.errstate(over="ignore"):
        wire.PolicyTickPacker([1], 190, 191, 1, 1, 3527, 0xC051).pack(0, 0, np.array([[1e39, 0, 0]]), None)
    for bad_v, bad_s, which in ((1e39, 0.5, "vel_enu"), (np.nan, 0.5, "vel_enu"), (0.0, np.inf, "power_split"),
                                (0.0, -1e39, "power_split")):
        with __import__("pytest").raises(ValueError, match=which):
            wire.PolicyTickPacker([1, 2], 190, 191, 1, 1, 3527, 0xC051).pack_enu(
                0, 0, np.array([[0.0, 0, 0], [0, 0, bad_v]]), np.array([[0.5, 0.5], [bad_s, 0.5]]))


def test_decode_lean_batch_leaves_vehicles_as_the_general_handlers_do() -> None:
    """Per frame of a datagram, what ``decode_lean_batch`` decodes and the vehicle's fast setters do gives the same
    vehicle state and the same answer as ``decode_lean``'s fields through ``handle_setpoint`` / ``handle_power_split``
    (setpoints of every mask and frame kind, NaN/inf/zero values, truncated payloads, splits of every shape)."""
    import numpy as np

    from cosim.mavlink import Fleet, px4
    from cosim.mavlink.vehicle import Source
    from cosim.world.geo import GeoFrame

    rng = random.Random(11)
    frame = GeoFrame(40.4168, -3.7038, 650.0)
    enc = mavlink2.MAVLink(None, 190, 191)
    masks = [3527, 2503, 2552, 3520, 3576, 3527 | 512, 0, 3527 & ~1024, 0xFFFF]
    frames_kinds = [1, 1, 1, 7, 8, 9, 12, 0, 21]
    seen = set()
    for _ in range(120):
        m = rng.choice([0, 1, 3, 5, 30])
        home = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
        fleets = [Fleet(frame, home, n_power=m) for _ in range(2)]
        for fl in fleets:
            fl.policy_link()
            fl.publish_state(1.0, home + [0, 0, 20], np.zeros((2, 3)), np.ones(2))
            for v in fl.vehicles:  # armed in OFFBOARD under the policy, as in a run
                v.armed, v.mode, v.owner = True, px4.Mode.OFFBOARD, fl.policy_source
        ref_fl, fast_fl = fleets
        sources = [ref_fl.policy_source, Source("gcs", 255, 190)]
        raws = []
        for _ in range(rng.randrange(1, 9)):
            target = rng.choice([1, 2, 1, 2, 9])
            if rng.random() < 0.5:
                val = lambda: rng.choice([0.0, -0.0, rng.uniform(-20, 20), float("nan"), float("inf")])  # noqa: E731
                msg = mavlink2.MAVLink_set_position_target_local_ned_message(
                    rng.randrange(2**32), target, rng.choice([1, 1, 0, 5]), rng.choice(frames_kinds),
                    rng.choice(masks), val(), val(), val(), *(val() for _ in range(3)), 0.0, 0.0, 0.0,
                    rng.choice([0.0, 1.0, float("nan")]), 0.0)
            else:
                k = rng.choice([m, m, max(m - 1, 0), m + 1, 0])
                vals = [rng.choice([rng.random(), 0.0, rng.random(), float("nan")]) for _ in range(k)]
                data = (np.array([rng.randrange(2**32)], "<u4").tobytes()
                        + bytes((rng.choice([0, 0, 1]), rng.choice([m, m, m + 1]))) + np.array(vals, "<f4").tobytes())
                data = data[:rng.choice([len(data), len(data), max(len(data) - 3, 0)])][:128]
                length = rng.choice([len(data), len(data), len(data) + 1, 200])
                msg = mavlink2.MAVLink_tunnel_message(target, rng.choice([1, 0, 1, 3]),
                                                      rng.choice([0xC051, 0xC051, 0xC051, 7]), min(length, 255),
                                                      list(data.ljust(128, b"\0")))
            raws.append(msg.pack(enc))
        datagram = b"".join(raws)
        rows, values = wire.decode_lean_batch(datagram, m)
        assert [r[0] for r in rows] == np.cumsum([len(r) for r in raws]).tolist()
        for k, raw in enumerate(raws):
            lf = wire.decode_lean(raw)
            end, sysid, compid, target, target_comp, code = rows[k]
            f = lf.fields
            assert (sysid, compid, target, target_comp) == (lf.sysid, lf.compid, f.target_system, f.target_component)
            seen.add(code)
            if code == wire.LEAN_IGNORED:
                assert lf.name == "TUNNEL" and f.payload_type != px4.TUNNEL_POWER_SPLIT
                continue
            src = sources[k % 2]
            vr, vf = ref_fl._by_sysid.get(target), fast_fl._by_sysid.get(target)
            if vr is None:
                continue
            if lf.name == "TUNNEL":
                ok_ref = vr.handle_power_split(f.payload[:min(f.payload_length, len(f.payload))], src)
            else:
                ok_ref = vr.handle_setpoint(f, src)
            if code == wire.LEAN_VELOCITY:
                vf.set_velocity_setpoint(values[k, :3], src)
                ok = True
            elif code == wire.LEAN_SPLIT:
                ok = vf.set_power_split(values[k, :m], src)
            else:
                g = wire.lean_fields(raw).fields
                ok = (vf.handle_power_split(g.payload[:min(g.payload_length, len(g.payload))], src)
                      if lf.name == "TUNNEL" else vf.handle_setpoint(g, src))
            assert ok == ok_ref
            assert vf.snapshot() == vr.snapshot()
            assert [sp.vel_enu.tolist() for sp in vf.setpoints.values()] == [
                sp.vel_enu.tolist() for sp in vr.setpoints.values()]
        bad = bytearray(datagram)
        bad[rng.randrange(len(bad))] ^= 0x04
        assert wire.decode_lean_batch(bytes(bad), m) is None
        assert wire.decode_lean_batch(datagram[:-1], m) is None and wire.decode_lean_batch(datagram + b"\0", m) is None
    assert seen == {wire.LEAN_VELOCITY, wire.LEAN_SPLIT, wire.LEAN_OTHER, wire.LEAN_IGNORED}
