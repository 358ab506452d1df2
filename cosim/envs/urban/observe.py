"""The urban observation o_{i,k} (paper, "MDP for Urban Application"), normalised, and the measures it and the
reward share (distances to the destination and the closest UAV, SINR_U-B, Q_S).

docs/ENVIRONMENT.md, "Spaces": the slices of :func:`obs_layout` and their scales.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cosim.config import Scenario
from cosim.envs.urban.reward import secondary_reward
from cosim.radio.model import RadioTick

OBS_CLIP = 10.0


def obs_layout(m: int, feature_dim: int) -> tuple[dict[str, slice], int]:
    """The named slices of the observation vector for m device slots, and its length."""
    layout: dict[str, slice] = {}
    off = 0
    for name, size in (("position", 3), ("destination", 3), ("distance", 1), ("closest_uav", 3),
                       ("closest_distance", 1), ("sinr_ub", 1), ("devices", 5 * m), ("features", feature_dim)):
        layout[name] = slice(off, off + size)
        off += size
    return layout, off


@dataclass(frozen=True)
class AreaScale:
    """A map's normalisation: positions relative to the area centre / half size (z / z_max), distances / size."""

    centre: np.ndarray  # (3,) m: the area's centre at z = 0
    half: np.ndarray  # (3,) m: half the area's extent, and the altitude ceiling
    size_m: float  # the area's larger side
    d_end_m: float  # the arrival radius

    @classmethod
    def of(cls, sc: Scenario) -> AreaScale:
        x0, y0, x1, y1 = sc.area.bounds
        return cls(np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0]),
                   np.array([(x1 - x0) / 2, (y1 - y0) / 2, sc.uavs.altitude_max_m]),
                   max(x1 - x0, y1 - y0), sc.episode.d_end_m)


def measure(pos: np.ndarray, dest: np.ndarray, alive: np.ndarray, sinr_ub_db: np.ndarray,
            link_utility: np.ndarray, sinr_clip_db: float) -> dict[str, np.ndarray]:
    """The per-UAV measures (n,) at the positions ``pos`` (n, 3): ``d_D`` (3D distance to the destination, m),
    ``h_d`` (height difference to it, m), ``sinr`` (SINR_U-B clipped at +-sinr_clip_db, dB), ``qos`` (Q_S),
    ``d_u`` (distance to the closest flying UAV, m; inf if none) and ``closest`` (its index)."""
    d = dest - pos
    d_D = np.sqrt(np.add.reduce(d * d, axis=1))  # = np.linalg.norm(d, axis=1), without its overhead
    h_d = np.abs(d[:, 2])
    sinr = np.minimum(np.maximum(sinr_ub_db, -sinr_clip_db), sinr_clip_db)
    diff = pos[:, None, :] - pos[None, :, :]
    diff *= diff
    dist = np.sqrt(np.add.reduce(diff, axis=2))
    dist = np.where(alive[None, :] & ~np.eye(len(pos), dtype=bool), dist, np.inf)  # (not a UAV to itself)
    closest = dist.argmin(axis=1)
    d_u = np.minimum.reduce(dist, axis=1)  # = dist[i, closest[i]]
    return {"d_D": d_D, "h_d": h_d, "sinr": sinr, "qos": secondary_reward(link_utility), "d_u": d_u,
            "closest": closest}


def destination_direction(rel_m: np.ndarray, d_D_m: np.ndarray, d_end_m: float,
                          size_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The "direction" encoding of the destination: the vector to it (n, 3) / max(d_D, d_end) (a unit vector,
    shrinking to |.| = d_D / d_end inside d_end) and log(1 + d_D / d_end) / log(1 + size / d_end) (n,)."""
    return rel_m / np.maximum(d_D_m, d_end_m)[:, None], np.log1p(d_D_m / d_end_m) / np.log1p(size_m / d_end_m)


def observe(layout: dict[str, slice], obs_dim: int, area: AreaScale, destination_obs: str, pos: np.ndarray,
            dest: np.ndarray, alive: np.ndarray, q: dict[str, np.ndarray], tick: RadioTick, dev_xyz: np.ndarray,
            features: np.ndarray) -> np.ndarray:
    """The observations (n, obs_dim) float32, clipped at +-OBS_CLIP; rows of finished UAVs are 0.

    ``q``: :func:`measure` at ``pos``; ``tick``: the radio tick at ``pos`` (connected devices, path loss);
    ``dev_xyz``: all devices' positions (GDs then PD slots); ``features``: the F_env slots (n, feature_dim)."""
    n = len(pos)
    m = tick.connected_mask.shape[1]
    scale = area.size_m
    obs = np.zeros((n, obs_dim), np.float32)
    obs[:, layout["position"]] = (pos - area.centre) / area.half
    if destination_obs == "direction":
        # resolution where it matters (near arrival) instead of d_D / size (10 m = 0.0125)
        u, dist = destination_direction(dest - pos, q["d_D"], area.d_end_m, scale)
        obs[:, layout["destination"]] = u
        obs[:, layout["distance"]] = dist[:, None]
    else:
        obs[:, layout["destination"]] = (dest - area.centre) / area.half
        obs[:, layout["distance"]] = (q["d_D"] / scale)[:, None]
    j = q["closest"]
    has = np.isfinite(q["d_u"])
    rel = np.where(has[:, None], pos.take(j, axis=0) - pos, 0.0)  # (take: a cheaper pos[j])
    obs[:, layout["closest_uav"]] = rel / scale
    obs[:, layout["closest_distance"]] = np.where(has, np.minimum(q["d_u"], scale) / scale, 1.0)[:, None]
    obs[:, layout["sinr_ub"]] = (q["sinr"] / 20.0)[:, None]
    # the m device slots (relative position, path loss, mask), written in place: (n, m, 5) view of obs
    dev = obs[:, layout["devices"]]
    dev.shape = (n, m, 5)  # a view (raises rather than copy)
    cm = tick.connected_mask
    dev[..., :3] = np.where(cm[..., None], dev_xyz.take(np.where(cm, tick.connected, 0), axis=0) - pos[:, None, :],
                            0.0) / scale
    dev[..., 3] = np.where(cm, (tick.link_pathloss_db - 100.0) / 50.0, 0.0)  # NaN on unused slots: masked
    dev[..., 4] = cm
    obs[:, layout["features"]] = features
    np.maximum(obs, -OBS_CLIP, out=obs)
    np.minimum(obs, OBS_CLIP, out=obs)
    obs[~alive] = 0.0  # finished UAVs (seen only with keep_finished, or on their last step)
    return obs
