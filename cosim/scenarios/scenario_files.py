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
from cosim.scenarios.raster import Grid, draw_polyline, fill_polygon_mask
from cosim.traffic.netfile import LaneGeom, PedestrianNetwork, strip_xml_header
from cosim.traffic.sumo_tools import run_tool, tool
from cosim.world.cellsites import write_opencellid
from cosim.world.geo import GeoFrame

ToLocal = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]

#: the OpenCellID test network used for generated sites (MCC 901 = international, MNC 70)
TEST_MCC, TEST_MNC = 901, 70


@dataclass(frozen=True)
class ScenarioParams:
    """What every builder draws besides the city itself: sites, devices, demand, UAV tasks, episode."""

    seed: int = 0
    res_m: float = 1.0  # DSM pitch
    setback_m: float = 2.0  # clearance between the sidewalk edge and a building (procedural)
    sites: int = 6  # generated rooftop sites (when no OpenCellID file is given)
    site_layout: str = "hex"  # hex | random
    site_min_height_m: float = 12.0
    gd_count: int = 30
    pd_min: int = 0
    pd_max: int = 50
    trips: int = 200  # randomTrips walks in the trip pool
    uavs: int = 4
    uav_min_trip_m: float = 400.0
    uav_z_m: tuple[float, float] = (35.0, 60.0)
    tick_s: float = 1.0
    t_end_s: float = 300.0

    def check(self) -> None:
        if not 0 <= self.pd_min <= self.pd_max:
            raise ValueError(f"need 0 <= pd_min <= pd_max, got {self.pd_min}, {self.pd_max}")
        if self.site_layout not in ("hex", "random"):
            raise ValueError(f"site_layout must be hex or random, got {self.site_layout!r}")


def sub_rng(seed: int, k: int) -> np.random.Generator:
    """An independent generator for part ``k`` of a build (parts do not shift each other's draws)."""
    return np.random.default_rng([int(seed), 0xC17, k])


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


def rel_posix(target: Path, start: Path) -> str:
    """``target`` relative to the folder ``start``, with forward slashes (for scenario.toml)."""
    return Path(os.path.relpath(Path(target).resolve(), Path(start).resolve())).as_posix()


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


def draw_uav_tasks(open_mask: np.ndarray, grid: Grid, rng: np.random.Generator, n: int, min_trip_m: float,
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


def restrict_pool(routes: Path, ped: PedestrianNetwork, allowed: np.ndarray) -> int:
    """Drop walks whose ends are not both ``allowed`` (a mask over ``ped.edges``); return the walks kept."""
    import xml.etree.ElementTree as ET

    main = {e for e, k in zip(ped.edges, allowed, strict=True) if k}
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


# ---- OpenCellID subsets -------------------------------------------------------------------------

def subset_cells(src: Path, dst: Path, frame: GeoFrame, bounds: tuple[float, float, float, float],
                 margin_m: float = 0.0) -> int:
    """Copy the rows of an OpenCellID CSV (plain/gzip, header or not) whose cell lies in ``bounds``
    (grown by ``margin_m``) verbatim into ``dst`` (modern header); return the number of cells."""
    import csv
    import gzip

    from cosim.world.cellsites import OPENCELLID_COLUMNS, read_opencellid

    read_opencellid(src)  # validates the file: a clear error for a broken or empty one
    with open(src, "rb") as fh:
        gz = fh.read(2) == b"\x1f\x8b"
    x0, y0, x1, y1 = bounds
    kept: list[list[str]] = []
    opener = gzip.open if gz else open
    with opener(src, "rt", encoding="utf-8", errors="replace", newline="") as fh:
        reader = csv.reader(fh)
        first = next(reader, None) or []
        if first and first[0].strip().lower() == "radio":
            names = [c.strip() for c in first]
            rows: Any = reader
        else:
            names = list(OPENCELLID_COLUMNS)
            rows = [first, *reader]
        i_lon, i_lat = names.index("lon"), names.index("lat")
        cand = []
        for row in rows:
            try:
                cand.append((row, float(row[i_lon]), float(row[i_lat])))
            except (ValueError, IndexError):
                continue
    if cand:
        lon = np.array([c[1] for c in cand])
        lat = np.array([c[2] for c in cand])
        x, y = frame.to_local(lon, lat)
        inside = (x >= x0 - margin_m) & (x <= x1 + margin_m) & (y >= y0 - margin_m) & (y <= y1 + margin_m)
        kept = [cand[i][0] for i in np.flatnonzero(inside)]
    if not kept:
        raise DataError(f"no cell lies within the scenario area {bounds} (+{margin_m:g} m); omit the cells "
                        "file to generate rooftop sites", file=src)
    dst.parent.mkdir(parents=True, exist_ok=True)
    with open(dst, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(names)
        w.writerows(kept)
    return len(kept)


# ---- finishing a scenario -----------------------------------------------------------------------

def dilate(mask: np.ndarray, k: int) -> np.ndarray:
    """Box dilation of a boolean raster by ``k`` cells (no wrap-around)."""
    out = mask.copy()
    for axis in (0, 1):
        src = out.copy()
        for d in range(1, k + 1):
            if axis == 0:
                out[d:] |= src[:-d]
                out[:-d] |= src[d:]
            else:
                out[:, d:] |= src[:, :-d]
                out[:, :-d] |= src[:, d:]
    return out


def roof_points(obj_h: np.ndarray, grid: Grid, min_height_m: float, step_m: float = 10.0) -> np.ndarray:
    """Rooftop candidates from a height raster alone: roof-interior cells on a ``step_m`` sub-grid."""
    k = max(1, int(round(step_m / grid.res)))
    roof = obj_h >= min_height_m
    interior = ~dilate(~roof, 1)
    iy, ix = np.nonzero(interior[::k, ::k])
    iy, ix = iy * k, ix * k
    return np.column_stack([grid.x0 + (ix + 0.5) * grid.res, grid.y0 + (iy + 0.5) * grid.res, obj_h[iy, ix]])


def finish_scenario(out: Path, p: ScenarioParams, *, name: str, description: str, header: str,
                    frame: GeoFrame, bounds: tuple[float, float, float, float], net_path: Path,
                    offset_m: tuple[float, float], ped: PedestrianNetwork, to_local: ToLocal,
                    obj_h: np.ndarray, ground: np.ndarray | None, label: np.ndarray | None,
                    dsm_table: dict[str, Any], cells_in: Path | None, cells_out: Path,
                    cells_margin_m: float = 0.0, files: list[Path] | None = None,
                    facts: dict[str, Any] | None = None) -> BuildReport:
    """Sites, GDs, UAV tasks, the trip pool and ``scenario.toml`` for a network plus a height raster.

    ``obj_h``/``ground``: object height above ground and ground height on the scenario grid (ground
    None = flat 0); ``label``: building ids (> 0) for rooftop sites, or None to find roofs in ``obj_h``."""
    from cosim.world.dsm import BUILDING_MIN_M

    p.check()
    toml_path = out / "scenario.toml"
    grid = Grid.over(bounds, p.res_m)
    if obj_h.shape != grid.shape:
        raise ValueError(f"height raster {obj_h.shape} does not match the grid {grid.shape}")
    ground = np.zeros(grid.shape, np.float32) if ground is None else ground
    assert ped.geometry is not None
    street = street_mask(ped.geometry, to_local, grid, p.setback_m)
    building = obj_h >= BUILDING_MIN_M
    facts = dict(facts or {})

    bs: dict[str, Any] = {"file": rel_posix(cells_out, out)}
    if cells_in is not None:
        n = subset_cells(cells_in, cells_out, frame, bounds, cells_margin_m)
        facts["sites"] = f"{n} cells from {cells_in.name} within the area -> {cells_out.name}"
    else:
        if label is not None:
            cands = rooftop_candidates(obj_h, label, grid, p.site_min_height_m, min_cells=int(100 / p.res_m**2))
        else:
            cands = roof_points(obj_h, grid, p.site_min_height_m)
        if len(cands) == 0 and building.any():  # low-rise: any roof will do
            cands = roof_points(obj_h, grid, BUILDING_MIN_M)
        w, h = bounds[2] - bounds[0], bounds[3] - bounds[1]
        n_sites = max(1, min(p.sites, int(w * h / 150.0**2)))  # no denser than one site per 150 m x 150 m
        min_sep = 0.5 * math.sqrt(w * h / n_sites)
        rng = sub_rng(p.seed, 3)
        where = "rooftop"
        if len(cands) == 0:  # no buildings at all: masts on open ground
            iy, ix = np.nonzero(~street)
            cands = np.column_stack([grid.x0 + (ix + 0.5) * grid.res, grid.y0 + (iy + 0.5) * grid.res,
                                     np.ones(len(ix))])[:: max(1, len(ix) // 5000)]
            bs["mast_m"] = 25.0
            where = "25 m ground mast"
        sites = choose_sites(cands, n_sites, p.site_layout, bounds, rng, min_sep_m=min_sep)
        if len(sites) == 0:
            raise DataError("no place for a base station site in the area", file=toml_path)
        write_sites_csv(cells_out, sites[:, :2], frame)
        bs.update({"radio": ["LTE"], "mcc": [TEST_MCC], "mnc": [TEST_MNC]})
        facts["sites"] = f"{len(sites)} {where} sites ({p.site_layout}), {3 * len(sites)} LTE cells -> {cells_out.name}"

    open_ground = ~building & ~street
    gds = open_cells(open_ground, grid, sub_rng(p.seed, 4), p.gd_count, "ground devices", toml_path)
    write_gds_csv(out / "gds.csv", gds)
    clear = ~dilate(building, int(math.ceil(5.0 / p.res_m)))
    min_trip = min(p.uav_min_trip_m, 0.5 * math.hypot(bounds[2] - bounds[0], bounds[3] - bounds[1]))  # small areas
    start, dest = draw_uav_tasks(clear, grid, sub_rng(p.seed, 5), p.uavs, min_trip, p.uav_z_m, toml_path)
    for pts in (start, dest):  # heights above the local ground
        iy = np.clip(((pts[:, 1] - grid.y0) / grid.res).astype(int), 0, grid.ny - 1)
        ix = np.clip(((pts[:, 0] - grid.x0) / grid.res).astype(int), 0, grid.nx - 1)
        pts[:, 2] = np.round(pts[:, 2] + ground[iy, ix], 1)
    alt_max = max(120.0, float(np.ceil(max(start[:, 2].max(), dest[:, 2].max()) + 20)))

    routes = out / "pedestrians.rou.xml"
    diag = math.hypot(bounds[2] - bounds[0], bounds[3] - bounds[1])
    random_trips(net_path, routes, p.seed, p.trips, min_distance_m=min(150.0, 0.4 * diag))
    allowed = ped.walk_edges(ped.inside(to_local, bounds))
    n_walks = p.trips if allowed.all() else restrict_pool(routes, ped, allowed)
    if n_walks == 0:
        raise DataError("randomTrips made no walk inside the main walkable component", file=net_path)

    write_toml(toml_path, {"name": name, "description": description, "seed": p.seed}, {
        "origin": {"lat": frame.lat0, "lon": frame.lon0, "alt_m": frame.alt0_m},
        "area": {"x_min_m": bounds[0], "x_max_m": bounds[2], "y_min_m": bounds[1], "y_max_m": bounds[3]},
        "dsm": dsm_table,
        "base_stations": bs,
        "sumo": {"net": rel_posix(net_path, out),
                 "routes": [routes.name], "offset_m": [float(offset_m[0]), float(offset_m[1])],
                 "pd_min": p.pd_min, "pd_max": p.pd_max, "device_height_m": 1.5},
        "ground_devices": {"file": "gds.csv", "height_m": 1.0},
        "uavs": {"count": p.uavs, "start_m": start.tolist(), "destination_m": dest.tolist(),
                 "altitude_min_m": 30.0, "altitude_max_m": alt_max},
        "episode": {"tick_s": p.tick_s, "t_end_s": p.t_end_s, "d_end_m": 10.0},
    }, header=header)
    facts["devices"] = f"{p.gd_count} GDs; PDs held in [{p.pd_min}, {p.pd_max}] from {n_walks} randomTrips walks"
    done = [toml_path, *(files or []), routes, out / "gds.csv", cells_out]
    return BuildReport(toml_path, list(dict.fromkeys(done)), facts)
