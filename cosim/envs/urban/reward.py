"""The urban rewards: the primary reward r term by term, and the secondary reward r_hat.

Paper, "MDP for Urban Application", eq. r_{i,k}:

    r = alpha_1 (d_D(k) - d_D(k+1)) + alpha_2 (h_d(k) - h_d(k-1)) + alpha_3 (SINR_U-B(k+1) - SINR_U-B(k))
      + alpha_4 (EC(k) - EC(k+1)) + alpha_5 (Q_S(k) - Q_S(k+1)) + alpha_6 P(k) + alpha_7 (d_u(k) - d_u(k+1))

with cosim's deviations R1-R4 (docs/DEVIATIONS.md): alpha_5 and alpha_7 with the sign that serves the task
(alpha_7 saturated at d_safe), alpha_2 on the same one-step difference as the others, and the time and terminal
terms. The SEC reward r_hat is the UAV's overall QoS Q_S(k+1). Every function maps (n_uav,) arrays to an
(n_uav,) array of the unweighted term; :func:`weighted_terms` stacks them and weighs them by name with
``RewardWeights`` (:func:`reward_terms`: the same by name) and :func:`total` sums them into r. k is the step before
the move, k+1 after it.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from cosim.envs.urban.config import RewardWeights, UrbanConfig
from cosim.envs.urban.events import StepEvents

#: the terms of r in the order they are summed (the names of :class:`RewardWeights`' fields)
TERMS = ("progress", "height", "sinr", "energy", "qos", "risk", "separation", "time", "arrival", "crash", "battery",
         "out_of_box")


def progress(d_D_prev_m: np.ndarray, d_D_m: np.ndarray) -> np.ndarray:
    """alpha_1's term d_D(k) - d_D(k+1): metres closer to the destination (3D distance)."""
    return d_D_prev_m - d_D_m


def height(h_d_prev_m: np.ndarray, h_d_m: np.ndarray) -> np.ndarray:
    """alpha_2's term h_d(k) - h_d(k+1) (deviation R2): metres closer to the destination's altitude."""
    return h_d_prev_m - h_d_m


def sinr_change(sinr_prev_db: np.ndarray, sinr_db: np.ndarray) -> np.ndarray:
    """alpha_3's term SINR_U-B(k+1) - SINR_U-B(k) in dB (both clipped at +-sinr_clip_db by the caller)."""
    return sinr_db - sinr_prev_db


def energy_kj(energy_j: np.ndarray) -> np.ndarray:
    """alpha_4's term EC(k) - EC(k+1), EC the energy consumed so far: minus this step's energy in kJ."""
    return -(energy_j / 1000.0)


def qos_change(qos_prev: np.ndarray, qos: np.ndarray) -> np.ndarray:
    """alpha_5's term Q_S(k+1) - Q_S(k) (deviation R1): the change of the overall QoS."""
    return qos - qos_prev


def collision_risk(d_u_m: np.ndarray, z_m: np.ndarray, z_surface_m: np.ndarray, collision_m: float,
                   safe_separation_m: float, clearance_m: float) -> np.ndarray:
    """alpha_6's term P(k+1) in [0, 1]: the larger of the UAV proximity (1 at ``collision_m`` from the closest
    UAV, 0 at ``safe_separation_m``, linear between) and the building proximity (1 at the surface under the move,
    ``z_surface_m``, 0 at ``clearance_m`` above it)."""
    p_uav = np.minimum(np.maximum(1.0 - (d_u_m - collision_m) / (safe_separation_m - collision_m), 0.0), 1.0)
    p_bld = np.minimum(np.maximum(1.0 - (z_m - z_surface_m) / clearance_m, 0.0), 1.0)
    return np.maximum(p_uav, p_bld)


def separation(d_u_prev_m: np.ndarray, d_u_m: np.ndarray, safe_separation_m: float) -> np.ndarray:
    """alpha_7's term min(d_u, d_safe)(k+1) - min(d_u, d_safe)(k) (deviation R3): metres further from the closest
    UAV, indifferent beyond d_safe (d_u = inf when no other UAV flies)."""
    return np.minimum(d_u_m, safe_separation_m) - np.minimum(d_u_prev_m, safe_separation_m)


def secondary_reward(link_utility: np.ndarray) -> np.ndarray:
    """r_hat = Q_S(k+1), the UAV's overall QoS: the sum of its m link utilities (n_uav, m) -> (n_uav,)
    (``cosim.radio.qos``; 0 on unused slots)."""
    return np.add.reduce(link_utility, axis=1)  # (= .sum(axis=1), without its wrapper)


def weighted_terms(cfg: UrbanConfig, prev: dict[str, np.ndarray], cur: dict[str, np.ndarray], energy_j: np.ndarray,
                   z_m: np.ndarray, z_surface_m: np.ndarray, flying: np.ndarray, ev: StepEvents) -> np.ndarray:
    """The terms of r weighted by name with ``cfg.reward``: (len(TERMS), n_uav), one row per term in :data:`TERMS`
    order.

    ``prev`` / ``cur``: the measures at k / k+1 (``d_D``, ``h_d``, ``sinr``, ``qos``, ``d_u``:
    :func:`cosim.envs.urban.observe.measure`); ``energy_j``: this step's energy; ``z_m``: the altitude at k+1;
    ``z_surface_m``: the surface under the move (:func:`cosim.envs.urban.events.max_surface_along`); ``flying``:
    the UAVs flying at k (the time term: 1 per step; the caller zeroes the other UAVs' terms); ``ev``: the step's
    events (the terminal terms: 1 at the event; leaving the box counts only without a crash)."""
    d_safe = cfg.safe_separation_m
    crash = ev.crash
    unweighted = np.array([
        progress(prev["d_D"], cur["d_D"]),
        height(prev["h_d"], cur["h_d"]),
        sinr_change(prev["sinr"], cur["sinr"]),
        energy_kj(energy_j),
        qos_change(prev["qos"], cur["qos"]),
        collision_risk(cur["d_u"], z_m, z_surface_m, cfg.uav_collision_m, d_safe, cfg.building_clearance_m),
        separation(prev["d_u"], cur["d_u"], d_safe),
        flying,  # time
        ev.arrived,
        crash,
        ev.battery,
        ev.out_of_box & ~crash,
    ], dtype=np.float64)
    return weight_column(cfg.reward) * unweighted


def weight_column(w: RewardWeights) -> np.ndarray:
    """The weights of :data:`TERMS`, by name, as a (len(TERMS), 1) column."""
    return np.array([[getattr(w, name)] for name in TERMS])


def reward_terms(cfg: UrbanConfig, prev: dict[str, np.ndarray], cur: dict[str, np.ndarray], energy_j: np.ndarray,
                 z_m: np.ndarray, z_surface_m: np.ndarray, flying: np.ndarray, ev: StepEvents) -> dict[str, np.ndarray]:
    """The rows of :func:`weighted_terms` by name (:data:`TERMS` order), each (n_uav,)."""
    return dict(zip(TERMS, weighted_terms(cfg, prev, cur, energy_j, z_m, z_surface_m, flying, ev), strict=True))


def total(terms: Mapping[str, np.ndarray] | np.ndarray) -> np.ndarray:
    """r = the sum of the weighted terms (by name, or :func:`weighted_terms`' rows), added one after the other in
    order (so r is the same float as ``sum(breakdown.values())`` of one UAV's breakdown; ``np.add.reduce`` would
    not keep that order)."""
    rows = np.asarray(list(terms.values())) if isinstance(terms, Mapping) else terms
    return np.add.accumulate(rows, axis=0)[-1]
