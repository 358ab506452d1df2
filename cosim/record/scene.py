"""Cheap-to-draw building boxes from a DSM, for the static scene of a recording."""

from __future__ import annotations

import math

import numpy as np

from cosim.world.dsm import BUILDING_MIN_M, DSM


def _tile_boxes(dsm: DSM, mask: np.ndarray, t: int) -> np.ndarray:
    ny, nx = mask.shape
    ty, tx = -(-ny // t), -(-nx // t)
    pad = ((0, ty * t - ny), (0, tx * t - nx))
    m4 = np.pad(mask, pad).reshape(ty, t, tx, t)
    occupied = m4.any(axis=(1, 3))
    if not occupied.any():
        return np.zeros((0, 6))
    rows = m4.any(axis=3)  # (ty, t, tx)
    cols = m4.any(axis=1)  # (ty, tx, t)
    r0 = rows.argmax(axis=1)
    r1 = t - 1 - rows[:, ::-1, :].argmax(axis=1)
    c0 = cols.argmax(axis=2)
    c1 = t - 1 - cols[:, :, ::-1].argmax(axis=2)
    top = np.pad(np.where(mask, dsm.surface_m, -np.inf), pad, constant_values=-np.inf).reshape(ty, t, tx, t)
    base = np.pad(np.where(mask, dsm.ground_m, np.inf), pad, constant_values=np.inf).reshape(ty, t, tx, t)
    top = top.max(axis=(1, 3))
    base = base.min(axis=(1, 3))
    iy, ix = np.nonzero(occupied)  # row-major: deterministic order
    res = dsm.res_m
    x0 = dsm.x0_m + (ix * t + c0[iy, ix]) * res
    x1 = dsm.x0_m + (ix * t + c1[iy, ix] + 1) * res
    y0 = dsm.y0_m + (iy * t + r0[iy, ix]) * res
    y1 = dsm.y0_m + (iy * t + r1[iy, ix] + 1) * res
    return np.column_stack([x0, y0, base[iy, ix], x1, y1, top[iy, ix]]).astype(np.float64)


def boxes_from_dsm(dsm: DSM, max_boxes: int = 400, min_height_m: float = BUILDING_MIN_M,
                   tile_m: float = 10.0) -> np.ndarray:
    """At most ``max_boxes`` boxes ``(x0, y0, z0, x1, y1, z1)`` covering the DSM's buildings.

    The grid is cut into square tiles, starting at ``tile_m`` and doubling until few enough tiles
    hold building cells (object height >= ``min_height_m``); each such tile gives the bounding box of
    its building cells, from their lowest ground to their highest surface.
    """
    if max_boxes < 1:
        raise ValueError(f"max_boxes: expected >= 1, got {max_boxes}")
    mask = dsm.object_height_m >= min_height_m
    t = max(1, int(math.ceil(tile_m / dsm.res_m)))
    limit = max(dsm.shape)
    while True:
        boxes = _tile_boxes(dsm, mask, t)
        if len(boxes) <= max_boxes or t >= limit:
            return boxes[:max_boxes]
        t *= 2


def static_scene_from_world(world, gd_xyz: np.ndarray, uav_start: np.ndarray, uav_dest: np.ndarray,
                            max_boxes: int = 400):
    """The :class:`~cosim.record.types.StaticScene` of a loaded ``cosim.world.world.World``."""
    from cosim.record.types import StaticScene

    return StaticScene(bs_xyz=world.sites.site_xyz_m, sector_azimuth_deg=world.sites.sector_azimuth_deg,
                       building_boxes=boxes_from_dsm(world.dsm, max_boxes=max_boxes), gd_xyz=gd_xyz,
                       uav_dest=uav_dest, uav_start=uav_start).normalized()
