"""Actions -> what the env applies: the velocity (n, 3) m/s ENU and the power split delta (n, m).

Two ways in: :func:`action_matrix`, :func:`velocity_from_action` and :func:`power_split` for the normalised
action ``a`` in ``Box(-1, 1, (3 + m,))`` (``UrbanEnv.step``); :func:`clip_setpoints` for a velocity and split
given directly (``UrbanEnv.apply``, the MAVLink path). docs/ENVIRONMENT.md, "Spaces".
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from cosim.envs.urban.config import ActionError
from cosim.uav.kinematics import clip_velocity


def action_matrix(actions: Mapping[str, np.ndarray], index: Mapping[str, int], width: int,
           agents: Sequence[str]) -> np.ndarray:
    """Actions by agent -> rows (len(agents), width) in ``index`` order, clipped to [-1, 1]; rows of agents
    without an action are 0. The first bad action in dict order raises :class:`ActionError` (a NaN/inf before a
    wrong shape or an unknown agent is reported first)."""
    act = np.zeros((len(agents), width))
    seen: list[tuple[str, np.ndarray]] = []
    for a, v in actions.items():
        i = index.get(a)
        if i is None or (arr := np.asarray(v, dtype=np.float64).reshape(-1)).shape != (width,):
            _check_finite(seen)
            if i is None:
                raise ActionError(f"unknown agent {a!r} (agents: {', '.join(agents)})")
            raise ActionError(f"action of {a}: expected shape ({width},), got {np.shape(v)}")
        act[i] = arr
        seen.append((a, arr))
    if not np.isfinite(act).all():
        _check_finite(seen)
    return np.minimum(np.maximum(act, -1.0), 1.0)


def _check_finite(seen: list[tuple[str, np.ndarray]]) -> None:
    """ActionError for the first (agent, action) pair holding NaN or inf."""
    for a, arr in seen:
        if not np.isfinite(arr).all():
            raise ActionError(f"action of {a} contains NaN or inf: {arr.tolist()}")


def velocity_from_action(act_xyz: np.ndarray, alive: np.ndarray, v_xy_mps: float, v_z_mps: float) -> np.ndarray:
    """``a[:3] * (v_xy, v_xy, v_z)``, the horizontal speed then capped at v_xy; 0 for finished UAVs."""
    vel = clip_velocity(act_xyz * np.array([v_xy_mps, v_xy_mps, v_z_mps]), v_xy_mps, v_z_mps)
    return np.where(alive[:, None], vel, 0.0)


def masked_softmax(logits: np.ndarray) -> np.ndarray:
    """Row-wise softmax over the finite entries; all-masked rows give zeros."""
    z = np.where(np.isfinite(logits), logits, -np.inf)
    mx = np.maximum.reduce(z, axis=1, keepdims=True)  # (= z.max(axis=1, keepdims=True), without its wrapper)
    mx = np.where(np.isfinite(mx), mx, 0.0)
    e = np.exp(z - mx)  # exactly 0 on the masked entries (exp(-inf))
    s = np.add.reduce(e, axis=1, keepdims=True)
    return e / np.where(s > 0, s, 1.0)  # all-masked rows: 0 / 1


def power_split(act_logits: np.ndarray, connected: np.ndarray, logit_scale: float, epsilon: float) -> np.ndarray:
    """delta = epsilon * softmax(logit_scale * a[3:]) over the connected slots (strongest first), 0 elsewhere."""
    return masked_softmax(np.where(connected, logit_scale * act_logits, -np.inf)) * epsilon


def clip_setpoints(vel_enu: np.ndarray, split: np.ndarray, alive: np.ndarray, connected: np.ndarray,
                   v_xy_mps: float, v_z_mps: float) -> tuple[np.ndarray, np.ndarray]:
    """A velocity (n, 3) and split (n, m) given directly: the velocity clipped to the limits
    (:func:`~cosim.uav.kinematics.clip_velocity`), 0 for finished UAVs; the split as given on the connected slots
    (NaN -> 0, +-inf -> the largest float), 0 elsewhere. A non-finite velocity raises :class:`ActionError`."""
    if not np.isfinite(vel_enu).all():
        raise ActionError("velocity setpoints must be finite")
    v = np.where(alive[:, None], clip_velocity(vel_enu, v_xy_mps, v_z_mps), 0.0)
    s = np.where(connected, split, 0.0)
    if not np.isfinite(s).all():  # (rare: np.nan_to_num costs as much as the rest)
        s = np.nan_to_num(s)
    return v, s
