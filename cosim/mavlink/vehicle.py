"""One simulated UAV as a MAVLink system behaving like a PX4 multicopter autopilot.

A vehicle holds no physics. The env publishes its state (position, velocity, battery) and reads back
the velocity the vehicle's flight mode asks for; the vehicle keeps PX4's protocol state: armed, mode,
offboard setpoints and their owner, parameters, message intervals.
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, NamedTuple

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from cosim.mavlink import px4
from cosim.mavlink.px4 import Mode
from cosim.world.geo import GeoFrame

_SETPOINT_FRAMES = frozenset((1, 7, 8, 9, 12))  # LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED, BODY_FRD
_BODY_FRAMES = frozenset((8, 9, 12))
OFFBOARD_FRESH_S = 0.5  # PX4 refuses OFFBOARD unless a setpoint arrived within ~0.5 s
LANDED_EPS_M = 0.15  # height above ground below which the vehicle counts as landed
POS_GAIN = 1.0  # 1/s, P gain of hold / position setpoints / takeoff approach
MAX_SETPOINT_SOURCES = 8
STALE_SETPOINT_S = 5.0
_COM_OF_LOSS_T = px4.PARAM_INDEX["COM_OF_LOSS_T"]
_SPLIT_HEAD = struct.Struct("<IBB")  # the power split's TUNNEL payload: time_boot_ms, first index, total m

R = mavlink2  # short alias for MAV_RESULT_* etc.
ACCEPTED = R.MAV_RESULT_ACCEPTED
DENIED = R.MAV_RESULT_DENIED
TEMP_REJECTED = R.MAV_RESULT_TEMPORARILY_REJECTED
UNSUPPORTED = R.MAV_RESULT_UNSUPPORTED
FAILED = R.MAV_RESULT_FAILED


class Control(StrEnum):
    """Who or what decides a UAV's velocity this tick."""

    POLICY = "policy"  # OFFBOARD, following the policy link's setpoints
    OFFBOARD = "offboard"  # OFFBOARD, following an outside client's setpoints
    HOLD = "hold"  # AUTO.LOITER: hold the position where it was entered (or a DO_REPOSITION target)
    TAKEOFF = "takeoff"  # AUTO.TAKEOFF: climb to the takeoff altitude, then HOLD
    LAND = "land"  # AUTO.LAND: descend at MPC_LAND_SPEED, disarm on the ground
    RTL = "rtl"  # AUTO.RTL: climb to RTL_RETURN_ALT, fly home, land
    DISARMED = "disarmed"  # motors off: zero velocity


_AUTO_CONTROL = {Mode.HOLD: Control.HOLD, Mode.TAKEOFF: Control.TAKEOFF, Mode.LAND: Control.LAND,
                 Mode.RTL: Control.RTL}


class Source(NamedTuple):
    """A sender of MAVLink: the link it came in on and its (sysid, compid)."""

    transport: str
    sysid: int
    compid: int

    def __str__(self) -> str:
        return f"{self.transport}:{self.sysid}/{self.compid}"


@dataclass
class Setpoint:
    """The latest SET_POSITION_TARGET_LOCAL_NED of one source, converted to ENU."""

    source: Source
    t: float  # receipt time on the source link's clock (sim time for in-process, wall time for UDP)
    seq: int  # arrival order across sources
    vel_enu: np.ndarray  # velocity (feed-forward when pos_enu is set), m/s
    pos_enu: np.ndarray | None  # position target, m, or None for a pure velocity setpoint
    yaw_ned: float | None  # yaw, rad, NED (0 = north, clockwise)


@dataclass
class Command:
    """COMMAND_LONG or COMMAND_INT, normalised: lat/lon in degrees (NaN unset), alt in metres."""

    command: int
    p1: float
    p2: float
    p3: float
    p4: float
    lat: float
    lon: float
    alt: float
    alt_relative: bool  # alt above home rather than AMSL

    @classmethod
    def from_long(cls, m: Any) -> Command:
        return cls(int(m.command), m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7, False)

    @classmethod
    def from_int(cls, m: Any) -> Command:
        lat = m.x / 1e7 if m.x not in (0, 0x7FFFFFFF) else math.nan
        lon = m.y / 1e7 if m.y not in (0, 0x7FFFFFFF) else math.nan
        rel = m.frame in (mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        return cls(int(m.command), m.param1, m.param2, m.param3, m.param4, lat, lon, m.z, rel)


class ProtocolVersionMessage(mavlink2.MAVLink_message):
    """PROTOCOL_VERSION (id 300; not in pymavlink's common dialect): MAVLink 2 supported, hashes unknown.

    QGC asks for it (MAV_CMD_REQUEST_PROTOCOL_VERSION) and falls back to MAVLink 1 when it is refused.
    """

    id = 300
    msgname = "PROTOCOL_VERSION"
    crc_extra = 217  # MAVLINK_MSG_ID_PROTOCOL_VERSION_CRC

    def __init__(self) -> None:
        super().__init__(300, "PROTOCOL_VERSION")
        self._fieldnames = ["version", "min_version", "max_version", "spec_version_hash", "library_version_hash"]
        self.version, self.min_version, self.max_version = 200, 100, 200

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        payload = struct.pack("<HHH8s8s", self.version, self.min_version, self.max_version, bytes(8), bytes(8))
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)


class FleetState:
    """The env's latest state of all UAVs (ENU, metres), shared by the vehicles; lat/lon computed lazily."""

    def __init__(self, frame: GeoFrame, home_enu: np.ndarray, n_power: int):
        self.frame = frame
        self.n = home_enu.shape[0]
        self.n_power = n_power
        self.set_home(home_enu)

    def set_home(self, home_enu: np.ndarray) -> None:
        self.home = np.array(home_enu, dtype=float).reshape(self.n, 3)
        lon, lat = self.frame.to_wgs84(self.home[:, 0], self.home[:, 1])
        self.home_lat = np.atleast_1d(np.asarray(lat, float))
        self.home_lon = np.atleast_1d(np.asarray(lon, float))
        self.t_sim = 0.0
        self.dt_last = 0.0  # the last sim step (t_sim increment between publish_state calls)
        self.have_state = False
        self.pos = self.home.copy()
        self.vel = np.zeros((self.n, 3))
        self.battery = np.ones(self.n)
        self.voltage = None  # default_voltage(battery), computed when telemetry first asks
        self.ground_z = self.home[:, 2].copy()
        self.heading = np.zeros(self.n)  # NED yaw, rad
        self._geo: tuple[np.ndarray, np.ndarray] | None = None

    def invalidate(self) -> None:
        self._geo = None

    @property
    def ground_z(self) -> np.ndarray:
        """Ground height under each UAV, m: the published one, or what the published ground function gives at the
        published positions, evaluated when first asked (only landing detection needs it)."""
        fn = self._ground_fn
        if fn is not None:
            z = np.array(fn(self.pos[:, 0], self.pos[:, 1]), dtype=float).reshape(self.n)
            if not np.isfinite(z).all():
                raise ValueError("publish_state: non-finite ground_z_m (from its ground function)")
            self._ground_z, self._ground_fn = z, None
        return self._ground_z

    @ground_z.setter
    def ground_z(self, z: np.ndarray) -> None:
        self._ground_z, self._ground_fn = z, None

    def ground_from(self, fn: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> None:
        """Take the ground from ``fn(x, y)`` at the current positions, when :attr:`ground_z` is first read."""
        self._ground_fn = fn

    @property
    def voltage(self) -> np.ndarray:
        """Battery voltage per UAV, V: the published one, else ``default_voltage(battery)``."""
        if self._voltage is None:
            self._voltage = default_voltage(self.battery)
        return self._voltage

    @voltage.setter
    def voltage(self, v: np.ndarray | None) -> None:
        self._voltage = v

    def latlon(self) -> tuple[np.ndarray, np.ndarray]:
        """lat, lon (degrees) of every UAV; a position far outside the projection's domain clips."""
        if self._geo is None:
            lon, lat = self.frame.to_wgs84(self.pos[:, 0], self.pos[:, 1])
            lat = np.clip(np.nan_to_num(np.atleast_1d(np.asarray(lat, float)), nan=self.frame.lat0), -90, 90)
            lon = np.clip(np.nan_to_num(np.atleast_1d(np.asarray(lon, float)), nan=self.frame.lon0), -180, 180)
            self._geo = (lat, lon)
        return self._geo

    @property
    def time_boot_ms(self) -> int:
        """Sim time, not wall time: keeps published frames independent of the wall clock."""
        return int(self.t_sim * 1000.0) & 0xFFFFFFFF


def default_voltage(frac: np.ndarray) -> np.ndarray:
    """A 4S LiPo: 3.5 V per cell empty .. 4.2 V full."""
    return 4.0 * (3.5 + 0.7 * np.clip(frac, 0.0, 1.0))


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


def _i16(v: float) -> int:
    return int(_clip(round(v), -32767, 32767))


def _i32(v: float) -> int:
    return int(_clip(round(v), -(2**31) + 1, 2**31 - 1))


def _param_id(raw: Any) -> str:
    if isinstance(raw, bytes | bytearray):
        raw = bytes(raw).split(b"\0", 1)[0].decode("ascii", "replace")
    return str(raw).split("\0", 1)[0]


def _int_as_float(v: int) -> float:
    """PX4's byte-wise INT32 encoding in PARAM_VALUE.param_value."""
    return struct.unpack("<f", struct.pack("<i", int(v)))[0]


def _float_as_int(f: float) -> int:
    return struct.unpack("<i", struct.pack("<f", f))[0]


class Vehicle:
    """A PX4-like autopilot: sysid ``sysid``, compid 1. Methods return the messages to send back."""

    def __init__(self, index: int, sysid: int, state: FleetState, link_now: Callable[[str], float],
                 policy: Source | None):
        self.index = index
        self.sysid = sysid
        self.state = state
        self._link_now = link_now
        self.policy = policy
        self.streams: dict[str, dict[str, list[float]]] = {}  # transport -> msg name -> [interval_s, next_due]
        self._default_rates: dict[str, dict[str, float]] = {}
        self.events: list[tuple[int, str]] = []  # STATUSTEXT to broadcast
        self.setpoints_ignored = 0
        self.params = [float(p.default) for p in px4.PARAMS]
        self.params[px4.PARAM_INDEX["MAV_SYS_ID"]] = float(self.sysid)
        self.reset()

    # ----------------------------------------------------------------- state
    def reset(self) -> None:
        """Flight state back to disarmed HOLD; parameters and message intervals persist (as over a reboot)."""
        self.armed = False
        self.mode = Mode.HOLD
        self.owner: Source | None = None
        self.setpoints: dict[Source, Setpoint] = {}
        self._sp_seq = 0
        self.hold_target: np.ndarray | None = None
        self.takeoff_z = math.nan
        self.rtl_phase = ""
        self.power_split = np.zeros(self.state.n_power)
        self.power_split_source: Source | None = None
        self._split_pending: tuple[int, np.ndarray, np.ndarray] | None = None

    def snapshot(self) -> tuple:
        """Everything inbound MAVLink can change (for tests: equal snapshots = no state change)."""
        sps = tuple(sorted((str(s), sp.seq, tuple(sp.vel_enu), None if sp.pos_enu is None else tuple(sp.pos_enu),
                            sp.yaw_ned) for s, sp in self.setpoints.items()))
        streams = tuple(sorted((t, n, v[0]) for t, d in self.streams.items() for n, v in d.items()))
        return (self.armed, self.mode, self.owner, sps, None if self.hold_target is None else tuple(self.hold_target),
                self.takeoff_z if not math.isnan(self.takeoff_z) else None, self.rtl_phase,
                tuple(self.power_split), self.power_split_source, tuple(self.params), streams)

    def param(self, name: str) -> float:
        return self.params[px4.PARAM_INDEX[name]]

    @property
    def pos(self) -> np.ndarray:
        return self.state.pos[self.index]

    @property
    def home(self) -> np.ndarray:
        return self.state.home[self.index]

    @property
    def landed(self) -> bool:
        return bool(self.pos[2] - self.state.ground_z[self.index] <= LANDED_EPS_M)

    def add_link(self, name: str, rates_hz: dict[str, float], now: float) -> None:
        """Start the telemetry schedule of one link; vehicles are staggered so they do not burst together."""
        self._default_rates[name] = dict(rates_hz)
        offset = (self.index * 0.037) % 0.25
        self.streams[name] = {m: [1.0 / hz, now + offset] for m, hz in rates_hz.items() if hz > 0}

    def _set_mode(self, mode: Mode) -> None:
        if mode is not Mode.OFFBOARD:
            self.owner = None
        if mode is Mode.HOLD:
            self.hold_target = self.pos.copy() if self.state.have_state else None
        if mode is not Mode.TAKEOFF:
            self.takeoff_z = math.nan
        self.rtl_phase = "climb" if mode is Mode.RTL else ""
        self.mode = mode

    def _event(self, severity: int, text: str) -> None:
        self.events.append((severity, text[:50]))

    def _fresh(self, sp: Setpoint, within: float) -> bool:
        age = self._link_now(sp.source.transport) - sp.t
        if sp.source == self.policy:  # one action per sim step: never stale within a step, however long
            within = max(within, self.state.dt_last * 1.000001)
        return 0.0 <= age <= within  # a clock that went back (a new episode) makes old setpoints stale

    def _fresh_source(self, requester: Source) -> Source | None:
        """The source OFFBOARD would follow: the requester's own fresh setpoint, else the newest fresh one."""
        sp = self.setpoints.get(requester)
        if sp is not None and self._fresh(sp, OFFBOARD_FRESH_S):
            return requester
        fresh = [s for s in self.setpoints.values() if self._fresh(s, OFFBOARD_FRESH_S)]
        return max(fresh, key=lambda s: s.seq).source if fresh else None

    # --------------------------------------------------------------- modes
    def request_mode(self, mode: Mode | None, src: Source) -> int:
        """DO_SET_MODE / SET_MODE. OFFBOARD needs a fresh setpoint; its source becomes the owner."""
        if mode is None:
            return DENIED
        if mode is Mode.OFFBOARD:
            if self.mode is Mode.OFFBOARD:
                sp = self.setpoints.get(src)
                if sp is not None and self._fresh(sp, OFFBOARD_FRESH_S) and src != self.owner:
                    self.owner = src
                    self._event(mavlink2.MAV_SEVERITY_INFO, f"Offboard control taken by {src}")
                return ACCEPTED
            owner = self._fresh_source(src)
            if owner is None:
                return TEMP_REJECTED
            self._set_mode(Mode.OFFBOARD)
            self.owner = owner
            return ACCEPTED
        if mode is Mode.TAKEOFF:
            return self._takeoff(math.nan, False)
        self._set_mode(mode)
        return ACCEPTED

    def _takeoff(self, alt: float, relative: bool) -> int:
        home_z = float(self.home[2])
        if math.isnan(alt):
            target = home_z + self.param("MIS_TAKEOFF_ALT")
        elif relative:
            target = home_z + alt
        else:
            target = alt - self.state.frame.alt0_m
        if not math.isfinite(target):
            return DENIED
        self._set_mode(Mode.TAKEOFF)
        self.takeoff_z = max(target, float(self.pos[2]))
        return ACCEPTED

    def update(self) -> None:
        """Per poll, after inbound traffic: offboard loss, takeoff / landing completion, RTL phases."""
        setpoints, owner = self.setpoints, self.owner
        if len(setpoints) > 1 or (setpoints and owner not in setpoints):  # (only the owner's: nothing to expire)
            stale = [s for s, sp in setpoints.items() if s != owner and not self._fresh(sp, STALE_SETPOINT_S)]
            for s in stale:
                del setpoints[s]
        if self.mode is Mode.OFFBOARD:
            sp = setpoints.get(owner) if owner is not None else None
            if sp is None or not self._fresh(sp, self.params[_COM_OF_LOSS_T]):
                self._set_mode(Mode.HOLD)
                self._event(mavlink2.MAV_SEVERITY_WARNING, "Offboard setpoints lost: holding")
        mode = self.mode
        if not self.armed or not self.state.have_state or mode is Mode.OFFBOARD or mode is Mode.HOLD:
            return  # (no phase to complete: takeoff, landing and return have one)
        z = float(self.state.pos[self.index, 2])
        if self.mode is Mode.TAKEOFF and z >= self.takeoff_z - 0.1:
            tz = self.takeoff_z
            self._set_mode(Mode.HOLD)
            self.hold_target = np.array([self.pos[0], self.pos[1], tz])
        elif self.mode is Mode.RTL:
            if self.rtl_phase == "climb" and z >= self.home[2] + self.param("RTL_RETURN_ALT") - 0.5:
                self.rtl_phase = "return"
            if self.rtl_phase == "return" and math.hypot(*(self.home[:2] - self.pos[:2])) < 1.0:
                self.rtl_phase = "land"
            if self.rtl_phase == "land" and self.landed:
                self._disarm("Landed at home: disarmed")
        elif self.mode is Mode.LAND and self.landed:
            self._disarm("Landed: disarmed")

    def _disarm(self, why: str = "") -> None:
        self.armed = False
        self._set_mode(Mode.HOLD)
        if why:
            self._event(mavlink2.MAV_SEVERITY_INFO, why)

    # ------------------------------------------------------------- control
    @property
    def control(self) -> Control:
        if not self.armed:
            return Control.DISARMED
        if self.mode is Mode.OFFBOARD:
            return Control.POLICY if self.owner is not None and self.owner == self.policy else Control.OFFBOARD
        return _AUTO_CONTROL[self.mode]

    def velocity_enu(self) -> np.ndarray:
        """The velocity the current mode commands, ENU m/s (zero when disarmed)."""
        return np.array(self.command_velocity(), dtype=float)

    def command_velocity(self) -> np.ndarray:
        """As :meth:`velocity_enu`, but the policy's setpoint comes as it is stored (not a copy): read, don't write."""
        if self.armed and self.mode is Mode.OFFBOARD and self.state.have_state and self.owner is not None \
                and self.owner == self.policy:
            sp = self.setpoints.get(self.owner)
            if sp is not None and sp.pos_enu is None:  # the policy's velocity, applied as sent (the env limits it)
                return sp.vel_enu
        return self._mode_velocity()

    def _mode_velocity(self) -> np.ndarray:
        out = np.zeros(3)
        if not self.armed or not self.state.have_state:
            return out
        pos = self.pos
        if self.mode is Mode.OFFBOARD:
            sp = self.setpoints.get(self.owner) if self.owner is not None else None
            if sp is None:
                return out
            v = sp.vel_enu.copy() if sp.pos_enu is None else sp.vel_enu + self._towards(sp.pos_enu)
            if self.owner != self.policy:  # PX4 limits an outside client; the env limits the policy
                vxy = math.hypot(v[0], v[1])
                cap = self.param("MPC_XY_VEL_MAX")
                if vxy > cap:
                    v[:2] *= cap / vxy
                v[2] = _clip(v[2], -self.param("MPC_Z_VEL_MAX_DN"), self.param("MPC_Z_VEL_MAX_UP"))
            return v
        if self.mode is Mode.HOLD:
            return self._towards(self.hold_target) if self.hold_target is not None else out
        if self.mode is Mode.TAKEOFF:
            out[2] = _clip(POS_GAIN * (self.takeoff_z - pos[2]), 0.0, self.param("MPC_TKO_SPEED"))
            return out
        if self.mode is Mode.LAND:
            if not self.landed:
                out[2] = -self.param("MPC_LAND_SPEED")
            return out
        # RTL
        home = self.home
        if self.rtl_phase == "climb":
            climb_to = home[2] + self.param("RTL_RETURN_ALT")
            out[2] = _clip(POS_GAIN * (climb_to - pos[2]), 0.0, self.param("MPC_Z_VEL_MAX_UP"))
        elif self.rtl_phase == "return":
            out[:2] = self._towards(np.array([home[0], home[1], pos[2]]))[:2]
        elif not self.landed:
            out[:2] = self._towards(np.array([home[0], home[1], pos[2]]))[:2]
            out[2] = -self.param("MPC_LAND_SPEED")
        return out

    def _towards(self, target: np.ndarray) -> np.ndarray:
        """P control to a position, capped at MPC_XY_CRUISE and MPC_Z_VEL_MAX_UP/DN; exactly 0 on target."""
        d = POS_GAIN * (np.asarray(target, float) - self.pos)
        vxy = math.hypot(d[0], d[1])
        cap = self.param("MPC_XY_CRUISE")
        if vxy > cap:
            d[:2] *= cap / vxy
        d[2] = _clip(d[2], -self.param("MPC_Z_VEL_MAX_DN"), self.param("MPC_Z_VEL_MAX_UP"))
        return d

    def heading(self) -> float:
        if self.mode is Mode.OFFBOARD and self.owner is not None:
            sp = self.setpoints.get(self.owner)
            if sp is not None and sp.yaw_ned is not None:
                return sp.yaw_ned
        return float(self.state.heading[self.index])

    # ----------------------------------------------------------- setpoints
    def handle_setpoint(self, m: Any, src: Source) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED: velocity and/or position targets (PX4's supported subsets).

        Frames: LOCAL_NED (1), LOCAL_OFFSET_NED (7), BODY_NED (8), BODY_OFFSET_NED (9), BODY_FRD (12).
        Acceleration/force targets, partial axes and non-finite values are refused (returns False).
        """
        mask = int(m.type_mask)
        frame = int(m.coordinate_frame)
        if frame not in _SETPOINT_FRAMES:
            return False
        pos_bits, vel_bits, acc_bits = mask & px4.MASK_POS, mask & px4.MASK_VEL, mask & px4.MASK_ACC
        if acc_bits != px4.MASK_ACC or pos_bits not in (0, px4.MASK_POS) or vel_bits not in (0, px4.MASK_VEL):
            return False
        use_pos, use_vel = pos_bits == 0, vel_bits == 0
        if not (use_pos or use_vel):
            return False
        use_yaw = not mask & px4.MASK_YAW
        isfinite = math.isfinite
        if ((use_vel and not (isfinite(m.vx) and isfinite(m.vy) and isfinite(m.vz)))
                or (use_pos and not (isfinite(m.x) and isfinite(m.y) and isfinite(m.z)))
                or (use_yaw and not isfinite(m.yaw))):
            return False
        if frame in _BODY_FRAMES:  # forward, right, down -> north, east, down
            yaw = self.heading()
            c, sn = math.cos(yaw), math.sin(yaw)
            vel = (np.array((m.vx * sn + m.vy * c, m.vx * c - m.vy * sn, -m.vz), dtype=float) if use_vel
                   else np.zeros(3))
            pos = np.array((m.x * sn + m.y * c, m.x * c - m.y * sn, -m.z), dtype=float) if use_pos else None
        else:
            vel = np.array((m.vy, m.vx, -m.vz), dtype=float) if use_vel else np.zeros(3)
            pos = np.array((m.y, m.x, -m.z), dtype=float) if use_pos else None
        if pos is not None and frame != mavlink2.MAV_FRAME_LOCAL_NED:
            pos = pos + self.pos
        self._sp_seq += 1
        self.setpoints[src] = Setpoint(src, self._link_now(src.transport), self._sp_seq, vel, pos,
                                       float(m.yaw) if use_yaw else None)
        if len(self.setpoints) > MAX_SETPOINT_SOURCES:
            oldest = min((sp for s, sp in self.setpoints.items() if s != self.owner), key=lambda sp: sp.seq)
            del self.setpoints[oldest.source]
        if self.mode is Mode.OFFBOARD and src != self.owner:
            self.setpoints_ignored += 1
        return True

    def set_velocity_setpoint(self, vel_enu: np.ndarray, src: Source, now: float | None = None) -> None:
        """:meth:`handle_setpoint`'s common case, decoded and checked by ``wire.decode_lean_batch``: LOCAL_NED, a
        finite velocity (``vel_enu``, ENU m/s, kept as given), position, acceleration and yaw ignored. ``now``:
        the source link's clock, if the caller has read it."""
        self._sp_seq += 1
        setpoints = self.setpoints
        setpoints[src] = Setpoint(src, self._link_now(src.transport) if now is None else now, self._sp_seq, vel_enu,
                                  None, None)
        if len(setpoints) > MAX_SETPOINT_SOURCES:
            oldest = min((sp for s, sp in setpoints.items() if s != self.owner), key=lambda sp: sp.seq)
            del setpoints[oldest.source]
        if self.mode is Mode.OFFBOARD and src != self.owner:
            self.setpoints_ignored += 1

    def take_policy_action(self, vel_enu: np.ndarray, split: np.ndarray | None, src: Source, now: float) -> Setpoint:
        """The policy link's frames of one tick for this vehicle, decoded and checked by ``wire.decode_lean_batch``:
        :meth:`set_velocity_setpoint` then, with ``split`` (m values), :meth:`set_power_split`, as one call.
        ``src`` must be :attr:`policy` (``Fleet._feed`` makes sure); returns the setpoint as stored."""
        self._sp_seq += 1
        setpoints = self.setpoints
        sp = setpoints[src] = Setpoint(src, now, self._sp_seq, vel_enu, None, None)
        if len(setpoints) > MAX_SETPOINT_SOURCES:
            oldest = min((sp for s, sp in setpoints.items() if s != self.owner), key=lambda sp: sp.seq)
            del setpoints[oldest.source]
        if self.mode is Mode.OFFBOARD and src != self.owner:
            self.setpoints_ignored += 1
        if split is not None:
            self.power_split = split
            self.power_split_source = src
            self._split_pending = None
        return sp

    def set_power_split(self, values: np.ndarray, src: Source) -> bool:
        """:meth:`handle_power_split`'s common case, decoded and checked by ``wire.decode_lean_batch``: the whole
        split (m finite values, kept as given) in one frame; False unless it comes from the policy link."""
        if src != self.policy:
            return False
        self.power_split = values
        self.power_split_source = src
        self._split_pending = None
        return True

    def handle_power_split(self, payload: bytes, src: Source) -> bool:
        """TUNNEL(payload_type TUNNEL_POWER_SPLIT): ``<IBB`` time_boot_ms, first index, total m, then f32s.

        Accepted from the policy link only: the MEC split is the policy's decision, not a flight command.
        """
        if src != self.policy or len(payload) < 6:
            return False
        t_ms, first, total = _SPLIT_HEAD.unpack_from(payload)
        k = (len(payload) - 6) // 4
        if total != self.state.n_power or (len(payload) - 6) % 4 or k == 0 or first + k > total:
            return False
        values = struct.unpack_from(f"<{k}f", payload, 6)  # float32 -> Python float (float64), exactly
        if not all(map(math.isfinite, values)):  # NaN or inf anywhere
            return False
        vals = np.array(values)
        if first == 0 and k == total:  # the whole split in one frame (m <= 30): nothing to assemble
            self.power_split = vals
            self.power_split_source = src
            self._split_pending = None
            return True
        if first == 0 or self._split_pending is None or self._split_pending[0] != t_ms:
            self._split_pending = (t_ms, np.zeros(total), np.zeros(total, dtype=bool))
        _, buf, have = self._split_pending
        buf[first:first + k] = vals
        have[first:first + k] = True
        if have.all():
            self.power_split = buf.copy()
            self.power_split_source = src
            self._split_pending = None
        return True

    # ------------------------------------------------------------ commands
    def handle_command(self, cmd: Command, src: Source, link: str) -> tuple[int, list[Any]]:
        """A COMMAND_LONG/INT addressed to this vehicle: (MAV_RESULT, messages to send after the ACK)."""
        c = cmd.command
        if c == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm(cmd), []
        if c == mavlink2.MAV_CMD_NAV_TAKEOFF:
            return self._takeoff(cmd.alt, cmd.alt_relative), []
        if c == mavlink2.MAV_CMD_NAV_LAND:
            self._set_mode(Mode.LAND)
            return ACCEPTED, []
        if c == mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._set_mode(Mode.RTL)
            return ACCEPTED, []
        if c == mavlink2.MAV_CMD_DO_SET_MODE:
            if not int(cmd.p1) & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return DENIED, []
            if not (math.isfinite(cmd.p2) and math.isfinite(cmd.p3)):
                return DENIED, []
            return self.request_mode(Mode.from_px4(int(cmd.p2), int(cmd.p3)), src), []
        if c == mavlink2.MAV_CMD_DO_REPOSITION:
            return self._reposition(cmd), []
        if c == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(link, cmd.p1, cmd.p2), []
        if c == mavlink2.MAV_CMD_GET_MESSAGE_INTERVAL:
            name = px4.MSG_NAME.get(int(cmd.p1)) if math.isfinite(cmd.p1) else None
            if name is None or name not in px4.STREAMABLE:
                return UNSUPPORTED, []
            iv = self.streams.get(link, {}).get(name)
            us = int(iv[0] * 1e6) if iv else -1
            return ACCEPTED, [mavlink2.MAVLink_message_interval_message(int(cmd.p1), us)]
        if c == mavlink2.MAV_CMD_REQUEST_MESSAGE:
            name = px4.MSG_NAME.get(int(cmd.p1)) if math.isfinite(cmd.p1) else None
            if math.isfinite(cmd.p1) and int(cmd.p1) == ProtocolVersionMessage.id:
                return ACCEPTED, [ProtocolVersionMessage()]
            msg = self.build(name) if name in px4.REQUESTABLE else None
            return (ACCEPTED, [msg]) if msg is not None else (UNSUPPORTED, [])
        if c == mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return ACCEPTED, [self.build("AUTOPILOT_VERSION")]
        if c == mavlink2.MAV_CMD_REQUEST_PROTOCOL_VERSION:
            return ACCEPTED, [ProtocolVersionMessage()]
        if c == mavlink2.MAV_CMD_GET_HOME_POSITION:
            return ACCEPTED, [self.build("HOME_POSITION")]
        return UNSUPPORTED, []

    def _arm(self, cmd: Command) -> int:
        if not math.isfinite(cmd.p1):
            return DENIED
        if cmd.p1 >= 0.5:
            if not self.state.have_state:
                return TEMP_REJECTED
            if not self.armed:
                self.armed = True
                if self.mode is Mode.HOLD:
                    self.hold_target = self.pos.copy()
            return ACCEPTED
        if self.armed and not self.landed and cmd.p2 != px4.FORCE_DISARM_MAGIC:
            return DENIED  # PX4: "Disarming denied: not landed"
        if self.armed:
            self._disarm()
        return ACCEPTED

    def _reposition(self, cmd: Command) -> int:
        if not self.armed or self.landed:
            return TEMP_REJECTED
        target = self.pos.copy()
        if math.isfinite(cmd.lat) and math.isfinite(cmd.lon):
            if not (-90 <= cmd.lat <= 90 and -180 <= cmd.lon <= 180):
                return DENIED
            x, y = self.state.frame.to_local(cmd.lon, cmd.lat)
            target[0], target[1] = float(x), float(y)
        if math.isfinite(cmd.alt):
            target[2] = self.home[2] + cmd.alt if cmd.alt_relative else cmd.alt - self.state.frame.alt0_m
        self._set_mode(Mode.HOLD)
        self.hold_target = target
        return ACCEPTED

    def _set_interval(self, link: str, msg_id: float, interval_us: float) -> int:
        """SET_MESSAGE_INTERVAL: -1 stop, 0 default rate, >0 interval in us (capped at MAX_RATE_HZ)."""
        if not (math.isfinite(msg_id) and math.isfinite(interval_us)):
            return DENIED
        name = px4.MSG_NAME.get(int(msg_id))
        if name is None or name not in px4.STREAMABLE:
            return UNSUPPORTED
        if name == "HEARTBEAT":
            return DENIED  # HEARTBEAT stays at 1 Hz: MAVSDK drops a system after 3 s of silence
        streams = self.streams.setdefault(link, {})
        now = self._link_now(link)
        if interval_us < 0:
            streams.pop(name, None)
            return ACCEPTED
        if interval_us == 0:
            hz = self._default_rates.get(link, {}).get(name, 0.0)
            if hz <= 0:
                streams.pop(name, None)
                return ACCEPTED
            interval = 1.0 / hz
        else:
            interval = max(interval_us * 1e-6, 1.0 / px4.MAX_RATE_HZ)
        streams[name] = [interval, now]
        return ACCEPTED

    # ---------------------------------------------------------- parameters
    def param_value(self, i: int) -> Any:
        spec = px4.PARAMS[i]
        v = self.params[i]
        if spec.is_int:
            value, ptype = _int_as_float(int(v)), mavlink2.MAV_PARAM_TYPE_INT32
        else:
            value, ptype = float(v), mavlink2.MAV_PARAM_TYPE_REAL32
        return mavlink2.MAVLink_param_value_message(spec.name.encode(), value, ptype, len(px4.PARAMS), i)

    def param_index(self, m: Any) -> int | None:
        if m.param_index >= 0:
            return m.param_index if m.param_index < len(px4.PARAMS) else None
        return px4.PARAM_INDEX.get(_param_id(m.param_id))

    def param_set(self, m: Any) -> Any | None:
        """PARAM_SET: store when valid and writable; reply PARAM_VALUE with the value now in force."""
        i = px4.PARAM_INDEX.get(_param_id(m.param_id))
        if i is None:
            return None
        spec = px4.PARAMS[i]
        value = float(_float_as_int(m.param_value)) if spec.is_int else float(m.param_value)
        if not spec.read_only and spec.accepts(value):
            self.params[i] = value
        return self.param_value(i)

    # ----------------------------------------------------------- telemetry
    def build(self, name: str | None) -> Any | None:
        """One telemetry message from the latest published state (lat/lon from the scenario's frame)."""
        st = self.state
        i = self.index
        t_ms = st.time_boot_ms
        if name == "HEARTBEAT":
            base = px4.BASE_MODE | (mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
            status = mavlink2.MAV_STATE_ACTIVE if self.armed else mavlink2.MAV_STATE_STANDBY
            return mavlink2.MAVLink_heartbeat_message(px4.MAV_TYPE, px4.MAV_AUTOPILOT, base, self.mode.custom_mode,
                                                      status, 3)
        pos, vel = st.pos[i], st.vel[i]
        alt0 = st.frame.alt0_m
        hdg = math.degrees(self.heading()) % 360.0
        if name in ("GLOBAL_POSITION_INT", "GPS_RAW_INT"):
            lat, lon = st.latlon()
            la, lo = int(round(lat[i] * 1e7)), int(round(lon[i] * 1e7))
            alt_mm = _i32((alt0 + pos[2]) * 1000.0)
            if name == "GLOBAL_POSITION_INT":
                return mavlink2.MAVLink_global_position_int_message(
                    t_ms, la, lo, alt_mm, _i32((pos[2] - self.home[2]) * 1000.0),
                    _i16(vel[1] * 100), _i16(vel[0] * 100), _i16(-vel[2] * 100), int(hdg * 100) % 36000)
            gs = math.hypot(vel[0], vel[1])
            return mavlink2.MAVLink_gps_raw_int_message(
                int(st.t_sim * 1e6), mavlink2.GPS_FIX_TYPE_3D_FIX, la, lo, alt_mm, 80, 120,
                int(_clip(gs * 100, 0, 65534)), int(hdg * 100) % 36000, 14, alt_mm, 500, 800, 100, 0, 0)
        if name == "LOCAL_POSITION_NED":
            return mavlink2.MAVLink_local_position_ned_message(t_ms, pos[1], pos[0], -pos[2], vel[1], vel[0], -vel[2])
        if name == "ATTITUDE":
            yaw = math.atan2(math.sin(self.heading()), math.cos(self.heading()))
            return mavlink2.MAVLink_attitude_message(t_ms, 0.0, 0.0, yaw, 0.0, 0.0, 0.0)
        if name == "ATTITUDE_QUATERNION":
            h = self.heading() / 2.0
            return mavlink2.MAVLink_attitude_quaternion_message(t_ms, math.cos(h), 0.0, 0.0, math.sin(h),
                                                                0.0, 0.0, 0.0, (0.0, 0.0, 0.0, 0.0))
        frac = float(_clip(st.battery[i], 0.0, 1.0))
        mv = int(_clip(st.voltage[i] * 1000.0, 0, 65534))
        if name == "SYS_STATUS":
            return mavlink2.MAVLink_sys_status_message(px4.SENSORS, px4.SENSORS, px4.SENSORS, 0, mv, -1,
                                                       int(round(frac * 100)), 0, 0, 0, 0, 0, 0, 0, 0, 0)
        if name == "BATTERY_STATUS":
            cells = [mv] + [65535] * 9
            return mavlink2.MAVLink_battery_status_message(0, mavlink2.MAV_BATTERY_FUNCTION_ALL,
                                                           mavlink2.MAV_BATTERY_TYPE_LIPO, 32767, cells, -1, -1, -1,
                                                           int(round(frac * 100)), 0, 0, (0, 0, 0, 0), 0, 0)
        if name == "EXTENDED_SYS_STATE":
            return mavlink2.MAVLink_extended_sys_state_message(mavlink2.MAV_VTOL_STATE_UNDEFINED, self.landed_state())
        if name == "HOME_POSITION":
            h = self.home
            return mavlink2.MAVLink_home_position_message(
                int(round(st.home_lat[i] * 1e7)), int(round(st.home_lon[i] * 1e7)), int(round((alt0 + h[2]) * 1000)),
                h[1], h[0], -h[2], (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, int(st.t_sim * 1e6))
        if name == "GPS_GLOBAL_ORIGIN":
            f = st.frame
            return mavlink2.MAVLink_gps_global_origin_message(int(round(f.lat0 * 1e7)), int(round(f.lon0 * 1e7)),
                                                              int(round(f.alt0_m * 1000)), int(st.t_sim * 1e6))
        if name == "VFR_HUD":
            gs = math.hypot(vel[0], vel[1])
            thr = 50 if self.armed and not self.landed else 0
            return mavlink2.MAVLink_vfr_hud_message(gs, gs, int(hdg) % 360, thr, alt0 + pos[2], vel[2])
        if name == "SYSTEM_TIME":
            return mavlink2.MAVLink_system_time_message(int(time.time() * 1e6), t_ms)
        if name == "AUTOPILOT_VERSION":
            return mavlink2.MAVLink_autopilot_version_message(
                px4.CAPABILITIES, px4.FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
                0x0C05_0000_0000_0000 | self.sysid, [0] * 18)
        return None

    def landed_state(self) -> int:
        if self.landed and not (self.armed and self.mode is Mode.TAKEOFF):
            return mavlink2.MAV_LANDED_STATE_ON_GROUND
        if self.armed and self.mode is Mode.TAKEOFF:
            return mavlink2.MAV_LANDED_STATE_TAKEOFF
        if self.armed and (self.mode is Mode.LAND or (self.mode is Mode.RTL and self.rtl_phase == "land")):
            return mavlink2.MAV_LANDED_STATE_LANDING
        return mavlink2.MAV_LANDED_STATE_IN_AIR
