"""Pedestrians by SUMO (the libsumo session and its demand) and the scenario builders.

Per tick the env calls :meth:`PedestrianSession.step` and reads the returned :class:`PDState`
(padded ``xyz``/``mask``/``ids`` arrays in the local frame). Builders: :func:`cosim.traffic.city.build_city`,
:func:`cosim.traffic.osm.build_osm`, :func:`cosim.traffic.osm.build_from_net`; the bundled maps are in
:mod:`cosim.traffic.bundled`. libsumo is imported only when a session starts.
"""

from cosim.traffic.demand import HoldParams
from cosim.traffic.session import PDState, PedestrianSession, active_libsumo_session

__all__ = ["HoldParams", "PDState", "PedestrianSession", "active_libsumo_session"]
