"""PX4 facts the vehicles emulate: flight modes, parameters, message ids, type masks.

PX4 reports its mode in HEARTBEAT.custom_mode as ``main << 16 | sub << 24`` (``px4_custom_mode.h``);
DO_SET_MODE carries the same pair as param2 (main) and param3 (sub).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from pymavlink.dialects.v20 import common as mavlink2

# PX4 main modes (px4_custom_mode.h)
MAIN_MANUAL = 1
MAIN_ALTCTL = 2
MAIN_POSCTL = 3
MAIN_AUTO = 4
MAIN_ACRO = 5
MAIN_OFFBOARD = 6
MAIN_STABILIZED = 7
# PX4 AUTO sub modes
SUB_AUTO_READY = 1
SUB_AUTO_TAKEOFF = 2
SUB_AUTO_LOITER = 3
SUB_AUTO_MISSION = 4
SUB_AUTO_RTL = 5
SUB_AUTO_LAND = 6


class Mode(Enum):
    """The PX4 flight modes a cosim vehicle can be in; value = (main, sub)."""

    HOLD = (MAIN_AUTO, SUB_AUTO_LOITER)
    TAKEOFF = (MAIN_AUTO, SUB_AUTO_TAKEOFF)
    LAND = (MAIN_AUTO, SUB_AUTO_LAND)
    RTL = (MAIN_AUTO, SUB_AUTO_RTL)
    OFFBOARD = (MAIN_OFFBOARD, 0)

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode (OFFBOARD = 393216, AUTO.LOITER = 50593792)."""
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @property
    def px4_name(self) -> str:
        return _PX4_NAMES[self]

    @classmethod
    def from_px4(cls, main: int, sub: int) -> Mode | None:
        """The mode for a (main, sub) pair, or None for a PX4 mode cosim does not fly."""
        if main == MAIN_OFFBOARD:
            return cls.OFFBOARD
        if main == MAIN_AUTO:
            return _AUTO_SUBS.get(sub)
        return None

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> Mode | None:
        return cls.from_px4((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)


_PX4_NAMES = {Mode.HOLD: "AUTO.LOITER", Mode.TAKEOFF: "AUTO.TAKEOFF", Mode.LAND: "AUTO.LAND",
              Mode.RTL: "AUTO.RTL", Mode.OFFBOARD: "OFFBOARD"}
_AUTO_SUBS = {SUB_AUTO_LOITER: Mode.HOLD, SUB_AUTO_TAKEOFF: Mode.TAKEOFF, SUB_AUTO_LAND: Mode.LAND,
              SUB_AUTO_RTL: Mode.RTL}

# HEARTBEAT of a PX4 multicopter
MAV_TYPE = mavlink2.MAV_TYPE_QUADROTOR
MAV_AUTOPILOT = mavlink2.MAV_AUTOPILOT_PX4
BASE_MODE = (mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
             | mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED)
VEHICLE_COMPID = 1  # MAV_COMP_ID_AUTOPILOT1: MAVSDK's has_autopilot() and QGC need it

# SET_POSITION_TARGET_LOCAL_NED type masks (bits set = field ignored)
MASK_POS = 0b111
MASK_VEL = 0b111000
MASK_ACC = 0b111000000
MASK_FORCE = 512
MASK_YAW = 1024
MASK_YAW_RATE = 2048
MASK_VELOCITY = MASK_POS | MASK_ACC | MASK_YAW | MASK_YAW_RATE  # 3527: velocity only (what PolicyLink sends)
MASK_VELOCITY_YAW = MASK_POS | MASK_ACC | MASK_YAW_RATE  # 2503: MAVSDK set_velocity_ned
MASK_POSITION_YAW = MASK_VEL | MASK_ACC | MASK_YAW_RATE  # 2552: MAVSDK set_position_ned

# sysids that clients use and vehicles must not: 0 broadcast, 255 QGC/MAVProxy, 245 MAVSDK
RESERVED_SYSIDS = frozenset({0, 245, 255})

# Cosim's own use of TUNNEL (id 385): payload_type >= 32768 is a private ("local experiment") type
TUNNEL_POWER_SPLIT = 0xC051

# PX4 flight-software version 1.14.0 release, encoded as in AUTOPILOT_VERSION (major, minor, patch, type 255)
FLIGHT_SW_VERSION = (1 << 24) | (14 << 16) | (0 << 8) | 255
CAPABILITIES = (mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED)

# SYS_STATUS: everything present, enabled and healthy (MAVSDK health and is_armable; the GEOFENCE health
# bit keeps MAVProxy from printing "fence breach")
SENSORS = (mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink2.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink2.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | mavlink2.MAV_SYS_STATUS_SENSOR_GPS | mavlink2.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
           | mavlink2.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mavlink2.MAV_SYS_STATUS_SENSOR_YAW_POSITION
           | mavlink2.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mavlink2.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
           | mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink2.MAV_SYS_STATUS_GEOFENCE
           | mavlink2.MAV_SYS_STATUS_AHRS | mavlink2.MAV_SYS_STATUS_SENSOR_BATTERY
           | mavlink2.MAV_SYS_STATUS_PREARM_CHECK)

FORCE_DISARM_MAGIC = 21196.0  # MAV_CMD_COMPONENT_ARM_DISARM param2: disarm even in the air

# Telemetry streams a vehicle can send, with PX4-like default rates (Hz) on a UDP link
DEFAULT_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "GLOBAL_POSITION_INT": 10.0,
    "LOCAL_POSITION_NED": 10.0,
    "ATTITUDE": 10.0,
    "ATTITUDE_QUATERNION": 5.0,
    "SYS_STATUS": 1.0,
    "GPS_RAW_INT": 1.0,
    "EXTENDED_SYS_STATE": 1.0,
    "BATTERY_STATUS": 0.5,
    "HOME_POSITION": 0.5,
    "VFR_HUD": 2.0,
    "SYSTEM_TIME": 1.0,
}
STREAMABLE = frozenset(DEFAULT_RATES_HZ) | {"GPS_GLOBAL_ORIGIN"}
REQUESTABLE = STREAMABLE | {"AUTOPILOT_VERSION"}
MAX_RATE_HZ = 50.0

MSG_ID = {name: getattr(mavlink2, f"MAVLINK_MSG_ID_{name}") for name in REQUESTABLE}
MSG_NAME = {v: k for k, v in MSG_ID.items()}


@dataclass(frozen=True)
class ParamSpec:
    """One PX4 parameter a vehicle answers for (REAL32, or INT32 sent byte-wise as PX4 does)."""

    name: str
    default: float
    lo: float
    hi: float
    is_int: bool = False
    read_only: bool = False

    def accepts(self, value: float) -> bool:
        return math.isfinite(value) and self.lo <= value <= self.hi


# The parameters cosim's vehicles use (names and units as PX4's); others are not answered.
PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("MIS_TAKEOFF_ALT", 2.5, 0.5, 500.0),  # takeoff height above home when NAV_TAKEOFF has NaN altitude
    ParamSpec("MPC_TKO_SPEED", 1.5, 0.1, 10.0),  # takeoff climb rate, m/s
    ParamSpec("MPC_LAND_SPEED", 0.7, 0.1, 5.0),  # land descent rate, m/s
    ParamSpec("MPC_XY_CRUISE", 5.0, 0.5, 30.0),  # RTL / reposition horizontal speed, m/s
    ParamSpec("MPC_XY_VEL_MAX", 12.0, 0.5, 50.0),  # outside clients' offboard velocity limit, m/s
    ParamSpec("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 10.0),  # RTL / reposition / outside offboard climb limit, m/s
    ParamSpec("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 10.0),  # reposition / outside offboard descent limit, m/s
    ParamSpec("RTL_RETURN_ALT", 30.0, 0.0, 500.0),  # RTL climbs to this height above home first
    ParamSpec("COM_OF_LOSS_T", 1.0, 0.1, 60.0),  # offboard setpoint loss timeout, s, then HOLD
    ParamSpec("MAV_SYS_ID", 1, 1, 254, is_int=True, read_only=True),
    ParamSpec("MAV_TYPE", float(mavlink2.MAV_TYPE_QUADROTOR), 0, 100, is_int=True, read_only=True),
    ParamSpec("SYS_AUTOSTART", 4001, 0, 9_999_999, is_int=True, read_only=True),
)
PARAM_INDEX = {p.name: i for i, p in enumerate(PARAMS)}
