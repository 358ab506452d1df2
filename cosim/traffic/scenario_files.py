"""Pieces every scenario builder shares: street mask, rooftop sites, GDs, UAV tasks, trip pool, TOML.

All draws take a ``numpy.random.Generator``; every file is written byte-deterministically (no
timestamps), so a builder run twice with one seed gives identical files.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cosim.errors import DataError
from cosim.traffic.netfile import LaneGeom, PedestrianNetwork, strip_xml_header
from cosim.traffic.raster import Grid, draw_polyline, fill_polygon_mask
from cosim.traffic.sumo_tools import run_tool, tool
from cosim.world.cellsites import write_opencellid
from cosim.world.geo import GeoFrame

ToLocal = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]

#: the OpenCellID test network used for generated sites (MCC 901 = international, MNC 70)
TEST_MCC, TEST_MNC = 901, 70


@dataclass
class BuildReport:
    """What a builder wrote, for the CLI summary and tests."""

    scenario: Path
    files: list[Path] = field(default_factory=list)
    facts: dict[str, Any] = field(default_factory=dict)

    def lines(self) -> list[str]:
        out = [f"scenario   {self.scenario}"]
        out += [f"{k:<10} {v}" for k, v in self.facts.items()]
        total = sum(f.stat().st_size for f in self.files if f.is_file())
        out.append(f"files      {len(self.files)} ({total / 1024:.0f} KiB): "
                   + ", ".join(os.path.relpath(f, self.scenario.parent) for f in self.files))
        return out


# ---- streets ------------------------------------------------------------------------------------

def street_mask(geom: LaneGeom, to_local: ToLocal, grid: Grid, setback_m: float) -> np.ndarray:
    """Cells within ``setback_m`` of any lane (road or sidewalk, by its width) or junction area."""
    mask = np.zeros(grid.shape, bool)
    for shape, width in zip(geom.shapes, geom.widths, strict=True):
        x, y = to_local(shape[:, 0], shape[:, 1])
        draw_polyline(mask, grid, np.column_stack([x, y]), 0.5 * width + setback_m)
    for shape in geom.junction_shapes:
        x, y = to_local(shape[:, 0], shape[:, 1])
        ring = np.column_stack([x, y])
        fill_polygon_mask(mask, grid, ring)
        if setback_m > 0:
            draw_polyline(mask, grid, np.vstack([ring, ring[:1]]), setback_m)
    return mask


# ---- rooftop base stations ----------------------------------------------------------------------

def rooftop_candidates(height: np.ndarray, labels: np.ndarray, grid: Grid, min_height_m: float,
                       min_cells: int) -> np.ndarray:
    """(n, 3) x, y, height of one rooftop point per building (label > 0) of at least the given size.

    The point is the building cell nearest the building's centroid (so it is on the roof)."""
    ys, xs = np.nonzero(labels > 0)
    lab = labels[ys, xs]
    if lab.size == 0:
        return np.zeros((0, 3))
    n = int(lab.max()) + 1
    cnt = np.bincount(lab, minlength=n)
    cx = np.bincount(lab, weights=xs, minlength=n) / np.maximum(cnt, 1)
    cy = np.bincount(lab, weights=ys, minlength=n) / np.maximum(cnt, 1)
    d2 = (xs - cx[lab]) ** 2 + (ys - cy[lab]) ** 2
    order = np.lexsort((d2, lab))  # per label, nearest cell first
    first = order[np.r_[True, lab[order][1:] != lab[order][:-1]]]
    px, py, pl = xs[first], ys[first], lab[first]
    h = height[py, px]
    keep = (cnt[pl] >= min_cells) & (h >= min_height_m)
    xc = grid.x0 + (px[keep] + 0.5) * grid.res
    yc = grid.y0 + (py[keep] + 0.5) * grid.res
    return np.column_stack([xc, yc, h[keep]])


def choose_sites(cands: np.ndarray, n_sites: int, layout: str, bounds: tuple[float, float, float, float],
                 rng: np.random.Generator, min_sep_m: float) -> np.ndarray:
    """Pick up to ``n_sites`` rooftop points: ``"hex"`` snaps a hexagonal lattice (random phase) sized
    for ``n_sites`` to the nearest roofs; ``"random"`` draws roofs (taller ones likelier). At least
    ``min_sep_m`` apart."""
    if len(cands) == 0 or n_sites <= 0:
        return np.zeros((0, 3))
    x0, y0, x1, y1 = bounds
    chosen: list[int] = []

    def ok(i: int) -> bool:
        return all(math.hypot(*(cands[i, :2] - cands[j, :2])) >= min_sep_m for j in chosen)

    if layout == "hex":
        area = (x1 - x0) * (y1 - y0)
        isd = math.sqrt(2 * area / (math.sqrt(3) * n_sites))
        ph = rng.uniform(0, 1, 2)
        pts = []
        row = 0
        yy = y0 + ph[1] * isd * math.sqrt(3) / 2
        while yy < y1:
            xx = x0 + (ph[0] + 0.5 * (row % 2)) % 1.0 * isd
            while xx < x1:
                pts.append((xx, yy))
                xx += isd
            yy += isd * math.sqrt(3) / 2
            row += 1
        pts_a = np.array(pts).reshape(-1, 2)
        centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
        pts_a = pts_a[np.argsort(np.hypot(*(pts_a - centre).T), kind="stable")]
        for p in pts_a:
            d = np.hypot(cands[:, 0] - p[0], cands[:, 1] - p[1])
            for i in np.argsort(d, kind="stable")[:8]:
                if d[i] <= 0.5 * isd and ok(int(i)):
                    chosen.append(int(i))
                    break
            if len(chosen) >= n_sites:
                break
    elif layout == "random":
        w = cands[:, 2] / cands[:, 2].sum()
        for i in rng.choice(len(cands), size=len(cands), replace=False, p=w):
            if ok(int(i)):
                chosen.append(int(i))
            if len(chosen) >= n_sites:
                break
    else:
        raise ValueError(f"unknown site layout {layout!r} (hex, random)")
    return cands[chosen]


def write_sites_csv(path: Path, sites_xy: np.ndarray, frame: GeoFrame, enb0: int = 1000) -> None:
    """Three LTE cells (sectors 0-2, cell = eNB * 256 + sector) per site, OpenCellID modern CSV."""
    lon, lat = frame.to_wgs84(sites_xy[:, 0], sites_xy[:, 1])
    enb = enb0 + np.arange(len(sites_xy))
    path.parent.mkdir(parents=True, exist_ok=True)
    write_opencellid(path, np.repeat(lon, 3), np.repeat(lat, 3), radio="LTE", mcc=TEST_MCC, net=TEST_MNC,
                     area=1, cell=(np.repeat(enb, 3) * 256 + np.tile(np.arange(3), len(enb))), created=0)


# ---- devices and UAV tasks ----------------------------------------------------------------------

def open_cells(open_mask: np.ndarray, grid: Grid, rng: np.random.Generator, n: int,
               what: str, file: Path) -> np.ndarray:
    """(n, 2) random points (cell centre + jitter, 0.1 m) on distinct cells of ``open_mask``."""
    cells = np.flatnonzero(open_mask.ravel())
    if len(cells) < n:
        raise DataError(f"only {len(cells)} open-ground cells for {n} {what}", file=file)
    pick = rng.choice(cells, size=n, replace=False)
    iy, ix = np.divmod(pick, grid.nx)
    x = grid.x0 + (ix + rng.uniform(0.1, 0.9, n)) * grid.res
    y = grid.y0 + (iy + rng.uniform(0.1, 0.9, n)) * grid.res
    return np.round(np.column_stack([x, y]), 1)


def write_gds_csv(path: Path, xy: np.ndarray) -> None:
    lines = ["x_m,y_m"] + [f"{x:.1f},{y:.1f}" for x, y in xy]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def uav_tasks(open_mask: np.ndarray, grid: Grid, rng: np.random.Generator, n: int, min_trip_m: float,
              z_range: tuple[float, float], file: Path) -> tuple[np.ndarray, np.ndarray]:
    """``n`` start/destination pairs (n, 3) on open ground at least ``min_trip_m`` apart."""
    cells = np.flatnonzero(open_mask.ravel())
    if len(cells) < 2:
        raise DataError("no open ground for UAV start and destination points", file=file)
    iy, ix = np.divmod(cells, grid.nx)
    xy = np.column_stack([grid.x0 + (ix + 0.5) * grid.res, grid.y0 + (iy + 0.5) * grid.res])
    start = np.zeros((n, 3))
    dest = np.zeros((n, 3))
    for i in range(n):
        for _ in range(2000):
            a, b = rng.integers(len(xy), size=2)
            if math.hypot(*(xy[a] - xy[b])) >= min_trip_m:
                break
        else:
            raise DataError(f"cannot find UAV trips of at least {min_trip_m:g} m on open ground", file=file)
        start[i] = (*xy[a], rng.uniform(*z_range))
        dest[i] = (*xy[b], rng.uniform(*z_range))
    return np.round(start, 1), np.round(dest, 1)


# ---- pedestrian trip pool -----------------------------------------------------------------------

def random_trips(net: Path, out: Path, seed: int, n_trips: int, *, min_distance_m: float = 150.0,
                 max_distance_m: float = 2000.0) -> None:
    """Pedestrian walks by SUMO's ``randomTrips.py --pedestrians`` (one per second, ``n_trips``), header-free."""
    with tempfile.TemporaryDirectory(prefix="cosim-trips-") as tmp:
        tmp_out = Path(tmp) / "pedestrians.rou.xml"
        run_tool([tool("randomTrips.py"), "-n", net.resolve(), "--pedestrians", "-b", "0", "-e", n_trips, "-p", "1",
                  "--seed", seed, "--min-distance", min_distance_m, "--max-distance", max_distance_m,
                  "-o", tmp_out], what="randomTrips.py --pedestrians", file=net, cwd=tmp)
        if not tmp_out.is_file() or b"<person" not in tmp_out.read_bytes():
            raise DataError("randomTrips.py made no pedestrian trips (no walkable edges far enough apart?)",
                            file=net)
        strip_xml_header(tmp_out)
        shutil.copyfile(tmp_out, out)


def restrict_pool(routes: Path, ped: PedestrianNetwork) -> int:
    """Drop walks whose ends are not in the main walkable component; return the walks kept."""
    import xml.etree.ElementTree as ET

    main = set(ped.main_edges)
    tree = ET.parse(routes)
    root = tree.getroot()
    kept = 0
    for person in list(root.findall("person")):
        walk = person.find("walk")
        if walk is None or walk.get("from") not in main or walk.get("to") not in main:
            root.remove(person)
        else:
            kept += 1
    ET.indent(tree, "    ")
    tree.write(routes, encoding="UTF-8", xml_declaration=True)
    return kept


# ---- scenario.toml ------------------------------------------------------------------------------

def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        r = repr(round(v, 6))
        return r if ("." in r or "e" in r or "inf" in r or "nan" in r) else r + ".0"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, np.generic):
        return _toml_value(v.item())
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def write_toml(path: Path, top: dict[str, Any], tables: dict[str, dict[str, Any]], header: str = "") -> None:
    """A flat TOML file: top-level keys, then ``[table]`` sections in the given order."""
    lines = [f"# {ln}" if ln else "#" for ln in header.splitlines()]
    lines += [f"{k} = {_toml_value(v)}" for k, v in top.items()]
    for name, tab in tables.items():
        lines += ["", f"[{name}]"] + [f"{k} = {_toml_value(v)}" for k, v in tab.items()]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
