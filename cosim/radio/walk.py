"""Compiled per-link DSM line of sight: an exact cell traversal, one link at a time.

Same rule and same cell test as the vectorised numpy ``SegmentMarcher`` the tests hold it to
(``tests/reference/los.py``): a segment is walked along its major axis one column at a time; in a
column it crosses one or two cells, each tested against the lowest line height over its own part of
the run; the two endpoint cells are not tested, cells off the grid are open, only the part below the
DSM's highest surface is walked. Compiled with numba because a per-link walk that stops at the first blocking cell (most
NLoS links stop within a few columns) does far less work than the vectorised ragged gather, and
without numpy's per-call overhead on arrays of a few hundred elements.

Walk order per link: with a ``witness`` (the fraction along a -> b of last tick's blocking cell),
the columns around it first, nearest first; then the end columns; then the inner columns from the
lower end, one ``tile``-wide strip at a time: a strip is skipped when its lowest line height (less
1e-6 m) is above the highest surface of the tiles (``tile`` x ``tile`` cells) its runs can touch, so
no cell in it could block. Order and skipping change how soon a link is decided, never the answer.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from cosim.world.dsm import DSM


@numba.njit(cache=True, inline="always")
def _column_hit(flat: np.ndarray, st: float, col: float, q0: float, z0: float, mq: float, mz: float, ratio: float,
                s_a: float, s_b: float, cell_0: float, cell_1: float) -> bool:
    """Does the run s in [s_a, s_b] of one column hit a cell (endpoint cells ``cell_0``/``cell_1`` skipped)?"""
    q_a = q0 + s_a * mq
    q_b = q0 + s_b * mq
    z_a = z0 + s_a * mz
    z_b = z0 + s_b * mz
    f_a = math.floor(q_a)
    f_b = math.floor(q_b)
    # height where the run crosses into the next row (used only when the rows differ)
    z_x = z_b if f_a == f_b else z_a + (max(f_a, f_b) - q_a) * ratio
    c_a = f_a * st + col
    c_b = f_b * st + col
    if c_a != cell_0 and c_a != cell_1 and flat[int(c_a)] >= min(z_a, z_x):
        return True
    return c_b != cell_0 and c_b != cell_1 and flat[int(c_b)] >= min(z_x, z_b)


@numba.njit(cache=True)
def _walk_one(flat: np.ndarray, st: float, nx: float, ny: float, size: float, hmax: float, tiles: np.ndarray,
              tile: float, ua: float, va: float, za: float, ub: float, vb: float, zb: float, w_in: float,
              wcols: int) -> float:
    """One segment in grid units: NaN if LoS, else the fraction along a -> b of a blocking cell."""
    nan = np.nan
    virt_a = virt_b = False
    if min(ua, va, ub, vb) < 0.0 or ua > nx or ub > nx or va > ny or vb > ny:
        # Liang-Barsky clip to the grid box (cells off the grid are open); a clipped end has no endpoint cell
        du, dv = ub - ua, vb - va
        t0, t1 = 0.0, 1.0
        for p, dd, lim in ((ua, du, nx), (va, dv, ny)):
            if dd == 0.0:
                if p < 0.0 or p > lim:
                    return nan
            else:
                ta, tb = (0.0 - p) / dd, (lim - p) / dd
                t0 = max(t0, min(ta, tb))
                t1 = min(t1, max(ta, tb))
        if t1 < t0:
            return nan
        virt_a = ua < 0.0 or ua > nx or va < 0.0 or va > ny
        virt_b = ub < 0.0 or ub > nx or vb < 0.0 or vb > ny
        dz = zb - za
        ua, va, ub, vb, za, zb = (min(max(ua + du * t0, 0.0), nx), min(max(va + dv * t0, 0.0), ny),
                                  min(max(ua + du * t1, 0.0), nx), min(max(va + dv * t1, 0.0), ny),
                                  za + dz * t0, za + dz * t1)
    xmaj = abs(ub - ua) >= abs(vb - va)
    swap = (ub < ua) if xmaj else (vb < va)
    if xmaj:
        base = 0.0
        p0, q0, p1, q1 = (ub, vb, ua, va) if swap else (ua, va, ub, vb)
    else:
        base = size
        p0, q0, p1, q1 = (vb, ub, va, ua) if swap else (va, ua, vb, ub)
    z0, z1 = (zb, za) if swap else (za, zb)
    length = p1 - p0
    if length <= 0.0:
        return nan  # vertical
    inv = 1.0 / max(length, 1e-12)
    c0 = math.floor(p0)
    f = p0 - c0
    fp1 = math.floor(p1)
    last = fp1 - c0
    mq = (q1 - q0) * inv
    mz = (z1 - z0) * inv
    ratio = mz / (mq + (1.0 if mq == 0.0 else 0.0))
    cell_0 = base + (math.floor(q0) + 1.0) * st + c0 + 1.0
    cell_1 = base + (math.floor(q1) + 1.0) * st + fp1 + 1.0
    if virt_b if swap else virt_a:
        cell_0 = -1.0
    if virt_a if swap else virt_b:
        cell_1 = -1.0
    # the run [lo, hi] where the line is at or below the highest surface
    if mz == 0.0:
        if z0 > hmax:
            return nan
        lo, hi = 0.0, length
    else:
        cross = (hmax - z0) / mz
        lo = max(cross, 0.0) if mz < 0.0 else 0.0
        hi = min(cross, length) if mz > 0.0 else length
    if hi < lo:
        return nan
    col0 = base + st + c0 + 1.0  # padded column index of column 0
    found = -1.0
    s_a = s_b = 0.0
    # columns around last tick's blocking point (inner columns only), from the nearest outwards
    if w_in == w_in and last > 1.0:
        s_w = (1.0 - w_in if swap else w_in) * length
        k_w = min(max(math.floor(s_w + f), 1.0), last - 1.0)
        for i in range(2 * wcols + 1):
            k = k_w + (i + 1) // 2 if i % 2 else k_w - i // 2
            if 1.0 <= k <= last - 1.0:
                s_a = k - f
                s_b = min(s_a + 1.0, length)
                if _column_hit(flat, st, col0 + k, q0, z0, mq, mz, ratio, s_a, s_b, cell_0, cell_1):
                    found = k
                    break
    # the end columns (the only ones holding the endpoint cells), runs clipped to the segment
    if found < 0.0:
        s_a, s_b = 0.0, min(1.0 - f, length)
        if _column_hit(flat, st, col0, q0, z0, mq, mz, ratio, s_a, s_b, cell_0, cell_1):
            found = 0.0
        else:
            s_a, s_b = max(last - f, 0.0), length
            if _column_hit(flat, st, col0 + last, q0, z0, mq, mz, ratio, s_a, s_b, cell_0, cell_1):
                found = last
    # the inner columns 1 .. last-1 that meet [lo, hi], from the lower end, one tile-wide strip at a time:
    # a strip whose lowest line height is above the highest surface of the tiles it crosses is skipped
    if found < 0.0:
        k_lo = max(math.floor(lo + f), 1.0)
        k_hi = min(math.floor(hi + f), last - 1.0)
        up = z0 <= z1
        fr = 0 if xmaj else 1
        top = tiles.shape[1] - 1
        k = k_lo if up else k_hi
        while found < 0.0 and k_lo <= k <= k_hi:
            t_p = math.floor((c0 + k) / tile)  # tile column of column k (grid column c0 + k)
            k_end = min(k_hi, (t_p + 1.0) * tile - 1.0 - c0) if up else max(k_lo, t_p * tile - c0)
            s_0 = min(k, k_end) - f
            s_1 = min(max(k, k_end) + 1.0 - f, length)
            q_s, q_e = q0 + s_0 * mq, q0 + s_1 * mq
            r_lo = min(max(int(math.floor((min(q_s, q_e) - 1e-6) / tile)), 0), top)
            r_hi = min(max(int(math.floor((max(q_s, q_e) + 1e-6) / tile)), 0), top)
            i_p = min(max(int(t_p), 0), top)
            h = tiles[fr, r_lo, i_p]
            for r in range(r_lo + 1, r_hi + 1):
                h = max(h, tiles[fr, r, i_p])
            if h >= min(z0 + s_0 * mz, z0 + s_1 * mz) - 1e-6:  # the strip may hit: test its columns
                step = 1.0 if up else -1.0
                for _ in range(int(abs(k_end - k)) + 1):
                    s_a = k - f
                    s_b = min(s_a + 1.0, length)  # as in the witness columns: one formula per column
                    if _column_hit(flat, st, col0 + k, q0, z0, mq, mz, ratio, s_a, s_b, cell_0, cell_1):
                        found = k
                        break
                    k += step
            if found < 0.0:
                k = k_end + 1.0 if up else k_end - 1.0
    if found < 0.0:
        return nan
    w = 0.5 * (s_a + s_b) / length
    return 1.0 - w if swap else w


@numba.njit(cache=True)
def _walk_segments(flat: np.ndarray, st: float, nx: float, ny: float, size: float, hmax: float, tiles: np.ndarray,
                   tile: float, x0: float, y0: float, inv_res: float, a: np.ndarray, b: np.ndarray,
                   witness: np.ndarray, wcols: int, out: np.ndarray) -> None:
    """``out[i]`` = the blocking fraction of segment a[i] -> b[i] (NaN if LoS)."""
    for i in range(a.shape[0]):
        out[i] = _walk_one(flat, st, nx, ny, size, hmax, tiles, tile, (a[i, 0] - x0) * inv_res,
                           (a[i, 1] - y0) * inv_res,
                           a[i, 2], (b[i, 0] - x0) * inv_res, (b[i, 1] - y0) * inv_res, b[i, 2], witness[i], wcols)


@numba.njit(cache=True)
def _walk_pairs(flat: np.ndarray, st: float, nx: float, ny: float, size: float, hmax: float, tiles: np.ndarray,
                tile: float, x0: float, y0: float, inv_res: float, a: np.ndarray, cols: np.ndarray, b: np.ndarray,
                witness: np.ndarray, wcols: int, los: np.ndarray, off: int) -> None:
    """The segments a[j] -> b[i] for j in ``cols``: ``witness[i, j]`` (read, then overwritten) is the blocking
    fraction (NaN if LoS) and ``los[i, off + j]`` the LoS flag."""
    for i in range(b.shape[0]):
        ub, vb, zb = (b[i, 0] - x0) * inv_res, (b[i, 1] - y0) * inv_res, b[i, 2]
        for j in cols:
            w = _walk_one(flat, st, nx, ny, size, hmax, tiles, tile, (a[j, 0] - x0) * inv_res,
                          (a[j, 1] - y0) * inv_res, a[j, 2], ub, vb, zb, witness[i, j], wcols)
            witness[i, j] = w
            los[i, off + j] = w != w


class CellWalker:
    """Compiled exact cell traversal of segments over a DSM, one link at a time with early exit.

    Same answers as the numpy reference ``SegmentMarcher`` (up to float rounding at exact touches);
    a ``witness`` (the previous tick's blocking fraction, NaN when it was LoS) only saves time.
    """

    def __init__(self, dsm: DSM, witness_cols: int = 5, tile: int = 8):
        ny, nx = dsm.shape
        self.dsm = dsm
        side = max(nx, ny) + 2
        pad = np.full((side, side), -np.inf, np.float32)
        pad[1:ny + 1, 1:nx + 1] = dsm.surface_m
        # the x-major frame pad[q=iy, p=ix], then the y-major frame pad.T[q=ix, p=iy]; square with a -inf
        # border, so the row stride is one number and cells off the grid are open
        self.flat = np.concatenate([pad.ravel(), np.ascontiguousarray(pad.T).ravel()])
        hmax = float(dsm.surface_m.max()) if dsm.surface_m.size else -np.inf
        # highest surface per tile x tile block, [frame, tile row q, tile column p] in both frames
        nt = -(-max(nx, ny, 1) // tile)
        blk = np.full((nt * tile, nt * tile), -np.inf, np.float32)
        blk[:ny, :nx] = dsm.surface_m
        t = blk.reshape(nt, tile, nt, tile).max(axis=(1, 3))
        self.tiles = np.ascontiguousarray(np.stack([t, t.T]))
        self._grid = (self.flat, float(side), float(nx), float(ny), float(pad.size), hmax, self.tiles, float(tile),
                      float(dsm.x0_m), float(dsm.y0_m), 1.0 / float(dsm.res_m))
        self.witness_cols = int(witness_cols)

    def los(self, a: np.ndarray, b: np.ndarray, witness: np.ndarray | None = None) -> np.ndarray:
        """LoS per segment a -> b, (n,) bool. See :meth:`los_witness`."""
        return self.los_witness(a, b, witness)[0]

    def los_witness(self, a: np.ndarray, b: np.ndarray,
                    witness: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(LoS (n,) bool, witness (n,) float): the fraction along a -> b of a blocking cell, NaN if LoS."""
        a = np.ascontiguousarray(a, float).reshape(-1, 3)
        b = np.ascontiguousarray(b, float).reshape(-1, 3)
        w = np.full(len(a), np.nan) if witness is None else np.ascontiguousarray(witness, float).reshape(len(a))
        out = np.empty(len(a))
        _walk_segments(*self._grid, a, b, w, self.witness_cols, out)
        return out != out, out

    def los_pairs(self, a: np.ndarray, cols: np.ndarray, b: np.ndarray, witness: np.ndarray, los: np.ndarray,
                  off: int = 0) -> None:
        """LoS of the segments a[j] -> b[i] for j in ``cols`` into ``los[i, off + j]`` (bool, C order);
        ``witness`` (n_b, n_a) float, C order, is read for those links and overwritten with this tick's."""
        _walk_pairs(*self._grid, np.ascontiguousarray(a, float), np.asarray(cols, np.int64),
                    np.ascontiguousarray(b, float), witness, self.witness_cols, los, int(off))
