"""A seeded synthetic Manhattan city for radio tests and benchmarks (not a scenario generator).

Blocks separated by streets, each block split into buildings of uniform random height, flat
ground at 0 m. Also random endpoints on the streets (devices, pedestrians), rooftop cell sites
and UAVs, all from one ``numpy.random.Generator``.
"""

from __future__ import annotations

import numpy as np

from cosim.world.dsm import DSM


def manhattan_dsm(rng: np.random.Generator, size_m: float = 800.0, res_m: float = 1.0,
                  block_m: tuple[float, float] = (40.0, 90.0), street_m: tuple[float, float] = (12.0, 24.0),
                  height_m: tuple[float, float] = (5.0, 40.0), lot_m: tuple[float, float] = (15.0, 40.0),
                  gap_p: float = 0.15) -> DSM:
    """A square city of ``size_m`` at ``res_m``: rectangular lots inside blocks, some left open."""
    n = int(round(size_m / res_m))
    surf = np.zeros((n, n), np.float32)

    def cuts(lo: tuple[float, float], gap: tuple[float, float]) -> list[tuple[int, int]]:
        out, pos = [], rng.uniform(0, gap[1])
        while pos < size_m:
            w = rng.uniform(*lo)
            out.append((int(pos / res_m), int(min(pos + w, size_m) / res_m)))
            pos += w + rng.uniform(*gap)
        return out

    for x0, x1 in cuts(block_m, street_m):
        for y0, y1 in cuts(block_m, street_m):
            # split the block into lots
            xs = _split(rng, x0, x1, lot_m, res_m)
            ys = _split(rng, y0, y1, lot_m, res_m)
            for a, b in zip(xs[:-1], xs[1:], strict=True):
                for c, d in zip(ys[:-1], ys[1:], strict=True):
                    if rng.random() < gap_p:
                        continue
                    surf[c:d, a:b] = rng.uniform(*height_m)
    return DSM(surf, np.zeros_like(surf), 0.0, 0.0, res_m)


def _split(rng: np.random.Generator, a: int, b: int, lot_m: tuple[float, float], res_m: float) -> list[int]:
    out = [a]
    while b - out[-1] > lot_m[1] / res_m:
        out.append(out[-1] + int(rng.uniform(*lot_m) / res_m))
    out.append(b)
    return out


def open_points(rng: np.random.Generator, dsm: DSM, n: int, height_m: float, margin_m: float = 0.0,
                max_object_m: float = 0.5) -> np.ndarray:
    """``n`` points (x, y, ground + height) on open cells (object height < ``max_object_m``)."""
    ny, nx = dsm.shape
    m = int(margin_m / dsm.res_m)
    ok = dsm.object_height_m[m:ny - m, m:nx - m] < max_object_m
    iy, ix = np.nonzero(ok)
    pick = rng.choice(len(iy), size=n, replace=len(iy) < n)
    x = dsm.x0_m + (ix[pick] + m + rng.random(n)) * dsm.res_m
    y = dsm.y0_m + (iy[pick] + m + rng.random(n)) * dsm.res_m
    return np.stack([x, y, dsm.ground_at(x, y) + height_m], axis=-1)


def rooftop_sites(rng: np.random.Generator, dsm: DSM, n: int, mast_m: float = 3.0, min_height_m: float = 15.0,
                  margin_m: float = 50.0) -> np.ndarray:
    """``n`` sites on building cells at least ``min_height_m`` tall, antenna ``mast_m`` above the roof."""
    ny, nx = dsm.shape
    m = int(margin_m / dsm.res_m)
    ok = dsm.object_height_m[m:ny - m, m:nx - m] >= min_height_m
    iy, ix = np.nonzero(ok)
    pick = rng.choice(len(iy), size=n, replace=False)
    x = dsm.x0_m + (ix[pick] + m + 0.5) * dsm.res_m
    y = dsm.y0_m + (iy[pick] + m + 0.5) * dsm.res_m
    return np.stack([x, y, dsm.surface_at(x, y) + mast_m], axis=-1)
