"""Line of sight over a DSM from static endpoints: horizon-slope maps and their compiled lookup.

Rule (as everywhere in cosim): the segment a -> b is NLoS when some DSM cell it crosses has a surface
at or above the segment's height there. The cells holding the two endpoints are not tested (an
antenna on its roof, a device under a canopy), cells off the grid are open, vertical segments are LoS.

:class:`SlopeMap`: for a static endpoint e, the viewshed "horizon slope" S_e(cell) = max over the
cells q between e and the cell of (h_q - z_e) / d_q. LoS from e to a point p at horizontal distance
D is then ``z_p > z_e + D * S_e(cell(p))``: O(1) per UAV, since LoS from a fixed point is monotone in
the far end's height. Built once by marching rays from e to every border cell. Segments with two
moving ends are walked by :class:`cosim.radio.walk.CellWalker`. The numpy references the tests hold
both to are in ``tests/reference/los.py``.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numba
import numpy as np

from cosim.world.dsm import DSM


def dsm_key(dsm: DSM) -> str:
    """A digest of a DSM's surface and geometry (to tie cached LoS maps to it)."""
    h = hashlib.blake2b(digest_size=16)
    h.update(np.ascontiguousarray(dsm.surface_m, np.float32).tobytes())
    h.update(np.array([dsm.x0_m, dsm.y0_m, dsm.res_m, *dsm.shape], float).tobytes())
    return h.hexdigest()


def _border_cells(iy0: int, iy1: int, ix0: int, ix1: int) -> tuple[np.ndarray, np.ndarray]:
    """(iy, ix) of the border cells of the block [iy0, iy1) x [ix0, ix1)."""
    xs = np.arange(ix0, ix1)
    ys = np.arange(iy0 + 1, iy1 - 1)
    iy = np.concatenate([np.full(len(xs), iy0), np.full(len(xs), iy1 - 1), ys, ys])
    ix = np.concatenate([xs, xs, np.full(len(ys), ix0), np.full(len(ys), ix1 - 1)])
    if iy1 - iy0 == 1:
        iy, ix = iy[: len(xs)], ix[: len(xs)]
    return iy, ix


class SlopeMap:
    """Horizon-slope maps S_e over a block of the DSM for static endpoints e (BS antennas, GDs).

    ``slopes`` is (n_e, ny_r, nx_r) float32: LoS from e to a point p in the block is
    ``z_p > z_e + D_h(e, p) * slopes[e, cell(p)]`` (D_h horizontal distance). Cells are filled by
    marching rays from e to the centres of all border cells of the block (viewshed "R2" sweep);
    each cell takes the value of the ray passing closest to its centre (``assign="centre"``) or,
    conservatively, the largest over the rays crossing it (``"max"``). Cells are tested like
    :class:`~cosim.radio.walk.CellWalker` does (each against its own part of a column run); the
    target's own cell is not tested. Maps are float32 (4 bytes a cell and endpoint; ``region_m``
    bounds the block).
    """

    def __init__(self, dsm: DSM, endpoints_m: np.ndarray, region_m: tuple[float, float, float, float] | None = None,
                 assign: str = "centre"):
        if assign not in ("centre", "max"):
            raise ValueError(f"assign must be 'centre' or 'max', got {assign!r}")
        self.dsm = dsm
        self.assign = assign
        self.endpoints_m = np.asarray(endpoints_m, float).reshape(-1, 3)
        ny, nx = dsm.shape
        if region_m is None:
            self.iy0, self.iy1, self.ix0, self.ix1 = 0, ny, 0, nx
        else:
            x_lo, y_lo, x_hi, y_hi = region_m
            r = dsm.res_m
            self.ix0 = int(np.clip(np.floor((x_lo - dsm.x0_m) / r), 0, nx - 1))
            self.iy0 = int(np.clip(np.floor((y_lo - dsm.y0_m) / r), 0, ny - 1))
            self.ix1 = int(np.clip(np.ceil((x_hi - dsm.x0_m) / r), self.ix0 + 1, nx))
            self.iy1 = int(np.clip(np.ceil((y_hi - dsm.y0_m) / r), self.iy0 + 1, ny))
        self.shape = (self.iy1 - self.iy0, self.ix1 - self.ix0)
        # cell-major storage (ny_r, nx_r, n_e): one UAV's lookup is one contiguous row
        self._cells = np.empty((*self.shape, len(self.endpoints_m)), np.float32)
        pad = np.full((ny + 2, nx + 2), -np.inf, np.float32)
        pad[1:-1, 1:-1] = dsm.surface_m
        # four marching frames, flat with their row stride: grid[q, p] with p growing away from e
        self._frames = {}
        for (major, flip), g in {(True, False): pad, (True, True): pad[:, ::-1], (False, False): pad.T,
                                 (False, True): pad.T[:, ::-1]}.items():
            g = np.ascontiguousarray(g)
            self._frames[(major, flip)] = (g.ravel(), g.shape[1])
        for i, e in enumerate(self.endpoints_m):
            self._cells[:, :, i] = self._build(e)

    def _build(self, e: np.ndarray) -> np.ndarray:
        dsm = self.dsm
        ny, nx = dsm.shape
        res = dsm.res_m
        ue, ve, ze = (e[0] - dsm.x0_m) / res, (e[1] - dsm.y0_m) / res, e[2]
        biy, bix = _border_cells(self.iy0, self.iy1, self.ix0, self.ix1)
        ut, vt = bix + 0.5, biy + 0.5
        out = np.full(self.shape[0] * self.shape[1], -np.inf, np.float32)
        self._best = np.full(out.shape, np.inf, np.float32)
        self._clip = not (0 <= ue < nx and 0 <= ve < ny)
        du, dv = ut - ue, vt - ve
        xmaj = np.abs(du) >= np.abs(dv)
        for major in (True, False):
            for flip in (False, True):
                d_p = du if major else dv
                sel = xmaj == major
                sel &= (d_p < 0) if flip else (d_p >= 0)
                if not sel.any():
                    continue
                grid = self._frames[(major, flip)]
                lim_p = nx if major else ny
                lim_q = ny if major else nx
                pe, qe = (ue, ve) if major else (ve, ue)
                pt = (ut if major else vt)[sel]
                qt = (vt if major else ut)[sel]
                if flip:
                    pe, pt = lim_p - pe, lim_p - pt
                self._rays(grid, lim_p, lim_q, pe, qe, ze, pt, qt, major, flip, out)
        return out.reshape(self.shape)

    def _rays(self, grid: tuple[np.ndarray, int], lim_p: int, lim_q: int, pe: float, qe: float, ze: float,
              pt: np.ndarray, qt: np.ndarray, major: bool, flip: bool, out: np.ndarray, chunk: int = 128) -> None:
        c0 = np.floor(pe)
        ncol = (np.floor(pt) - c0).astype(np.int64) + 1  # columns 0..ncol-1 from e; column 0 holds e
        order = np.argsort(ncol, kind="stable")
        for lo in range(0, len(order), chunk):
            sel = order[lo:lo + chunk]
            self._ray_chunk(grid, lim_p, lim_q, pe, qe, ze, pt[sel], qt[sel], int(ncol[sel].max()), ncol[sel],
                            major, flip, out)

    def _ray_chunk(self, frame: tuple[np.ndarray, int], lim_p: int, lim_q: int, pe: float, qe: float, ze: float,
                   pt: np.ndarray, qt: np.ndarray, kmax: int, ncol: np.ndarray, major: bool, flip: bool,
                   out: np.ndarray) -> None:
        if kmax < 2:
            return
        flat, stride = frame
        f32 = np.float32
        c0 = np.floor(pe)
        f = pe - c0
        length = (pt - pe).astype(f32)[None, :]
        mq64 = (qt - qe) / np.maximum(pt - pe, 1e-12)
        mq = mq64.astype(f32)[None, :]
        k = np.arange(1, kmax, dtype=f32)[:, None]  # (K, rays): columns 1..kmax-1 from e
        s_in = np.minimum(k - f32(f), length)  # past the ray's end (padding) stays at its end
        s_out = np.minimum(s_in + f32(1.0), length)
        q_in = s_in * mq
        q_in += f32(qe)
        q_out = s_out * mq
        q_out += f32(qe)
        col = (int(c0) + 1 + np.arange(1, kmax))[:, None]  # padded column index
        # padded grid: one -inf border cell on each side, rows/cols shifted by +1
        r_in = np.floor(q_in).astype(np.int64)
        r_out = np.floor(q_out).astype(np.int64)
        if self._clip:
            np.clip(r_in, -1, lim_q, out=r_in)
            np.clip(r_out, -1, lim_q, out=r_out)
            col = np.clip(col, -1 + 1, lim_p + 1)
        h_in = flat[(r_in + 1) * stride + col] - f32(ze)
        h_out = flat[(r_out + 1) * stride + col] - f32(ze)
        # each cell against its own part of the column run: [s_in, s_x] and [s_x, s_out], s_x the row crossing
        same = r_in == r_out
        s_x = s_in + (np.maximum(r_in, r_out) - q_in) / np.where(mq == 0, f32(1.0), mq)
        s_x = np.where(same, s_out, np.clip(s_x, s_in, s_out))
        scale = f32(self.dsm.res_m) * np.sqrt(f32(1.0) + mq * mq)
        with np.errstate(divide="ignore", invalid="ignore"):
            sl_in = h_in / (np.where(h_in > 0, s_in, s_x) * scale)
            sl_out = h_out / (np.where(h_out > 0, s_x, s_out) * scale)
        slope = np.maximum(sl_in, sl_out)
        pad = k >= ncol[None, :]
        slope[pad] = -np.inf
        cum = np.maximum.accumulate(slope, axis=0)
        # a cell in column k takes the running max over columns 1..k-1, and the column's first cell when
        # it is the second one; the cell is the ray's at the column centre
        q_mid = (q_in + q_out) * f32(0.5)
        fl_mid = np.floor(q_mid)
        r_mid = fl_mid.astype(np.int64)
        second = (r_mid == r_out) & ~same
        before = np.where(second[1:], np.maximum(cum[:-1], sl_in[1:]), cum[:-1])
        pcell = (lim_p - col) if flip else (col - 1)
        if major:
            iy, ix = r_mid[1:] - self.iy0, np.broadcast_to(pcell[1:] - self.ix0, r_mid[1:].shape)
        else:
            iy, ix = np.broadcast_to(pcell[1:] - self.iy0, r_mid[1:].shape), r_mid[1:] - self.ix0
        ny_r, nx_r = self.shape
        m = (iy >= 0) & (iy < ny_r) & (ix >= 0) & (ix < nx_r) & ~pad[1:]
        cell = iy[m] * nx_r + ix[m]
        val = before[m]
        if self.assign == "max":
            np.maximum.at(out, cell, val)  # column-1 cells stay open (-inf)
        else:  # the ray passing closest to the cell centre
            off = np.abs(q_mid[1:] - fl_mid[1:] - f32(0.5))[m]
            np.minimum.at(self._best, cell, off)
            sel = off <= self._best[cell]
            out[cell[sel]] = val[sel]

    def save(self, path: str | Path) -> None:
        """Write the maps to an ``.npz`` (reload with :meth:`load` for the same DSM)."""
        np.savez(path, slopes=self.slopes, endpoints=self.endpoints_m, block=np.array(self._block_idx),
                 dsm_key=np.array(dsm_key(self.dsm)), assign=np.array(self.assign))

    @classmethod
    def load(cls, path: str | Path, dsm: DSM) -> SlopeMap:
        """Maps saved by :meth:`save`; ValueError if they were built on another DSM."""
        with np.load(path, allow_pickle=False) as z:
            if str(z["dsm_key"]) != dsm_key(dsm):
                raise ValueError(f"{path}: slope maps were built on another DSM")
            self = cls.__new__(cls)
            self.dsm = dsm
            self.assign = str(z["assign"])
            self.endpoints_m = z["endpoints"].astype(float)
            self.iy0, self.iy1, self.ix0, self.ix1 = (int(v) for v in z["block"])
            self.shape = (self.iy1 - self.iy0, self.ix1 - self.ix0)
            self._cells = np.ascontiguousarray(np.moveaxis(z["slopes"], 0, -1), np.float32)
        return self

    @property
    def slopes(self) -> np.ndarray:
        """(n_e, ny_r, nx_r) view of the maps."""
        return np.moveaxis(self._cells, -1, 0)

    @property
    def _block_idx(self) -> tuple[int, int, int, int]:
        return self.iy0, self.iy1, self.ix0, self.ix1

    def los(self, points_m: np.ndarray, d2d_m: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(LoS (n_pt, n_e) bool, inside (n_pt,) bool) from every endpoint to every point.

        Rows of points off the block are not valid (``inside`` False): test those another way.
        ``d2d_m`` (n_pt, n_e), the horizontal distances, may be passed when already known.
        """
        p = np.ascontiguousarray(points_m, float).reshape(-1, 3)
        los = np.empty((len(p), len(self.endpoints_m)), bool)
        inside = np.empty(len(p), bool)
        d2d = np.empty((0, 0)) if d2d_m is None else np.ascontiguousarray(d2d_m, float)
        dsm = self.dsm
        _slope_lookup(self._cells, self.endpoints_m, p, d2d, float(dsm.x0_m), float(dsm.y0_m), float(dsm.res_m),
                      float(self.ix0), float(self.iy0), los, inside)
        return los, inside

    def cell_of(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(iy, ix, inside) of points in the block's own cell indices (clipped)."""
        dsm = self.dsm
        fx = np.floor((p[:, 0] - dsm.x0_m) / dsm.res_m) - self.ix0
        fy = np.floor((p[:, 1] - dsm.y0_m) / dsm.res_m) - self.iy0
        ny_r, nx_r = self.shape
        inside = (fx >= 0) & (fx < nx_r) & (fy >= 0) & (fy < ny_r)
        iy = np.minimum(np.maximum(fy, 0), ny_r - 1).astype(np.intp)
        ix = np.minimum(np.maximum(fx, 0), nx_r - 1).astype(np.intp)
        return iy, ix, inside


@numba.njit(cache=True)
def _slope_lookup(cells: np.ndarray, ends: np.ndarray, p: np.ndarray, d2d: np.ndarray, x0: float, y0: float,
                  res: float, ix0: float, iy0: float, los: np.ndarray, inside: np.ndarray) -> None:
    """SlopeMap.los: ``los[i, e] = z_i > z_e + D(e, i) S_e(cell(i))`` (cells clipped to the block), D from
    ``d2d`` or, when it is empty, hypot of the horizontal offsets."""
    ny_r, nx_r = cells.shape[0], cells.shape[1]
    have_d = d2d.shape[0] > 0
    for i in range(p.shape[0]):
        fx = math.floor((p[i, 0] - x0) / res) - ix0
        fy = math.floor((p[i, 1] - y0) / res) - iy0
        inside[i] = fx >= 0 and fx < nx_r and fy >= 0 and fy < ny_r
        iy = int(min(max(fy, 0.0), ny_r - 1.0))
        ix = int(min(max(fx, 0.0), nx_r - 1.0))
        for e in range(ends.shape[0]):
            d = d2d[i, e] if have_d else math.hypot(p[i, 0] - ends[e, 0], p[i, 1] - ends[e, 1])
            los[i, e] = p[i, 2] > ends[e, 2] + d * np.float64(cells[iy, ix, e])
