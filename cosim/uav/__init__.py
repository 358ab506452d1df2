"""UAV physics: rotary-wing energy, battery, UAV types, kinematics; see docs/RADIO.md."""

from cosim.uav.energy import (
    UAV_TYPES,
    EnergyMeter,
    PaperParams,
    RotorParams,
    UavType,
    flight_power_w,
    max_endurance_speed,
    max_range_speed,
    paper_power_w,
    uav_type,
    zeng_power_w,
)
from cosim.uav.kinematics import clip_velocity, integrate

__all__ = [
    "UAV_TYPES", "EnergyMeter", "PaperParams", "RotorParams", "UavType", "clip_velocity", "flight_power_w",
    "integrate", "max_endurance_speed", "max_range_speed", "paper_power_w", "uav_type", "zeng_power_w",
]
