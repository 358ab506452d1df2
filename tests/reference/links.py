"""Numpy reference of :func:`cosim.radio.links.associate` (a compiled top-m selection): a stable argsort."""

from __future__ import annotations

import numpy as np


def associate(rx_dbm: np.ndarray, active: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """The m strongest finite active entries per row by ``np.argsort(-rx, kind="stable")``; -1, False elsewhere."""
    rx = np.where(np.asarray(active, bool)[None, :], rx_dbm, -np.inf)
    n_uav, n_dev = rx.shape
    if n_dev == 0:
        return np.full((n_uav, m), -1), np.zeros((n_uav, m), bool)
    order = np.argsort(-rx, axis=1, kind="stable")[:, :m]
    mask = np.isfinite(rx[np.arange(n_uav)[:, None], order])
    idx = np.where(mask, order, -1)
    if idx.shape[1] < m:
        idx = np.concatenate([idx, np.full((n_uav, m - idx.shape[1]), -1)], axis=1)
        mask = np.concatenate([mask, np.zeros((n_uav, m - mask.shape[1]), bool)], axis=1)
    return idx, mask
