"""The procedural city: a seeded street network, building blocks between the streets, rooftop sites.

:func:`build_city` writes a complete scenario folder: the network (netgenerate grid or spider with
sidewalks and crossings, in the scenario's local frame shifted by ``[sumo].offset_m``), a DSM of
buildings on lots between the streets (deflate GeoTIFF, ``crs = "local"``), BS sites on rooftops as
an OpenCellID CSV, GDs on open ground, a randomTrips pedestrian trip pool, UAV tasks and the
``scenario.toml``. Everything is drawn from ``CityParams.seed``: one seed, identical bytes.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cosim.errors import DataError
from cosim.scenarios.raster import Grid
from cosim.scenarios.scenario_files import BuildReport, ScenarioParams, finish_scenario, street_mask, sub_rng
from cosim.traffic.netfile import pedestrian_network, strip_xml_header, write_bytes
from cosim.traffic.sumo_tools import binary, run_tool
from cosim.world.geo import GeoFrame
from cosim.world.rasters import write_geotiff

LAYOUTS = ("grid", "perturbed", "superblock", "spider")
HEIGHT_DISTS = ("lognormal", "uniform")


@dataclass(frozen=True)
class HeightDist:
    """Building heights: ``lognormal`` (``median_m``, ``sigma``) or ``uniform``, clipped to [min_m, max_m]."""

    kind: str = "lognormal"
    median_m: float = 18.0
    sigma: float = 0.45
    min_m: float = 4.0
    max_m: float = 90.0

    def draw(self, rng: np.random.Generator, n: int) -> np.ndarray:
        if self.kind == "lognormal":
            h = self.median_m * np.exp(self.sigma * rng.standard_normal(n))
        elif self.kind == "uniform":
            h = rng.uniform(self.min_m, self.max_m, n)
        else:
            raise ValueError(f"unknown height distribution {self.kind!r} ({', '.join(HEIGHT_DISTS)})")
        return np.clip(np.round(h), self.min_m, self.max_m)


@dataclass(frozen=True)
class CityParams(ScenarioParams):
    """Everything a procedural city is drawn from (the defaults give a mid-density 800 m grid city)."""

    size_m: float = 800.0
    origin: tuple[float, float] = (43.2630, -2.9350)  # lat, lon of the area's south-west corner
    # streets
    layout: str = "grid"
    block_m: tuple[float, float] = (120.0, 120.0)  # street spacing in x and y (grid layouts)
    margin_m: float = 40.0  # outermost streets this far inside the area
    perturb_m: float = 12.0  # junction jitter (perturbed)
    remove_frac: float = 0.25  # share of inner streets removed (superblock)
    spider_arms: int = 8
    spider_circles: int = 4
    spider_radius_m: float = 90.0
    lanes: int = 1  # lanes per direction
    speed_ms: float = 11.11
    # buildings
    lot_m: tuple[float, float] = (16.0, 34.0)  # lot width range (both axes)
    alley_m: float = 2.0  # gap between neighbouring buildings
    density: float = 0.75  # share of lots built (the rest is open ground)
    heights: HeightDist = field(default_factory=HeightDist)

    def check(self) -> None:
        super().check()
        if self.layout not in LAYOUTS:
            raise ValueError(f"layout must be one of {LAYOUTS}, got {self.layout!r}")
        if not 100 <= self.size_m <= 5000:
            raise ValueError(f"size_m must be in [100, 5000], got {self.size_m}")
        if not 0 <= self.density <= 1:
            raise ValueError(f"density must be in [0, 1], got {self.density}")
        if self.lot_m[0] <= self.alley_m or self.lot_m[1] < self.lot_m[0]:
            raise ValueError(f"lot_m must be an increasing range above alley_m, got {self.lot_m}")


# ---- streets ------------------------------------------------------------------------------------

def _netgenerate(p: CityParams, out: Path, tmp: Path) -> tuple[float, float]:
    """Write the network; return ``offset_m`` (local = net xy - netOffset + offset_m)."""
    common = ["--no-turnarounds", "--default.speed", p.speed_ms, "-L", p.lanes, "--seed", p.seed,
              "--default.junctions.radius", 6.0]
    ped = ["--sidewalks.guess", "--crossings.guess"]
    inner = p.size_m - 2 * p.margin_m
    if p.layout == "spider":
        radius = min(p.spider_radius_m, 0.5 * inner / p.spider_circles)
        args = ["--spider", "--spider.arm-number", p.spider_arms, "--spider.circle-number", p.spider_circles,
                "--spider.space-radius", radius, "--spider.omit-center"]
        span = (0.0, 0.0)  # the spider is centred on its origin
        offset = (p.size_m / 2, p.size_m / 2)
    else:
        nx = max(2, int(inner // p.block_m[0]) + 1)
        ny = max(2, int(inner // p.block_m[1]) + 1)
        bx, by = inner / (nx - 1), inner / (ny - 1)
        args = ["--grid", "--grid.x-number", nx, "--grid.y-number", ny, "--grid.x-length", round(bx, 2),
                "--grid.y-length", round(by, 2)]
        if p.layout == "perturbed":
            args += ["--perturb-x", p.perturb_m, "--perturb-y", p.perturb_m]
        span = ((nx - 1) * round(bx, 2), (ny - 1) * round(by, 2))
        offset = ((p.size_m - span[0]) / 2, (p.size_m - span[1]) / 2)
    if p.layout == "superblock":
        base = tmp / "base.net.xml"
        run_tool([binary("netgenerate"), *args, *common, "-o", base], what="netgenerate", file=out)
        drop = _superblock_edges(base, p)
        run_tool([binary("netconvert"), "-s", base, *ped, "--remove-edges.explicit", ",".join(drop),
                  "--no-turnarounds", "--offset.disable-normalization", "-o", tmp / "net.xml"],
                 what="netconvert", file=out)
    else:
        run_tool([binary("netgenerate"), *args, *common, *ped, "-o", tmp / "net.xml"], what="netgenerate", file=out)
    strip_xml_header(tmp / "net.xml")
    write_bytes(out, (tmp / "net.xml").read_bytes())
    return offset


def _superblock_edges(base: Path, p: CityParams) -> list[str]:
    """Inner streets (both directions) to remove, keeping every junction on at least two streets."""
    import xml.etree.ElementTree as ET

    rng = sub_rng(p.seed, 1)
    streets: dict[tuple[str, str], list[str]] = {}
    degree: dict[str, int] = {}
    for e in ET.parse(base).getroot().iter("edge"):
        if e.get("function"):
            continue
        a, b = e.get("from", ""), e.get("to", "")
        streets.setdefault((min(a, b), max(a, b)), []).append(e.get("id", ""))
    for a, b in streets:
        degree[a] = degree.get(a, 0) + 1
        degree[b] = degree.get(b, 0) + 1
    keys = sorted(k for k in streets if degree[k[0]] >= 4 and degree[k[1]] >= 4)
    drop: list[str] = []
    for i in rng.permutation(len(keys))[: int(round(p.remove_frac * len(keys)))]:
        a, b = keys[int(i)]
        if degree[a] > 3 and degree[b] > 3:
            degree[a] -= 1
            degree[b] -= 1
            drop += streets[keys[int(i)]]
    return sorted(drop)


# ---- buildings ----------------------------------------------------------------------------------

def _breaks(rng: np.random.Generator, lo: float, hi: float, length: float) -> np.ndarray:
    """Lot boundaries along an axis: random widths in [lo, hi] from a random phase."""
    b = [-rng.uniform(0, hi)]
    while b[-1] < length:
        b.append(b[-1] + rng.uniform(lo, hi))
    return np.array(b)


def buildings(p: CityParams, grid: Grid, street: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(height (ny, nx) float32, building label (ny, nx) int) for lots off the streets."""
    rng = sub_rng(p.seed, 2)
    xb = _breaks(rng, p.lot_m[0], p.lot_m[1], p.size_m)
    yb = _breaks(rng, p.lot_m[0], p.lot_m[1], p.size_m)
    xc, yc = grid.centres()
    ix = np.searchsorted(xb, xc, side="right") - 1
    iy = np.searchsorted(yb, yc, side="right") - 1
    half = p.alley_m / 2
    inner_x = (xc - xb[ix] >= half) & (xb[ix + 1] - xc >= half)
    inner_y = (yc - yb[iy] >= half) & (yb[iy + 1] - yc >= half)
    n_lx = len(xb) - 1
    lot = iy[:, None] * n_lx + ix[None, :]
    n_lots = (len(yb) - 1) * n_lx
    built = rng.random(n_lots) < p.density
    height = p.heights.draw(rng, n_lots)
    foot = inner_y[:, None] & inner_x[None, :] & ~street & built[lot]
    # drop slivers left where streets cut a lot
    area = np.bincount(lot[foot], minlength=n_lots) * grid.res**2
    foot &= area[lot] >= 60.0
    label = np.where(foot, lot + 1, 0)
    return np.where(foot, height[lot], 0.0).astype(np.float32), label


# ---- the whole scenario -------------------------------------------------------------------------

def build_city(out_dir: str | Path, params: CityParams | None = None, *, name: str | None = None,
               cells_csv: str | Path | None = None, description: str | None = None) -> BuildReport:
    """Write a procedural city scenario into ``out_dir``; sites go to ``cells_csv`` (default
    ``out_dir/cells.csv``). Returns what was written."""
    p = params or CityParams()
    p.check()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    net_path = out / "city.net.xml.gz"
    with tempfile.TemporaryDirectory(prefix="cosim-city-") as tmp:
        offset = _netgenerate(p, net_path, Path(tmp))
    ped = pedestrian_network(net_path, geometry=True)
    if ped.unreachable_edges:
        raise DataError(f"{len(ped.unreachable_edges)} sidewalk edges unreachable on foot", file=net_path)
    ox, oy = ped.location.net_offset if ped.location else (0.0, 0.0)

    def to_local(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return x - ox + offset[0], y - oy + offset[1]

    bounds = (0.0, 0.0, p.size_m, p.size_m)
    grid = Grid.over(bounds, p.res_m)
    assert ped.geometry is not None
    height, label = buildings(p, grid, street_mask(ped.geometry, to_local, grid, p.setback_m))
    dsm_path = out / "dsm.tif"
    dtype = np.uint8 if height.max() < 256 else np.uint16
    write_geotiff(dsm_path, np.ascontiguousarray(height[::-1]).astype(dtype), 0.0, p.size_m, p.res_m, p.res_m)
    built = label > 0
    facts = {
        "streets": f"{p.layout}, {len(ped.edges)} walkable edges, {ped.n_crossings} crossings, "
                   f"{ped.walkable_length_m / 1000:.1f} km of sidewalk",
        "buildings": (f"{len(np.unique(label[built]))} on {100 * built.mean():.1f}% of the area, height "
                      f"{height[built].min():.0f}..{height[built].max():.0f} m (median {np.median(height[built]):.0f})"
                      if built.any() else "none"),
    }
    return finish_scenario(
        out, p, name=name or out.name, description=description or f"procedural city ({p.layout}), seed {p.seed}",
        header=f"Generated by cosim.scenarios.city.build_city from seed {p.seed} ({p.layout} layout).\n"
               "Edit the builder parameters and rebuild rather than this file.",
        frame=GeoFrame(*p.origin), bounds=bounds, net_path=net_path, offset_m=offset, ped=ped, to_local=to_local,
        obj_h=height, ground=None, label=label,
        dsm_table={"file": dsm_path.name, "kind": "surface", "crs": "local", "resolution_m": p.res_m},
        cells_in=None, cells_out=Path(cells_csv) if cells_csv is not None else out / "cells.csv",
        files=[net_path, dsm_path], facts=facts)
