"""A tick packed straight from the simulation's own arrays, in one compiled pass.

:class:`GatherPacker` gives the bytes and layout :func:`cosim.record.sink.unpack_tick` reads, for the
:class:`~cosim.record.types.TickRecord` the co-simulation loop would otherwise build field by field and pack
(``TickPacker``): canonical dtypes (float64, int64, bool), each field padded to 8 bytes, in the record's field order.
The gathers the record needs are done in the same pass: the present pedestrians' rows, and each link slot's device
through the device map. Unpacked, the result equals ``tick.canonical()`` of that record exactly (tested), so the file
is the same; the main process does one call instead of ~30 array operations and a per-field plan.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: error codes of ``_pack`` (0 = packed)
_ERRORS = {
    1: "uav arrays: expected uav_pos/uav_vel (n, 3) and (n,) battery, energy, serving, SINR, r, r_hat, QoS",
    2: "links: expected connected, mask, capacity and split of one shape (n, m)",
    3: "pedestrians: a slot outside the pedestrian array",
    4: "links: a connected device outside the device map",
    5: "action: expected (n, a)",
    6: "gd_xyz / pd ids: expected (g, 3) and one id per present slot",
}


@njit(cache=True, nogil=True)
def _put_rows(out_f, o, a):  # pragma: no cover - compiled
    """A 2-D array's values, row by row, into ``out_f`` from word ``o``."""
    c = a.shape[1]
    for i in range(a.shape[0]):
        for j in range(c):
            out_f[o + c * i + j] = a[i, j]


@njit(cache=True, nogil=True)
def _pack(out_f, out_i, out_b, off, pos, vel, soc, ec, pd_all, slots, ids, gd, serving, sinr, connected, cm,
          dev_map, cap, split, action, r, r_hat, qos):  # pragma: no cover - compiled
    n = pos.shape[0]
    m = cm.shape[1]
    if (pos.shape[1] != 3 or vel.shape[0] != n or vel.shape[1] != 3 or soc.shape[0] != n or ec.shape[0] != n
            or serving.shape[0] != n or sinr.shape[0] != n or r.shape[0] != n or r_hat.shape[0] != n
            or qos.shape[0] != n or cm.shape[0] != n):
        return 1
    if (connected.shape[0] != n or connected.shape[1] != m or cap.shape[0] != n or cap.shape[1] != m
            or split.shape[0] != n or split.shape[1] != m):
        return 2
    if action.shape[0] != n:
        return 5
    k = slots.shape[0]
    if ids.shape[0] != k or gd.shape[1] != 3:
        return 6
    n_pd = pd_all.shape[0]
    n_dev = dev_map.shape[0]
    # (field order: TickRecord's array fields; offsets in 8-byte words, the mask's in bytes. An index is checked
    # where it is used, before the read; on an error code the caller discards the buffer)
    _put_rows(out_f, off[0], pos)
    _put_rows(out_f, off[1], vel)
    o, o2 = off[2], off[3]
    for i in range(n):
        out_f[o + i] = soc[i]
        out_f[o2 + i] = ec[i]
    o, o2 = off[4], off[5]
    for j in range(k):
        s = slots[j]
        if s < 0 or s >= n_pd:
            return 3
        for d in range(3):
            out_f[o + 3 * j + d] = pd_all[s, d]
        out_i[o2 + j] = ids[j]
    _put_rows(out_f, off[6], gd)
    o, o2 = off[7], off[8]
    for i in range(n):
        out_i[o + i] = serving[i]
        out_f[o2 + i] = sinr[i]
    o, ob, oc, os_ = off[9], off[10], off[11], off[12]
    for i in range(n):
        for j in range(m):
            c = connected[i, j] if cm[i, j] else -1
            if c < 0:
                c += n_dev
            if c < 0 or c >= n_dev:
                return 4
            out_i[o + m * i + j] = dev_map[c]
            out_b[ob + m * i + j] = cm[i, j]
            out_f[oc + m * i + j] = cap[i, j]
            out_f[os_ + m * i + j] = split[i, j]
    _put_rows(out_f, off[13], action)
    o, o2, o3 = off[14], off[15], off[16]
    for i in range(n):
        out_f[o + i] = r[i]
        out_f[o2 + i] = r_hat[i]
        out_f[o3 + i] = qos[i]
    return 0


_F8, _I8, _B1 = np.dtype(np.float64).str, np.dtype(np.int64).str, np.dtype(bool).str


class GatherPacker:
    """Packs ticks for ``unpack_tick`` from the simulation's arrays; one layout object per (n, k, g, m, a)."""

    def __init__(self) -> None:
        self._plans: dict[tuple[int, int, int, int, int], tuple[tuple, np.ndarray, int]] = {}

    def pack(self, pos, vel, soc, ec, pd_all, slots, ids, gd, serving, sinr, connected, cm, dev_map, cap, split,
             action, r, r_hat, qos) -> tuple[tuple, np.ndarray]:
        """(layout, buffer): the record whose fields are ``pos`` .. ``qos`` with ``pd_xyz = pd_all[slots]`` and
        ``link_dev = dev_map[where(cm, connected, -1)]``, packed (the buffer read-only, a new one per call). All
        arrays C-contiguous numpy arrays of a bool, integer or float dtype; raises ValueError on a shape or index
        that does not fit."""
        n, k, g = pos.shape[0], slots.shape[0], gd.shape[0]
        m = cm.shape[1] if cm.ndim == 2 else -1
        a = action.shape[1] if action.ndim == 2 else -1
        key = (n, k, g, m, a)
        plan = self._plans.get(key)
        if plan is None:
            if m < 0 or a < 0:
                raise ValueError(f"links and action: expected 2-D arrays, got {cm.shape} and {action.shape}")
            plan = self._plan(key)
        layout, off, words = plan
        buf = np.zeros(words, np.float64)
        code = _pack(buf, buf.view(np.int64), buf.view(np.bool_), off, pos, vel, soc, ec, pd_all, slots, ids, gd,
                     serving, sinr, connected, cm, dev_map, cap, split, action, r, r_hat, qos)
        if code:
            raise ValueError(_ERRORS[code])
        buf.flags.writeable = False
        return layout, buf

    def _plan(self, key: tuple[int, int, int, int, int]) -> tuple[tuple, np.ndarray, int]:
        n, k, g, m, a = key
        fields = (((n, 3), _F8), ((n, 3), _F8), ((n,), _F8), ((n,), _F8), ((k, 3), _F8), ((k,), _I8),
                  ((g, 3), _F8), ((n,), _I8), ((n,), _F8), ((n, m), _I8), ((n, m), _B1), ((n, m), _F8),
                  ((n, m), _F8), ((n, a), _F8), ((n,), _F8), ((n,), _F8), ((n,), _F8))
        layout, off, at = [], [], 0  # at: bytes
        for shape, dt in fields:
            size = int(np.prod(shape)) * (1 if dt == _B1 else 8)
            layout.append((dt, shape))
            off.append(at if dt == _B1 else at // 8)
            at += -(-size // 8) * 8
        if len(self._plans) >= 256:
            self._plans.clear()
        plan = (tuple(layout), np.array(off, np.int64), at // 8)
        self._plans[key] = plan
        return plan


__all__ = ["GatherPacker"]
