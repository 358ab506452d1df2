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
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.LocationFixes_pb2 import LocationFixes
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.Point3_pb2 import Point3
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf.descriptor import FileDescriptor
from google.protobuf.descriptor_pb2 import FileDescriptorSet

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

def _tag(message_class: Any, field: str) -> int:
    """The one-byte tag of a length-delimited field (number < 16)."""
    number = message_class.DESCRIPTOR.fields_by_name[field].number
    assert number < 16, f"{message_class.__name__}.{field}: tag needs more than one byte"
    return number << 3 | 2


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


#: one entry of a repeated Point3 field: tag, length, then x, y, z as tagged doubles (29 bytes, no padding)
_POINT_ENTRY = np.dtype([("tag", "u1"), ("len", "u1"), ("tx", "u1"), ("x", "<f8"), ("ty", "u1"), ("y", "<f8"),
                         ("tz", "u1"), ("z", "<f8")])
_POINT_COORD_TAGS = tuple(Point3.DESCRIPTOR.fields_by_name[c].number << 3 | 1 for c in "xyz")  # 64-bit wire type


def _point_entries(tag: int, xyz: np.ndarray) -> tuple[bytes, list[int]]:
    """Rows of ``xyz`` as entries of the repeated Point3 field ``tag``, as protobuf writes them (proto3 leaves out
    a coordinate that is +0.0); returns the bytes and the offset where each entry starts (plus the end)."""
    xyz = np.ascontiguousarray(xyz, dtype=np.float64)
    k = len(xyz)
    rec = np.empty(k, _POINT_ENTRY)
    rec["tag"] = tag
    rec["tx"], rec["ty"], rec["tz"] = _POINT_COORD_TAGS
    rec["x"], rec["y"], rec["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    zero = xyz.view(np.uint64) == 0  # exactly +0.0 (-0.0 is written)
    if not zero.any():
        rec["len"] = 27
        return rec.tobytes(), list(range(0, 29 * k + 1, 29))
    dropped = zero.sum(axis=1)
    rec["len"] = 27 - 9 * dropped
    keep = np.ones((k, 29), dtype=bool)
    for j, first in enumerate((2, 11, 20)):
        keep[zero[:, j], first:first + 9] = False
    starts = np.zeros(k + 1, dtype=np.int64)
    np.cumsum(29 - 9 * dropped, out=starts[1:])
    return rec.view(np.uint8).reshape(k, 29)[keep].tobytes(), starts.tolist()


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


def point_cloud(ns: int, xyz: np.ndarray, ids: np.ndarray) -> bytes:
    """foxglove.PointCloud in frame ``world`` with float64 x, y, z and uint32 id.

    Assembled from its serialized parts in field order (timestamp, the fixed layout, data): the bytes protobuf
    gives for the whole message."""
    stamp = PointCloud()
    _stamp(stamp.timestamp, ns)
    buf = np.empty(len(xyz), POINT_DTYPE)
    if len(xyz):
        buf["x"], buf["y"], buf["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
        buf["id"] = ids
    data = buf.tobytes()
    return stamp.SerializeToString() + _CLOUD_LAYOUT + (_len_field(_CLOUD_DATA_TAG, data) if data else b"")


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
        return b"".join(_len_field(_UPDATE_ENTITIES_TAG, head + rest) for rest in self._rest)


class TickEncoder:
    """Builds the per-tick payloads from message templates made at the first tick (only the changing
    fields are set per tick); keeps each UAV's last heading (held while hovering)."""

    def __init__(self, frame: GeoFrame, scene: StaticScene):
        self.frame = frame
        self.scene = scene
        self.antenna_xyz = scene.antenna_xyz()
        self._n = -1

    def _templates(self, n: int) -> None:
        self._n = n
        self._yaw = [0.0] * n
        self._tf = FrameTransforms()
        for i in range(n):
            x = self._tf.transforms.add()
            x.parent_frame_id = WORLD
            x.child_frame_id = uav_frame(i)
        self._fixes = LocationFixes()
        for i in range(n):
            f = self._fixes.fixes.add()
            f.frame_id = uav_frame(i)
            _color(f.color, PALETTE[i % len(PALETTE)])
        self._uavs = SceneUpdate()
        self._texts = []
        for i in range(n):
            e = self._uavs.entities.add()
            e.frame_id = uav_frame(i)
            e.id = uav_frame(i)
            e.frame_locked = True
            rgb = PALETTE[i % len(PALETTE)]
            c = e.cubes.add()
            c.pose.orientation.w = 1.0
            c.size.x, c.size.y, c.size.z = 2.0, 2.0, 0.6
            _color(c.color, rgb)
            a = e.arrows.add()
            a.pose.orientation.w = 1.0
            a.shaft_length, a.shaft_diameter, a.head_length, a.head_diameter = 2.5, 0.3, 1.0, 0.8
            _color(a.color, rgb)
            t = e.texts.add()
            t.pose.position.z = 3.0
            t.pose.orientation.w = 1.0
            t.billboard = True
            t.font_size = 14.0
            t.scale_invariant = True
            _color(t.color, (1.0, 1.0, 1.0))
            self._texts.append(t)
        # /scene/links, assembled per tick from serialized parts: each entity's frame and id, each line kind's
        # fixed fields (before the points) and colour (after them)
        self._link_entity = [SceneEntity(frame_id=WORLD, id=f"links_{i}").SerializeToString() for i in range(n)]
        head = LinePrimitive(type=LinePrimitive.LINE_LIST, thickness=2.0, scale_invariant=True)
        head.pose.orientation.w = 1.0
        self._device_line = head.SerializeToString()
        head.thickness = 3.0
        self._serving_line = head.SerializeToString()
        self._device_color = []
        for i in range(n):
            tail = LinePrimitive()
            _color(tail.color, PALETTE[i % len(PALETTE)], 0.8)
            self._device_color.append(tail.SerializeToString())

    def encode(self, tick: TickRecord, ns: int) -> list[tuple[str, bytes]]:
        """(topic, payload) for every per-tick topic, in the order they are written."""
        n = tick.uav_pos.shape[0]
        if n != self._n:
            self._templates(n)
        sec, nsec = divmod(ns, 1_000_000_000)
        pos = tick.uav_pos.tolist()
        vel = tick.uav_vel.tolist()
        yaw = self._yaw
        for i in range(n):
            vx, vy = vel[i][0], vel[i][1]
            if vx * vx + vy * vy > 0.01:  # > 0.1 m/s horizontally
                yaw[i] = math.atan2(vy, vx)
        out: list[tuple[str, bytes]] = []

        for i, x in enumerate(self._tf.transforms):
            x.timestamp.seconds, x.timestamp.nanos = sec, nsec
            x.translation.x, x.translation.y, x.translation.z = pos[i]
            x.rotation.z, x.rotation.w = math.sin(yaw[i] / 2), math.cos(yaw[i] / 2)
        out.append((rt.TF, self._tf.SerializeToString()))

        lon, lat = self.frame.to_wgs84(tick.uav_pos[:, 0], tick.uav_pos[:, 1])
        lon, lat = np.atleast_1d(lon).tolist(), np.atleast_1d(lat).tolist()
        alt0 = self.frame.alt0_m
        for i, f in enumerate(self._fixes.fixes):
            f.timestamp.seconds, f.timestamp.nanos = sec, nsec
            f.latitude, f.longitude, f.altitude = lat[i], lon[i], pos[i][2] + alt0
        out.append((rt.UAV_GPS, self._fixes.SerializeToString()))

        bat = tick.uav_battery_frac.tolist()
        modes = tick.uav_mode.tolist()
        for i, e in enumerate(self._uavs.entities):
            e.timestamp.seconds, e.timestamp.nanos = sec, nsec
            b = bat[i]
            self._texts[i].text = f"{e.id} {modes[i]} {b * 100:.0f}%" if math.isfinite(b) else f"{e.id} {modes[i]}"
        out.append((rt.SCENE_UAVS, self._uavs.SerializeToString()))

        out.append((rt.SCENE_LINKS, self._links(tick, sec, nsec)))

        out.append((rt.PD_POINTS, point_cloud(ns, tick.pd_xyz, tick.pd_ids)))

        head = {"timestamp": {"sec": sec, "nsec": nsec}, "t_s": tick.t_s, "step": tick.step}
        out.append((rt.UAV_STATE, json_exact({**head, "pos_m": tick.uav_pos, "vel_mps": tick.uav_vel,
                                             "battery_frac": tick.uav_battery_frac, "energy_j": tick.uav_energy_j,
                                             "mode": modes})))
        out.append((rt.RADIO_LINKS, json_exact({**head, "serving_antenna": tick.serving_antenna,
                                               "sinr_ub_db": tick.sinr_ub_db, "link_dev": tick.link_dev,
                                               "link_mask": tick.link_mask,
                                               "link_capacity_bps": tick.link_capacity_bps,
                                               "power_split": tick.power_split})))
        out.append((rt.RL_STEP, json_exact({**head, "action": tick.action, "r": tick.r, "r_hat": tick.r_hat,
                                           "qos": tick.qos})))
        return out


    def _links(self, tick: TickRecord, sec: int, nsec: int) -> bytes:
        """/scene/links: per UAV an entity ``links_i`` in ``world`` with a LINE_LIST to its connected devices (UAV
        colour) and a line to its serving antenna (coloured by SINR), as one SceneUpdate."""
        pos = tick.uav_pos
        ant = self.antenna_xyz
        mask = tick.link_mask
        serving = tick.serving_antenna
        has_serving = (serving >= 0) & (serving < len(ant))
        dev_xyz = np.concatenate([tick.gd_xyz, tick.pd_xyz]) if tick.pd_xyz.size else tick.gd_xyz
        # every line's points as (UAV, other end) pairs: first the device pairs (row-major: UAV by UAV, slot
        # order), then the serving-antenna pairs; serialized in one go, cut per line below
        uav_of = np.nonzero(mask)[0]
        n_pairs = len(uav_of)
        pairs = np.empty((n_pairs + int(has_serving.sum()), 2, 3))
        pairs[:n_pairs, 0] = pos[uav_of]
        pairs[:n_pairs, 1] = dev_xyz[tick.link_dev[mask]]
        pairs[n_pairs:, 0] = pos[has_serving]
        pairs[n_pairs:, 1] = ant[serving[has_serving]]
        data, at = _point_entries(_LINE_POINTS_TAG, pairs.reshape(-1, 3))

        stamp = SceneEntity()
        stamp.timestamp.seconds, stamp.timestamp.nanos = sec, nsec
        stamp_bytes = stamp.SerializeToString()
        n_dev = mask.sum(axis=1).tolist()
        sinr = tick.sinr_ub_db.tolist()
        device_pair, serving_pair = 0, n_pairs
        entities = []
        for i, has in enumerate(has_serving.tolist()):
            lines = b""
            if n_dev[i]:
                end = device_pair + n_dev[i]
                lines += _len_field(_ENTITY_LINES_TAG, self._device_line + data[at[2 * device_pair]:at[2 * end]]
                                    + self._device_color[i])
                device_pair = end
            if has:
                r, g, b = _sinr_rgb(sinr[i])
                lines += _len_field(_ENTITY_LINES_TAG, self._serving_line
                                    + data[at[2 * serving_pair]:at[2 * serving_pair + 2]]
                                    + _len_field(_LINE_COLOR_TAG, Color(r=r, g=g, b=b, a=1.0).SerializeToString()))
                serving_pair += 1
            entities.append(_len_field(_UPDATE_ENTITIES_TAG, stamp_bytes + self._link_entity[i] + lines))
        return b"".join(entities)


_LINE_POINTS_TAG = _tag(LinePrimitive, "points")
_LINE_COLOR_TAG = _tag(LinePrimitive, "color")
_ENTITY_LINES_TAG = _tag(SceneEntity, "lines")
_UPDATE_ENTITIES_TAG = _tag(SceneUpdate, "entities")


def mavlink_msgid(raw: bytes) -> int:
    """Message id from a MAVLink 2 (0xFD) or 1 (0xFE) frame header; -1 otherwise."""
    if len(raw) >= 10 and raw[0] == 0xFD:
        return raw[7] | (raw[8] << 8) | (raw[9] << 16)
    if len(raw) >= 6 and raw[0] == 0xFE:
        return raw[5]
    return -1


def mavlink_json(ns: int, t_s: float, sysid: int, raw: bytes) -> bytes:
    return json_bytes({"timestamp": _time(ns), "t_s": t_s, "sysid": sysid, "msgid": mavlink_msgid(raw),
                       "len": len(raw), "data": base64.b64encode(raw).decode("ascii")})


def log_message(ns: int, text: str, level: int, name: str) -> bytes:
    msg = Log()
    _stamp(msg.timestamp, ns)
    msg.level = level
    msg.message = text
    msg.name = name
    return msg.SerializeToString()


__all__ = ["PALETTE", "POINT_DTYPE", "PROTOBUF_TYPES", "Restamper", "TickEncoder", "WORLD",
           "decode_point_cloud", "file_descriptor_set", "json_bytes", "json_exact", "log_message", "mavlink_json",
           "mavlink_msgid", "point_cloud", "restamp", "restore_nonfinite", "static_scene_update", "uav_frame"]
