"""The straightforward encoders the recorder's fast paths are pinned against: every per-tick message built field
by field with the protobuf classes, every JSON message as one dict (the encoders' former code)."""

from __future__ import annotations

import base64
import math

import numpy as np
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.LocationFixes_pb2 import LocationFixes
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from cosim.record import encode as fx
from cosim.record import types as rt
from cosim.record.types import StaticScene, TickRecord
from cosim.world.geo import GeoFrame


def links_reference(tick: TickRecord, ns: int, antenna_xyz: np.ndarray) -> bytes:
    """/scene/links."""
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


def cloud_reference(ns: int, xyz: np.ndarray, ids: np.ndarray) -> bytes:
    """A foxglove.PointCloud of float64 x, y, z and uint32 id."""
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


def mavlink_json_reference(ns: int, t_s: float, sysid: int, raw: bytes) -> bytes:
    return fx.json_bytes({"timestamp": fx._time(ns), "t_s": t_s, "sysid": sysid, "msgid": fx.mavlink_msgid(raw),
                          "len": len(raw), "data": base64.b64encode(raw).decode("ascii")})


class ReferenceTickEncoder:
    """``TickEncoder``'s payloads, every message built anew per tick; keeps each UAV's last heading."""

    def __init__(self, frame: GeoFrame, scene: StaticScene):
        self.frame = frame
        self.antenna_xyz = scene.antenna_xyz()
        self._yaw: list[float] = []

    def encode(self, tick: TickRecord, ns: int) -> list[tuple[str, bytes]]:
        n = tick.uav_pos.shape[0]
        if len(self._yaw) != n:
            self._yaw = [0.0] * n
        sec, nsec = divmod(ns, 1_000_000_000)
        pos = tick.uav_pos.tolist()
        vel = tick.uav_vel.tolist()
        for i in range(n):
            vx, vy = vel[i][0], vel[i][1]
            if vx * vx + vy * vy > 0.01:
                self._yaw[i] = math.atan2(vy, vx)
        out = []

        tf = FrameTransforms()
        for i in range(n):
            x = tf.transforms.add()
            x.timestamp.seconds, x.timestamp.nanos = sec, nsec
            x.parent_frame_id = fx.WORLD
            x.child_frame_id = fx.uav_frame(i)
            x.translation.x, x.translation.y, x.translation.z = pos[i]
            x.rotation.z, x.rotation.w = math.sin(self._yaw[i] / 2), math.cos(self._yaw[i] / 2)
        out.append((rt.TF, tf.SerializeToString()))

        lon, lat = self.frame.to_wgs84(tick.uav_pos[:, 0], tick.uav_pos[:, 1])
        lon, lat = np.atleast_1d(lon).tolist(), np.atleast_1d(lat).tolist()
        fixes = LocationFixes()
        for i in range(n):
            f = fixes.fixes.add()
            f.timestamp.seconds, f.timestamp.nanos = sec, nsec
            f.frame_id = fx.uav_frame(i)
            f.latitude, f.longitude, f.altitude = lat[i], lon[i], pos[i][2] + self.frame.alt0_m
            fx._color(f.color, fx.PALETTE[i % len(fx.PALETTE)])
        out.append((rt.UAV_GPS, fixes.SerializeToString()))

        uavs = SceneUpdate()
        bat = tick.uav_battery_frac.tolist()
        modes = tick.uav_mode.tolist()
        for i in range(n):
            e = uavs.entities.add()
            e.timestamp.seconds, e.timestamp.nanos = sec, nsec
            e.frame_id = fx.uav_frame(i)
            e.id = fx.uav_frame(i)
            e.frame_locked = True
            rgb = fx.PALETTE[i % len(fx.PALETTE)]
            c = e.cubes.add()
            c.pose.orientation.w = 1.0
            c.size.x, c.size.y, c.size.z = 2.0, 2.0, 0.6
            fx._color(c.color, rgb)
            a = e.arrows.add()
            a.pose.orientation.w = 1.0
            a.shaft_length, a.shaft_diameter, a.head_length, a.head_diameter = 2.5, 0.3, 1.0, 0.8
            fx._color(a.color, rgb)
            t = e.texts.add()
            t.pose.position.z = 3.0
            t.pose.orientation.w = 1.0
            t.billboard = True
            t.font_size = 14.0
            t.scale_invariant = True
            fx._color(t.color, (1.0, 1.0, 1.0))
            b = bat[i]
            t.text = f"{e.id} {modes[i]} {b * 100:.0f}%" if math.isfinite(b) else f"{e.id} {modes[i]}"
        out.append((rt.SCENE_UAVS, uavs.SerializeToString()))

        out.append((rt.SCENE_LINKS, links_reference(tick, ns, self.antenna_xyz)))
        out.append((rt.PD_POINTS, cloud_reference(ns, tick.pd_xyz, tick.pd_ids)))

        head = {"timestamp": {"sec": sec, "nsec": nsec}, "t_s": tick.t_s, "step": tick.step}
        out.append((rt.UAV_STATE, fx.json_exact({**head, "pos_m": tick.uav_pos, "vel_mps": tick.uav_vel,
                                                "battery_frac": tick.uav_battery_frac,
                                                "energy_j": tick.uav_energy_j, "mode": modes})))
        out.append((rt.RADIO_LINKS, fx.json_exact({**head, "serving_antenna": tick.serving_antenna,
                                                  "sinr_ub_db": tick.sinr_ub_db, "link_dev": tick.link_dev,
                                                  "link_mask": tick.link_mask,
                                                  "link_capacity_bps": tick.link_capacity_bps,
                                                  "power_split": tick.power_split})))
        out.append((rt.RL_STEP, fx.json_exact({**head, "action": tick.action, "r": tick.r, "r_hat": tick.r_hat,
                                              "qos": tick.qos})))
        return out
