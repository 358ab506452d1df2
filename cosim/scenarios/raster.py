"""Rasterising street lanes and building polygons onto a local grid (numpy only).

A :class:`Grid` is south-up like :class:`cosim.world.dsm.DSM`: row ``iy`` covers
``y in [y0 + iy*res, y0 + (iy+1)*res)``. Shapes are drawn one at a time inside their bounding
window, vectorised over that window's cells.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Grid:
    x0: float
    y0: float
    res: float
    nx: int
    ny: int

    @classmethod
    def over(cls, bounds: tuple[float, float, float, float], res: float) -> Grid:
        x0, y0, x1, y1 = bounds
        return cls(float(x0), float(y0), float(res), max(1, math.ceil((x1 - x0) / res - 1e-9)),
                   max(1, math.ceil((y1 - y0) / res - 1e-9)))

    @property
    def shape(self) -> tuple[int, int]:
        return (self.ny, self.nx)

    def centres(self) -> tuple[np.ndarray, np.ndarray]:
        """1-D cell-centre coordinates x (nx,) and y (ny,)."""
        return (self.x0 + (np.arange(self.nx) + 0.5) * self.res, self.y0 + (np.arange(self.ny) + 0.5) * self.res)

    def window(self, xmin: float, ymin: float, xmax: float, ymax: float) -> tuple[slice, slice] | None:
        """Row and column slices of the cells whose centres may lie in the box (None if off the grid)."""
        c0 = max(0, int(math.floor((xmin - self.x0) / self.res - 0.5)))
        c1 = min(self.nx, int(math.ceil((xmax - self.x0) / self.res + 0.5)))
        r0 = max(0, int(math.floor((ymin - self.y0) / self.res - 0.5)))
        r1 = min(self.ny, int(math.ceil((ymax - self.y0) / self.res + 0.5)))
        if c0 >= c1 or r0 >= r1:
            return None
        return slice(r0, r1), slice(c0, c1)


def _window_xy(grid: Grid, rs: slice, cs: slice) -> tuple[np.ndarray, np.ndarray]:
    xs = grid.x0 + (np.arange(cs.start, cs.stop) + 0.5) * grid.res
    ys = grid.y0 + (np.arange(rs.start, rs.stop) + 0.5) * grid.res
    return np.meshgrid(xs, ys)


def draw_polyline(mask: np.ndarray, grid: Grid, pts: np.ndarray, halfwidth: float) -> None:
    """Set cells whose centre lies within ``halfwidth`` of the polyline ``pts`` (n, 2)."""
    pts = np.asarray(pts, float).reshape(-1, 2)
    if len(pts) == 1:
        pts = np.vstack([pts, pts])
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        win = grid.window(min(a[0], b[0]) - halfwidth, min(a[1], b[1]) - halfwidth,
                          max(a[0], b[0]) + halfwidth, max(a[1], b[1]) + halfwidth)
        if win is None:
            continue
        rs, cs = win
        gx, gy = _window_xy(grid, rs, cs)
        d = b - a
        L2 = float(d @ d)
        t = np.zeros_like(gx) if L2 == 0 else np.clip(((gx - a[0]) * d[0] + (gy - a[1]) * d[1]) / L2, 0, 1)
        dist2 = (gx - a[0] - t * d[0]) ** 2 + (gy - a[1] - t * d[1]) ** 2
        mask[rs, cs] |= dist2 <= halfwidth * halfwidth


def polygon_cells(grid: Grid, ring: np.ndarray,
                  holes: list[np.ndarray] | tuple = ()) -> tuple[slice, slice, np.ndarray] | None:
    """Cells with centres inside a polygon (even-odd rule, holes subtracted): (rows, cols, inside)."""
    ring = np.asarray(ring, float).reshape(-1, 2)
    if len(ring) < 3:
        return None
    win = grid.window(ring[:, 0].min(), ring[:, 1].min(), ring[:, 0].max(), ring[:, 1].max())
    if win is None:
        return None
    rs, cs = win
    gx, gy = _window_xy(grid, rs, cs)
    inside = np.zeros(gx.shape, bool)
    for r in (ring, *holes):
        r = np.asarray(r, float).reshape(-1, 2)
        if len(r) < 3:
            continue
        x1, y1 = r[:, 0], r[:, 1]
        x2, y2 = np.roll(x1, -1), np.roll(y1, -1)
        for xa, ya, xb, yb in zip(x1, y1, x2, y2, strict=True):
            if ya == yb:
                continue
            cross = (ya > gy) != (yb > gy)
            xint = xa + (gy - ya) * (xb - xa) / (yb - ya)
            inside ^= cross & (gx < xint)
    return rs, cs, inside


def fill_polygon_mask(mask: np.ndarray, grid: Grid, ring: np.ndarray) -> None:
    """Set cells inside the polygon."""
    got = polygon_cells(grid, ring)
    if got is not None:
        rs, cs, inside = got
        mask[rs, cs] |= inside
