"""The recorder's fast paths give the bytes of the stock libraries: mcap's Writer and protobuf's serializer."""

from __future__ import annotations

import io
import random

import numpy as np
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.writer import CompressionType, Writer

from cosim.record import encode as fx
from cosim.record.sink import _Writer
from cosim.record.synthetic import synthetic_scene, synthetic_ticks
from cosim.world.geo import GeoFrame


def _write(cls: type, compression: CompressionType, chunk_size: int) -> bytes:
    rng = random.Random(3)
    out = io.BytesIO()
    w = cls(out, chunk_size=chunk_size, compression=compression)
    w.start(profile="", library="test")
    sid = w.register_schema("s", "jsonschema", b"{}")
    channels = [w.register_channel(f"/t{i}", "json", sid) for i in range(4)]
    t = 0
    for k in range(3000):
        t += rng.randrange(3)
        w.add_message(rng.choice(channels), t, rng.randbytes(rng.randrange(80)), t, k)
    w.finish()
    return out.getvalue()


def test_writer_is_byte_identical_to_mcap() -> None:
    for compression in (CompressionType.ZSTD, CompressionType.NONE):
        for chunk_size in (1 << 20, 2048):
            assert _write(_Writer, compression, chunk_size) == _write(Writer, compression, chunk_size)


def _links_reference(tick, ns: int, antenna_xyz: np.ndarray) -> bytes:
    """/scene/links built field by field with the protobuf classes (the encoder's former code)."""
    sec, nsec = divmod(ns, 1_000_000_000)
    links = SceneUpdate()
    dev_xyz = np.concatenate([tick.gd_xyz, tick.pd_xyz]) if tick.pd_xyz.size else tick.gd_xyz
    for i in range(tick.uav_pos.shape[0]):
        e = links.entities.add()
        e.timestamp.seconds, e.timestamp.nanos = sec, nsec
        e.frame_id = fx.WORLD
        e.id = f"links_{i}"
        px, py, pz = tick.uav_pos[i].tolist()
        devs = dev_xyz[tick.link_dev[i][tick.link_mask[i]]].tolist()
        if devs:
            ln = e.lines.add(type=LinePrimitive.LINE_LIST, thickness=2.0, scale_invariant=True)
            ln.pose.orientation.w = 1.0
            fx._color(ln.color, fx.PALETTE[i % len(fx.PALETTE)], 0.8)
            for dx, dy, dz in devs:
                ln.points.add(x=px, y=py, z=pz)
                ln.points.add(x=dx, y=dy, z=dz)
        k = int(tick.serving_antenna[i])
        if 0 <= k < len(antenna_xyz):
            ln = e.lines.add(type=LinePrimitive.LINE_LIST, thickness=3.0, scale_invariant=True)
            ln.pose.orientation.w = 1.0
            fx._color(ln.color, fx._sinr_rgb(float(tick.sinr_ub_db[i])))
            ax, ay, az = antenna_xyz[k].tolist()
            ln.points.add(x=px, y=py, z=pz)
            ln.points.add(x=ax, y=ay, z=az)
    return links.SerializeToString()


def _cloud_reference(ns: int, xyz: np.ndarray, ids: np.ndarray) -> bytes:
    pc = PointCloud()
    fx._stamp(pc.timestamp, ns)
    pc.frame_id = fx.WORLD
    pc.pose.orientation.w = 1.0
    pc.point_stride = fx.POINT_DTYPE.itemsize
    for name, off, typ in (("x", 0, 8), ("y", 8, 8), ("z", 16, 8), ("id", 24, 5)):
        f = pc.fields.add()
        f.name, f.offset, f.type = name, off, typ
    buf = np.empty(len(xyz), fx.POINT_DTYPE)
    if len(xyz):
        buf["x"], buf["y"], buf["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
        buf["id"] = ids
    pc.data = buf.tobytes()
    return pc.SerializeToString()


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
        assert got["/scene/links"] == _links_reference(tick, ns, enc.antenna_xyz)
        assert got["/pedestrians/points"] == _cloud_reference(ns, tick.pd_xyz, tick.pd_ids)
        assert fx.point_cloud(ns, tick.gd_xyz, np.arange(len(tick.gd_xyz))) == \
            _cloud_reference(ns, tick.gd_xyz, np.arange(len(tick.gd_xyz)))
    assert fx.point_cloud(0, np.zeros((0, 3)), np.zeros(0, np.int64)) == _cloud_reference(0, np.zeros((0, 3)),
                                                                                          np.zeros(0, np.int64))


def test_restamper_matches_restamp() -> None:
    scene = synthetic_scene(n_uav=3, n_gd=5, n_building=50).normalized()
    su = fx.static_scene_update(0, scene)
    fast = fx.Restamper(su)
    for ns in (0, 1, 999_999_999, 10_000_000_000, 123_456_789_012):
        assert fast.bytes(ns) == fx.restamp(su, ns)
