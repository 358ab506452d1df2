"""Digital surface model on the scenario's local grid, and rasterio-free readers for DSM files.

A :class:`DSM` holds two co-registered float32 grids in the local frame: ``surface_m`` (the top of
buildings, trees and terrain) and ``ground_m`` (bare terrain). Row ``iy`` covers
``y in [y0_m + iy*res_m, y0_m + (iy+1)*res_m)`` and column ``ix`` covers
``x in [x0_m + ix*res_m, ...)``: rows grow northwards (south-up), so a point's cell is
``(floor((y - y0)/res), floor((x - x0)/res))`` with no flip. Readers return a north-up
:class:`Raster` in the file's own CRS; :func:`load_dsm` resamples rasters into a :class:`DSM`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cosim.errors import DataError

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
        ix = np.clip(fx, 0, nx - 1).astype(np.intp)
        iy = np.clip(fy, 0, ny - 1).astype(np.intp)
        return iy, ix, inside

    def surface_at(self, x: np.ndarray, y: np.ndarray, outside: float = np.nan) -> np.ndarray:
        """Surface height at points (nearest cell, vectorised); ``outside`` off the grid."""
        iy, ix, inside = self.cell_index(x, y)
        return np.where(inside, self.surface_m[iy, ix], outside)

    def ground_at(self, x: np.ndarray, y: np.ndarray, outside: float = np.nan) -> np.ndarray:
        """Terrain height at points (nearest cell, vectorised); ``outside`` off the grid."""
        iy, ix, inside = self.cell_index(x, y)
        return np.where(inside, self.ground_m[iy, ix], outside)

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """1-D x (nx,) and y (ny,) coordinates of cell centres."""
        ny, nx = self.shape
        return (self.x0_m + (np.arange(nx) + 0.5) * self.res_m, self.y0_m + (np.arange(ny) + 0.5) * self.res_m)

    def save_npy(self, path: str | Path) -> None:
        """Write ``surface_m`` as a north-up ``.npy`` with a ``.json`` sidecar (see :func:`read_npy`)."""
        path = Path(path)
        np.save(path, np.ascontiguousarray(self.surface_m[::-1]).astype(np.float32))
        ny, _ = self.shape
        sidecar = {"x_ul": self.x0_m, "y_ul": self.y0_m + ny * self.res_m, "dx": self.res_m,
                   "dy": self.res_m, "crs": "local", "nodata": None}
        path.with_suffix(".json").write_text(json.dumps(sidecar, indent=1) + "\n")


@dataclass(frozen=True)
class Raster:
    """A single-band raster as stored: north-up, in the file's CRS, NaN where nodata.

    Pixel (row r, col c) covers x in [x_ul + c*dx, x_ul + (c+1)*dx) and y in
    (y_ul - (r+1)*dy, y_ul - r*dy].
    """

    values: np.ndarray  # (rows, cols) float32, NaN = nodata
    x_ul: float
    y_ul: float
    dx: float
    dy: float
    crs: str | None
    source: str

    @property
    def shape(self) -> tuple[int, int]:
        return self.values.shape  # type: ignore[return-value]

    def sample(self, x: np.ndarray, y: np.ndarray, method: str = "nearest") -> np.ndarray:
        """Values at points in the raster's CRS; NaN outside. ``method``: nearest or bilinear."""
        rows, cols = self.shape
        fc = (np.asarray(x, float) - self.x_ul) / self.dx
        fr = (self.y_ul - np.asarray(y, float)) / self.dy
        if method == "nearest":
            c = np.floor(fc)
            r = np.floor(fr)
            ok = (c >= 0) & (c < cols) & (r >= 0) & (r < rows)
            ci = np.clip(c, 0, cols - 1).astype(np.intp)
            ri = np.clip(r, 0, rows - 1).astype(np.intp)
            return np.where(ok, self.values[ri, ci], np.nan)
        if method != "bilinear":
            raise ValueError(f"unknown resampling method {method!r}")
        fc = fc - 0.5
        fr = fr - 0.5
        ok = (fc >= -0.5) & (fc <= cols - 0.5) & (fr >= -0.5) & (fr <= rows - 0.5)
        fc = np.clip(fc, 0, cols - 1)
        fr = np.clip(fr, 0, rows - 1)
        c0 = np.minimum(np.floor(fc).astype(np.intp), max(cols - 2, 0))
        r0 = np.minimum(np.floor(fr).astype(np.intp), max(rows - 2, 0))
        c1 = np.minimum(c0 + 1, cols - 1)
        r1 = np.minimum(r0 + 1, rows - 1)
        tc = fc - c0
        tr = fr - r0
        v = self.values
        top = v[r0, c0] * (1 - tc) + v[r0, c1] * tc
        bot = v[r1, c0] * (1 - tc) + v[r1, c1] * tc
        return np.where(ok, top * (1 - tr) + bot * tr, np.nan)


def _finite_dims(path: Path, rows: int, cols: int) -> None:
    if rows <= 0 or cols <= 0:
        raise DataError(f"raster has no pixels ({rows} x {cols})", file=path)


def read_npy(path: str | Path) -> Raster:
    """A ``.npy`` array (north-up) with a ``.json`` sidecar: ``x_ul, y_ul, dx, dy[, crs, nodata]``."""
    path = Path(path)
    side = path.with_suffix(".json")
    try:
        meta = json.loads(side.read_text())
    except FileNotFoundError:
        raise DataError("missing sidecar with the geotransform (x_ul, y_ul, dx, dy, crs)",
                        file=side) from None
    except json.JSONDecodeError as exc:
        raise DataError(f"sidecar is not valid JSON: {exc}", file=side) from None
    if not isinstance(meta, dict):
        raise DataError("sidecar must be a JSON object", file=side)
    for key in ("x_ul", "y_ul", "dx", "dy"):
        if key not in meta:
            raise DataError("missing key", file=side, field=key)
        val = meta[key]
        if isinstance(val, bool) or not isinstance(val, int | float) or not math.isfinite(val):
            raise DataError(f"expected a finite number, got {val!r}", file=side, field=key)
    for key in ("dx", "dy"):
        if meta[key] <= 0:
            raise DataError(f"expected a pixel size > 0, got {meta[key]!r}", file=side, field=key)
    unknown = set(meta) - {"x_ul", "y_ul", "dx", "dy", "crs", "nodata"}
    if unknown:
        raise DataError(f"unknown key(s) {sorted(unknown)}", file=side)
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise DataError(f"cannot read .npy array: {exc}", file=path) from None
    if arr.ndim != 2 or arr.dtype.kind not in "iuf":
        raise DataError(f"expected a 2-D numeric array, got shape {arr.shape} dtype {arr.dtype}", file=path)
    _finite_dims(path, *arr.shape)
    vals = arr.astype(np.float32)
    nodata = meta.get("nodata")
    if nodata is not None:
        vals[arr == nodata] = np.nan
    crs = meta.get("crs")
    return Raster(vals, float(meta["x_ul"]), float(meta["y_ul"]), float(meta["dx"]), float(meta["dy"]),
                  None if crs in (None, "") else str(crs), str(path))
