"""Serialisation of ticks into Foxglove protobuf messages and the recorder's JSON messages.

Every payload depends only on its inputs (no wall clock), so equal inputs give equal bytes.
"""

from __future__ import annotations

import base64
import math
from typing import Any

import numpy as np
import orjson
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix
from foxglove_schemas_protobuf.LocationFixes_pb2 import LocationFixes
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.Point3_pb2 import Point3
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.TextPrimitive_pb2 import TextPrimitive
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.descriptor import FileDescriptor
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from numba import njit

from cosim.record import types as rt
from cosim.record.types import StaticScene, TickRecord
from cosim.world.geo import GeoFrame

WORLD = "world"
_JSON_OPTS = orjson.OPT_SERIALIZE_NUMPY

#: UAV colours (RGB, 0..1), cycled by index
PALETTE = ((0.12, 0.47, 0.71), (1.0, 0.50, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16), (0.58, 0.40, 0.74),
           (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.50, 0.50, 0.50), (0.74, 0.74, 0.13), (0.09, 0.75, 0.81))

#: point layout of the PD/GD clouds: x, y, z float64 and id uint32 (exact positions, 28 B a point)
POINT_DTYPE = np.dtype([("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("id", "<u4")])

#: SINR (dB) mapped onto red..green for the UAV-BS line
SINR_COLOR_RANGE_DB = (-5.0, 20.0)

PROTOBUF_TYPES = {"foxglove.FrameTransforms": FrameTransforms, "foxglove.LocationFixes": LocationFixes,
                  "foxglove.SceneUpdate": SceneUpdate, "foxglove.PointCloud": PointCloud, "foxglove.Log": Log}


def uav_frame(i: int) -> str:
    return f"uav_{i}"


def file_descriptor_set(message_class: Any) -> bytes:
    """Serialized FileDescriptorSet of a protobuf message class and its imports (MCAP protobuf schema data)."""
    fds = FileDescriptorSet()
    seen: set[str] = set()

    def add(fd: FileDescriptor) -> None:
        for dep in fd.dependencies:
            if dep.name not in seen:
                seen.add(dep.name)
                add(dep)
        fd.CopyToProto(fds.file.add())

    add(message_class.DESCRIPTOR.file)
    return fds.SerializeToString()


def json_bytes(obj: dict) -> bytes:
    """Compact JSON (numpy arrays allowed; NaN/inf become null)."""
    return orjson.dumps(obj, option=_JSON_OPTS)


def _nonfinite(obj: dict) -> dict[str, list[list[Any]]]:
    out: dict[str, list[list[Any]]] = {}
    for key, v in obj.items():
        if isinstance(v, np.ndarray) and v.dtype.kind == "f":
            flat = v.reshape(-1)
            bad = np.flatnonzero(~np.isfinite(flat))
            if bad.size:
                out[key] = [[int(j), "nan" if math.isnan(flat[j]) else ("inf" if flat[j] > 0 else "-inf")]
                            for j in bad]
    return out


def json_exact(obj: dict) -> bytes:
    """Like :func:`json_bytes`, but when a float array holds NaN/inf (written as null) the message gets a
    ``nonfinite`` member, ``{field: [[flat_index, "nan"|"inf"|"-inf"], ...]}``, so a reader restores it."""
    data = orjson.dumps(obj, option=_JSON_OPTS)
    if b"null" not in data:
        return data
    bad = _nonfinite(obj)
    return orjson.dumps({**obj, "nonfinite": bad}, option=_JSON_OPTS) if bad else data


def restore_nonfinite(arr: np.ndarray, marks: list[list[Any]] | None) -> np.ndarray:
    """Put the values listed by :func:`json_exact` back into ``arr`` (float array, changed in place)."""
    if marks:
        flat = arr.reshape(-1)
        for j, what in marks:
            flat[int(j)] = float(what)
    return arr


# --- protobuf wire format, for messages assembled from cached serialized parts -------------------------
# Protobuf writes fields in field-number order, and a message's encoding is the concatenation of its fields'
# encodings; so the parts that never change are serialized once (with the official classes) and only the
# changing ones per tick. The result is the bytes ``SerializeToString`` gives for the whole message (tested).

def _tag(message_class: Any, field: str, wire_type: int = 2) -> int:
    """The one-byte tag of a field (number < 16); wire type 2: length-delimited, 1: 64-bit."""
    number = message_class.DESCRIPTOR.fields_by_name[field].number
    assert number < 16, f"{message_class.__name__}.{field}: tag needs more than one byte"
    return number << 3 | wire_type


def _varint(n: int) -> bytes:
    out = bytearray()
    while n > 0x7F:
        out.append(n & 0x7F | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)


def _len_field(tag: int, payload: bytes) -> bytes:
    """A length-delimited field: tag, varint length, payload."""
    n = len(payload)
    return (bytes((tag, n)) if n < 0x80 else bytes((tag,)) + _varint(n)) + payload


def _stamp(ts: Any, ns: int) -> None:
    ts.seconds, ts.nanos = divmod(ns, 1_000_000_000)


def _time(ns: int) -> dict:
    s, n = divmod(ns, 1_000_000_000)
    return {"sec": s, "nsec": n}


def _color(c: Any, rgb: tuple[float, float, float], a: float = 1.0) -> None:
    c.r, c.g, c.b = rgb
    c.a = a


def _yaw_quat(q: Any, yaw: float) -> None:
    q.x = 0.0
    q.y = 0.0
    q.z = math.sin(yaw / 2)
    q.w = math.cos(yaw / 2)


def _sinr_rgb(sinr_db: float) -> tuple[float, float, float]:
    lo, hi = SINR_COLOR_RANGE_DB
    u = 0.0 if not math.isfinite(sinr_db) else min(max((sinr_db - lo) / (hi - lo), 0.0), 1.0)
    return (1.0 - u, u, 0.1)


def _cloud_layout() -> bytes:
    """The fixed fields of cosim's point clouds (frame, pose, stride, field layout), serialized once."""
    pc = PointCloud()
    pc.frame_id = WORLD
    pc.pose.orientation.w = 1.0
    pc.point_stride = POINT_DTYPE.itemsize
    for name, off, typ in (("x", 0, 8), ("y", 8, 8), ("z", 16, 8), ("id", 24, 5)):
        f = pc.fields.add()
        f.name = name
        f.offset = off
        f.type = typ  # PackedElementField.NumericType FLOAT64 = 8, UINT32 = 5
    return pc.SerializeToString()


_CLOUD_LAYOUT = _cloud_layout()
_CLOUD_DATA_TAG = _tag(PointCloud, "data")
_CLOUD_STAMP_TAG = _tag(PointCloud, "timestamp")
assert [POINT_DTYPE.fields[c][1] for c in ("x", "y", "z", "id")] == [0, 8, 16, 24]


def point_cloud(ns: int, xyz: np.ndarray, ids: np.ndarray) -> bytes:
    """foxglove.PointCloud in frame ``world`` with float64 x, y, z and uint32 id.

    Assembled from its serialized parts in field order (timestamp, the fixed layout, data): the bytes protobuf
    gives for the whole message."""
    k = len(xyz)
    stamp = _len_field(_CLOUD_STAMP_TAG, _timestamp(*divmod(ns, 1_000_000_000)))
    if not k:
        return stamp + _CLOUD_LAYOUT
    buf = np.empty(k * POINT_DTYPE.itemsize, np.uint8)  # the points' x, y, z and id, as two strided views
    np.ndarray((k, 3), np.float64, buf, 0, (POINT_DTYPE.itemsize, 8))[...] = xyz
    np.ndarray((k,), np.uint32, buf, 24, (POINT_DTYPE.itemsize,))[...] = ids
    return stamp + _CLOUD_LAYOUT + _len_field(_CLOUD_DATA_TAG, buf.tobytes())


def decode_point_cloud(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    """(xyz (k, 3) float64, ids (k,) int64) from a point cloud written by :func:`point_cloud`."""
    pc = PointCloud.FromString(data)
    layout = {f.name: (f.offset, f.type) for f in pc.fields}
    if (layout.get("x"), layout.get("y"), layout.get("z"), layout.get("id")) != ((0, 8), (8, 8), (16, 8), (24, 5)) \
            or pc.point_stride != POINT_DTYPE.itemsize:
        raise ValueError("point cloud layout is not cosim's (x, y, z float64, id uint32)")
    arr = np.frombuffer(pc.data, POINT_DTYPE)
    xyz = np.column_stack([arr["x"], arr["y"], arr["z"]]) if len(arr) else np.zeros((0, 3))
    return xyz, arr["id"].astype(np.int64)


def static_scene_update(ns: int, scene: StaticScene) -> SceneUpdate:
    """Buildings (cubes), base stations (mast, sector arrows, label) and UAV destinations."""
    su = SceneUpdate()
    e = su.entities.add()
    _stamp(e.timestamp, ns)
    e.frame_id = WORLD
    e.id = "buildings"
    boxes = scene.building_boxes
    top = float(boxes[:, 5].max()) if len(boxes) else 1.0
    for x0, y0, z0, x1, y1, z1 in boxes.tolist():
        c = e.cubes.add()
        p = c.pose.position
        p.x, p.y, p.z = (x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2
        c.pose.orientation.w = 1.0
        c.size.x, c.size.y, c.size.z = x1 - x0, y1 - y0, z1 - z0
        u = min(max(z1 / top, 0.0), 1.0) if top > 0 else 0.0
        _color(c.color, (0.55 + 0.3 * u, 0.58 + 0.3 * u, 0.65 + 0.3 * u), 0.85)
    e = su.entities.add()
    _stamp(e.timestamp, ns)
    e.frame_id = WORLD
    e.id = "base_stations"
    az = scene.sector_azimuth_deg.tolist()
    for k, (x, y, z) in enumerate(scene.bs_xyz.tolist()):
        h = max(min(z, 30.0), 1.0)
        cyl = e.cylinders.add()
        cyl.pose.position.x, cyl.pose.position.y, cyl.pose.position.z = x, y, z - h / 2
        cyl.pose.orientation.w = 1.0
        cyl.size.x, cyl.size.y, cyl.size.z = 1.5, 1.5, h
        cyl.bottom_scale = cyl.top_scale = 1.0
        _color(cyl.color, (0.35, 0.35, 0.40))
        for a in az:
            arr = e.arrows.add()
            arr.pose.position.x, arr.pose.position.y, arr.pose.position.z = x, y, z
            _yaw_quat(arr.pose.orientation, math.radians(90.0 - a))  # compass -> ENU yaw
            arr.shaft_length, arr.shaft_diameter, arr.head_length, arr.head_diameter = 12.0, 0.8, 4.0, 2.5
            _color(arr.color, (0.95, 0.75, 0.10))
        t = e.texts.add()
        t.pose.position.x, t.pose.position.y, t.pose.position.z = x, y, z + 5.0
        t.pose.orientation.w = 1.0
        t.billboard = True
        t.font_size = 12.0
        t.scale_invariant = True
        _color(t.color, (1.0, 1.0, 1.0))
        t.text = f"BS {k}"
    e = su.entities.add()
    _stamp(e.timestamp, ns)
    e.frame_id = WORLD
    e.id = "destinations"
    for i, (x, y, z) in enumerate(scene.uav_dest.tolist()):
        s = e.spheres.add()
        s.pose.position.x, s.pose.position.y, s.pose.position.z = x, y, z
        s.pose.orientation.w = 1.0
        s.size.x = s.size.y = s.size.z = 4.0
        _color(s.color, PALETTE[i % len(PALETTE)], 0.6)
        t = e.texts.add()
        t.pose.position.x, t.pose.position.y, t.pose.position.z = x, y, z + 4.0
        t.pose.orientation.w = 1.0
        t.billboard = True
        t.font_size = 12.0
        t.scale_invariant = True
        _color(t.color, PALETTE[i % len(PALETTE)])
        t.text = f"dest {i}"
    return su


def restamp(su: SceneUpdate, ns: int) -> bytes:
    """Serialize a cached SceneUpdate with every entity's timestamp set to ``ns``."""
    for e in su.entities:
        _stamp(e.timestamp, ns)
    return su.SerializeToString()


class Restamper:
    """A SceneUpdate that changes only in its entities' timestamps, serialized once: ``bytes(ns)`` gives what
    :func:`restamp` gives, re-serializing only the timestamps."""

    def __init__(self, su: SceneUpdate):
        self._rest = []
        for e in su.entities:
            bare = SceneEntity()
            bare.CopyFrom(e)
            bare.ClearField("timestamp")
            self._rest.append(bare.SerializeToString())

    def bytes(self, ns: int) -> bytes:
        stamp = SceneEntity()
        _stamp(stamp.timestamp, ns)
        head = stamp.SerializeToString()
        return b"".join(_len_field(_ENTITY, head + rest) for rest in self._rest)


# --- the per-tick protobuf messages, written by one compiled pass ----------------------------------------
# /tf, /uav/gps and /scene/links change per tick only in timestamps, doubles and which lines exist: the kernel
# writes them field by field into one buffer from the fixed parts serialized once per UAV count (ids, colours,
# line heads). proto3 leaves out a double that is +0.0 (bit pattern zero; -0.0 and NaN are written) and an
# int that is 0; a submessage that was set is written even when empty (its timestamp at time 0).

#: tags of the fields the kernel writes (field number << 3 | wire type: 2 length-delimited, 1 64-bit)
_TF_ENTRY = _tag(FrameTransforms, "transforms")
_TF_STAMP = _tag(FrameTransform, "timestamp")
_TF_TRANSLATION = _tag(FrameTransform, "translation")
_TF_ROTATION = _tag(FrameTransform, "rotation")
_FIX_ENTRY = _tag(LocationFixes, "fixes")
_FIX_STAMP = _tag(LocationFix, "timestamp")
_FIX_LAT, _FIX_LON, _FIX_ALT = (_tag(LocationFix, f, 1) for f in ("latitude", "longitude", "altitude"))
_ENTITY = _tag(SceneUpdate, "entities")
_ENTITY_STAMP = _tag(SceneEntity, "timestamp")
_ENTITY_LINES = _tag(SceneEntity, "lines")
_ENTITY_TEXTS = _tag(SceneEntity, "texts")
_LINE_POINTS = _tag(LinePrimitive, "points")
_LINE_COLOR = _tag(LinePrimitive, "color")
_TEXT_TEXT = _tag(TextPrimitive, "text")
_X, _Y, _Z = (_tag(Point3, c, 1) for c in "xyz")  # Point3 and Vector3
_QZ, _QW = (_tag(Quaternion, c, 1) for c in "zw")
_R, _G, _B, _A = (_tag(Color, c, 1) for c in "rgba")
assert tuple(_tag(Vector3, c, 1) for c in "xyz") == (_X, _Y, _Z)


@njit(cache=True)
def _put_f64(out: np.ndarray, at: int, tag: int, v: float, sc: np.ndarray, sc8: np.ndarray) -> int:
    """A double field (left out when +0.0); ``sc``/``sc8``: a 1-element float64 scratch and its bytes."""
    if v == 0.0 and math.copysign(1.0, v) > 0.0:
        return at
    out[at] = tag
    sc[0] = v
    for k in range(8):  # (element by element: a slice assignment costs more than the copy)
        out[at + 1 + k] = sc8[k]
    return at + 9


@njit(cache=True)
def _put(out: np.ndarray, at: int, src: np.ndarray, start: int, end: int) -> int:
    """Copy ``src[start:end]`` to ``out[at:]``."""
    for k in range(start, end):
        out[at] = src[k]
        at += 1
    return at


@njit(cache=True)
def _close(out: np.ndarray, start: int, end: int) -> int:
    """Finish the length-delimited field whose tag is at ``start`` (one length byte reserved after it, the
    payload from ``start + 2`` to ``end``): write the varint length, moving the payload if it needs more bytes."""
    n = end - start - 2
    if n < 0x80:
        out[start + 1] = n
        return end
    k = 1
    m = n >> 7
    while m:
        k += 1
        m >>= 7
    for q in range(end - 1, start + 1, -1):  # move the payload k - 1 bytes on, last byte first
        out[q + k - 1] = out[q]
    m = n
    p = start + 1
    while m > 0x7F:
        out[p] = (m & 0x7F) | 0x80
        m >>= 7
        p += 1
    out[p] = m
    return end + k - 1


@njit(cache=True)
def _put_point(out: np.ndarray, at: int, tag: int, x: float, y: float, z: float, sc: np.ndarray,
               sc8: np.ndarray) -> int:
    """One entry of a repeated Point3 field."""
    s = at
    out[at] = tag
    at += 2
    at = _put_f64(out, at, _X, x, sc, sc8)
    at = _put_f64(out, at, _Y, y, sc, sc8)
    at = _put_f64(out, at, _Z, z, sc, sc8)
    return _close(out, s, at)


@njit(cache=True)
def _tick_messages(stamp: np.ndarray, parts: np.ndarray, part_at: np.ndarray, pos: np.ndarray, qz: np.ndarray,
                   qw: np.ndarray, lat: np.ndarray, lon: np.ndarray, alt: np.ndarray, gd: np.ndarray,
                   pd: np.ndarray, ant: np.ndarray, link_dev: np.ndarray, mask: np.ndarray, serving: np.ndarray,
                   sinr: np.ndarray, lo: float, span: float) -> tuple[np.ndarray, int, int, int]:
    """/tf, /uav/gps and /scene/links of one tick, one after the other in the returned buffer (with the ends of
    the three). ``stamp``: the serialized Timestamp; ``parts[part_at[j]:part_at[j + 1]]``: part j, for UAV i
    4i: /tf's frame ids, 4i + 1: /uav/gps's frame id and colour, 4i + 2: the link entity's frame and id, 4i + 3:
    the device line's colour; 4n: the device line's head, 4n + 1: the serving line's head (fields before the
    points)."""
    n, m = mask.shape
    g = len(gd)
    n_ant = len(ant)
    out = np.empty(len(parts) + n * (384 + 64 * m) + 64, np.uint8)
    sc = np.empty(1, np.float64)
    sc8 = sc.view(np.uint8)
    ns = len(stamp)
    at = 0
    for i in range(n):  # /tf: FrameTransform(timestamp, parent and child frame, translation, rotation)
        e = at
        out[at] = _TF_ENTRY
        at += 2
        out[at] = _TF_STAMP
        out[at + 1] = ns
        at = _put(out, at + 2, stamp, 0, ns)
        at = _put(out, at, parts, part_at[4 * i], part_at[4 * i + 1])
        s = at
        out[at] = _TF_TRANSLATION
        at += 2
        at = _put_f64(out, at, _X, pos[i, 0], sc, sc8)
        at = _put_f64(out, at, _Y, pos[i, 1], sc, sc8)
        at = _put_f64(out, at, _Z, pos[i, 2], sc, sc8)
        at = _close(out, s, at)
        s = at
        out[at] = _TF_ROTATION
        at += 2
        at = _put_f64(out, at, _QZ, qz[i], sc, sc8)
        at = _put_f64(out, at, _QW, qw[i], sc, sc8)
        at = _close(out, s, at)
        at = _close(out, e, at)
    end_tf = at
    for i in range(n):  # /uav/gps: LocationFix(latitude, longitude, altitude, timestamp, frame id, colour)
        e = at
        out[at] = _FIX_ENTRY
        at += 2
        at = _put_f64(out, at, _FIX_LAT, lat[i], sc, sc8)
        at = _put_f64(out, at, _FIX_LON, lon[i], sc, sc8)
        at = _put_f64(out, at, _FIX_ALT, alt[i], sc, sc8)
        out[at] = _FIX_STAMP
        out[at + 1] = ns
        at = _put(out, at + 2, stamp, 0, ns)
        at = _put(out, at, parts, part_at[4 * i + 1], part_at[4 * i + 2])
        at = _close(out, e, at)
    end_gps = at
    for i in range(n):  # /scene/links: SceneEntity(timestamp, frame and id, the device line, the serving line)
        e = at
        out[at] = _ENTITY
        at += 2
        out[at] = _ENTITY_STAMP
        out[at + 1] = ns
        at = _put(out, at + 2, stamp, 0, ns)
        at = _put(out, at, parts, part_at[4 * i + 2], part_at[4 * i + 3])
        x, y, z = pos[i, 0], pos[i, 1], pos[i, 2]
        s = -1
        for j in range(m):
            if mask[i, j]:
                if s < 0:
                    s = at
                    out[at] = _ENTITY_LINES
                    at = _put(out, at + 2, parts, part_at[4 * n], part_at[4 * n + 1])
                d = link_dev[i, j]
                at = _put_point(out, at, _LINE_POINTS, x, y, z, sc, sc8)
                if d < g:
                    at = _put_point(out, at, _LINE_POINTS, gd[d, 0], gd[d, 1], gd[d, 2], sc, sc8)
                else:
                    at = _put_point(out, at, _LINE_POINTS, pd[d - g, 0], pd[d - g, 1], pd[d - g, 2], sc, sc8)
        if s >= 0:
            at = _put(out, at, parts, part_at[4 * i + 3], part_at[4 * i + 4])
            at = _close(out, s, at)
        k = serving[i]
        if 0 <= k < n_ant:
            s = at
            out[at] = _ENTITY_LINES
            at = _put(out, at + 2, parts, part_at[4 * n + 1], part_at[4 * n + 2])
            at = _put_point(out, at, _LINE_POINTS, x, y, z, sc, sc8)
            at = _put_point(out, at, _LINE_POINTS, ant[k, 0], ant[k, 1], ant[k, 2], sc, sc8)
            u = 0.0  # _sinr_rgb: (1 - u, u, 0.1), alpha 1
            if math.isfinite(sinr[i]):
                u = (sinr[i] - lo) / span
                u = 0.0 if u < 0.0 else u  # Python's max(u, 0.0), then min(u, 1.0) (-0.0 kept)
                u = 1.0 if u > 1.0 else u
            c = at
            out[at] = _LINE_COLOR
            at += 2
            at = _put_f64(out, at, _R, 1.0 - u, sc, sc8)
            at = _put_f64(out, at, _G, u, sc, sc8)
            at = _put_f64(out, at, _B, 0.1, sc, sc8)
            at = _put_f64(out, at, _A, 1.0, sc, sc8)
            at = _close(out, c, at)
            at = _close(out, s, at)
        at = _close(out, e, at)
    return out, end_tf, end_gps, at


def _warm_up() -> None:
    """Call the kernel once on writable arrays (the writer process's and the inline writer's ticks): numba loads
    (or compiles) it now, at the recorder's start, rather than at its first tick."""
    f, i = np.zeros((1, 3)), np.zeros((1, 1), np.int64)
    u8, one = np.zeros(1, np.uint8), np.zeros(1)
    _tick_messages(u8, u8, np.zeros(7, np.int64), f, one, one, one, one, one, f, f, f, i, i.astype(bool),
                   np.zeros(1, np.int64), one, -5.0, 25.0)


def _timestamp(sec: int, nsec: int) -> bytes:
    """A serialized google.protobuf.Timestamp (fields left out when 0)."""
    return (b"\x08" + _varint(sec) if sec else b"") + (b"\x10" + _varint(nsec) if nsec else b"")


class TickEncoder:
    """Builds the per-tick payloads from parts serialized at the first tick (only the changing fields are
    written per tick); keeps each UAV's last heading (held while hovering)."""

    def __init__(self, frame: GeoFrame, scene: StaticScene):
        self.frame = frame
        self.scene = scene
        self.antenna_xyz = np.ascontiguousarray(scene.antenna_xyz(), dtype=np.float64)
        self._n = -1
        self._to_wgs = frame._to_wgs.transform  # GeoFrame.to_wgs84 without its conversions (float arrays here)
        _warm_up()


    def _templates(self, n: int) -> None:
        self._n = n
        self._yaw = [0.0] * n
        parts = []
        for i in range(n):
            rgb = PALETTE[i % len(PALETTE)]
            x = FrameTransforms().transforms.add()
            x.parent_frame_id = WORLD
            x.child_frame_id = uav_frame(i)
            parts.append(x.SerializeToString())
            f = LocationFixes().fixes.add()
            f.frame_id = uav_frame(i)
            _color(f.color, rgb)
            parts.append(f.SerializeToString())
            parts.append(SceneEntity(frame_id=WORLD, id=f"links_{i}").SerializeToString())
            tail = LinePrimitive()
            _color(tail.color, rgb, 0.8)
            parts.append(tail.SerializeToString())
        head = LinePrimitive(type=LinePrimitive.LINE_LIST, thickness=2.0, scale_invariant=True)
        head.pose.orientation.w = 1.0
        parts.append(head.SerializeToString())
        head.thickness = 3.0
        parts.append(head.SerializeToString())
        self._parts = np.frombuffer(bytearray(b"".join(parts)), np.uint8)
        self._part_at = np.cumsum([0] + [len(p) for p in parts], dtype=np.int64)
        # /scene/uavs: per UAV its entity's fixed fields (all but the timestamp and the label) and the label's
        # fixed fields (all but the text, its last field)
        self._ids = [uav_frame(i) for i in range(n)]
        self._uav_entity = []
        for i in range(n):
            e = SceneEntity(frame_id=uav_frame(i), id=uav_frame(i), frame_locked=True)
            rgb = PALETTE[i % len(PALETTE)]
            c = e.cubes.add()
            c.pose.orientation.w = 1.0
            c.size.x, c.size.y, c.size.z = 2.0, 2.0, 0.6
            _color(c.color, rgb)
            a = e.arrows.add()
            a.pose.orientation.w = 1.0
            a.shaft_length, a.shaft_diameter, a.head_length, a.head_diameter = 2.5, 0.3, 1.0, 0.8
            _color(a.color, rgb)
            self._uav_entity.append(e.SerializeToString())
        t = TextPrimitive(billboard=True, font_size=14.0, scale_invariant=True)
        t.pose.position.z = 3.0
        t.pose.orientation.w = 1.0
        _color(t.color, (1.0, 1.0, 1.0))
        self._label = t.SerializeToString()

    def encode(self, tick: TickRecord, ns: int) -> list[tuple[str, bytes]]:
        """(topic, payload) for every per-tick topic, in the order they are written."""
        n = tick.uav_pos.shape[0]
        if n != self._n:
            self._templates(n)
        sec, nsec = divmod(ns, 1_000_000_000)
        vel = tick.uav_vel.tolist()
        yaw = self._yaw
        qz, qw = [], []
        sin, cos, atan2 = math.sin, math.cos, math.atan2
        for i in range(n):
            vx, vy = vel[i][0], vel[i][1]
            if vx * vx + vy * vy > 0.01:  # > 0.1 m/s horizontally
                yaw[i] = atan2(vy, vx)
            qz.append(sin(yaw[i] / 2))
            qw.append(cos(yaw[i] / 2))
        stamp = _timestamp(sec, nsec)
        pos = tick.uav_pos
        lon, lat = self._to_wgs(pos[:, 0], pos[:, 1])
        lo, hi = SINR_COLOR_RANGE_DB
        buf, end_tf, end_gps, end = _tick_messages(
            np.frombuffer(bytearray(stamp), np.uint8), self._parts, self._part_at, pos, np.array(qz), np.array(qw),
            np.atleast_1d(lat), np.atleast_1d(lon), pos[:, 2] + self.frame.alt0_m, tick.gd_xyz, tick.pd_xyz,
            self.antenna_xyz, tick.link_dev, tick.link_mask, tick.serving_antenna, tick.sinr_ub_db, lo, hi - lo)
        data = buf[:end].tobytes()

        entity_stamp = _len_field(_ENTITY_STAMP, stamp)
        bat = tick.uav_battery_frac.tolist()
        modes = tick.uav_mode.tolist()
        uavs = []
        label, isfinite = self._label, math.isfinite
        for name, fixed, mode, b in zip(self._ids, self._uav_entity, modes, bat, strict=True):
            text = (f"{name} {mode} {b * 100:.0f}%" if isfinite(b) else f"{name} {mode}").encode()
            uavs.append(_len_field(_ENTITY, entity_stamp + fixed + _len_field(
                _ENTITY_TEXTS, label + _len_field(_TEXT_TEXT, text))))

        head = {"timestamp": {"sec": sec, "nsec": nsec}, "t_s": tick.t_s, "step": tick.step}
        return [
            (rt.TF, data[:end_tf]),
            (rt.UAV_GPS, data[end_tf:end_gps]),
            (rt.SCENE_UAVS, b"".join(uavs)),
            (rt.SCENE_LINKS, data[end_gps:]),
            (rt.PD_POINTS, point_cloud(ns, tick.pd_xyz, tick.pd_ids)),
            (rt.UAV_STATE, json_exact({**head, "pos_m": pos, "vel_mps": tick.uav_vel,
                                       "battery_frac": tick.uav_battery_frac, "energy_j": tick.uav_energy_j,
                                       "mode": modes})),
            (rt.RADIO_LINKS, json_exact({**head, "serving_antenna": tick.serving_antenna,
                                         "sinr_ub_db": tick.sinr_ub_db, "link_dev": tick.link_dev,
                                         "link_mask": tick.link_mask, "link_capacity_bps": tick.link_capacity_bps,
                                         "power_split": tick.power_split})),
            (rt.RL_STEP, json_exact({**head, "action": tick.action, "r": tick.r, "r_hat": tick.r_hat,
                                     "qos": tick.qos})),
        ]




def mavlink_msgid(raw: bytes) -> int:
    """Message id from a MAVLink 2 (0xFD) or 1 (0xFE) frame header; -1 otherwise."""
    if len(raw) >= 10 and raw[0] == 0xFD:
        return raw[7] | (raw[8] << 8) | (raw[9] << 16)
    if len(raw) >= 6 and raw[0] == 0xFE:
        return raw[5]
    return -1


def mavlink_json(ns: int, t_s: float, sysid: int, raw: bytes) -> bytes:
    """The JSON message of one MAVLink frame (``MavlinkFrame`` schema)."""
    return json_bytes({"timestamp": _time(ns), "t_s": t_s, "sysid": sysid, "msgid": mavlink_msgid(raw),
                       "len": len(raw), "data": base64.b64encode(raw).decode("ascii")})


def mavlink_jsons(ns: int, t_s: float, frames: list[tuple[Any, int, bytes]]) -> list[bytes]:
    """``mavlink_json(ns, t_s, sysid, raw)`` of each (topic, sysid, raw): the bytes orjson gives, formatted around
    the shared head (time as orjson writes it), base64 and the integers."""
    sec, nsec = divmod(ns, 1_000_000_000)
    head = b'{"timestamp":{"sec":%d,"nsec":%d},"t_s":%s,"sysid":' % (sec, nsec, orjson.dumps(t_s, option=_JSON_OPTS))
    b64 = base64.b64encode
    out = []
    for _, sysid, raw in frames:
        if sysid.__class__ is int and 0 <= sysid < 1 << 63 and raw.__class__ is bytes:
            msgid = (raw[7] | raw[8] << 8 | raw[9] << 16 if len(raw) >= 10 and raw[0] == 0xFD else
                     raw[5] if len(raw) >= 6 and raw[0] == 0xFE else -1)  # mavlink_msgid
            out.append(b'%s%d,"msgid":%d,"len":%d,"data":"%s"}' % (head, sysid, msgid, len(raw), b64(raw)))
        else:  # (what orjson makes of other integers)
            out.append(mavlink_json(ns, t_s, sysid, raw))
    return out


def log_message(ns: int, text: str, level: int, name: str) -> bytes:
    msg = Log()
    _stamp(msg.timestamp, ns)
    msg.level = level
    msg.message = text
    msg.name = name
    return msg.SerializeToString()


__all__ = ["PALETTE", "POINT_DTYPE", "PROTOBUF_TYPES", "Restamper", "TickEncoder", "WORLD",
           "decode_point_cloud", "file_descriptor_set", "json_bytes", "json_exact", "log_message", "mavlink_json",
           "mavlink_jsons", "mavlink_msgid", "point_cloud", "restamp", "restore_nonfinite", "static_scene_update",
           "uav_frame"]
