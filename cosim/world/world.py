"""The static world of a scenario: frame, DSM and BS sites, plus the seeded placement of GDs and UAV tasks."""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cosim.config import Scenario
from cosim.errors import DataError, ScenarioError
from cosim.world.cellsites import CellSites, read_opencellid, sites_from_cells
from cosim.world.dsm import DSM, load_dsm
from cosim.world.geo import GeoFrame


@dataclass(frozen=True)
class World:
    """What does not move during a run: the local frame, the DSM on the scenario grid, the BS sites."""

    scenario: Scenario
    frame: GeoFrame
    dsm: DSM
    sites: CellSites


def load_world(scenario: Scenario) -> World:
    """Read the DSM and the OpenCellID file named by ``scenario`` into the local frame."""
    frame = GeoFrame(scenario.origin.lat, scenario.origin.lon, scenario.origin.alt_m)
    s = scenario.dsm
    dsm = load_dsm(s.file, frame, scenario.area.bounds, s.resolution_m, kind=s.kind, dem=s.dem, crs=s.crs,
                   nodata_fill_m=s.nodata_fill_m)
    b = scenario.base_stations
    cells = read_opencellid(b.file)
    sites = sites_from_cells(cells, frame, scenario.area.bounds, dsm=dsm, radio=b.radio, mcc=b.mcc, mnc=b.mnc,
                             site_merge_m=b.site_merge_m, mast_m=b.mast_m,
                             sector_azimuths_deg=b.sector_azimuths_deg, downtilt_deg=b.downtilt_deg,
                             max_sites=b.max_sites)
    return World(scenario, frame, dsm, sites)


def open_ground_cells(dsm: DSM) -> np.ndarray:
    """Flat indices of DSM cells without a building (candidate GD and take-off spots)."""
    return np.flatnonzero(~dsm.building_mask.ravel())


def place_ground_devices(world: World, rng: np.random.Generator) -> np.ndarray:
    """GD positions (n_gd, 3): from the scenario's file, or ``count`` random open-ground cells.

    z = ground height + ``height_m`` (a file's z column, when given, is used as is)."""
    spec = world.scenario.ground_devices
    dsm = world.dsm
    if spec.file is not None:
        return read_ground_devices(spec.file, dsm, spec.height_m, world.scenario.area.bounds)
    if spec.count == 0:
        return np.zeros((0, 3))
    cells = open_ground_cells(dsm)
    if len(cells) < spec.count:
        raise ScenarioError(f"only {len(cells)} open-ground cells for {spec.count} ground devices",
                            file=world.scenario.path, field="ground_devices.count")
    pick = rng.choice(cells, size=spec.count, replace=False)
    ny, nx = dsm.shape
    iy, ix = np.divmod(pick, nx)
    x = dsm.x0_m + (ix + rng.random(spec.count)) * dsm.res_m
    y = dsm.y0_m + (iy + rng.random(spec.count)) * dsm.res_m
    return np.column_stack([x, y, dsm.ground_m[iy, ix] + spec.height_m])


def read_ground_devices(path: Path, dsm: DSM, height_m: float, bounds: tuple[float, float, float, float]) -> np.ndarray:
    """A CSV with header ``x_m,y_m[,z_m]`` (local metres) -> (n, 3)."""
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise DataError(f"cannot read ground devices: {exc.strerror}", file=path) from None
    if not rows or [c.strip() for c in rows[0][:2]] != ["x_m", "y_m"]:
        raise DataError("expected a header row x_m,y_m[,z_m]", file=path, field="header")
    has_z = len(rows[0]) > 2 and rows[0][2].strip() == "z_m"
    pts = []
    for line, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        try:
            vals = [float(v) for v in row[: 3 if has_z else 2]]
        except ValueError:
            raise DataError(f"line {line}: expected numbers, got {row}", file=path) from None
        if len(vals) != (3 if has_z else 2) or not np.all(np.isfinite(vals)):
            raise DataError(f"line {line}: expected {3 if has_z else 2} finite numbers", file=path)
        x, y = vals[0], vals[1]
        if not (bounds[0] <= x <= bounds[2] and bounds[1] <= y <= bounds[3]):
            raise DataError(f"line {line}: ({x:g}, {y:g}) lies outside the scenario area", file=path)
        z = vals[2] if has_z else float(dsm.ground_at(x, y)) + height_m
        pts.append((x, y, z))
    return np.array(pts, dtype=np.float64).reshape(-1, 3)


def uav_tasks(world: World, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """UAV start and destination positions, (n_uav, 3) each: from the scenario, or drawn (rule "random").

    The random rule draws open-ground cells at least ``min_trip_m`` apart, at the lower altitude bound
    above the local surface (start) and mid-range (destination)."""
    spec = world.scenario.uavs
    if spec.rule is None:
        start = np.array(spec.start_m, dtype=np.float64)
        dest = np.array(spec.destination_m, dtype=np.float64)
        return start, dest
    dsm = world.dsm
    cells = open_ground_cells(dsm)
    ny, nx = dsm.shape
    start = np.zeros((spec.count, 3))
    dest = np.zeros((spec.count, 3))
    for i in range(spec.count):
        for _ in range(1000):
            a, b = rng.choice(cells, size=2, replace=False)
            ay, ax = divmod(int(a), nx)
            by, bx = divmod(int(b), nx)
            pa = np.array([dsm.x0_m + (ax + 0.5) * dsm.res_m, dsm.y0_m + (ay + 0.5) * dsm.res_m])
            pb = np.array([dsm.x0_m + (bx + 0.5) * dsm.res_m, dsm.y0_m + (by + 0.5) * dsm.res_m])
            if np.hypot(*(pa - pb)) >= spec.min_trip_m:
                break
        else:
            raise ScenarioError(f"cannot draw a trip of at least {spec.min_trip_m:g} m in the area",
                                file=world.scenario.path, field="uavs.min_trip_m")
        za = max(spec.altitude_min_m, float(dsm.ground_m[ay, ax]) + spec.altitude_min_m)
        zb = 0.5 * (spec.altitude_min_m + spec.altitude_max_m)
        start[i] = (*pa, min(za, spec.altitude_max_m))
        dest[i] = (*pb, zb)
    return start, dest
