"""Data recorded per tick and once per run, and the topic names of a cosim MCAP log.

Everything is in the scenario's local frame (x east, y north, z up, metres; see ``cosim.world.geo``).
Arrays are numpy; shapes use ``n`` UAVs, ``k`` pedestrians (PDs, varies per tick), ``g`` ground
devices (GDs), ``m`` link slots per UAV and ``a`` action components.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

#: value of the ``format`` key in the ``cosim.recording`` metadata record
FORMAT = "cosim-mcap/1"

# --- topics -------------------------------------------------------------------------------------
TF = "/tf"
UAV_GPS = "/uav/gps"
SCENE_UAVS = "/scene/uavs"
SCENE_LINKS = "/scene/links"
SCENE_STATIC = "/scene/static"
PD_POINTS = "/pedestrians/points"
GD_POINTS = "/ground_devices/points"
UAV_STATE = "/uav/state"
RADIO_LINKS = "/radio/links"
RL_STEP = "/rl/step"
LOG = "/log"
MAVLINK_TO_UAV = "/mavlink/to_uav"
MAVLINK_FROM_UAV = "/mavlink/from_uav"

#: topics with exactly one message per tick
TICK_TOPICS = (TF, UAV_GPS, SCENE_UAVS, SCENE_LINKS, PD_POINTS, UAV_STATE, RADIO_LINKS, RL_STEP)
#: topics written at the first tick, then every ``static_period_s`` of simulated time (GDs also on change)
PERIODIC_TOPICS = (SCENE_STATIC, GD_POINTS)
#: topics written when the caller has something to write
EVENT_TOPICS = (LOG, MAVLINK_TO_UAV, MAVLINK_FROM_UAV)
ALL_TOPICS = TICK_TOPICS + PERIODIC_TOPICS + EVENT_TOPICS

#: ``write_mavlink`` directions and their topics (seen from the UAV: to_uav = commands/setpoints)
MAVLINK_TOPICS = {"to_uav": MAVLINK_TO_UAV, "from_uav": MAVLINK_FROM_UAV}

#: attachment holding the :class:`StaticScene` as JSON
STATIC_ATTACHMENT = "cosim/static_scene.json"
#: metadata record written by the recorder (format, frame origin)
RECORDING_METADATA = "cosim.recording"


def _f64(a: object, shape_tail: tuple[int, ...], name: str) -> np.ndarray:
    arr = np.ascontiguousarray(a, dtype=np.float64)
    if arr.ndim != 1 + len(shape_tail) or arr.shape[1:] != shape_tail:
        want = "(N" + "".join(f", {d}" for d in shape_tail) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {arr.shape}")
    return arr


def _i64(a: object, name: str) -> np.ndarray:
    arr = np.ascontiguousarray(a, dtype=np.int64)
    if arr.ndim != 1:
        raise ValueError(f"{name}: expected shape (N,), got {arr.shape}")
    return arr


@dataclass
class TickRecord:
    """One tick of the co-simulation, as recorded and as read back.

    :meth:`normalized` gives the canonical form that is written (float64, int64, bool, str object
    arrays); a tick read back equals it exactly, NaN and infinities included.
    """

    t_s: float  # simulated time of the tick, s (strictly increasing, >= 0)
    step: int  # tick index (0, 1, ...)
    uav_pos: np.ndarray  # (n, 3) m
    uav_vel: np.ndarray  # (n, 3) m/s
    uav_battery_frac: np.ndarray  # (n,) state of charge, 0..1
    uav_energy_j: np.ndarray  # (n,) energy used so far, J
    uav_mode: np.ndarray  # (n,) str, e.g. "OFFBOARD", "RTL", "LANDED"
    pd_xyz: np.ndarray  # (k, 3) m
    pd_ids: np.ndarray  # (k,) int, stable pedestrian ids (0 <= id < 2**32)
    gd_xyz: np.ndarray  # (g, 3) m
    serving_antenna: np.ndarray  # (n,) int, antenna index (site-major; -1 = none)
    sinr_ub_db: np.ndarray  # (n,) UAV-BS SINR, dB
    link_dev: np.ndarray  # (n, m) int, device on each slot: row of gd_xyz, or g + row of pd_xyz
    link_mask: np.ndarray  # (n, m) bool, slot in use
    link_capacity_bps: np.ndarray  # (n, m) capacity of the UAV-device link, bit/s
    power_split: np.ndarray  # (n, m) fraction of the UAV's transmit power per slot
    action: np.ndarray  # (n, a) policy output
    r: np.ndarray  # (n,) primary-task reward
    r_hat: np.ndarray  # (n,) secondary-task reward
    qos: np.ndarray  # (n,) QoS of the UAV's devices

    def normalized(self) -> TickRecord:
        """A copy with canonical dtypes (float64, int64, bool, str), shapes checked; raises ValueError."""
        pos = _f64(self.uav_pos, (3,), "uav_pos")
        n = pos.shape[0]
        vel = _f64(self.uav_vel, (3,), "uav_vel")
        link_dev = np.ascontiguousarray(self.link_dev, dtype=np.int64)
        if link_dev.ndim != 2:
            raise ValueError(f"link_dev: expected shape (n, m), got {link_dev.shape}")
        m = link_dev.shape[1]
        act = np.ascontiguousarray(self.action, dtype=np.float64)
        if act.ndim == 1:
            act = act.reshape(-1, 1)
        if act.ndim != 2:
            raise ValueError(f"action: expected shape (n, a), got {act.shape}")
        out = TickRecord(
            t_s=float(self.t_s), step=int(self.step), uav_pos=pos, uav_vel=vel,
            uav_battery_frac=_f64(self.uav_battery_frac, (), "uav_battery_frac"),
            uav_energy_j=_f64(self.uav_energy_j, (), "uav_energy_j"),
            uav_mode=np.asarray([str(s) for s in np.asarray(self.uav_mode).reshape(-1)], dtype=object),
            pd_xyz=_f64(np.reshape(self.pd_xyz, (-1, 3)) if np.size(self.pd_xyz) == 0 else self.pd_xyz, (3,),
                        "pd_xyz"),
            pd_ids=_i64(np.reshape(self.pd_ids, -1) if np.size(self.pd_ids) == 0 else self.pd_ids, "pd_ids"),
            gd_xyz=_f64(np.reshape(self.gd_xyz, (-1, 3)) if np.size(self.gd_xyz) == 0 else self.gd_xyz, (3,),
                        "gd_xyz"),
            serving_antenna=_i64(self.serving_antenna, "serving_antenna"),
            sinr_ub_db=_f64(self.sinr_ub_db, (), "sinr_ub_db"),
            link_dev=link_dev,
            link_mask=np.ascontiguousarray(self.link_mask, dtype=bool),
            link_capacity_bps=_f64(self.link_capacity_bps, (m,), "link_capacity_bps"),
            power_split=_f64(self.power_split, (m,), "power_split"),
            action=act,
            r=_f64(self.r, (), "r"), r_hat=_f64(self.r_hat, (), "r_hat"), qos=_f64(self.qos, (), "qos"),
        )
        if not np.isfinite(out.t_s) or out.t_s < 0:
            raise ValueError(f"t_s: expected a finite time >= 0, got {self.t_s!r}")
        for name in _UAV_ROW_FIELDS:
            v = getattr(out, name)
            if v.shape[0] != n:
                raise ValueError(f"{name}: expected {n} rows (one per UAV), got shape {v.shape}")
        if out.link_mask.shape != link_dev.shape:
            raise ValueError(f"link_mask: expected shape {link_dev.shape}, got {out.link_mask.shape}")
        if out.pd_ids.shape[0] != out.pd_xyz.shape[0]:
            raise ValueError(f"pd_ids: expected {out.pd_xyz.shape[0]} ids, got {out.pd_ids.shape[0]}")
        if out.pd_ids.size and (out.pd_ids.min() < 0 or out.pd_ids.max() >= 2**32):
            raise ValueError("pd_ids: expected ids in [0, 2**32)")
        used = link_dev[out.link_mask]
        n_dev = out.gd_xyz.shape[0] + out.pd_xyz.shape[0]
        bad = used[(used < 0) | (used >= n_dev)]
        if bad.size:
            raise ValueError(f"link_dev: a used slot names device {int(bad[0])}, outside the GDs + PDs "
                             f"(0..{n_dev - 1})")
        return out

    def canonical(self) -> TickRecord:
        """:meth:`normalized`'s conversions without its checks (shapes, row counts, ids, device indices), for ticks
        built by code that guarantees them (the co-simulation loop): for such a tick the same record, cheaper."""
        f64, i64, asc = np.float64, np.int64, np.ascontiguousarray

        def points(a: np.ndarray) -> np.ndarray:
            return asc(a, dtype=f64) if np.size(a) else asc(np.reshape(a, (-1, 3)), dtype=f64)

        act = asc(self.action, dtype=f64)
        return TickRecord(
            t_s=float(self.t_s), step=int(self.step), uav_pos=asc(self.uav_pos, dtype=f64),
            uav_vel=asc(self.uav_vel, dtype=f64), uav_battery_frac=asc(self.uav_battery_frac, dtype=f64),
            uav_energy_j=asc(self.uav_energy_j, dtype=f64),
            uav_mode=np.asarray([str(s) for s in np.asarray(self.uav_mode).reshape(-1)], dtype=object),
            pd_xyz=points(self.pd_xyz),
            pd_ids=asc(self.pd_ids, dtype=i64) if np.size(self.pd_ids) else asc(np.reshape(self.pd_ids, -1), dtype=i64),
            gd_xyz=points(self.gd_xyz), serving_antenna=asc(self.serving_antenna, dtype=i64),
            sinr_ub_db=asc(self.sinr_ub_db, dtype=f64), link_dev=asc(self.link_dev, dtype=i64),
            link_mask=asc(self.link_mask, dtype=bool), link_capacity_bps=asc(self.link_capacity_bps, dtype=f64),
            power_split=asc(self.power_split, dtype=f64), action=act.reshape(-1, 1) if act.ndim == 1 else act,
            r=asc(self.r, dtype=f64), r_hat=asc(self.r_hat, dtype=f64), qos=asc(self.qos, dtype=f64))

    def equals(self, other: TickRecord) -> bool:
        """Field-by-field equality (NaN equals NaN)."""
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
                a, b = np.asarray(a), np.asarray(b)
                if a.shape != b.shape:
                    return False
                if a.dtype.kind == "f" or b.dtype.kind == "f":
                    if not np.array_equal(a.astype(float), b.astype(float), equal_nan=True):
                        return False
                elif not np.array_equal(a, b):
                    return False
            elif a != b:
                return False
        return True


#: TickRecord's array fields with one row per UAV
_UAV_ROW_FIELDS = tuple(f.name for f in fields(TickRecord)
                        if f.name not in ("t_s", "step", "pd_xyz", "pd_ids", "gd_xyz"))


@dataclass
class StaticScene:
    """What does not change per tick: base stations, buildings, UAV destinations (and initial GDs)."""

    bs_xyz: np.ndarray  # (n_site, 3) antenna positions of each site, m
    sector_azimuth_deg: np.ndarray  # (n_sector,) compass azimuths of every site's sectors
    building_boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))  # (nb, 6) x0 y0 z0 x1 y1 z1
    gd_xyz: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (g, 3) m, initial GD positions
    uav_dest: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (n, 3) m
    uav_start: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (n, 3) m, optional

    def normalized(self) -> StaticScene:
        """A copy with float64 arrays of checked shapes; raises ValueError."""
        return StaticScene(
            bs_xyz=_f64(np.reshape(self.bs_xyz, (-1, 3)), (3,), "bs_xyz"),
            sector_azimuth_deg=np.ascontiguousarray(self.sector_azimuth_deg, dtype=np.float64).reshape(-1),
            building_boxes=_f64(np.reshape(self.building_boxes, (-1, 6)), (6,), "building_boxes"),
            gd_xyz=_f64(np.reshape(self.gd_xyz, (-1, 3)), (3,), "gd_xyz"),
            uav_dest=_f64(np.reshape(self.uav_dest, (-1, 3)), (3,), "uav_dest"),
            uav_start=_f64(np.reshape(self.uav_start, (-1, 3)), (3,), "uav_start"),
        )

    @property
    def n_sectors(self) -> int:
        return max(len(self.sector_azimuth_deg), 1)

    def antenna_xyz(self) -> np.ndarray:
        """(n_site * n_sector, 3) antenna positions, site-major (antenna k on site k // n_sector)."""
        return np.repeat(np.reshape(self.bs_xyz, (-1, 3)), self.n_sectors, axis=0)

    def to_json(self) -> dict:
        s = self.normalized()
        return {"bs_xyz": s.bs_xyz.tolist(), "sector_azimuth_deg": s.sector_azimuth_deg.tolist(),
                "building_boxes": s.building_boxes.tolist(), "gd_xyz": s.gd_xyz.tolist(),
                "uav_dest": s.uav_dest.tolist(), "uav_start": s.uav_start.tolist()}

    @classmethod
    def from_json(cls, d: dict) -> StaticScene:
        return cls(**{k: np.asarray(d.get(k, []), dtype=np.float64) for k in
                      ("bs_xyz", "sector_azimuth_deg", "building_boxes", "gd_xyz", "uav_dest", "uav_start")}
                   ).normalized()


@dataclass(frozen=True)
class MavlinkFrame:
    """One raw MAVLink frame as recorded."""

    t_s: float
    direction: str  # "to_uav" or "from_uav"
    sysid: int
    msgid: int  # parsed from the frame header; -1 if the frame is not MAVLink 1/2
    raw: bytes
