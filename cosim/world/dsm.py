"""Digital surface model on the scenario's local grid, resampled from raster files.

A :class:`DSM` holds two co-registered float32 grids in the local frame: ``surface_m`` (the top of
buildings, trees and terrain) and ``ground_m`` (bare terrain). Row ``iy`` covers
``y in [y0_m + iy*res_m, y0_m + (iy+1)*res_m)`` and column ``ix`` covers
``x in [x0_m + ix*res_m, ...)``: rows grow northwards (south-up), so a point's cell is
``(floor((y - y0)/res), floor((x - x0)/res))`` with no flip. The file readers
(:mod:`cosim.world.rasters`) return a north-up :class:`~cosim.world.rasters.Raster` in the file's own
CRS; :func:`load_dsm` resamples rasters into a :class:`DSM`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np

from cosim.errors import DataError
from cosim.world.rasters import Raster, read_raster

#: cells whose surface is at least this much above ground count as buildings in summaries
BUILDING_MIN_M = 2.5


@dataclass(frozen=True)
class DSM:
    """Surface and ground heights (m, local vertical datum) on a regular local grid (south-up)."""

    surface_m: np.ndarray  # (ny, nx) float32, no NaN
    ground_m: np.ndarray  # (ny, nx) float32, no NaN, <= surface_m
    x0_m: float
    y0_m: float
    res_m: float

    def __post_init__(self) -> None:
        if self.surface_m.shape != self.ground_m.shape or self.surface_m.ndim != 2:
            raise ValueError("surface_m and ground_m must be 2-D arrays of one shape")
        if not self.res_m > 0:
            raise ValueError("res_m must be > 0")

    @property
    def shape(self) -> tuple[int, int]:
        return self.surface_m.shape  # type: ignore[return-value]

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) of the grid in local metres."""
        ny, nx = self.shape
        return (self.x0_m, self.y0_m, self.x0_m + nx * self.res_m, self.y0_m + ny * self.res_m)

    @property
    def object_height_m(self) -> np.ndarray:
        """Height of buildings/objects above the ground, (ny, nx)."""
        return self.surface_m - self.ground_m

    @property
    def building_mask(self) -> np.ndarray:
        return self.object_height_m >= BUILDING_MIN_M

    def cell_index(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(iy, ix, inside) for points; indices are clipped to the grid, ``inside`` says which were in."""
        ny, nx = self.shape
        fx = np.floor((np.asarray(x, float) - self.x0_m) / self.res_m)
        fy = np.floor((np.asarray(y, float) - self.y0_m) / self.res_m)
        inside = (fx >= 0) & (fx < nx) & (fy >= 0) & (fy < ny)
        # np.minimum/maximum = np.clip, with less overhead on the small arrays of a tick
        ix = np.minimum(np.maximum(fx, 0), nx - 1).astype(np.intp)
        iy = np.minimum(np.maximum(fy, 0), ny - 1).astype(np.intp)
        return iy, ix, inside

    def _at(self, grid: np.ndarray, x: np.ndarray, y: np.ndarray, outside: float | None) -> np.ndarray:
        """``grid`` at the points' cells (nearest cell); ``outside`` off the grid (None: the nearest edge cell)."""
        if outside is not None:
            iy, ix, inside = self.cell_index(x, y)
            return np.where(inside, grid[iy, ix], outside)
        x = np.asarray(x, float)
        y = np.asarray(y, float)
        if x.shape != y.shape:
            x, y = np.broadcast_arrays(x, y)
        out = np.empty(x.shape, grid.dtype)  # (the grid's dtype, as indexing it gives)
        if not _nearest_clipped(np.ascontiguousarray(grid), x.ravel(), y.ravel(), self.x0_m, self.y0_m,
                                self.res_m, out.reshape(-1)):
            raise ValueError("point coordinates must be finite")
        return out if out.ndim else out[()]

    def surface_at(self, x: np.ndarray, y: np.ndarray, outside: float | None = np.nan) -> np.ndarray:
        """Surface height at points (nearest cell, vectorised); ``outside`` off the grid (None: the nearest
        edge cell's value)."""
        return self._at(self.surface_m, x, y, outside)

    def ground_at(self, x: np.ndarray, y: np.ndarray, outside: float | None = np.nan) -> np.ndarray:
        """Terrain height at points (nearest cell, vectorised); ``outside`` off the grid (None: the nearest
        edge cell's value)."""
        return self._at(self.ground_m, x, y, outside)

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """1-D x (nx,) and y (ny,) coordinates of cell centres."""
        ny, nx = self.shape
        return (self.x0_m + (np.arange(nx) + 0.5) * self.res_m, self.y0_m + (np.arange(ny) + 0.5) * self.res_m)

    def save_npy(self, path: str | Path) -> None:
        """Write ``surface_m`` north-up as ``.npy`` + ``.json`` sidecar (:func:`cosim.world.rasters.read_npy`)."""
        path = Path(path)
        np.save(path, np.ascontiguousarray(self.surface_m[::-1]).astype(np.float32))
        ny, _ = self.shape
        sidecar = {"x_ul": self.x0_m, "y_ul": self.y0_m + ny * self.res_m, "dx": self.res_m,
                   "dy": self.res_m, "crs": "local", "nodata": None}
        path.with_suffix(".json").write_text(json.dumps(sidecar, indent=1) + "\n")


# --- resampling onto the scenario grid ----------------------------------------------------------

#: the scenario area may stick out of the raster by at most this fraction of its cells
MAX_UNCOVERED_FRACTION = 0.01


def _raster_coords(raster: Raster, crs: str, frame, x: np.ndarray, y: np.ndarray):
    if crs == "local":
        return x, y
    try:
        return frame.to_crs(crs, x, y)
    except ValueError as exc:
        raise DataError(str(exc), file=raster.source, field="crs") from None


def _covered(raster: Raster, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    rows, cols = raster.shape
    c = (x - raster.x_ul) / raster.dx
    r = (raster.y_ul - y) / raster.dy
    return (c >= 0) & (c < cols) & (r >= 0) & (r < rows)


def load_dsm(file: str | Path, frame, bounds_m: tuple[float, float, float, float], resolution_m: float,
             kind: str = "surface", dem: str | Path | None = None, crs: str | None = None,
             nodata_fill_m: float = 0.0) -> DSM:
    """Read a DSM (and optionally a DEM) and resample it onto the scenario's local grid.

    ``bounds_m`` = (x_min, y_min, x_max, y_max) of the scenario area (the crop). ``kind`` is
    ``"surface"`` (absolute heights) or ``"normalised"`` (heights above ground; absolute = DEM +
    nDSM, the DEM resampled bilinearly from its own grid). ``crs`` is used where a file carries no
    CRS (``"local"`` = already in the scenario frame). Nodata cells get ground + ``nodata_fill_m``.
    Without a DEM the ground is flat at the 1st percentile of the surface (a ``surface`` DSM) or 0.
    Heights are shifted by the frame's ``alt0_m`` so that z = 0 is the origin's height.
    """
    if kind not in ("surface", "normalised"):
        raise ValueError(f"kind must be 'surface' or 'normalised', got {kind!r}")
    x_min, y_min, x_max, y_max = bounds_m
    nx = max(1, int(math.ceil((x_max - x_min) / resolution_m - 1e-9)))
    ny = max(1, int(math.ceil((y_max - y_min) / resolution_m - 1e-9)))
    xc = x_min + (np.arange(nx) + 0.5) * resolution_m
    yc = y_min + (np.arange(ny) + 0.5) * resolution_m
    gx, gy = np.meshgrid(xc, yc)  # (ny, nx), row 0 = south

    def sample(path: str | Path, method: str, what: str) -> np.ndarray:
        raster = read_raster(path)
        use = raster.crs or crs
        if use is None:
            raise DataError("the raster carries no CRS: set dsm.crs in the scenario (\"local\" or e.g. "
                            "\"EPSG:25830\")", file=path, field="crs")
        rx, ry = _raster_coords(raster, use, frame, gx.ravel(), gy.ravel())
        frac_out = 1.0 - float(_covered(raster, rx, ry).mean())
        if frac_out > MAX_UNCOVERED_FRACTION:
            raise DataError(f"{what} covers only {100 * (1 - frac_out):.1f}% of the scenario area "
                            f"{bounds_m} (check origin, area and crs)", file=path)
        return raster.sample(rx, ry, method).reshape(ny, nx)

    top = sample(file, "nearest", "the DSM")
    if dem is not None:
        ground = sample(dem, "bilinear", "the DEM")
        if np.all(np.isnan(ground)):
            raise DataError("the DEM has no data in the scenario area", file=dem)
        ground = np.where(np.isnan(ground), np.nanmedian(ground), ground)
    else:
        ground = None
    if np.all(np.isnan(top)):
        raise DataError("the DSM has no data in the scenario area", file=file)
    if kind == "normalised":
        base = ground if ground is not None else np.zeros_like(top)
        surface = base + np.where(np.isnan(top), nodata_fill_m, np.maximum(top, 0.0))
        ground = base
    else:
        if ground is None:  # flat ground at the 1st percentile, never above the surface
            ground = np.fmin(np.full_like(top, np.nanpercentile(top, 1.0)), top)
        surface = np.where(np.isnan(top), ground + nodata_fill_m, np.maximum(top, ground))
    alt0 = float(getattr(frame, "alt0_m", 0.0))
    return DSM((surface - alt0).astype(np.float32), (ground - alt0).astype(np.float32),
               float(x_min), float(y_min), float(resolution_m))


@numba.njit(cache=True)
def _nearest_clipped(grid: np.ndarray, x: np.ndarray, y: np.ndarray, x0: float, y0: float, res: float,
                     out: np.ndarray) -> bool:
    """``out[i] = grid[clip(floor((y - y0) / res)), clip(floor((x - x0) / res))]`` (the nearest cell, clipped to
    the grid); False, with ``out`` unfinished, if a coordinate is not finite. Compiled: it runs every tick on the
    few points of the UAVs and PDs, where numpy's per-call overhead is most of the cost."""
    ny, nx = grid.shape
    for i in range(x.shape[0]):
        fx = np.floor((x[i] - x0) / res)
        fy = np.floor((y[i] - y0) / res)
        if not (math.isfinite(fx) and math.isfinite(fy)):
            return False
        out[i] = grid[int(min(max(fy, 0.0), ny - 1)), int(min(max(fx, 0.0), nx - 1))]
    return True
