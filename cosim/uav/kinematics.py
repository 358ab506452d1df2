"""UAV kinematics: velocity limits and integration in the local frame (x east, y north, z up)."""

from __future__ import annotations

import numpy as np


def clip_velocity(v: np.ndarray, v_max_h: float, v_max_z: float) -> np.ndarray:
    """Scale the horizontal part to at most ``v_max_h`` (keeping its direction) and clip v_z."""
    v = np.array(v, float, copy=True).reshape(-1, 3)
    vh = np.hypot(v[:, 0], v[:, 1])
    scale = np.where(vh > v_max_h, v_max_h / np.maximum(vh, 1e-12), 1.0)
    v[:, :2] *= scale[:, None]
    v[:, 2] = np.minimum(np.maximum(v[:, 2], -v_max_z), v_max_z)  # = np.clip, cheaper on small arrays
    return v


def integrate(pos: np.ndarray, v: np.ndarray, dt_s: float, box: tuple[float, float, float, float] | None = None,
              z_range: tuple[float, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Positions after ``dt_s`` at constant velocity, clipped to the box (x_min, y_min, x_max, y_max)
    and altitude range; returns (new positions (n, 3), clipped (n,) bool)."""
    p = np.asarray(pos, float).reshape(-1, 3) + np.asarray(v, float).reshape(-1, 3) * dt_s
    q = p.copy()
    if box is not None:
        q[:, 0] = np.clip(q[:, 0], box[0], box[2])
        q[:, 1] = np.clip(q[:, 1], box[1], box[3])
    if z_range is not None:
        q[:, 2] = np.clip(q[:, 2], z_range[0], z_range[1])
    return q, np.any(q != p, axis=1)
