"""The urban application as a PettingZoo ``ParallelEnv``: multi-UAV package delivery with MEC service.

Paper, "Urban Application Overview/Model Design" and "MDP for Urban Application". Each UAV ``uav_i``
flies from its origin to its destination (the primary task, PRI) while serving up to m IoT devices
(GDs, then the SUMO pedestrians' PDs) with its power split (the secondary task, SEC).

Per step and UAV:

- **action** ``a`` in ``Box(-1, 1, (3 + m,))``: ``a[:3] * (v_xy, v_xy, v_z)`` is the velocity (m/s,
  ENU; the horizontal speed is then capped at ``v_xy``), ``a[3:]`` are power-split logits for the
  connected slots, strongest first; the split is ``epsilon * softmax(logit_scale * a[3:])`` over the
  connected slots (paper eq. for delta, sum = epsilon) (:mod:`.actions`).
- **observation** (the paper's o_{i,k}, normalised, ``Box(-OBS_CLIP, OBS_CLIP)``): own position, the
  destination, the distance to it, the closest UAV (relative position and distance), SINR_U-B, the m
  connected devices (relative position, path loss, mask), then ``feature_dim`` slots for F_env (zeros
  unless a feature model fills them with :meth:`UrbanEnv.set_features`). :attr:`UrbanEnv.obs_layout`
  names the slices (:mod:`.observe`).
- **rewards**: the primary reward r with the paper's seven terms plus the time and terminal terms, each a named
  function in :mod:`.reward` weighted by :class:`RewardWeights`; ``infos[agent]["reward_terms"]`` holds the
  weighted terms (their sum is r), ``infos[agent]["reward_secondary"]`` the secondary reward r_hat = the UAV's QoS.

The env owns the clock: one step = one SUMO step = ``tick_s``. UAVs that arrive, crash, run out of
battery or leave the task box terminate and leave ``agents`` (:mod:`.events`); all are truncated at T_end.
Modules: :mod:`.env` (the class: maps, SUMO session, radio, reset / step / apply), :mod:`.config`,
:mod:`.map_state`, :mod:`.actions`, :mod:`.observe`, :mod:`.events`, :mod:`.reward`, :mod:`.metrics`.
"""

from __future__ import annotations

from typing import Any

from cosim.envs.urban.config import (
    DESTINATION_OBS,
    ActionError,
    RewardWeights,
    UrbanConfig,
    env_config_dict,
    urban_config_from_dict,
)
from cosim.envs.urban.env import UrbanEnv
from cosim.envs.urban.events import StepEvents
from cosim.envs.urban.map_state import MapState
from cosim.envs.urban.metrics import EpisodeMetrics
from cosim.envs.urban.observe import OBS_CLIP
from cosim.envs.urban.reward import TERMS as REWARD_TERMS


def parallel_env(**kwargs: Any) -> UrbanEnv:
    """PettingZoo-style factory: ``parallel_env()`` is the default map ``city-0``."""
    return UrbanEnv(**kwargs)


__all__ = ["DESTINATION_OBS", "OBS_CLIP", "REWARD_TERMS", "ActionError", "EpisodeMetrics", "MapState",
           "RewardWeights", "StepEvents", "UrbanConfig", "UrbanEnv", "env_config_dict", "parallel_env",
           "urban_config_from_dict"]
