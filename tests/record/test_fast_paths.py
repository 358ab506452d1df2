"""The recorder's fast paths give the bytes of the stock libraries: mcap's Writer and protobuf's serializer."""

from __future__ import annotations

import dataclasses
import io
import random

import numpy as np
from mcap.writer import CompressionType, Writer

from cosim.record import encode as fx
from cosim.record.sink import _Writer, pack_tick, unpack_tick
from cosim.record.synthetic import synthetic_scene, synthetic_ticks
from cosim.record.types import TickRecord
from cosim.world.geo import GeoFrame

from .reference_encode import ReferenceTickEncoder, cloud_reference, links_reference, mavlink_json_reference


def _started(cls: type, compression: CompressionType, chunk_size: int) -> tuple[io.BytesIO, Writer, list[int]]:
    """A started writer of class ``cls`` into a buffer, with one schema and four channels."""
    out = io.BytesIO()
    w = cls(out, chunk_size=chunk_size, compression=compression)
    w.start(profile="", library="test")
    sid = w.register_schema("s", "jsonschema", b"{}")
    return out, w, [w.register_channel(f"/t{i}", "json", sid) for i in range(4)]


def _write(cls: type, compression: CompressionType, chunk_size: int) -> bytes:
    rng = random.Random(3)
    out, w, channels = _started(cls, compression, chunk_size)
    t = 0
    for k in range(3000):
        t += rng.randrange(3)
        w.add_message(rng.choice(channels), t, rng.randbytes(rng.randrange(80)), t, k)
    w.finish()
    return out.getvalue()


def _write_batches(compression: CompressionType, chunk_size: int) -> bytes:
    """``_write``'s messages, those of one log time through one ``add_messages``."""
    rng = random.Random(3)
    out, w, channels = _started(_Writer, compression, chunk_size)
    t = 0
    batch: list[tuple[int, bytes, int]] = []
    for k in range(3000):
        step = rng.randrange(3)
        if step and batch:
            w.add_messages(t, batch)
            batch = []
        t += step
        batch.append((rng.choice(channels), rng.randbytes(rng.randrange(80)), k))
    w.add_messages(t, batch)
    w.add_messages(t, [])
    w.finish()
    return out.getvalue()


def test_writer_is_byte_identical_to_mcap() -> None:
    for compression in (CompressionType.ZSTD, CompressionType.NONE):
        for chunk_size in (1 << 20, 2048, 100):
            ref = _write(Writer, compression, chunk_size)
            assert _write(_Writer, compression, chunk_size) == ref
            assert _write_batches(compression, chunk_size) == ref


def test_assembled_protobuf_matches_the_serializer() -> None:
    scene = synthetic_scene(n_uav=4, n_gd=20, n_building=10).normalized()
    enc = fx.TickEncoder(GeoFrame(52.52, 13.405, 34.0), scene)
    ticks = [t.normalized() for t in synthetic_ticks(30, scene, n_pd=15, m=5)]
    t = ticks[3]
    t.gd_xyz = t.gd_xyz.copy()
    t.gd_xyz[:, 2] = 0.0  # +0.0 coordinates are left out by protobuf, -0.0 is written
    t.gd_xyz[0] = [0.0, -0.0, 0.0]
    t.uav_pos[1, 0] = 0.0
    t.sinr_ub_db[0] = np.nan
    ticks[4].link_mask[:] = False
    ticks[4].serving_antenna[:] = -1
    ticks[5].t_s = 0.0
    for tick in ticks:
        ns = round(tick.t_s * 1e9)
        got = dict(enc.encode(tick, ns))
        assert got["/scene/links"] == links_reference(tick, ns, enc.antenna_xyz)
        assert got["/pedestrians/points"] == cloud_reference(ns, tick.pd_xyz, tick.pd_ids)
        assert fx.point_cloud(ns, tick.gd_xyz, np.arange(len(tick.gd_xyz))) == \
            cloud_reference(ns, tick.gd_xyz, np.arange(len(tick.gd_xyz)))
    assert fx.point_cloud(0, np.zeros((0, 3)), np.zeros(0, np.int64)) == cloud_reference(0, np.zeros((0, 3)),
                                                                                          np.zeros(0, np.int64))


def test_restamper_matches_restamp() -> None:
    scene = synthetic_scene(n_uav=3, n_gd=5, n_building=50).normalized()
    su = fx.static_scene_update(0, scene)
    fast = fx.Restamper(su)
    for ns in (0, 1, 999_999_999, 10_000_000_000, 123_456_789_012):
        assert fast.bytes(ns) == fx.restamp(su, ns)


def _varied_ticks() -> list[TickRecord]:
    """Ticks that reach the encoder's corners: no pedestrians, NaN/inf/-0.0/+0.0 values, no links (m = 0), no
    serving antenna, long link lines (lengths > 127 bytes), the UAV count and the shapes changing between ticks,
    times 0 and whole seconds."""
    scene = synthetic_scene(n_uav=4, n_gd=20, n_building=10).normalized()
    out = [t.normalized() for t in synthetic_ticks(6, scene, n_pd=15, m=5)]
    t = out[1]
    t.uav_pos[0] = [0.0, -0.0, np.nan]
    t.uav_vel[1] = [np.inf, -np.inf, 0.0]
    t.gd_xyz = t.gd_xyz.copy()
    t.gd_xyz[0] = [0.0, -0.0, 0.0]
    t.sinr_ub_db[:] = [np.nan, -5.0, 20.0, -0.0]
    t.uav_battery_frac[:] = [np.nan, 0.125, -np.inf, 0.005]
    out[2].link_mask[:] = False
    out[2].serving_antenna[:] = -1
    out += [t.normalized() for t in synthetic_ticks(3, scene, n_pd=0, m=5, t0_s=6.0)]
    out += [t.normalized() for t in synthetic_ticks(3, scene, n_pd=7, m=0, t0_s=9.0)]
    out += [t.normalized() for t in synthetic_ticks(3, scene, n_pd=30, m=24, t0_s=12.0)]
    small = synthetic_scene(n_uav=2, n_gd=3, n_building=2).normalized()
    out += [dataclasses.replace(t.normalized(), t_s=15.0 + k) for k, t in enumerate(synthetic_ticks(3, small))]
    out[0].t_s = 0.0
    out[3].t_s = 2.5e-9
    return out


def test_tick_encoder_matches_the_reference() -> None:
    """Every per-tick payload is the bytes of the straightforward encoder (protobuf classes, one dict per JSON
    message), also across shape and UAV-count changes and at the edges of proto3's zero rules."""
    scene = synthetic_scene(n_uav=4, n_gd=20, n_building=10).normalized()
    frame = GeoFrame(52.52, 13.405, 34.0)
    fast, ref = fx.TickEncoder(frame, scene), ReferenceTickEncoder(frame, scene)
    for tick in _varied_ticks():
        ns = round(tick.t_s * 1e9)
        for got, want in zip(fast.encode(tick, ns), ref.encode(tick, ns), strict=True):
            assert got == want, got[0]
        # the writer process's ticks: read-only views of the received bytes
        meta, bufs = pack_tick(tick)
        back = unpack_tick(meta, b"".join(bytes(b) for b in bufs))
        assert not back.uav_pos.flags.writeable and back.equals(tick)
        for got, want in zip(fast.encode(back, ns + 1), ref.encode(back, ns + 1), strict=True):
            assert got == want, got[0]


def test_mavlink_json_matches_the_reference() -> None:
    rng = random.Random(5)
    frames = [("/mavlink/to_uav", 1, bytes([0xFD, 9, 0, 0, 3, 1, 1, 0x12, 0x34, 0x05]) + bytes(11)),
              ("/mavlink/from_uav", 255, bytes([0xFE, 9, 0, 1, 1, 30]) + bytes(11)), ("/mavlink/to_uav", 0, b""),
              ("/mavlink/to_uav", 7, b"\xfd\x01"), ("/mavlink/to_uav", 2**63 - 1, b"\xfe" * 5),
              ("/mavlink/to_uav", 2**63, b"x"), ("/mavlink/to_uav", 2**64 - 1, b"y"), ("/mavlink/to_uav", -3, b"z"),
              ("/mavlink/to_uav", True, b"w")]
    frames += [("/mavlink/from_uav", rng.randrange(256), rng.randbytes(rng.randrange(300))) for _ in range(50)]
    for ns, t_s in ((0, 0.0), (1_500_000_000, 1.5), (123_456_789_012, 123.456789012), (10**16, 1e7),
                    (5, 5e-9), (2**62, 2**62 / 1e9)):
        got = fx.mavlink_jsons(ns, t_s, frames)
        assert got == [mavlink_json_reference(ns, t_s, sysid, raw) for _, sysid, raw in frames]
        assert [fx.mavlink_json(ns, t_s, sysid, raw) for _, sysid, raw in frames] == got
