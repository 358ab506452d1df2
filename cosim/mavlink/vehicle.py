"""One simulated UAV as a MAVLink system behaving like a PX4 multicopter autopilot.

A vehicle holds no physics. The env publishes its state (position, velocity, battery) and reads back
the velocity the vehicle's flight mode asks for; the vehicle keeps PX4's protocol state: armed, mode,
offboard setpoints and their owner, the power split, parameters (``params.py``) and message intervals
(``telemetry.py``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, NamedTuple

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from cosim.mavlink import px4
from cosim.mavlink.params import Params
from cosim.mavlink.px4 import Mode
from cosim.mavlink.state import FleetState
from cosim.mavlink.telemetry import Streams
from cosim.mavlink.wire import read_power_split

_SETPOINT_FRAMES = frozenset((1, 7, 8, 9, 12))  # LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED, BODY_FRD
_BODY_FRAMES = frozenset((8, 9, 12))
OFFBOARD_FRESH_S = 0.5  # PX4 refuses OFFBOARD unless a setpoint arrived within ~0.5 s
LANDED_EPS_M = 0.15  # height above ground below which the vehicle counts as landed
POS_GAIN = 1.0  # 1/s, P gain of hold / position setpoints / takeoff approach
MAX_SETPOINT_SOURCES = 8
STALE_SETPOINT_S = 5.0

ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
DENIED = mavlink2.MAV_RESULT_DENIED
TEMP_REJECTED = mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
UNSUPPORTED = mavlink2.MAV_RESULT_UNSUPPORTED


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
    def from_message(cls, m: Any) -> Command:
        if m.get_type() == "COMMAND_LONG":
            return cls(int(m.command), m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7, False)
        lat = m.x / 1e7 if m.x not in (0, 0x7FFFFFFF) else math.nan
        lon = m.y / 1e7 if m.y not in (0, 0x7FFFFFFF) else math.nan
        rel = m.frame in (mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        return cls(int(m.command), m.param1, m.param2, m.param3, m.param4, lat, lon, m.z, rel)


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


class Vehicle:
    """A PX4-like autopilot: sysid ``sysid``, compid 1, UAV ``index`` of the fleet's ``state``.

    ``link_now(transport)``: that link's clock (sim time for the in-process link, wall time for UDP);
    ``policy``: the policy link's source, set by the fleet when it opens the link.
    """

    def __init__(self, index: int, sysid: int, state: FleetState, link_now: Callable[[str], float]):
        self.index = index
        self.sysid = sysid
        self.state = state
        self._link_now = link_now
        self.policy: Source | None = None
        self.streams = Streams((index * 0.037) % 0.25)
        self.params = Params(sysid)
        self.events: list[tuple[int, str]] = []  # STATUSTEXT to broadcast
        self.setpoints_ignored = 0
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
        return (self.armed, self.mode, self.owner, sps, None if self.hold_target is None else tuple(self.hold_target),
                self.takeoff_z if not math.isnan(self.takeoff_z) else None, self.rtl_phase,
                tuple(self.power_split), self.power_split_source, tuple(self.params.values), self.streams.snapshot())

    @property
    def pos(self) -> np.ndarray:
        return self.state.pos[self.index]

    @property
    def home(self) -> np.ndarray:
        return self.state.home[self.index]

    @property
    def landed(self) -> bool:
        return bool(self.pos[2] - self.state.ground_z[self.index] <= LANDED_EPS_M)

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
            target = home_z + self.params["MIS_TAKEOFF_ALT"]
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
        for s in [s for s, sp in setpoints.items() if s != owner and not self._fresh(sp, STALE_SETPOINT_S)]:
            del setpoints[s]
        if self.mode is Mode.OFFBOARD:
            sp = setpoints.get(owner) if owner is not None else None
            if sp is None or not self._fresh(sp, self.params["COM_OF_LOSS_T"]):
                self._set_mode(Mode.HOLD)
                self._event(mavlink2.MAV_SEVERITY_WARNING, "Offboard setpoints lost: holding")
        mode = self.mode
        if not self.armed or not self.state.have_state or mode is Mode.OFFBOARD or mode is Mode.HOLD:
            return  # (no phase to complete: takeoff, landing and return have one)
        z = float(self.pos[2])
        if mode is Mode.TAKEOFF and z >= self.takeoff_z - 0.1:
            tz = self.takeoff_z
            self._set_mode(Mode.HOLD)
            self.hold_target = np.array([self.pos[0], self.pos[1], tz])
        elif mode is Mode.RTL:
            if self.rtl_phase == "climb" and z >= self.home[2] + self.params["RTL_RETURN_ALT"] - 0.5:
                self.rtl_phase = "return"
            if self.rtl_phase == "return" and math.hypot(*(self.home[:2] - self.pos[:2])) < 1.0:
                self.rtl_phase = "land"
            if self.rtl_phase == "land" and self.landed:
                self._disarm("Landed at home: disarmed")
        elif mode is Mode.LAND and self.landed:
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
        if not self.armed or not self.state.have_state:
            return np.zeros(3)
        if self.mode is Mode.OFFBOARD:
            sp = self.setpoints.get(self.owner) if self.owner is not None else None
            if sp is None:
                return np.zeros(3)
            v = sp.vel_enu.copy() if sp.pos_enu is None else sp.vel_enu + self._towards(sp.pos_enu)
            if self.owner != self.policy:  # PX4 limits an outside client; the env limits the policy
                p = self.params
                vxy = math.hypot(v[0], v[1])
                if vxy > p["MPC_XY_VEL_MAX"]:
                    v[:2] *= p["MPC_XY_VEL_MAX"] / vxy
                v[2] = _clip(v[2], -p["MPC_Z_VEL_MAX_DN"], p["MPC_Z_VEL_MAX_UP"])
            return v
        out, pos, p = np.zeros(3), self.pos, self.params
        if self.mode is Mode.HOLD:
            return self._towards(self.hold_target) if self.hold_target is not None else out
        if self.mode is Mode.TAKEOFF:
            out[2] = _clip(POS_GAIN * (self.takeoff_z - pos[2]), 0.0, p["MPC_TKO_SPEED"])
            return out
        if self.mode is Mode.LAND:
            if not self.landed:
                out[2] = -p["MPC_LAND_SPEED"]
            return out
        home = self.home  # RTL
        if self.rtl_phase == "climb":
            out[2] = _clip(POS_GAIN * (home[2] + p["RTL_RETURN_ALT"] - pos[2]), 0.0, p["MPC_Z_VEL_MAX_UP"])
        elif self.rtl_phase == "return":
            out[:2] = self._towards(np.array([home[0], home[1], pos[2]]))[:2]
        elif not self.landed:
            out[:2] = self._towards(np.array([home[0], home[1], pos[2]]))[:2]
            out[2] = -p["MPC_LAND_SPEED"]
        return out

    def _towards(self, target: np.ndarray) -> np.ndarray:
        """P control to a position, capped at MPC_XY_CRUISE and MPC_Z_VEL_MAX_UP/DN; exactly 0 on target."""
        d = POS_GAIN * (np.asarray(target, float) - self.pos)
        vxy = math.hypot(d[0], d[1])
        cap = self.params["MPC_XY_CRUISE"]
        if vxy > cap:
            d[:2] *= cap / vxy
        d[2] = _clip(d[2], -self.params["MPC_Z_VEL_MAX_DN"], self.params["MPC_Z_VEL_MAX_UP"])
        return d

    def heading(self) -> float:
        """Compass heading, rad: the owner's yaw setpoint in OFFBOARD if it sent one, else the published one."""
        if self.mode is Mode.OFFBOARD and self.owner is not None:
            sp = self.setpoints.get(self.owner)
            if sp is not None and sp.yaw_ned is not None:
                return sp.yaw_ned
        return float(self.state.heading[self.index])

    # ---------------------------------------------------- setpoints, split
    def handle_setpoint(self, m: Any, src: Source) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED: velocity and/or position targets (PX4's supported subsets).

        Frames: LOCAL_NED (1), LOCAL_OFFSET_NED (7), BODY_NED (8), BODY_OFFSET_NED (9), BODY_FRD (12).
        Acceleration/force targets, partial axes and non-finite values are refused (returns False).
        """
        mask, frame = int(m.type_mask), int(m.coordinate_frame)
        if frame not in _SETPOINT_FRAMES:
            return False
        pos_bits, vel_bits, acc_bits = mask & px4.MASK_POS, mask & px4.MASK_VEL, mask & px4.MASK_ACC
        if acc_bits != px4.MASK_ACC or pos_bits not in (0, px4.MASK_POS) or vel_bits not in (0, px4.MASK_VEL):
            return False
        use_pos, use_vel, use_yaw = pos_bits == 0, vel_bits == 0, not mask & px4.MASK_YAW
        if not (use_pos or use_vel):
            return False
        fin = math.isfinite
        if ((use_vel and not (fin(m.vx) and fin(m.vy) and fin(m.vz))) or (use_yaw and not fin(m.yaw))
                or (use_pos and not (fin(m.x) and fin(m.y) and fin(m.z)))):
            return False
        if frame in _BODY_FRAMES:  # forward, right, down -> north, east, down
            yaw = self.heading()
            c, s = math.cos(yaw), math.sin(yaw)
            vel = np.array((m.vx * s + m.vy * c, m.vx * c - m.vy * s, -m.vz)) if use_vel else np.zeros(3)
            pos = np.array((m.x * s + m.y * c, m.x * c - m.y * s, -m.z)) if use_pos else None
        else:  # NED -> ENU
            vel = np.array((m.vy, m.vx, -m.vz), dtype=float) if use_vel else np.zeros(3)
            pos = np.array((m.y, m.x, -m.z), dtype=float) if use_pos else None
        if pos is not None and frame != mavlink2.MAV_FRAME_LOCAL_NED:
            pos = pos + self.pos
        self._store_setpoint(src, vel, pos, float(m.yaw) if use_yaw else None)
        return True

    def _store_setpoint(self, src: Source, vel_enu: np.ndarray, pos_enu: np.ndarray | None,
                        yaw_ned: float | None) -> None:
        """Keep ``src``'s latest setpoint (at most MAX_SETPOINT_SOURCES sources; the oldest non-owner goes)."""
        self._sp_seq += 1
        setpoints = self.setpoints
        setpoints[src] = Setpoint(src, self._link_now(src.transport), self._sp_seq, vel_enu, pos_enu, yaw_ned)
        if len(setpoints) > MAX_SETPOINT_SOURCES:
            oldest = min((sp for s, sp in setpoints.items() if s != self.owner), key=lambda sp: sp.seq)
            del setpoints[oldest.source]
        if self.mode is Mode.OFFBOARD and src != self.owner:
            self.setpoints_ignored += 1

    def handle_power_split(self, payload: bytes, src: Source) -> bool:
        """TUNNEL(payload_type TUNNEL_POWER_SPLIT), ``wire.read_power_split``'s layout; several frames with the same
        time_boot_ms make up a split of more than 30 values.

        Accepted from the policy link only: the MEC split is the policy's decision, not a flight command.
        """
        split = read_power_split(payload, self.state.n_power) if src == self.policy else None
        if split is None:
            return False
        t_ms, first, values = split
        total, k = self.state.n_power, len(values)
        if first == 0 and k == total:  # the whole split in one frame (m <= 30): nothing to assemble
            self._store_split(values, src)
            return True
        if first == 0 or self._split_pending is None or self._split_pending[0] != t_ms:
            self._split_pending = (t_ms, np.zeros(total), np.zeros(total, dtype=bool))
        _, buf, have = self._split_pending
        buf[first:first + k] = values
        have[first:first + k] = True
        if have.all():
            self._store_split(buf, src)
        return True

    def _store_split(self, values: np.ndarray, src: Source) -> None:
        self.power_split = values
        self.power_split_source = src
        self._split_pending = None

    # ------------------------------------------------------------ commands
    def handle_command(self, cmd: Command, src: Source) -> int:
        """A flight command (arm/disarm, takeoff, land, RTL, DO_SET_MODE, DO_REPOSITION) -> MAV_RESULT."""
        c = cmd.command
        if c == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm(cmd)
        if c == mavlink2.MAV_CMD_NAV_TAKEOFF:
            return self._takeoff(cmd.alt, cmd.alt_relative)
        if c in (mavlink2.MAV_CMD_NAV_LAND, mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH):
            self._set_mode(Mode.LAND if c == mavlink2.MAV_CMD_NAV_LAND else Mode.RTL)
            return ACCEPTED
        if c == mavlink2.MAV_CMD_DO_SET_MODE:
            if not int(cmd.p1) & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return DENIED
            if not (math.isfinite(cmd.p2) and math.isfinite(cmd.p3)):
                return DENIED
            return self.request_mode(Mode.from_px4(int(cmd.p2), int(cmd.p3)), src)
        if c == mavlink2.MAV_CMD_DO_REPOSITION:
            return self._reposition(cmd)
        return UNSUPPORTED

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
