"""The payloads of a cosim MCAP file: Foxglove protobuf messages (the ``foxglove-schemas-protobuf`` classes) and
cosim's JSON messages (orjson).

Every payload depends only on its inputs (no wall clock), so equal inputs give equal bytes.
"""

from __future__ import annotations

import base64
import math
from typing import Any

import numpy as np
import orjson
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.LocationFixes_pb2 import LocationFixes
from foxglove_schemas_protobuf.Log_pb2 import Log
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


# --- JSON -----------------------------------------------------------------------------------------------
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


# --- protobuf helpers -----------------------------------------------------------------------------------
def _stamp(ts: Any, ns: int) -> None:
    ts.seconds, ts.nanos = divmod(ns, 1_000_000_000)


def _color(c: Any, rgb: tuple[float, float, float], a: float = 1.0) -> None:
    c.r, c.g, c.b = rgb
    c.a = a


def _yaw_quat(q: Any, yaw: float) -> None:
    q.z = math.sin(yaw / 2)
    q.w = math.cos(yaw / 2)


def _sinr_rgb(sinr_db: float) -> tuple[float, float, float]:
    lo, hi = SINR_COLOR_RANGE_DB
    u = 0.0 if not math.isfinite(sinr_db) else min(max((sinr_db - lo) / (hi - lo), 0.0), 1.0)
    return (1.0 - u, u, 0.1)


def _cloud_template() -> PointCloud:
    """The fixed fields of cosim's point clouds: frame, pose, stride, field layout."""
    pc = PointCloud(frame_id=WORLD, point_stride=POINT_DTYPE.itemsize)
    pc.pose.orientation.w = 1.0
    for name, typ in (("x", 8), ("y", 8), ("z", 8), ("id", 5)):  # PackedElementField FLOAT64 = 8, UINT32 = 5
        pc.fields.add(name=name, offset=POINT_DTYPE.fields[name][1], type=typ)
    return pc


_CLOUD = _cloud_template()


def point_cloud(ns: int, xyz: np.ndarray, ids: np.ndarray) -> bytes:
    """foxglove.PointCloud in frame ``world`` with float64 x, y, z and uint32 id."""
    pc = PointCloud()
    pc.CopyFrom(_CLOUD)
    _stamp(pc.timestamp, ns)
    if len(xyz):
        pts = np.empty(len(xyz), POINT_DTYPE)
        pts["x"], pts["y"], pts["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
        pts["id"] = ids
        pc.data = pts.tobytes()
    return pc.SerializeToString()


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


def _text(e: SceneEntity, x: float, y: float, z: float, rgb: tuple[float, float, float], text: str,
          font_size: float = 12.0) -> None:
    t = e.texts.add(billboard=True, font_size=font_size, scale_invariant=True, text=text)
    t.pose.position.x, t.pose.position.y, t.pose.position.z = x, y, z
    t.pose.orientation.w = 1.0
    _color(t.color, rgb)


def static_scene_update(ns: int, scene: StaticScene) -> SceneUpdate:
    """Buildings (cubes), base stations (mast, sector arrows, label) and UAV destinations."""
    su = SceneUpdate()
    e = su.entities.add(frame_id=WORLD, id="buildings")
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
    e = su.entities.add(frame_id=WORLD, id="base_stations")
    az = scene.sector_azimuth_deg.tolist()
    for k, (x, y, z) in enumerate(scene.bs_xyz.tolist()):
        h = max(min(z, 30.0), 1.0)
        cyl = e.cylinders.add(bottom_scale=1.0, top_scale=1.0)
        cyl.pose.position.x, cyl.pose.position.y, cyl.pose.position.z = x, y, z - h / 2
        cyl.pose.orientation.w = 1.0
        cyl.size.x, cyl.size.y, cyl.size.z = 1.5, 1.5, h
        _color(cyl.color, (0.35, 0.35, 0.40))
        for a in az:
            arr = e.arrows.add(shaft_length=12.0, shaft_diameter=0.8, head_length=4.0, head_diameter=2.5)
            arr.pose.position.x, arr.pose.position.y, arr.pose.position.z = x, y, z
            _yaw_quat(arr.pose.orientation, math.radians(90.0 - a))  # compass -> ENU yaw
            _color(arr.color, (0.95, 0.75, 0.10))
        _text(e, x, y, z + 5.0, (1.0, 1.0, 1.0), f"BS {k}")
    e = su.entities.add(frame_id=WORLD, id="destinations")
    for i, (x, y, z) in enumerate(scene.uav_dest.tolist()):
        s = e.spheres.add()
        s.pose.position.x, s.pose.position.y, s.pose.position.z = x, y, z
        s.pose.orientation.w = 1.0
        s.size.x = s.size.y = s.size.z = 4.0
        _color(s.color, PALETTE[i % len(PALETTE)], 0.6)
        _text(e, x, y, z + 4.0, PALETTE[i % len(PALETTE)], f"dest {i}")
    return restamp(su, ns)


def restamp(su: SceneUpdate, ns: int) -> SceneUpdate:
    """``su`` with every entity's timestamp set to ``ns`` (changed in place)."""
    for e in su.entities:
        _stamp(e.timestamp, ns)
    return su


class TickEncoder:
    """The per-tick payloads of :meth:`encode`; keeps each UAV's last heading (held while hovering). What does not
    change between ticks (frame ids, colours, shapes) is built once per UAV count and copied per tick."""

    def __init__(self, frame: GeoFrame, scene: StaticScene):
        self.frame = frame
        self.antenna_xyz = scene.antenna_xyz().tolist()
        self._yaw: list[float] = []
        self._uav: list[SceneEntity] = []

    def _templates(self, n: int) -> None:
        """/scene/uavs' entity per UAV (all but the timestamp and the label's text) and the link lines' heads."""
        self._yaw = [0.0] * n
        self._uav = []
        for i in range(n):
            rgb = PALETTE[i % len(PALETTE)]
            e = SceneEntity(frame_id=uav_frame(i), id=uav_frame(i), frame_locked=True)
            c = e.cubes.add()
            c.pose.orientation.w = 1.0
            c.size.x, c.size.y, c.size.z = 2.0, 2.0, 0.6
            _color(c.color, rgb)
            a = e.arrows.add(shaft_length=2.5, shaft_diameter=0.3, head_length=1.0, head_diameter=0.8)
            a.pose.orientation.w = 1.0
            _color(a.color, rgb)
            _text(e, 0.0, 0.0, 3.0, (1.0, 1.0, 1.0), "", font_size=14.0)
            self._uav.append(e)

    def encode(self, tick: TickRecord, ns: int) -> list[tuple[str, bytes]]:
        """(topic, payload) for every per-tick topic, in the order they are written (``tick`` normalized)."""
        n = tick.uav_pos.shape[0]
        if n != len(self._uav):
            self._templates(n)
        sec, nsec = divmod(ns, 1_000_000_000)
        pos = tick.uav_pos.tolist()
        yaw = self._yaw
        for i, (vx, vy, _) in enumerate(tick.uav_vel.tolist()):
            if vx * vx + vy * vy > 0.01:  # > 0.1 m/s horizontally
                yaw[i] = math.atan2(vy, vx)
        lon, lat = self.frame.to_wgs84(tick.uav_pos[:, 0], tick.uav_pos[:, 1])
        lon, lat = np.atleast_1d(lon).tolist(), np.atleast_1d(lat).tolist()
        modes = tick.uav_mode.tolist()
        tf, fixes, uavs, links = FrameTransforms(), LocationFixes(), SceneUpdate(), SceneUpdate()
        for i, (x, y, z) in enumerate(pos):
            rgb = PALETTE[i % len(PALETTE)]
            t = tf.transforms.add(parent_frame_id=WORLD, child_frame_id=uav_frame(i))
            t.timestamp.seconds, t.timestamp.nanos = sec, nsec
            t.translation.x, t.translation.y, t.translation.z = x, y, z
            _yaw_quat(t.rotation, yaw[i])
            f = fixes.fixes.add(frame_id=uav_frame(i), latitude=lat[i], longitude=lon[i],
                                altitude=z + self.frame.alt0_m)
            f.timestamp.seconds, f.timestamp.nanos = sec, nsec
            _color(f.color, rgb)
            e = uavs.entities.add()
            e.CopyFrom(self._uav[i])
            e.timestamp.seconds, e.timestamp.nanos = sec, nsec
            b = float(tick.uav_battery_frac[i])
            e.texts[0].text = f"{e.id} {modes[i]} {b * 100:.0f}%" if math.isfinite(b) else f"{e.id} {modes[i]}"
            self._links(links.entities.add(frame_id=WORLD, id=f"links_{i}"), tick, i, (x, y, z), rgb, sec, nsec)
        head = {"timestamp": {"sec": sec, "nsec": nsec}, "t_s": tick.t_s, "step": tick.step}
        return [
            (rt.TF, tf.SerializeToString()),
            (rt.UAV_GPS, fixes.SerializeToString()),
            (rt.SCENE_UAVS, uavs.SerializeToString()),
            (rt.SCENE_LINKS, links.SerializeToString()),
            (rt.PD_POINTS, point_cloud(ns, tick.pd_xyz, tick.pd_ids)),
            (rt.UAV_STATE, json_exact({**head, "pos_m": tick.uav_pos, "vel_mps": tick.uav_vel,
                                       "battery_frac": tick.uav_battery_frac, "energy_j": tick.uav_energy_j,
                                       "mode": modes})),
            (rt.RADIO_LINKS, json_exact({**head, "serving_antenna": tick.serving_antenna,
                                         "sinr_ub_db": tick.sinr_ub_db, "link_dev": tick.link_dev,
                                         "link_mask": tick.link_mask, "link_capacity_bps": tick.link_capacity_bps,
                                         "power_split": tick.power_split})),
            (rt.RL_STEP, json_exact({**head, "action": tick.action, "r": tick.r, "r_hat": tick.r_hat,
                                     "qos": tick.qos})),
        ]

    def _links(self, e: SceneEntity, tick: TickRecord, i: int, p: tuple[float, float, float],
               rgb: tuple[float, float, float], sec: int, nsec: int) -> None:
        """/scene/links' entity of UAV ``i`` at ``p``: a line to each connected device, one to the serving antenna."""
        e.timestamp.seconds, e.timestamp.nanos = sec, nsec
        x, y, z = p
        used = tick.link_dev[i][tick.link_mask[i]]
        if used.size:
            g = len(tick.gd_xyz)
            ln = e.lines.add(type=LinePrimitive.LINE_LIST, thickness=2.0, scale_invariant=True)
            ln.pose.orientation.w = 1.0
            for d in used.tolist():
                dx, dy, dz = (tick.gd_xyz[d] if d < g else tick.pd_xyz[d - g]).tolist()
                ln.points.add(x=x, y=y, z=z)
                ln.points.add(x=dx, y=dy, z=dz)
            _color(ln.color, rgb, 0.8)
        k = int(tick.serving_antenna[i])
        if 0 <= k < len(self.antenna_xyz):
            ln = e.lines.add(type=LinePrimitive.LINE_LIST, thickness=3.0, scale_invariant=True)
            ln.pose.orientation.w = 1.0
            ax, ay, az = self.antenna_xyz[k]
            ln.points.add(x=x, y=y, z=z)
            ln.points.add(x=ax, y=ay, z=az)
            _color(ln.color, _sinr_rgb(float(tick.sinr_ub_db[i])))


# --- MAVLink frames and log lines -------------------------------------------------------------------------
def mavlink_msgid(raw: bytes) -> int:
    """Message id from a MAVLink 2 (0xFD) or 1 (0xFE) frame header; -1 otherwise."""
    if len(raw) >= 10 and raw[0] == 0xFD:
        return raw[7] | (raw[8] << 8) | (raw[9] << 16)
    if len(raw) >= 6 and raw[0] == 0xFE:
        return raw[5]
    return -1


def mavlink_json(ns: int, t_s: float, sysid: int, raw: bytes) -> bytes:
    """The JSON message of one MAVLink frame (``MavlinkFrame`` schema)."""
    sec, nsec = divmod(ns, 1_000_000_000)
    return json_bytes({"timestamp": {"sec": sec, "nsec": nsec}, "t_s": t_s, "sysid": sysid,
                       "msgid": mavlink_msgid(raw), "len": len(raw), "data": base64.b64encode(raw).decode("ascii")})


def log_message(ns: int, text: str, level: int, name: str) -> bytes:
    msg = Log(level=level, message=text, name=name)  # type: ignore[arg-type]
    _stamp(msg.timestamp, ns)
    return msg.SerializeToString()


__all__ = ["PALETTE", "POINT_DTYPE", "PROTOBUF_TYPES", "TickEncoder", "WORLD", "decode_point_cloud",
           "file_descriptor_set", "json_bytes", "json_exact", "log_message", "mavlink_json", "mavlink_msgid",
           "point_cloud", "restamp", "restore_nonfinite", "static_scene_update", "uav_frame"]
