"""Fixtures for the scenario-builder tests: the SUMO networks and the small city of the traffic tests."""

from tests.traffic.conftest import grid_net, libsumo_closed, small_city

__all__ = ["grid_net", "libsumo_closed", "small_city"]
