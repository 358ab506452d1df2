"""What is fixed per map (world, GDs, the radio model's static part, the UAV type), loaded once per env."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from cosim.config import Scenario, load_scenario, resolve_scenario
from cosim.errors import ScenarioError
from cosim.radio.model import RadioModel
from cosim.radio.params import RadioParams
from cosim.uav.energy import UavType, uav_type
from cosim.world.world import World, load_world, place_ground_devices


@dataclass
class MapState:
    """One map's fixed part: ``env.current`` is the current map's."""

    scenario: Scenario
    world: World
    gd_xyz: np.ndarray  # (n_gd, 3) local metres
    radio: RadioModel
    params: RadioParams
    uav: UavType


def radio_params(sc: Scenario, overrides: dict[str, Any]) -> RadioParams:
    """The scenario's ``[radio]`` table (same field names) plus env-level overrides (e.g. shadowing)."""
    return RadioParams(**{**asdict(sc.radio), **overrides})


def load_map_state(name: str, radio_overrides: dict[str, Any]) -> MapState:
    """Load scenario ``name`` (a name or a path), its world, GDs (seeded by the scenario) and radio model (seconds)."""
    sc = load_scenario(resolve_scenario(name))
    world = load_world(sc)
    gd = place_ground_devices(world, np.random.default_rng(sc.seed))
    params = radio_params(sc, radio_overrides)
    try:
        utype = uav_type(sc.uavs.type)
    except ValueError as exc:
        raise ScenarioError(str(exc), file=sc.path, field="uavs.type") from None
    radio = RadioModel(world.dsm, world.sites.antenna_xyz_m, world.sites.antenna_azimuth_deg, gd,
                       sc.sumo.pd_max, params, downtilt_deg=world.sites.downtilt_deg,
                       region_m=sc.area.bounds, rng=np.random.default_rng(sc.seed))
    return MapState(sc, world, gd, radio, params, utype)


class MapCache:
    """Map name -> :class:`MapState`, loaded on first use and kept for the env's lifetime."""

    def __init__(self, radio_overrides: dict[str, Any]):
        self._radio_overrides = radio_overrides
        self._maps: dict[str, MapState] = {}

    def __getitem__(self, name: str) -> MapState:
        if name not in self._maps:
            self._maps[name] = load_map_state(name, self._radio_overrides)
        return self._maps[name]
