"""What a vehicle tells its clients: telemetry messages from the published state, their per-link schedule
(message intervals), and the commands that ask for messages (SET/GET_MESSAGE_INTERVAL, REQUEST_MESSAGE, ...).
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink2

from cosim.mavlink import px4
from cosim.mavlink.px4 import Mode
from cosim.mavlink.wire import ProtocolVersionMessage

if TYPE_CHECKING:
    from cosim.mavlink.vehicle import Command, Vehicle

ACCEPTED, DENIED, UNSUPPORTED = (mavlink2.MAV_RESULT_ACCEPTED, mavlink2.MAV_RESULT_DENIED,
                                 mavlink2.MAV_RESULT_UNSUPPORTED)


class Streams:
    """One vehicle's telemetry schedule per link: message name -> [interval_s, next_due] on the link's clock."""

    def __init__(self, offset_s: float):
        self.offset_s = offset_s  # vehicles are staggered so that they do not all send at once
        self.links: dict[str, dict[str, list[float]]] = {}
        self._defaults: dict[str, dict[str, float]] = {}
        self._earliest: dict[str, float] = {}  # per link: the earliest next_due

    def add_link(self, link: str, rates_hz: dict[str, float], now: float) -> None:
        self._defaults[link] = dict(rates_hz)
        self.links[link] = {m: [1.0 / hz, now + self.offset_s] for m, hz in rates_hz.items() if hz > 0}
        self._update(link)

    def _update(self, link: str) -> None:
        self._earliest[link] = min((e[1] for e in self.links[link].values()), default=math.inf)

    def due(self, link: str, now: float) -> list[str]:
        """The streams due on ``link`` at ``now``; each moves on by its interval (from now, if it fell behind)."""
        if now < self._earliest.get(link, math.inf):
            return []
        out = []
        for name, entry in self.links[link].items():
            if now >= entry[1]:
                entry[1] += entry[0]
                if entry[1] <= now:
                    entry[1] = now + entry[0]
                out.append(name)
        self._update(link)
        return out

    def set_interval(self, link: str, msg_id: float, interval_us: float, now: float) -> int:
        """SET_MESSAGE_INTERVAL: -1 stop, 0 default rate, >0 interval in us (capped at MAX_RATE_HZ)."""
        if not (math.isfinite(msg_id) and math.isfinite(interval_us)):
            return DENIED
        name = px4.MSG_NAME.get(int(msg_id))
        if name is None or name not in px4.STREAMABLE:
            return UNSUPPORTED
        if name == "HEARTBEAT":
            return DENIED  # HEARTBEAT stays at 1 Hz: MAVSDK drops a system after 3 s of silence
        streams = self.links.setdefault(link, {})
        hz = self._defaults.get(link, {}).get(name, 0.0) if interval_us == 0 else 0.0
        if interval_us < 0 or (interval_us == 0 and hz <= 0):
            streams.pop(name, None)
        else:
            streams[name] = [1.0 / hz if interval_us == 0 else max(interval_us * 1e-6, 1.0 / px4.MAX_RATE_HZ), now]
        self._update(link)
        return ACCEPTED

    def interval_us(self, link: str, name: str) -> int:
        """A stream's interval on ``link`` in us, -1 when it is off."""
        entry = self.links.get(link, {}).get(name)
        return int(entry[0] * 1e6) if entry else -1

    def snapshot(self) -> tuple:
        return tuple(sorted((t, n, v[0]) for t, d in self.links.items() for n, v in d.items()))


def message_command(v: Vehicle, cmd: Command, link: str, now: float) -> tuple[int, list[Any]] | None:
    """A command that asks for messages or changes a stream: (MAV_RESULT, messages to send after the ACK); None for
    any other command."""
    c, p1 = cmd.command, cmd.p1
    name = px4.MSG_NAME.get(int(p1)) if math.isfinite(p1) else None
    if c == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
        return v.streams.set_interval(link, p1, cmd.p2, now), []
    if c == mavlink2.MAV_CMD_GET_MESSAGE_INTERVAL:
        if name is None or name not in px4.STREAMABLE:
            return UNSUPPORTED, []
        return ACCEPTED, [mavlink2.MAVLink_message_interval_message(int(p1), v.streams.interval_us(link, name))]
    if c == mavlink2.MAV_CMD_REQUEST_MESSAGE:
        if math.isfinite(p1) and int(p1) == ProtocolVersionMessage.id:
            return ACCEPTED, [ProtocolVersionMessage()]
        msg = build(v, name) if name in px4.REQUESTABLE else None
        return (ACCEPTED, [msg]) if msg is not None else (UNSUPPORTED, [])
    if c == mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
        return ACCEPTED, [build(v, "AUTOPILOT_VERSION")]
    if c == mavlink2.MAV_CMD_REQUEST_PROTOCOL_VERSION:
        return ACCEPTED, [ProtocolVersionMessage()]
    if c == mavlink2.MAV_CMD_GET_HOME_POSITION:
        return ACCEPTED, [build(v, "HOME_POSITION")]
    return None


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


def _i16(v: float) -> int:
    return int(_clip(round(v), -32767, 32767))


def _i32(v: float) -> int:
    return int(_clip(round(v), -(2**31) + 1, 2**31 - 1))


def landed_state(v: Vehicle) -> int:
    """EXTENDED_SYS_STATE.landed_state."""
    if v.landed and not (v.armed and v.mode is Mode.TAKEOFF):
        return mavlink2.MAV_LANDED_STATE_ON_GROUND
    if v.armed and v.mode is Mode.TAKEOFF:
        return mavlink2.MAV_LANDED_STATE_TAKEOFF
    if v.armed and (v.mode is Mode.LAND or (v.mode is Mode.RTL and v.rtl_phase == "land")):
        return mavlink2.MAV_LANDED_STATE_LANDING
    return mavlink2.MAV_LANDED_STATE_IN_AIR


def build(v: Vehicle, name: str | None) -> Any | None:
    """One message ``name`` of vehicle ``v`` from the latest published state (lat/lon from the scenario's frame);
    None for a name it does not send."""
    st, i = v.state, v.index
    t_ms = st.time_boot_ms
    if name == "HEARTBEAT":
        base = px4.BASE_MODE | (mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if v.armed else 0)
        status = mavlink2.MAV_STATE_ACTIVE if v.armed else mavlink2.MAV_STATE_STANDBY
        return mavlink2.MAVLink_heartbeat_message(px4.MAV_TYPE, px4.MAV_AUTOPILOT, base, v.mode.custom_mode, status, 3)
    pos, vel = st.pos[i], st.vel[i]
    alt0 = st.frame.alt0_m
    yaw = v.heading()
    hdg = math.degrees(yaw) % 360.0
    if name in ("GLOBAL_POSITION_INT", "GPS_RAW_INT"):
        lat, lon = st.latlon()
        la, lo = int(round(lat[i] * 1e7)), int(round(lon[i] * 1e7))
        alt_mm = _i32((alt0 + pos[2]) * 1000.0)
        if name == "GLOBAL_POSITION_INT":
            return mavlink2.MAVLink_global_position_int_message(
                t_ms, la, lo, alt_mm, _i32((pos[2] - v.home[2]) * 1000.0),
                _i16(vel[1] * 100), _i16(vel[0] * 100), _i16(-vel[2] * 100), int(hdg * 100) % 36000)
        gs = math.hypot(vel[0], vel[1])
        return mavlink2.MAVLink_gps_raw_int_message(
            int(st.t_sim * 1e6), mavlink2.GPS_FIX_TYPE_3D_FIX, la, lo, alt_mm, 80, 120,
            int(_clip(gs * 100, 0, 65534)), int(hdg * 100) % 36000, 14, alt_mm, 500, 800, 100, 0, 0)
    if name == "LOCAL_POSITION_NED":
        return mavlink2.MAVLink_local_position_ned_message(t_ms, pos[1], pos[0], -pos[2], vel[1], vel[0], -vel[2])
    if name == "ATTITUDE":
        return mavlink2.MAVLink_attitude_message(t_ms, 0.0, 0.0, math.atan2(math.sin(yaw), math.cos(yaw)),
                                                 0.0, 0.0, 0.0)
    if name == "ATTITUDE_QUATERNION":
        return mavlink2.MAVLink_attitude_quaternion_message(t_ms, math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2),
                                                            0.0, 0.0, 0.0, (0.0, 0.0, 0.0, 0.0))
    frac = float(_clip(st.battery[i], 0.0, 1.0))
    mv = int(_clip(st.voltage[i] * 1000.0, 0, 65534))
    if name == "SYS_STATUS":
        return mavlink2.MAVLink_sys_status_message(px4.SENSORS, px4.SENSORS, px4.SENSORS, 0, mv, -1,
                                                   int(round(frac * 100)), 0, 0, 0, 0, 0, 0, 0, 0, 0)
    if name == "BATTERY_STATUS":
        return mavlink2.MAVLink_battery_status_message(0, mavlink2.MAV_BATTERY_FUNCTION_ALL,
                                                       mavlink2.MAV_BATTERY_TYPE_LIPO, 32767, [mv] + [65535] * 9,
                                                       -1, -1, -1, int(round(frac * 100)), 0, 0, (0, 0, 0, 0), 0, 0)
    if name == "EXTENDED_SYS_STATE":
        return mavlink2.MAVLink_extended_sys_state_message(mavlink2.MAV_VTOL_STATE_UNDEFINED, landed_state(v))
    if name == "HOME_POSITION":
        h = v.home
        return mavlink2.MAVLink_home_position_message(
            int(round(st.home_lat[i] * 1e7)), int(round(st.home_lon[i] * 1e7)), int(round((alt0 + h[2]) * 1000)),
            h[1], h[0], -h[2], (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, int(st.t_sim * 1e6))
    if name == "GPS_GLOBAL_ORIGIN":
        f = st.frame
        return mavlink2.MAVLink_gps_global_origin_message(int(round(f.lat0 * 1e7)), int(round(f.lon0 * 1e7)),
                                                          int(round(f.alt0_m * 1000)), int(st.t_sim * 1e6))
    if name == "VFR_HUD":
        gs = math.hypot(vel[0], vel[1])
        thr = 50 if v.armed and not v.landed else 0
        return mavlink2.MAVLink_vfr_hud_message(gs, gs, int(hdg) % 360, thr, alt0 + pos[2], vel[2])
    if name == "SYSTEM_TIME":
        return mavlink2.MAVLink_system_time_message(int(time.time() * 1e6), t_ms)
    if name == "AUTOPILOT_VERSION":
        return mavlink2.MAVLink_autopilot_version_message(
            px4.CAPABILITIES, px4.FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
            0x0C05_0000_0000_0000 | v.sysid, [0] * 18)
    return None
