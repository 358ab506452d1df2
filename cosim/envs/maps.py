"""Map sets: which bundled maps train and which test (the paper trains on 3 maps, tests on another).

The split is data, in ``sumo_scenarios/mapsets.toml``; :func:`draw_map` picks a random map of a set
per episode with the caller's generator.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np

from cosim.config import scenario_search_path
from cosim.errors import ScenarioError

MAPSETS_FILE = "mapsets.toml"


def _mapsets_path() -> Path:
    for folder in scenario_search_path():
        cand = folder / MAPSETS_FILE
        if cand.is_file():
            return cand
    raise ScenarioError(f"no {MAPSETS_FILE} found (looked in {', '.join(map(str, scenario_search_path()))})")


def map_sets(path: str | Path | None = None) -> dict[str, tuple[str, ...]]:
    """{set name: map names}, e.g. {"train": ("city-0", "city-1", "city-2"), "test": (...), "all": (...)}."""
    p = Path(path) if path is not None else _mapsets_path()
    try:
        raw = tomllib.loads(p.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ScenarioError(f"cannot read map sets: {exc}", file=p) from None
    sets = raw.get("sets")
    if not isinstance(sets, dict) or not sets:
        raise ScenarioError("expected a [sets] table of name = [maps]", file=p, field="sets")
    out: dict[str, tuple[str, ...]] = {}
    for name, maps in sets.items():
        if not isinstance(maps, list) or not maps or not all(isinstance(m, str) for m in maps):
            raise ScenarioError("expected a non-empty list of map names", file=p, field=f"sets.{name}")
        out[name] = tuple(maps)
    return out


def resolve_maps(spec: str | list[str] | tuple[str, ...]) -> tuple[str, ...]:
    """A set name ("train"), a comma list ("city-0,city-4") or a sequence -> map names."""
    if isinstance(spec, str):
        sets = map_sets()
        if spec in sets:
            return sets[spec]
        return tuple(s.strip() for s in spec.split(",") if s.strip())
    return tuple(spec)


def draw_map(maps: tuple[str, ...] | list[str], rng: np.random.Generator) -> str:
    """One map of ``maps``, uniformly, from ``rng``."""
    if not maps:
        raise ValueError("no maps to draw from")
    return maps[int(rng.integers(len(maps)))]
