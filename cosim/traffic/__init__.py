"""Pedestrians by SUMO: the libsumo session and its demand.

Per tick the env calls :meth:`PedestrianSession.step` and reads the returned :class:`PDState`
(padded ``xyz``/``mask``/``ids`` arrays in the local frame). libsumo is imported only when a session
starts. ``netfile`` reads SUMO networks (also for the builders in :mod:`cosim.scenarios`) and
``sumo_tools`` finds and runs SUMO's binaries and tools.
"""

from cosim.traffic.demand import HoldParams
from cosim.traffic.session import PDState, PedestrianSession, active_libsumo_session

__all__ = ["HoldParams", "PDState", "PedestrianSession", "active_libsumo_session"]
