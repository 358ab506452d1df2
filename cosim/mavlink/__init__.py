"""MAVLink vehicles: each simulated UAV is a PX4-like MAVLink 2 system (sysid 1+i, compid 1).

``Fleet`` owns the vehicles and their links (an in-process link for the policy, UDP endpoints for
ground stations and APIs); ``PolicyLink`` is the policy's side of the in-process link. See
docs/MAVLINK.md.
"""

from cosim.mavlink.fleet import Fleet, FleetCommands, Frame
from cosim.mavlink.policy import POLICY_COMPID, POLICY_SYSID, PolicyLink
from cosim.mavlink.px4 import DEFAULT_RATES_HZ, Mode
from cosim.mavlink.signing import Signing
from cosim.mavlink.transport import DEFAULT_ENDPOINTS, Endpoint, LinkStats
from cosim.mavlink.vehicle import Control, Source, Vehicle
from cosim.mavlink.wire import power_split_payloads

__all__ = [
    "DEFAULT_ENDPOINTS", "DEFAULT_RATES_HZ", "POLICY_COMPID", "POLICY_SYSID", "Control", "Endpoint", "Fleet",
    "FleetCommands", "Frame", "LinkStats", "Mode", "PolicyLink", "Signing", "Source", "Vehicle",
    "power_split_payloads",
]
