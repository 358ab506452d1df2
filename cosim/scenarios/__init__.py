"""Scenario builders: a scenario folder (SUMO network, trip pool, DSM, BS sites, GDs, UAV tasks, TOML).

:func:`cosim.scenarios.city.build_city` (procedural, seeded), :func:`cosim.scenarios.osm.build_osm`
(OpenStreetMap extract), :func:`cosim.scenarios.osm.build_from_net` (an existing SUMO network); the
bundled maps are in :mod:`cosim.scenarios.bundled`, the command line in :mod:`cosim.scenarios.build_cli`.
"""
