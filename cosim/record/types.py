"""Data recorded per tick and once per run, and the topic names of a cosim MCAP log.

Everything is in the scenario's local frame (x east, y north, z up, metres; see ``cosim.world.geo``).
Arrays are numpy; shapes use ``n`` UAVs, ``k`` pedestrians (PDs, varies per tick), ``g`` ground
devices (GDs), ``m`` link slots per UAV and ``a`` action components.
"""

from __future__ import annotations

import math
import operator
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
        """The canonical record: C-contiguous arrays of their field's dtype (``ARRAY_FIELDS``; arrays that have it
        already are kept, not copied), a 1-D action as one column, empty point sets as (0, 3), the modes as a str
        object array; a record that is canonical already is returned itself. Raises ValueError naming the field on a
        shape, row count, id or device index that does not fit."""
        arrays = _GET_ARRAYS(self)
        # C-level passes over the fields (``map``); a field that is not canonical sends all through the conversions
        canonical = (list(map(type, arrays)).count(np.ndarray) == _N_ARRAYS and list(map(_DTYPE, arrays)) == _DTYPES
                     and all(map(_C_CONTIGUOUS, arrays)))
        if not canonical:
            arrays = [np.ascontiguousarray(a, dtype=dtype) for a, dtype in zip(arrays, _DTYPES, strict=True)]
        shapes = list(map(_SHAPE, arrays))
        want = _shapes_for(shapes)
        if shapes != want:  # (a 1-D action, an empty point set as (0,), a wrong shape)
            arrays = [_dimensioned(a, *f) for a, f in zip(arrays, ARRAY_FIELDS, strict=True)]
            canonical = False
            shapes = list(map(_SHAPE, arrays))
            want = _shapes_for(shapes)
            if shapes != want:
                name, w, got = next((f[0], w, s) for f, w, s in zip(ARRAY_FIELDS, want, shapes, strict=True)
                                    if s != w)
                raise ValueError(f"{name}: expected shape {w}, got {got} ({shapes[0][0]} UAVs, {shapes[4][0]} PDs, "
                                 f"{shapes[6][0]} GDs)")
        n, k, g = shapes[0][0], shapes[4][0], shapes[6][0]
        mode = self.uav_mode
        modes = mode.tolist() if mode.__class__ is np.ndarray else mode
        if not (mode.__class__ is np.ndarray and mode.dtype is _OBJECT and mode.shape == (n,)
                and list(map(type, modes)).count(str) == n):
            modes = np.asarray(mode).reshape(-1).tolist()
            if len(modes) != n:
                raise ValueError(f"uav_mode: expected {n} modes (one per UAV), got {len(modes)}")
            mode = np.empty(n, dtype=object)
            mode[:] = [s if s.__class__ is str else str(s) for s in modes]
            canonical = False
        t_s = self.t_s
        if t_s.__class__ is not float:
            t_s = float(t_s)
            canonical = False
        if not math.isfinite(t_s) or t_s < 0:
            raise ValueError(f"t_s: expected a finite time >= 0, got {self.t_s!r}")
        if np.count_nonzero(arrays[5] >> 32):  # pd_ids (a negative id shifts to -1)
            raise ValueError("pd_ids: expected ids in [0, 2**32)")
        link_dev = arrays[9]
        n_dev = g + k
        bad = arrays[10] & (link_dev.view(_U8) >= n_dev)  # (a negative index is huge as uint64)
        if np.count_nonzero(bad):
            raise ValueError(f"link_dev: a used slot names device {int(link_dev[bad][0])}, outside the GDs + PDs "
                             f"(0..{n_dev - 1})")
        if canonical and self.step.__class__ is int:
            return self
        return TickRecord(t_s, int(self.step), *arrays[:4], mode, *arrays[4:])  # (the fields in order)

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


_F8, _I8, _B1 = np.dtype(np.float64), np.dtype(np.int64), np.dtype(bool)
#: TickRecord's numeric array fields in order: (name, canonical dtype, number of dimensions)
ARRAY_FIELDS: tuple[tuple[str, np.dtype, int], ...] = (
    ("uav_pos", _F8, 2), ("uav_vel", _F8, 2), ("uav_battery_frac", _F8, 1), ("uav_energy_j", _F8, 1),
    ("pd_xyz", _F8, 2), ("pd_ids", _I8, 1), ("gd_xyz", _F8, 2), ("serving_antenna", _I8, 1), ("sinr_ub_db", _F8, 1),
    ("link_dev", _I8, 2), ("link_mask", _B1, 2), ("link_capacity_bps", _F8, 2), ("power_split", _F8, 2),
    ("action", _F8, 2), ("r", _F8, 1), ("r_hat", _F8, 1), ("qos", _F8, 1))
_NAMES = tuple(f[0] for f in ARRAY_FIELDS)
_DTYPES = [f[1] for f in ARRAY_FIELDS]
_N_ARRAYS = len(ARRAY_FIELDS)
_GET_ARRAYS = operator.attrgetter(*_NAMES)
_DTYPE, _SHAPE = operator.attrgetter("dtype"), operator.attrgetter("shape")
_C_CONTIGUOUS = operator.attrgetter("flags.c_contiguous")
_OBJECT, _U8 = np.dtype(object), np.dtype(np.uint64)
_MAY_BE_EMPTY = ("pd_xyz", "pd_ids", "gd_xyz")


def _dimensioned(a: np.ndarray, name: str, _dtype: np.dtype, ndim: int) -> np.ndarray:
    """``a`` with ``ndim`` dimensions: an empty point set as (0, 3) or (0,), a 1-D action as one column."""
    if a.size == 0 and name in _MAY_BE_EMPTY:
        return a.reshape((0, 3)[:ndim])
    if a.ndim == ndim:
        return a
    if name == "action" and a.ndim == 1:
        return a.reshape(-1, 1)
    raise ValueError(f"{name}: expected {ndim} dimensions, got shape {a.shape}")
assert [f.name for f in fields(TickRecord)] == ["t_s", "step", *_NAMES[:4], "uav_mode", *_NAMES[4:]]


def _shapes_for(shapes: list[tuple[int, ...]]) -> list[tuple[int, ...]] | None:
    """The shapes ``ARRAY_FIELDS`` must have for the counts that ``shapes`` (theirs) give, None if those do not have
    the dimensions to give them."""
    try:
        return field_shapes(shapes[0][0], shapes[4][0], shapes[6][0], shapes[9][1], shapes[13][1])
    except IndexError:
        return None


def field_shapes(n: int, k: int, g: int, m: int, a: int) -> list[tuple[int, ...]]:
    """The shapes of ``ARRAY_FIELDS`` for n UAVs, k PDs, g GDs, m link slots and a action components."""
    return [(n, 3), (n, 3), (n,), (n,), (k, 3), (k,), (g, 3), (n,), (n,), (n, m), (n, m), (n, m), (n, m), (n, a),
            (n,), (n,), (n,)]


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
