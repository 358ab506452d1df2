"""Numpy references for DSM line of sight, to check the compiled paths of :mod:`cosim.radio`.

Same rule as the product: the segment a -> b is NLoS when some DSM cell it crosses has a surface at
or above the segment's height there; the cells holding the two endpoints are not tested, cells off
the grid are open, vertical segments are LoS.

- :func:`los_reference`: samples every ``step_m`` (0.25 m) along the segment; the truth (up to the
  sampling) that the fast methods may differ from on at most 1 % of links.
- :class:`SegmentMarcher`: the exact cell traversal (supercover) of
  :class:`cosim.radio.walk.CellWalker`, vectorised over segments as ragged gathers; each crossed
  cell is tested against the lowest line height over its own part of the segment. The compiled walk
  must give its answers (but for exact touches that float rounding decides).
- :func:`slope_los`: :meth:`cosim.radio.los.SlopeMap.los` in numpy (the compiled lookup's numbers).
"""

from __future__ import annotations

import numpy as np

from cosim.radio.los import SlopeMap
from cosim.world.dsm import DSM


def _grid_coords(dsm: DSM, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(u, v, z) of points in grid units (cell (iy, ix) = (floor v, floor u))."""
    return (p[:, 0] - dsm.x0_m) / dsm.res_m, (p[:, 1] - dsm.y0_m) / dsm.res_m, p[:, 2]


def los_reference(dsm: DSM, a: np.ndarray, b: np.ndarray, step_m: float = 0.25,
                  max_samples: int = 2_000_000) -> np.ndarray:
    """LoS per segment by fine sampling (``step_m``), (n,) bool. Straightforward; for tests."""
    a = np.asarray(a, float).reshape(-1, 3)
    b = np.asarray(b, float).reshape(-1, 3)
    ny, nx = dsm.shape
    flat = dsm.surface_m.ravel()
    ua, va, za = _grid_coords(dsm, a)
    ub, vb, zb = _grid_coords(dsm, b)
    length = np.hypot(ub - ua, vb - va) * dsm.res_m
    nsteps = np.maximum(np.ceil(length / step_m).astype(np.int64), 1)
    cell_a = np.floor(va) * nx + np.floor(ua)
    cell_b = np.floor(vb) * nx + np.floor(ub)
    out = np.ones(len(a), bool)
    start = 0
    while start < len(a):
        csum = np.cumsum(nsteps[start:] + 1)
        stop = start + max(1, int(np.searchsorted(csum, max_samples)))
        sl = slice(start, stop)
        cnt = nsteps[sl] + 1
        link = np.repeat(np.arange(stop - start), cnt)
        first = np.concatenate([[0], np.cumsum(cnt)[:-1]])
        k = np.arange(cnt.sum()) - np.repeat(first, cnt)
        t = k / np.repeat(nsteps[sl], cnt)
        u = np.repeat(ua[sl], cnt) + t * np.repeat(ub[sl] - ua[sl], cnt)
        v = np.repeat(va[sl], cnt) + t * np.repeat(vb[sl] - va[sl], cnt)
        z = np.repeat(za[sl], cnt) + t * np.repeat(zb[sl] - za[sl], cnt)
        iu = np.floor(u)
        iv = np.floor(v)
        cell = iv * nx + iu
        inside = (iu >= 0) & (iu < nx) & (iv >= 0) & (iv < ny)
        test = inside & (cell != np.repeat(cell_a[sl], cnt)) & (cell != np.repeat(cell_b[sl], cnt))
        idx = np.where(test, cell, 0).astype(np.int64)
        hit = test & (flat[idx] >= z)
        blocked = np.zeros(stop - start, bool)
        blocked[link[hit]] = True
        vertical = length[sl] < 1e-9
        out[sl] = ~blocked | vertical
        start = stop
    return out


class _Segs:
    """Per-segment marching parameters in the segment's frame (internal; arrays of length n)."""

    __slots__ = ("q0", "z0", "z1", "length", "c0", "f", "ncol", "mq", "mz", "ratio", "base", "cell_0", "cell_1",
                 "lo", "hi", "swap")


class SegmentMarcher:
    """Exact cell traversal (supercover) of many segments at once, vectorised over segments.

    A segment is walked along its major axis one column at a time; in a column it crosses one or two
    cells, each tested against the lowest line height over its own part of the segment, so the test
    is exact for the continuous segment (the reference's 0.25 m sampling is the approximation). Only
    the part of a segment below the DSM's highest surface is walked. Order of work: the two end
    columns (the only ones holding endpoint cells) as small arrays; with a ``witness`` from the
    previous tick, the columns around the old blocking point (a proof of NLoS when it still blocks);
    then one ragged gather over the rest (without a witness: first ``first_m`` metres from the lower
    end, then the rest of the segments still open). A witness only saves time, never changes the answer.
    """

    def __init__(self, dsm: DSM, first_m: float = 32.0, witness_cols: int = 5):
        ny, nx = dsm.shape
        self.dsm = dsm
        self.nx, self.ny = nx, ny
        self.res = float(dsm.res_m)
        self.x0, self.y0 = float(dsm.x0_m), float(dsm.y0_m)
        side = max(nx, ny) + 2
        pad = np.full((side, side), -np.inf, np.float32)
        pad[1:ny + 1, 1:nx + 1] = dsm.surface_m
        # one flat array: the x-major frame pad[q=iy, p=ix], then the y-major frame pad.T[q=ix, p=iy];
        # square with a -inf border so that the row stride is one number and cells off the grid are open
        self.flat = np.concatenate([pad.ravel(), np.ascontiguousarray(pad.T).ravel()])
        self.stride = float(side)
        self.hmax = float(dsm.surface_m.max()) if dsm.surface_m.size else -np.inf
        self.first_m = float(first_m)
        self._g = np.arange(4096, dtype=np.float64)
        self._origin4 = np.array([self.x0, self.y0, self.x0, self.y0])
        self._box = np.array([nx, ny, nx, ny], dtype=np.float64)
        # column orders (p0, q0, p1, q1) of (u_a, v_a, u_b, v_b) for case = 2 * x_major + swapped
        self._perm = np.array([[1, 0, 3, 2], [3, 2, 1, 0], [0, 1, 2, 3], [2, 3, 0, 1]])
        self._base = np.array([pad.size, pad.size, 0.0, 0.0])
        self._woff = np.arange(-int(witness_cols), int(witness_cols) + 1, dtype=np.float64)

    def _arange(self, n: int) -> np.ndarray:
        if len(self._g) < n:
            self._g = np.arange(max(n, 2 * len(self._g)), dtype=np.float64)
        return self._g[:n]

    def los(self, a: np.ndarray, b: np.ndarray, witness: np.ndarray | None = None) -> np.ndarray:
        """LoS per segment a -> b, (n,) bool. See :meth:`los_witness`."""
        return self.los_witness(a, b, witness)[0]

    def los_witness(self, a: np.ndarray, b: np.ndarray,
                    witness: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(LoS (n,) bool, witness (n,) float): the fraction along a -> b of a blocking cell, NaN if LoS.

        Pass the witness of the previous call for the same links to re-test them faster.
        """
        a = np.asarray(a, float).reshape(-1, 3)
        b = np.asarray(b, float).reshape(-1, 3)
        n = len(a)
        los = np.ones(n, bool)
        wit = np.empty(n)
        wit.fill(np.nan)
        if n == 0:
            return los, wit
        sg, todo = self._prepare(a, b)
        if len(todo):
            todo = self._block(sg, todo, None if witness is None else np.asarray(witness, float), los, wit)
        if witness is not None:
            if len(todo):  # the links that were LoS and the witnesses that failed, in one walk
                self._walk(sg, todo, sg.lo[todo], sg.hi[todo], los, wit)
        elif len(todo):
            L, lo, hi = sg.length[todo], sg.lo[todo], sg.hi[todo]
            r1 = self.first_m / self.res
            low0 = sg.z0[todo] <= sg.z1[todo]
            where, minimum, maximum = np.where, np.minimum, np.maximum
            open_ = self._walk(sg, todo, where(low0, lo, maximum(lo, L - r1)), where(low0, minimum(hi, r1), hi),
                               los, wit)
            rest_lo = where(low0, maximum(lo, r1), lo)
            rest_hi = where(low0, hi, minimum(hi, L - r1))
            more = open_ & (rest_hi >= rest_lo)
            if more.any():
                self._walk(sg, todo[more], rest_lo[more], rest_hi[more], los, wit)
        return los, np.where(sg.swap, 1.0 - wit, wit)

    def _prepare(self, a: np.ndarray, b: np.ndarray) -> tuple[_Segs, np.ndarray]:
        """Segment parameters in their marching frame, and the segments that can be blocked at all."""
        n = len(a)
        mul, sub, where, minimum, maximum, floor = np.multiply, np.subtract, np.where, np.minimum, np.maximum, np.floor
        uv = np.concatenate([a[:, :2], b[:, :2]], axis=1)
        uv -= self._origin4
        uv *= 1.0 / self.res  # (n, 4): u_a, v_a, u_b, v_b in grid units
        za, zb = a[:, 2], b[:, 2]
        virt_a = virt_b = keep = None
        if uv.min() < 0.0 or (uv - self._box).max() > 0.0:
            uv, za, zb, virt_a, virt_b, keep = self._clip_to_grid(uv, za, zb)
        d = np.abs(uv[:, 2:] - uv[:, :2])
        xmaj = d[:, 0] >= d[:, 1]
        swap = where(xmaj, uv[:, 2] < uv[:, 0], uv[:, 3] < uv[:, 1])
        case = xmaj * 2 + swap
        p0, q0, p1, q1 = uv[np.arange(n)[:, None], self._perm[case]].T  # p along the major axis, p1 >= p0
        sg = _Segs()
        sg.swap = swap
        sg.z0, sg.z1 = z0, z1 = where(swap, zb, za), where(swap, za, zb)
        sg.base = base = self._base[case]
        sg.length = length = sub(p1, p0)
        inv = 1.0 / maximum(length, 1e-12)  # zero-length segments are dropped below
        sg.c0 = c0 = floor(p0)
        sg.f = p0 - c0
        fp1 = floor(p1)
        sg.ncol = fp1 - c0 + 1.0
        sg.q0 = q0
        sg.mq = mq = mul(sub(q1, q0), inv)
        sg.mz = mz = mul(sub(z1, z0), inv)
        sg.ratio = mz / (mq + (mq == 0))  # dz/dq; unused where mq == 0 (a column then has one row)
        st = self.stride
        cell_0 = base + (floor(q0) + 1.0) * st + c0 + 1.0
        cell_1 = base + (floor(q1) + 1.0) * st + fp1 + 1.0
        if virt_a is not None:  # an end moved onto the grid's edge by clipping is not an endpoint cell
            cell_0 = where(where(swap, virt_b, virt_a), -1.0, cell_0)
            cell_1 = where(where(swap, virt_a, virt_b), -1.0, cell_1)
        sg.cell_0, sg.cell_1 = cell_0, cell_1
        # runs (s = p - p0, grid units) where the line is at or below the highest surface
        cross = (self.hmax - z0) / (mz + (mz == 0))  # unused where mz == 0
        sg.lo = lo = where(mz < 0, maximum(cross, 0.0), 0.0)
        hi = where(mz > 0, minimum(cross, length), length)
        dead = ((mz == 0) & (z0 > self.hmax)) | (length <= 0)
        if keep is not None:
            dead |= ~keep
        hi[dead] = -1.0
        sg.hi = hi
        return sg, (hi >= lo).nonzero()[0]

    def _clip_to_grid(self, uv: np.ndarray, za: np.ndarray, zb: np.ndarray) -> tuple[np.ndarray, ...]:
        """Liang-Barsky clip of the segments to the grid box (cells off the grid are open anyway)."""
        d = uv[:, 2:] - uv[:, :2]
        t0 = np.zeros(len(uv))
        t1 = np.ones(len(uv))
        for ax, lim in ((0, self.nx), (1, self.ny)):
            p, dd = uv[:, ax], d[:, ax]
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                ta, tb = (0.0 - p) / dd, (lim - p) / dd
            par = dd == 0
            out = par & ((p < 0) | (p > lim))
            t0 = np.maximum(t0, np.where(par, 0.0, np.minimum(ta, tb)))
            t1 = np.minimum(t1, np.where(par, 1.0, np.maximum(ta, tb)))
            t1 = np.where(out, -1.0, t1)
        keep = t1 >= t0
        t0c, t1c = np.where(keep, t0, 0.0), np.where(keep, t1, 0.0)
        new = np.concatenate([uv[:, :2] + d * t0c[:, None], uv[:, :2] + d * t1c[:, None]], axis=1)
        np.clip(new, 0.0, self._box, out=new)
        dz = zb - za
        box = self._box[:2]
        out_a = np.any((uv[:, :2] < 0) | (uv[:, :2] > box), axis=1)  # an end off the grid has no cell on it
        out_b = np.any((uv[:, 2:] < 0) | (uv[:, 2:] > box), axis=1)
        return new, za + dz * t0c, za + dz * t1c, out_a, out_b, keep

    def _column_hits(self, q_a: np.ndarray, q_b: np.ndarray, z_a: np.ndarray, z_b: np.ndarray, ratio: np.ndarray,
                     col: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Hit flags of the (one or two) cells a column run crosses, each against the lowest line height
        over its own part of the run; runs go from (q_a, z_a) to (q_b, z_b), ``ratio`` = dz/dq, ``col`` the
        padded column index (frame base included). Returns (hit_a, hit_b, cell_a, cell_b)."""
        f_a = np.floor(q_a)
        f_b = np.floor(q_b)
        # height where the run crosses into the next row (used only when the rows differ)
        z_x = z_a + (np.maximum(f_a, f_b) - q_a) * ratio
        z_x = np.where(f_a == f_b, z_b, z_x)
        f_a *= self.stride
        f_a += col
        f_b *= self.stride
        f_b += col
        i_a = f_a.astype(np.int64)
        i_b = f_b.astype(np.int64)
        flat = self.flat
        h_a = flat[i_a] >= np.minimum(z_a, z_x)
        h_b = flat[i_b] >= np.minimum(z_x, z_b)
        return h_a, h_b, i_a, i_b

    def _block(self, sg: _Segs, todo: np.ndarray, witness: np.ndarray | None, los: np.ndarray,
               wit: np.ndarray) -> np.ndarray:
        """Test small (n, c) blocks of columns: the first and last column of each segment (runs clipped,
        endpoint cells skipped) and, with a ``witness``, the inner columns around the previous blocking
        point. Marks the blocked segments; returns those still open that have inner columns to walk."""
        minimum, maximum = np.minimum, np.maximum
        L, f = sg.length[todo], sg.f[todo]
        last = sg.ncol[todo] - 1.0
        zero = np.zeros(len(todo))
        ks = [zero[:, None], last[:, None]]
        sa = [zero[:, None], maximum(last - f, 0.0)[:, None]]
        sb = [minimum(1.0 - f, L)[:, None], L[:, None]]
        has = None
        if witness is not None:
            w = witness[todo]
            has = w == w
            s_w = np.where(sg.swap[todo], 1.0 - w, w) * L
            k = np.floor(np.where(has, s_w, 0.0) + f)[:, None] + self._woff[None, :]
            k = minimum(maximum(k, 1.0), maximum(last - 1.0, 1.0)[:, None])
            ks.append(k)
            s_in = k - f[:, None]
            sa.append(s_in)
            sb.append(minimum(s_in + 1.0, L[:, None]))
        k = np.concatenate(ks, axis=1)
        s_a = np.concatenate(sa, axis=1)
        s_b = np.concatenate(sb, axis=1)
        mq, mz, q0, z0 = sg.mq[todo][:, None], sg.mz[todo][:, None], sg.q0[todo][:, None], sg.z0[todo][:, None]
        col = (sg.base[todo] + self.stride + sg.c0[todo] + 1.0)[:, None] + k
        ca, cb = sg.cell_0[todo][:, None], sg.cell_1[todo][:, None]
        h1, h2, i1, i2 = self._column_hits(q0 + s_a * mq, q0 + s_b * mq, z0 + s_a * mz, z0 + s_b * mz,
                                           sg.ratio[todo][:, None], col)
        he = (h1 & (i1 != ca) & (i1 != cb)) | (h2 & (i2 != ca) & (i2 != cb))
        if has is not None:
            he[:, 2:] &= has[:, None]
        blk = he.any(axis=1)
        if blk.any():
            rows = blk.nonzero()[0]
            j = he[rows].argmax(axis=1)
            los[todo[rows]] = False
            wit[todo[rows]] = 0.5 * (s_a[rows, j] + s_b[rows, j]) / maximum(L[rows], 1e-12)
        return todo[~blk & (last > 1.0)]

    def _walk(self, sg: _Segs, idx: np.ndarray, s_lo: np.ndarray, s_hi: np.ndarray, los: np.ndarray,
              wit: np.ndarray) -> np.ndarray:
        """One ragged gather over the inner columns (1 .. ncol-2) of segments ``idx`` that meet their run
        windows [s_lo, s_hi]; marks the blocked ones and returns a mask of those still open."""
        minimum, maximum, floor = np.minimum, np.maximum, np.floor
        f, L = sg.f[idx], sg.length[idx]
        k_lo = maximum(floor(s_lo + f), 1.0)
        cnt = maximum(minimum(floor(s_hi + f), sg.ncol[idx] - 2.0) - k_lo + 1.0, 0.0).astype(np.int64)
        ends = np.add.accumulate(cnt)
        first = ends - cnt
        total = int(ends[-1])
        if total == 0:
            return np.ones(len(idx), bool)
        g = self._arange(total)
        mq, mz = sg.mq[idx], sg.mz[idx]
        s_first = k_lo - f - first  # run at each column's entry is g + s_first (inner columns: no clipping)
        rmq = mq.repeat(cnt)
        q_in = g * rmq
        q_in += (sg.q0[idx] + s_first * mq).repeat(cnt)
        rmz = mz.repeat(cnt)
        z_in = g * rmz
        z_in += (sg.z0[idx] + s_first * mz).repeat(cnt)
        col = g + (sg.base[idx] + self.stride + sg.c0[idx] + k_lo + 1.0 - first).repeat(cnt)
        h1, h2, _, _ = self._column_hits(q_in, q_in + rmq, z_in, z_in + rmz, sg.ratio[idx].repeat(cnt), col)
        hit = np.zeros(total + 1, bool)
        h = hit[:total]
        np.logical_or(h1, h2, out=h)
        blk = np.logical_or.reduceat(hit, first)
        blk &= cnt > 0
        if blk.any():
            hp = h.nonzero()[0]
            fb = first[blk]
            k_hit = k_lo[blk] + (hp[hp.searchsorted(fb)] - fb)
            ib = idx[blk]
            los[ib] = False
            wit[ib] = (k_hit + 0.5 - f[blk]) / L[blk]
        return ~blk


def slope_los(maps: SlopeMap, points_m: np.ndarray,
              d2d_m: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(LoS (n_pt, n_e), inside (n_pt,)): ``z_p > z_e + D(e, p) S_e(cell(p))``, cells clipped to the block."""
    p = np.asarray(points_m, float).reshape(-1, 3)
    iy, ix, inside = maps.cell_of(p)
    s = np.moveaxis(maps.slopes, 0, -1)[iy, ix]  # (n_pt, n_e)
    e = maps.endpoints_m
    if d2d_m is None:
        d2d_m = np.hypot(p[:, None, 0] - e[None, :, 0], p[:, None, 1] - e[None, :, 1])
    return p[:, None, 2] > e[None, :, 2] + d2d_m * s, inside
