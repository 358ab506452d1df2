"""The urban application as a PettingZoo ``ParallelEnv``: multi-UAV package delivery with MEC service.

Paper, "Urban Application Overview/Model Design" and "MDP for Urban Application". Each UAV ``uav_i``
flies from its origin to its destination (the primary task, PRI) while serving up to m IoT devices
(GDs, then the SUMO pedestrians' PDs) with its power split (the secondary task, SEC).

Per step and UAV:

- **action** ``a`` in ``Box(-1, 1, (3 + m,))``: ``a[:3] * (v_xy, v_xy, v_z)`` is the velocity (m/s,
  ENU; the horizontal speed is then capped at ``v_xy``), ``a[3:]`` are power-split logits for the
  connected slots, strongest first; the split is ``epsilon * softmax(logit_scale * a[3:])`` over the
  connected slots (paper eq. for delta, sum = epsilon).
- **observation** (the paper's o_{i,k}, normalised, ``Box(-OBS_CLIP, OBS_CLIP)``): own position, the
  destination, the distance to it, the closest UAV (relative position and distance), SINR_U-B, the m
  connected devices (relative position, path loss, mask), then ``feature_dim`` slots for F_env (zeros
  unless a feature model fills them with :meth:`UrbanEnv.set_features`). :attr:`UrbanEnv.obs_layout`
  names the slices.
- **rewards**: the primary reward r with the paper's seven terms (see :class:`RewardWeights`) plus
  terminal bonus/penalties; the secondary reward r_hat = the UAV's QoS is returned in
  ``infos[agent]["reward_secondary"]``.

The env owns the clock: one step = one SUMO step = ``tick_s``. UAVs that arrive, crash, run out of
battery or leave the task box terminate and leave ``agents``; all are truncated at T_end.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from functools import lru_cache, partial
from types import MappingProxyType
from typing import Any

import numba
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from cosim.config import DEFAULT_SCENARIO, Scenario, load_scenario, resolve_scenario
from cosim.envs.maps import draw_map, resolve_maps
from cosim.errors import CosimError, ScenarioError
from cosim.radio.model import RadioModel, RadioTick
from cosim.radio.params import RadioParams
from cosim.radio.qos import ServiceProcess
from cosim.traffic.session import PedestrianSession
from cosim.uav.energy import EnergyMeter, UavType, uav_type
from cosim.uav.kinematics import clip_velocity
from cosim.world.world import World, load_world, place_ground_devices, uav_tasks

OBS_CLIP = 10.0


class ActionError(CosimError, ValueError):
    """An action that cannot be applied (NaN, wrong shape, unknown agent)."""


@dataclass(frozen=True)
class RewardWeights:
    """alpha_1..alpha_7 of the paper's reward r and the terminal terms (documented in docs/ENVIRONMENT.md).

    r = a1 (d_D(k) - d_D(k+1))                  progress to the destination, per metre
      + a2 (h_d(k) - h_d(k+1))                  closing the height difference to the destination, per metre
      + a3 (SINR(k+1) - SINR(k))                SINR_U-B change, per dB (clipped at sinr_clip_db)
      + a4 (EC(k) - EC(k+1))                    energy used this step, per kJ
      + a5 (Q_S(k+1) - Q_S(k))                  QoS change (sum of link utilities)
      + a6 P(k+1)                               collision-risk penalty P in [0, 1] (a6 < 0)
      + a7 (min(d_u, d_safe)(k+1) - min(d_u, d_safe)(k))   separation from the closest UAV, per metre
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


DESTINATION_OBS = ("direction", "absolute")


def urban_config_from_dict(d: dict[str, Any]) -> UrbanConfig:
    """Inverse of :func:`env_config_dict` (e.g. a checkpoint's env config); unknown keys are an error.
    A dict without ``destination_obs`` predates that field and so had the ``"absolute"`` encoding."""
    d = dict(d)
    reward = RewardWeights(**d.pop("reward", {}))
    d.setdefault("destination_obs", "absolute")
    return UrbanConfig(reward=reward, **d)


@dataclass
class EpisodeMetrics:
    """Per-UAV episode metrics (the paper's Table reports QoS and completion time)."""

    success: np.ndarray
    completion_time_s: np.ndarray  # NaN where not arrived
    qos_sum: np.ndarray
    qos_steps: np.ndarray
    energy_j: np.ndarray
    collisions: np.ndarray
    outcome: list[str]

    def summary(self) -> dict[str, Any]:
        ok = self.success
        return {
            "success_rate": float(ok.mean()),
            "completion_time_s": float(np.nanmean(self.completion_time_s)) if ok.any() else None,
            "mean_qos": float(self.qos_sum.sum() / max(self.qos_steps.sum(), 1)),
            "energy_j": float(self.energy_j.sum()),
            "collisions": int(self.collisions.sum()),
        }


@dataclass
class _MapState:
    """What is fixed per map: the world, GDs, the radio model's static part."""

    scenario: Scenario
    world: World
    gd_xyz: np.ndarray
    radio: RadioModel
    params: RadioParams
    uav: UavType


def _radio_params(sc: Scenario, overrides: dict[str, Any]) -> RadioParams:
    """The scenario's ``[radio]`` table (same field names) plus env-level overrides (e.g. shadowing)."""
    return RadioParams(**{**asdict(sc.radio), **overrides})


class UrbanEnv(ParallelEnv):
    """Multi-UAV delivery + MEC over one of a set of maps (see the module doc).

    ``maps``: scenario names/paths, a set name from ``mapsets.toml`` (``"train"``) or one scenario
    (default ``city-0``); ``reset(seed, options={"map": name})`` picks one, else a random map of the
    set is drawn per episode. ``n_uavs`` overrides the scenario's UAV count only when it matches.
    """

    metadata = {"name": "cosim_urban_v0", "render_modes": ["ansi"], "is_parallelizable": True}

    def __init__(self, maps: str | list[str] | tuple[str, ...] = DEFAULT_SCENARIO, *,
                 config: UrbanConfig | None = None, render_mode: str | None = None):
        self.config = cfg = config or UrbanConfig()
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}")
        self.render_mode = render_mode
        self.map_names = resolve_maps(maps)
        self._maps: dict[str, _MapState] = {}
        first = self._map(self.map_names[0])
        sc = first.scenario
        self.n_uav = sc.uavs.count
        self.m = first.params.m_devices
        for name in self.map_names[1:]:  # every map of a set must agree on the spaces
            other = load_scenario(resolve_scenario(name))
            if other.uavs.count != self.n_uav or other.radio.m_devices != self.m:
                raise CosimError(f"map {name} has {other.uavs.count} UAVs / m = {other.radio.m_devices}; "
                                 f"the set needs {self.n_uav} / {self.m}", file=other.path)
        self.possible_agents = [f"uav_{i}" for i in range(self.n_uav)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self.agent_index: Mapping[str, int] = MappingProxyType(self._index)  # agent -> row of the (n_uav, ...) arrays
        m = self.m
        layout: dict[str, slice] = {}
        off = 0
        for name, size in (("position", 3), ("destination", 3), ("distance", 1), ("closest_uav", 3),
                           ("closest_distance", 1), ("sinr_ub", 1), ("devices", 5 * m), ("features", cfg.feature_dim)):
            layout[name] = slice(off, off + size)
            off += size
        self.obs_layout = layout
        self.obs_dim = off
        self._obs_space = spaces.Box(-OBS_CLIP, OBS_CLIP, (self.obs_dim,), np.float32)
        self._act_space = spaces.Box(-1.0, 1.0, (3 + m,), np.float32)
        self._features = np.zeros((self.n_uav, cfg.feature_dim), np.float32)
        self._not_self = ~np.eye(self.n_uav, dtype=bool)
        rw = cfg.reward
        self._reward_consts = np.array([rw.progress, rw.height, rw.sinr, rw.energy, rw.qos, rw.risk, rw.separation,
                                        rw.time, rw.arrival, rw.crash, rw.battery, rw.out_of_box,
                                        cfg.uav_collision_m, cfg.safe_separation_m, cfg.building_clearance_m], float)
        self._session: PedestrianSession | None = None
        self._session_map: str | None = None
        self._rng = np.random.default_rng()
        self.current: _MapState = first
        self.t_s = 0.0
        self.tick = 0

    # ---- PettingZoo API ---------------------------------------------------------------------------

    def observation_space(self, agent: str) -> spaces.Box:
        """The same cached space object for every agent and call (the PettingZoo API test checks identity)."""
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Box:
        return self._act_space

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        options = options or {}
        name = options.get("map") or draw_map(self.map_names, self._rng)
        ms = self._map(name)
        self.current = ms
        sc = ms.scenario
        ep_seed = int(self._rng.integers(2**31 - 1))
        ep_rng = np.random.default_rng(ep_seed)
        self.episode_seed = ep_seed
        # pedestrians (one libsumo simulation per process: reuse the session, switch maps by restarting)
        if self._session is None or self._session_map != name:
            if self._session is not None:
                self._session.close()
            extra = {"demand": self.config.sumo_demand} if self.config.sumo_demand else {}
            self._session = PedestrianSession.from_scenario(sc, seed=ep_seed, **extra,
                                                            ground_m=partial(ms.world.dsm.ground_at, outside=None))
            self._session_map = name
            pds = self._session.start(ep_seed)
        else:
            pds = self._session.reset(ep_seed)
        self._pds = pds
        # radio: fresh service process and caches per episode
        ms.radio.services = ServiceProcess(ms.radio.n_dev, np.random.default_rng(ep_rng.integers(2**63)))
        ms.radio.rng = np.random.default_rng(ep_rng.integers(2**63))
        ms.radio.reset()
        # UAVs
        start, dest = uav_tasks(ms.world, ep_rng)
        n = self.n_uav
        self.pos = start.astype(np.float64).copy()
        self.dest = dest.astype(np.float64)
        self.vel = np.zeros((n, 3))
        self.energy = EnergyMeter(n, ms.uav, self.config.energy_model)
        #: ``energy.ec_j`` and ``energy.soc`` after the last reset or step (computed properties: computed once)
        self.uav_ec_j, self.uav_soc = self.energy.ec_j, self.energy.soc
        self.alive = np.ones(n, bool)
        self.split = np.zeros((n, self.m))
        self.t_s = 0.0
        self.tick = 0
        self._features[:] = 0.0
        self.agents = list(self.possible_agents)
        self.metrics = EpisodeMetrics(np.zeros(n, bool), np.full(n, np.nan), np.zeros(n), np.zeros(n, np.int64),
                                      np.zeros(n), np.zeros(n, np.int64), [""] * n)
        self.radio_tick = ms.radio.step(self.pos, pds.xyz, pds.mask, None, advance_services=False)
        self._prev = self._quantities(self.radio_tick)
        obs = self._observe(self.radio_tick)
        infos = {a: {"map": name, "episode_seed": ep_seed} for a in self.agents}
        return obs, infos

    def step(self, actions: dict[str, np.ndarray]):
        vel, split = self.decode_actions(actions)
        return self._advance(vel, split, self.current.scenario.episode.tick_s)

    def decode_actions(self, actions: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Normalised actions -> (velocity (n, 3) m/s ENU, power split (n, m)) as :meth:`step` applies them."""
        if not self.agents:
            raise ActionError("step() called on a finished episode: call reset() first")
        act = self._decode(actions)
        # velocity: per-axis scaling, then cap the horizontal speed
        vxy, vz = self.velocity_limits()
        vel = clip_velocity(act[:, :3] * np.array([vxy, vxy, vz]), vxy, vz)
        vel[~self.alive] = 0.0
        # power split over the connected slots, strongest first (softmax, sum = epsilon)
        logits = np.where(self.radio_tick.connected_mask, self.config.logit_scale * act[:, 3:], -np.inf)
        split = _masked_softmax(logits) * self.current.params.power_budget
        return vel, split

    def apply(self, vel_enu: np.ndarray, split: np.ndarray):
        """Step with a velocity (n, 3) m/s and a power split (n, m) given directly (the MAVLink path):
        the velocity is clipped to the limits, the split is used on the connected slots as given."""
        if not self.agents:
            raise ActionError("apply() called on a finished episode: call reset() first")
        vel = np.asarray(vel_enu, float).reshape(self.n_uav, 3)
        mask = self.radio_tick.connected_mask
        split = np.asarray(split, float).reshape(mask.shape)
        # ``_apply_inputs_reference``'s clip, mask and NaN handling in one compiled pass
        vel, s, ok = _apply_inputs(vel, split, self.alive, mask, *self.velocity_limits())
        if not ok:
            raise ActionError("velocity setpoints must be finite")
        return self._advance(vel, s, self.current.scenario.episode.tick_s)

    def _advance(self, vel: np.ndarray, split: np.ndarray, dt: float):
        cfg = self.config
        sc = self.current.scenario
        dsm = self.current.world.dsm
        alive0 = self.alive.copy()
        old = self.pos.copy()
        self.pos = np.where(alive0[:, None], old + vel * dt, old)
        self.vel = vel
        self.split = split
        # world advances
        self._pds = self._session.step()
        self.t_s += dt
        self.tick += 1
        tick = self.current.radio.step(self.pos, self._pds.xyz, self._pds.mask, split)
        self.radio_tick = tick
        # energy of this step for the flying UAVs: computation + communication (Pw_ut + Pw_ur) + flight
        energy_j = self.energy.step(vel, dt, self.current.radio.comm_power_w(tick), alive0)
        cur = self._quantities(tick)
        prev = self._prev
        # events, the reward r (paper's seven terms) and the terminal terms, in one compiled pass
        z_surface = _max_surface_along(dsm, old, self.pos)
        x0, y0, x1, y1 = sc.area.bounds
        box = (x0, y0, x1, y1, sc.uavs.altitude_min_m, sc.uavs.altitude_max_m, sc.episode.d_end_m)
        r = np.empty(self.n_uav)
        ev = np.empty((5, self.n_uav), bool)
        _events_and_reward(self.pos, alive0, z_surface, cur["d_D"], prev["d_D"], cur["h_d"], prev["h_d"],
                           cur["sinr"], prev["sinr"], cur["qos"], prev["qos"], cur["d_u"], prev["d_u"], energy_j,
                           self.energy.depleted, np.array(box, float), self._reward_consts, r, ev)
        crash_bldg, out, crash_uav, arrived, battery = ev
        done = arrived | crash_bldg | crash_uav | battery | out
        truncate = self.t_s >= sc.episode.t_end_s - 1e-9
        # metrics
        mt = self.metrics
        mt.qos_sum[alive0] += cur["qos"][alive0]
        mt.qos_steps[alive0] += 1
        self.uav_ec_j = ec = self.energy.ec_j
        mt.energy_j[:] = ec
        mt.collisions += crash_bldg | crash_uav
        for i in np.nonzero(done)[0]:
            mt.outcome[i] = ("arrived" if arrived[i] else "crash_building" if crash_bldg[i] else
                             "crash_uav" if crash_uav[i] else "battery" if battery[i] else "out_of_box")
        mt.success |= arrived
        mt.completion_time_s[arrived] = self.t_s
        self._prev = cur
        self.alive = alive0 & ~done
        obs = self._observe(tick)
        agents = self.agents
        r = np.where(alive0, r, 0.0)
        if cfg.keep_finished:  # terminal flags only when the whole episode ends
            over = truncate or not self.alive.any()
            ended = np.array([bool(o) and o != "timeout" for o in mt.outcome])
            term_v = ended & over
            trunc_v = ~ended & over
        else:
            term_v = done
            trunc_v = np.full(self.n_uav, truncate) & ~done
        # per-agent values as Python scalars, converted once per array
        r_l, term_l, trunc_l, done_l = r.tolist(), term_v.tolist(), trunc_v.tolist(), done.tolist()
        qos_l, sinr_l, d_l = cur["qos"].tolist(), tick.sinr_ub_db.tolist(), cur["d_D"].tolist()
        self.uav_soc = soc = self.energy.soc
        ec_l, soc_l = ec.tolist(), soc.tolist()
        rewards: dict[str, float] = {}
        terms: dict[str, bool] = {}
        truncs: dict[str, bool] = {}
        infos: dict[str, dict[str, Any]] = {}
        for a in agents:
            i = self._index[a]
            rewards[a], terms[a], truncs[a] = r_l[i], term_l[i], trunc_l[i]
            infos[a] = {"reward_secondary": qos_l[i], "qos": qos_l[i], "sinr_ub_db": sinr_l[i], "energy_j": ec_l[i],
                        "battery_frac": soc_l[i], "distance_m": d_l[i]}
            if done_l[i] or truncate:
                infos[a]["outcome"] = mt.outcome[i] or "timeout"
        if truncate:
            for i in range(self.n_uav):
                if not mt.outcome[i]:
                    mt.outcome[i] = "timeout"
            self.agents = []
        elif cfg.keep_finished:
            self.agents = [] if not self.alive.any() else agents
        else:
            self.agents = [a for a in agents if not done[self._index[a]]]
        if not self.agents:
            summary = mt.summary()
            for a in agents:
                infos[a]["episode_metrics"] = summary  # not "episode": SB3/Gymnasium reserve it for {"r", "l", "t"}
        return obs, rewards, terms, truncs, infos

    def render(self) -> str | None:
        if self.render_mode != "ansi":
            return None
        rows = [f"t={self.t_s:.0f}s map={self.current.scenario.name}"]
        for i, a in enumerate(self.possible_agents):
            p = self.pos[i]
            rows.append(f"{a}: ({p[0]:.0f},{p[1]:.0f},{p[2]:.0f}) d={self._prev['d_D'][i]:.0f}m "
                        f"SINR={self.radio_tick.sinr_ub_db[i]:.1f}dB QoS={self._prev['qos'][i]:.2f} "
                        f"{'alive' if self.alive[i] else self.metrics.outcome[i]}")
        return "\n".join(rows)

    def close(self) -> None:
        if self._session is not None:
            self._session.close()
            self._session = None
            self._session_map = None

    # ---- features and entity sets -----------------------------------------------------------------

    def set_features(self, features: np.ndarray) -> None:
        """Fill the F_env slots (n_uav, feature_dim) used by the next observations."""
        f = np.asarray(features, np.float32).reshape(self.n_uav, self.config.feature_dim)
        self._features[:] = f

    def entities(self) -> dict[str, dict[str, np.ndarray]]:
        """The entity sets feature models read (copies, local metres):

        - ``uav``: ``xyz`` (n_uav, 3), ``vel`` (n_uav, 3), ``dest`` (n_uav, 3), ``battery_frac``, ``alive``;
        - ``bs``: ``xyz`` (n_ant, 3), ``azimuth_deg`` (n_ant,), ``site`` (n_ant,);
        - ``gd``: ``xyz`` (n_gd, 3), ``service`` (n_gd,);
        - ``pd``: ``xyz`` (max_pd, 3), ``mask`` (max_pd,), ``service`` (max_pd,);
        - ``area``: ``bounds`` (4,) x_min, y_min, x_max, y_max and ``altitude`` (2,).
        """
        ms = self.current
        sites = ms.world.sites
        n_gd = len(ms.gd_xyz)
        types = ms.radio.services.types
        sc = ms.scenario
        return {
            "uav": {"xyz": self.pos.copy(), "vel": self.vel.copy(), "dest": self.dest.copy(),
                    "battery_frac": self.energy.soc.copy(), "alive": self.alive.copy()},
            "bs": {"xyz": sites.antenna_xyz_m, "azimuth_deg": sites.antenna_azimuth_deg, "site": sites.antenna_site},
            "gd": {"xyz": ms.gd_xyz.copy(), "service": types[:n_gd].copy()},
            "pd": {"xyz": self._pds.xyz.copy(), "mask": self._pds.mask.copy(), "service": types[n_gd:].copy()},
            "area": {"bounds": np.array(sc.area.bounds), "altitude": np.array([sc.uavs.altitude_min_m,
                                                                                 sc.uavs.altitude_max_m])},
        }

    # ---- internals --------------------------------------------------------------------------------

    def _map(self, name: str) -> _MapState:
        if name not in self._maps:
            sc = load_scenario(resolve_scenario(name))
            world = load_world(sc)
            gd = place_ground_devices(world, np.random.default_rng(sc.seed))
            params = _radio_params(sc, self.config.radio)
            try:
                utype = uav_type(sc.uavs.type)
            except ValueError as exc:
                raise ScenarioError(str(exc), file=sc.path, field="uavs.type") from None
            radio = RadioModel(world.dsm, world.sites.antenna_xyz_m, world.sites.antenna_azimuth_deg, gd,
                               sc.sumo.pd_max, params, downtilt_deg=world.sites.downtilt_deg,
                               region_m=sc.area.bounds, rng=np.random.default_rng(sc.seed))
            self._maps[name] = _MapState(sc, world, gd, radio, params, utype)
        return self._maps[name]

    def velocity_limits(self) -> tuple[float, float]:
        """(v_xy, v_z) in m/s on the current map: the config's limits, else the UAV type's."""
        t = self.current.uav
        return (self.config.v_xy_mps or t.v_max_h, self.config.v_z_mps or t.v_max_z)

    def map_world(self, name: str | None = None) -> World:
        """The :class:`~cosim.world.world.World` of map ``name`` (default: the current one), loaded on demand."""
        return self.current.world if name is None else self._map(name).world

    @property
    def pedestrians(self) -> Any:
        """This step's PD slots from the SUMO session (``xyz`` (pd_max, 3), ``mask`` (pd_max,))."""
        return self._pds

    def _decode(self, actions: dict[str, np.ndarray]) -> np.ndarray:
        """Actions (n, 3 + m) clipped to [-1, 1]; the first bad action in dict order raises ActionError."""
        act = np.zeros((self.n_uav, 3 + self.m))
        seen: list[tuple[str, np.ndarray]] = []
        for a, v in actions.items():
            i = self._index.get(a)
            if i is None or (arr := np.asarray(v, dtype=np.float64).reshape(-1)).shape != (3 + self.m,):
                _check_finite(seen)  # a non-finite action earlier in the dict is reported first
                if i is None:
                    raise ActionError(f"unknown agent {a!r} (agents: {', '.join(self.possible_agents)})")
                raise ActionError(f"action of {a}: expected shape ({3 + self.m},), got {np.shape(v)}")
            act[i] = arr
            seen.append((a, arr))
        if not np.isfinite(act).all():
            _check_finite(seen)
        return np.minimum(np.maximum(act, -1.0), 1.0)

    def _quantities(self, tick: RadioTick) -> dict[str, np.ndarray]:
        d = self.dest - self.pos
        d_D = np.sqrt((d * d).sum(axis=1))  # = np.linalg.norm(d, axis=1), without its overhead
        h_d = np.abs(d[:, 2])
        c = self.config.sinr_clip_db
        sinr = np.minimum(np.maximum(tick.sinr_ub_db, -c), c)
        diff = self.pos[:, None, :] - self.pos[None, :, :]
        diff *= diff
        dist = np.sqrt(diff.sum(axis=2))
        dist = np.where(self.alive[None, :] & self._not_self, dist, np.inf)
        j = np.argmin(dist, axis=1)
        d_u = dist.min(axis=1)  # = dist[i, j[i]]
        return {"d_D": d_D, "h_d": h_d, "sinr": sinr, "qos": tick.qos.sum(axis=1), "d_u": d_u, "closest": j}

    def _observe(self, tick: RadioTick) -> dict[str, np.ndarray]:
        sc = self.current.scenario
        x0, y0, x1, y1 = sc.area.bounds
        centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
        half = np.array([(x1 - x0) / 2, (y1 - y0) / 2, sc.uavs.altitude_max_m])
        scale = max(x1 - x0, y1 - y0)
        q = self._prev
        n, m = self.n_uav, self.m
        L = self.obs_layout
        obs = np.zeros((n, self.obs_dim), np.float32)
        obs[:, L["position"]] = (self.pos - centre) / half
        if self.config.destination_obs == "direction":
            # unit vector to the destination (|.| = d_D / d_end inside d_end) and log(1 + d_D / d_end) / log(1 +
            # size / d_end): resolution where it matters (near arrival) instead of d_D / size (10 m = 0.0125)
            d_end = sc.episode.d_end_m
            obs[:, L["destination"]] = (self.dest - self.pos) / np.maximum(q["d_D"], d_end)[:, None]
            obs[:, L["distance"]] = (np.log1p(q["d_D"] / d_end) / np.log1p(scale / d_end))[:, None]
        else:
            obs[:, L["destination"]] = (self.dest - centre) / half
            obs[:, L["distance"]] = (q["d_D"] / scale)[:, None]
        j = q["closest"]
        has = np.isfinite(q["d_u"])
        rel = np.where(has[:, None], self.pos[j] - self.pos, 0.0)
        obs[:, L["closest_uav"]] = rel / scale
        obs[:, L["closest_distance"]] = np.where(has, np.minimum(q["d_u"], scale) / scale, 1.0)[:, None]
        obs[:, L["sinr_ub"]] = (q["sinr"] / 20.0)[:, None]
        # the m device slots (relative position, path loss, mask), written in place: (n, m, 5) view of obs
        dev = obs[:, L["devices"]]
        dev.shape = (n, m, 5)  # a view (raises rather than copy)
        cm = tick.connected_mask
        dev_xyz = np.concatenate([self.current.gd_xyz, self._pds.xyz])
        dev[..., :3] = np.where(cm[..., None], dev_xyz[np.where(cm, tick.connected, 0)] - self.pos[:, None, :],
                                0.0) / scale
        dev[..., 3] = np.where(cm, (tick.link_pathloss_db - 100.0) / 50.0, 0.0)  # NaN on unused slots: masked
        dev[..., 4] = cm
        obs[:, L["features"]] = self._features
        np.maximum(obs, -OBS_CLIP, out=obs)
        np.minimum(obs, OBS_CLIP, out=obs)
        obs[~self.alive] = 0.0  # finished UAVs (seen only with keep_finished, or on their last step)
        return {a: obs[self._index[a]].copy() for a in self.agents}


@numba.njit(cache=True)
def _events_and_reward(pos: np.ndarray, alive: np.ndarray, z_surface: np.ndarray, d_D: np.ndarray, d_D0: np.ndarray,
                       h_d: np.ndarray, h_d0: np.ndarray, sinr: np.ndarray, sinr0: np.ndarray, qos: np.ndarray,
                       qos0: np.ndarray, d_u: np.ndarray, d_u0: np.ndarray, energy_j: np.ndarray,
                       depleted: np.ndarray, box: np.ndarray, k: np.ndarray, r: np.ndarray, ev: np.ndarray) -> None:
    """Per UAV (``0`` suffix: the previous step): the events ``ev`` = (crash_building, out_of_box, crash_uav,
    arrived, battery) and the reward ``r`` (see :class:`RewardWeights`; ``k`` holds its weights, then the
    collision, safe-separation and building-clearance distances; ``box`` the area bounds, altitude range and
    d_end). The risk penalty P in [0, 1] is the larger of the UAV-UAV and UAV-building proximities."""
    w_prog, w_h, w_sinr, w_e, w_qos, w_risk, w_sep, w_time, w_arr, w_crash, w_batt, w_out = k[:12]
    d_col, d_safe, clear = k[12], k[13], k[14]
    for i in range(len(r)):
        x, y, z = pos[i, 0], pos[i, 1], pos[i, 2]
        on = alive[i]
        crash_b = on and z <= z_surface[i]
        out = on and (x < box[0] or x > box[2] or y < box[1] or y > box[3] or z < box[4] or z > box[5])
        crash_u = on and d_u[i] < d_col
        arrived = on and d_D[i] <= box[6] and not crash_b and not crash_u
        battery = on and depleted[i] and not arrived
        # risk: np.nan_to_num(z_surface, nan=-inf) below the UAV, clipped ramps
        zs = z_surface[i]
        zs = -np.inf if zs != zs else (1.7976931348623157e308 if zs == np.inf else
                                       (-1.7976931348623157e308 if zs == -np.inf else zs))
        p_uav = min(max(1.0 - (d_u[i] - d_col) / (d_safe - d_col), 0.0), 1.0)
        p_bld = min(max(1.0 - (z - zs) / clear, 0.0), 1.0)
        risk = max(p_uav, p_bld) if on else 0.0
        # the seven terms and the step cost, summed in the numpy form's order
        v = (w_prog * (d_D0[i] - d_D[i]) + w_h * (h_d0[i] - h_d[i]) + w_sinr * (sinr[i] - sinr0[i])
             - w_e * (energy_j[i] / 1000.0) + w_qos * (qos[i] - qos0[i]) + w_risk * risk
             + w_sep * (min(d_u[i], d_safe) - min(d_u0[i], d_safe)) + w_time)
        v = (v + w_arr * (1.0 if arrived else 0.0) + w_crash * (1.0 if crash_b or crash_u else 0.0)
             + w_batt * (1.0 if battery else 0.0) + w_out * (1.0 if out and not crash_b and not crash_u else 0.0))
        r[i] = v
        ev[0, i], ev[1, i], ev[2, i], ev[3, i], ev[4, i] = crash_b, out, crash_u, arrived, battery


def _check_finite(seen: list[tuple[str, np.ndarray]]) -> None:
    """ActionError for the first (agent, action) pair holding NaN or inf."""
    for a, arr in seen:
        if not np.isfinite(arr).all():
            raise ActionError(f"action of {a} contains NaN or inf: {arr.tolist()}")



def _apply_inputs_reference(vel: np.ndarray, split: np.ndarray, alive: np.ndarray, mask: np.ndarray, v_xy: float,
                            v_z: float) -> tuple[np.ndarray, np.ndarray, bool]:
    """What :meth:`UrbanEnv.apply` applies (the numpy form of ``_apply_inputs``, its test reference): velocities
    clipped to the limits (``clip_velocity``), zero for finished UAVs; the split on the connected slots, NaN -> 0,
    +-inf -> the largest float (``np.nan_to_num``), 0 elsewhere; False if a velocity is not finite."""
    if not np.isfinite(vel).all():
        return vel, split, False
    v = clip_velocity(vel, v_xy, v_z)
    v[~alive] = 0.0
    return v, np.where(mask, np.nan_to_num(split), 0.0), True


@numba.njit(cache=True)
def _apply_inputs(vel: np.ndarray, split: np.ndarray, alive: np.ndarray, mask: np.ndarray, v_xy: float,
                  v_z: float) -> tuple[np.ndarray, np.ndarray, bool]:
    n = vel.shape[0]
    v = np.empty((n, 3))
    s = np.zeros(split.shape)
    big = np.finfo(np.float64).max
    for i in range(n):
        for k in range(3):
            if not np.isfinite(vel[i, k]):
                return v, s, False
    for i in range(n):
        x, y, z = vel[i, 0], vel[i, 1], vel[i, 2]
        vh = math.hypot(x, y)
        if vh > v_xy:  # clip_velocity: the horizontal part scaled to v_xy, v_z clipped
            scale = v_xy / max(vh, 1e-12)
            x *= scale
            y *= scale
        z = min(max(z, -v_z), v_z)
        if not alive[i]:
            x = y = z = 0.0
        v[i, 0], v[i, 1], v[i, 2] = x, y, z
        for j in range(split.shape[1]):
            if mask[i, j]:
                q = split[i, j]
                s[i, j] = 0.0 if math.isnan(q) else (big if q == math.inf else (-big if q == -math.inf else q))
    return v, s, True


def _masked_softmax(logits: np.ndarray) -> np.ndarray:
    """Row-wise softmax over finite entries; all-masked rows give zeros."""
    z = np.where(np.isfinite(logits), logits, -np.inf)
    mx = z.max(axis=1, keepdims=True)
    mx = np.where(np.isfinite(mx), mx, 0.0)
    e = np.exp(z - mx)  # exactly 0 on the masked entries (exp(-inf))
    s = e.sum(axis=1, keepdims=True)
    return e / np.where(s > 0, s, 1.0)  # all-masked rows: 0 / 1


def _max_surface_along(dsm, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The effective surface under each straight move a -> b (n, 3), sampled at the DSM pitch: ``b_z`` minus
    the smallest clearance along the move, so ``b_z <= result`` iff some sample touches the DSM."""
    d = np.hypot(b[:, 0] - a[:, 0], b[:, 1] - a[:, 1])
    k = max(1, int(np.ceil(d.max() / dsm.res_m)))
    out = np.empty(len(a))
    ny, nx = dsm.shape
    _min_clearance(a, b - a, _unit_steps(k), dsm.surface_m.reshape(-1), nx, ny, float(dsm.x0_m), float(dsm.y0_m),
                   float(dsm.res_m), out)
    return b[:, 2] + out


@numba.njit(cache=True)
def _min_clearance(a: np.ndarray, ab: np.ndarray, t: np.ndarray, surface: np.ndarray, nx: int, ny: int, x0: float,
                   y0: float, res: float, out: np.ndarray) -> None:
    """``out[i]`` = max over the samples a + (b - a) t of (surface at the sample's cell - sample height); samples
    off the grid are ignored (-inf if all are)."""
    for i in range(a.shape[0]):
        worst = -np.inf
        for j in range(t.shape[0]):
            px, py, pz = a[i, 0] + ab[i, 0] * t[j], a[i, 1] + ab[i, 1] * t[j], a[i, 2] + ab[i, 2] * t[j]
            fx = math.floor((px - x0) / res)
            fy = math.floor((py - y0) / res)
            if fx >= 0 and fx < nx and fy >= 0 and fy < ny:
                worst = max(worst, surface[int(fy) * nx + int(fx)] - pz)
        out[i] = worst


@lru_cache(maxsize=64)
def _unit_steps(k: int) -> np.ndarray:
    """np.linspace(0, 1, k + 1), read-only (cached: the move length in cells changes little)."""
    t = np.linspace(0.0, 1.0, k + 1)
    t.flags.writeable = False
    return t


def parallel_env(**kwargs: Any) -> UrbanEnv:
    """PettingZoo-style factory: ``parallel_env()`` is the default map ``city-0``."""
    return UrbanEnv(**kwargs)


def env_config_dict(cfg: UrbanConfig) -> dict[str, Any]:
    """The config as plain data (for logs and checkpoints)."""
    return asdict(cfg)


__all__ = ["ActionError", "EpisodeMetrics", "RewardWeights", "UrbanConfig", "UrbanEnv", "parallel_env"]
