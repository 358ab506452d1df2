"""Deterministic synthetic runs (ticks and a static scene) for tests, benchmarks and demos."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from cosim.record.types import StaticScene, TickRecord

MODES = ("OFFBOARD", "OFFBOARD", "OFFBOARD", "RTL")


def synthetic_scene(n_uav: int = 4, n_gd: int = 50, n_site: int = 6, n_building: int = 40, seed: int = 0,
                    size_m: float = 1000.0) -> StaticScene:
    """A square city of ``size_m``: random boxes, BS sites with 3 sectors, GDs and UAV tasks."""
    rng = np.random.default_rng(seed)
    lo = rng.uniform(0, size_m - 40, (n_building, 2))
    wh = rng.uniform(10, 40, (n_building, 2))
    h = rng.uniform(8, 60, n_building)
    boxes = np.column_stack([lo, np.zeros(n_building), lo + wh, h])
    bs = np.column_stack([rng.uniform(0, size_m, (n_site, 2)), rng.uniform(20, 40, n_site)])
    gd = np.column_stack([rng.uniform(0, size_m, (n_gd, 2)), np.full(n_gd, 1.5)])
    start = np.column_stack([rng.uniform(0, size_m, (n_uav, 2)), np.full(n_uav, 60.0)])
    dest = np.column_stack([rng.uniform(0, size_m, (n_uav, 2)), np.full(n_uav, 80.0)])
    return StaticScene(bs_xyz=bs, sector_azimuth_deg=np.array([30.0, 150.0, 270.0]), building_boxes=boxes,
                       gd_xyz=gd, uav_dest=dest, uav_start=start)


def synthetic_ticks(n_ticks: int, scene: StaticScene, *, n_pd: int = 50, m: int = 5, n_action: int = 4,
                    tick_s: float = 1.0, t0_s: float = 0.0, seed: int = 1) -> Iterator[TickRecord]:
    """``n_ticks`` ticks of UAVs flying from start to destination over wandering pedestrians."""
    rng = np.random.default_rng(seed)
    n = len(scene.uav_dest)
    g = len(scene.gd_xyz)
    n_ant = len(scene.bs_xyz) * max(len(scene.sector_azimuth_deg), 1)
    pos = np.array(scene.uav_start, float) if len(scene.uav_start) == n else np.zeros((n, 3))
    pd = np.column_stack([rng.uniform(0, 1000, (n_pd, 2)), np.zeros(n_pd)])
    energy = np.zeros(n)
    for step in range(n_ticks):
        to_dest = scene.uav_dest - pos
        dist = np.linalg.norm(to_dest, axis=1, keepdims=True)
        vel = np.where(dist > 1e-9, to_dest / np.maximum(dist, 1e-9) * np.minimum(dist, 10.0 * tick_s), 0.0) / tick_s
        pos = pos + vel * tick_s
        energy = energy + 150.0 * tick_s + 2.0 * np.linalg.norm(vel, axis=1)
        pd = pd + np.column_stack([rng.normal(0, 1.2, (n_pd, 2)), np.zeros(n_pd)])
        dev = rng.integers(0, max(g, 1), (n, m))
        mask = rng.random((n, m)) < 0.8 if g else np.zeros((n, m), bool)
        split = rng.random((n, m)) * mask
        split = split / np.maximum(split.sum(axis=1, keepdims=True), 1e-12)
        sinr = rng.normal(8, 6, n)
        sinr[step % n] = -np.inf if step % 17 == 5 else sinr[step % n]
        yield TickRecord(
            t_s=t0_s + step * tick_s, step=step, uav_pos=pos, uav_vel=vel,
            uav_battery_frac=np.clip(1.0 - energy / 2.0e5, 0, 1), uav_energy_j=energy,
            uav_mode=np.array([MODES[(i + step // 50) % len(MODES)] for i in range(n)]),
            pd_xyz=pd.copy(), pd_ids=np.arange(n_pd) + 1000, gd_xyz=np.array(scene.gd_xyz, float),
            serving_antenna=rng.integers(-1, max(n_ant, 1), n) if n_ant else np.full(n, -1), sinr_ub_db=sinr,
            link_dev=dev, link_mask=mask, link_capacity_bps=rng.uniform(1e5, 2e7, (n, m)) * mask,
            power_split=split, action=rng.uniform(-1, 1, (n, n_action)),
            r=rng.normal(0, 1, n), r_hat=rng.normal(0, 1, n), qos=rng.uniform(0, 1, n))
