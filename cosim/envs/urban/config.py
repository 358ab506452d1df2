"""The urban env's parameters: the reward weights (alpha_1..alpha_7 and the terminal terms) and the env config."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from cosim.errors import CosimError

#: how the destination enters the observation (docs/ENVIRONMENT.md, "Spaces")
DESTINATION_OBS = ("direction", "absolute")


class ActionError(CosimError, ValueError):
    """An action that cannot be applied (NaN, wrong shape, unknown agent)."""


@dataclass(frozen=True)
class RewardWeights:
    """The weights of the paper's reward r (eq. r_{i,k}, "MDP for Urban Application") and of the terminal terms,
    by the name of the term they weigh in :mod:`cosim.envs.urban.reward` (docs/ENVIRONMENT.md, "Rewards").

    r = progress (d_D(k) - d_D(k+1))                                alpha_1, per metre
      + height (h_d(k) - h_d(k+1))                                  alpha_2, per metre
      + sinr (SINR(k+1) - SINR(k))                                  alpha_3, per dB (clipped at sinr_clip_db)
      + energy (EC(k) - EC(k+1))                                    alpha_4, per kJ used this step
      + qos (Q_S(k+1) - Q_S(k))                                     alpha_5 (sum of link utilities)
      + risk P(k+1)                                                 alpha_6 < 0, P in [0, 1]
      + separation (min(d_u, d_safe)(k+1) - min(d_u, d_safe)(k))    alpha_7, per metre
      + time + arrival + crash + battery + out_of_box               per step flying; once, at the event
    """

    progress: float = 1.0
    height: float = 0.2
    sinr: float = 0.05
    energy: float = 0.5
    qos: float = 1.0
    risk: float = -2.0
    separation: float = 0.2
    arrival: float = 100.0
    crash: float = -100.0
    battery: float = -100.0
    out_of_box: float = -100.0
    time: float = -0.1  # per step, for each UAV still flying (the PRI task minimises completion time)


@dataclass(frozen=True)
class UrbanConfig:
    """Env parameters that are not part of a map (scenario files hold the map's)."""

    v_xy_mps: float | None = None  # horizontal speed limit; default: the UAV type's v_max_h
    v_z_mps: float | None = None  # vertical speed limit; default: the UAV type's v_max_z
    energy_model: str = "zeng"  # flight power: zeng | paper | paper-printed (cosim.uav.energy)
    logit_scale: float = 3.0
    uav_collision_m: float = 5.0  # closer than this: both UAVs crash
    safe_separation_m: float = 30.0  # d_safe of the separation term and the risk penalty
    building_clearance_m: float = 10.0  # risk penalty ramps up when closer than this above the DSM
    sinr_clip_db: float = 40.0
    feature_dim: int = 0
    reward: RewardWeights = field(default_factory=RewardWeights)
    radio: dict[str, Any] = field(default_factory=dict)  # RadioParams overrides (e.g. shadowing=True)
    sumo_demand: str | None = None  # override the scenario's [sumo] demand ("hold" | "routes")
    # "black death" for libraries that need a fixed agent set (SuperSuit's vector envs): finished UAVs stay in
    # `agents` with zero observations and rewards, and every agent is terminated/truncated at the episode's end
    keep_finished: bool = False
    # how the destination enters the observation (docs/ENVIRONMENT.md): "direction" = the unit vector
    # towards it (shrinking inside d_end) and the distance on a log scale; "absolute" = its position in
    # the area frame and d_D / area size (the encoding of checkpoints written before this field existed)
    destination_obs: str = "direction"

    def __post_init__(self) -> None:
        if self.destination_obs not in DESTINATION_OBS:
            raise CosimError(f"destination_obs must be one of {', '.join(DESTINATION_OBS)}, "
                             f"got {self.destination_obs!r}")


def urban_config_from_dict(d: dict[str, Any]) -> UrbanConfig:
    """Inverse of :func:`env_config_dict` (e.g. a checkpoint's env config); unknown keys are an error.
    A dict without ``destination_obs`` predates that field and so had the ``"absolute"`` encoding."""
    d = dict(d)
    reward = RewardWeights(**d.pop("reward", {}))
    d.setdefault("destination_obs", "absolute")
    return UrbanConfig(reward=reward, **d)


def env_config_dict(cfg: UrbanConfig) -> dict[str, Any]:
    """The config as plain data (for logs and checkpoints)."""
    return asdict(cfg)
