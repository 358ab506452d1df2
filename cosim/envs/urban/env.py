"""The urban env's PettingZoo ``ParallelEnv`` class and its lifecycle: maps, the SUMO session, the radio model's
per-episode state, reset / step / apply. Observation, events and rewards are computed by
:mod:`~cosim.envs.urban.observe`, :mod:`~cosim.envs.urban.events` and :mod:`~cosim.envs.urban.reward`.
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import partial
from types import MappingProxyType
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from cosim.config import DEFAULT_SCENARIO, load_scenario, resolve_scenario
from cosim.envs.maps import draw_map, resolve_maps
from cosim.envs.urban.actions import action_matrix, clip_setpoints, power_split, velocity_from_action
from cosim.envs.urban.config import ActionError, UrbanConfig
from cosim.envs.urban.events import max_surface_along, step_events
from cosim.envs.urban.map_state import MapCache, MapState
from cosim.envs.urban.metrics import EpisodeMetrics
from cosim.envs.urban.observe import OBS_CLIP, AreaScale, measure, obs_layout, observe
from cosim.envs.urban.reward import TERMS, total, weighted_terms
from cosim.errors import CosimError
from cosim.radio.qos import ServiceProcess
from cosim.traffic.session import PedestrianSession
from cosim.uav.energy import EnergyMeter
from cosim.world.world import World, uav_tasks


class UrbanEnv(ParallelEnv):
    """Multi-UAV delivery + MEC over one of a set of maps (see the package doc).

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
        self._maps = MapCache(cfg.radio)
        first = self._maps[self.map_names[0]]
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
        self.obs_layout, self.obs_dim = obs_layout(self.m, cfg.feature_dim)
        self._obs_space = spaces.Box(-OBS_CLIP, OBS_CLIP, (self.obs_dim,), np.float32)
        self._act_space = spaces.Box(-1.0, 1.0, (3 + self.m,), np.float32)
        self._features = np.zeros((self.n_uav, cfg.feature_dim), np.float32)
        self._session: PedestrianSession | None = None
        self._session_map: str | None = None
        self._rng = np.random.default_rng()
        self.current: MapState = first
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
        ms = self._maps[name]
        self.current = ms
        sc = ms.scenario
        x0, y0, x1, y1 = sc.area.bounds
        self._area = AreaScale.of(sc)
        self._box = (np.array([x0, y0, sc.uavs.altitude_min_m]), np.array([x1, y1, sc.uavs.altitude_max_m]))
        ep_seed = int(self._rng.integers(2**31 - 1))
        ep_rng = np.random.default_rng(ep_seed)
        self.episode_seed = ep_seed
        self._pds = self._start_pedestrians(name, ms, ep_seed)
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
        self.metrics = EpisodeMetrics.zeros(n)
        self.radio_tick = tick = ms.radio.step(self.pos, self._pds.xyz, self._pds.mask, None, advance_services=False)
        self._prev = measure(self.pos, self.dest, self.alive, tick.sinr_ub_db, tick.qos, self.config.sinr_clip_db)
        obs = self._observe()
        infos = {a: {"map": name, "episode_seed": ep_seed} for a in self.agents}
        return obs, infos

    def _start_pedestrians(self, name: str, ms: MapState, ep_seed: int) -> Any:
        """One libsumo simulation per process: reuse the session, switch maps by restarting it."""
        if self._session is not None and self._session_map == name:
            return self._session.reset(ep_seed)
        if self._session is not None:
            self._session.close()
        extra = {"demand": self.config.sumo_demand} if self.config.sumo_demand else {}
        self._session = PedestrianSession.from_scenario(ms.scenario, seed=ep_seed, **extra,
                                                        ground_m=partial(ms.world.dsm.ground_at, outside=None))
        self._session_map = name
        return self._session.start(ep_seed)

    def step(self, actions: dict[str, np.ndarray]):
        vel, split = self.decode_actions(actions)
        return self._advance(vel, split, self.current.scenario.episode.tick_s)

    def decode_actions(self, actions: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Normalised actions -> (velocity (n, 3) m/s ENU, power split (n, m)) as :meth:`step` applies them."""
        if not self.agents:
            raise ActionError("step() called on a finished episode: call reset() first")
        act = action_matrix(actions, self._index, 3 + self.m, self.possible_agents)
        vel = velocity_from_action(act[:, :3], self.alive, *self.velocity_limits())
        split = power_split(act[:, 3:], self.radio_tick.connected_mask, self.config.logit_scale,
                             self.current.params.power_budget)
        return vel, split

    def apply(self, vel_enu: np.ndarray, split: np.ndarray):
        """Step with a velocity (n, 3) m/s and a power split (n, m) given directly (the MAVLink path):
        the velocity is clipped to the limits, the split is used on the connected slots as given."""
        if not self.agents:
            raise ActionError("apply() called on a finished episode: call reset() first")
        mask = self.radio_tick.connected_mask
        vel, s = clip_setpoints(np.asarray(vel_enu, float).reshape(self.n_uav, 3),
                                 np.asarray(split, float).reshape(mask.shape), self.alive, mask,
                                 *self.velocity_limits())
        return self._advance(vel, s, self.current.scenario.episode.tick_s)

    def _advance(self, vel: np.ndarray, split: np.ndarray, dt: float):
        """One step with the velocity (n, 3) and split (n, m) to apply: move, SUMO, radio, energy, events, r."""
        cfg = self.config
        ms = self.current
        sc = ms.scenario
        flying = self.alive.copy()
        old = self.pos.copy()
        self.pos = np.where(flying[:, None], old + vel * dt, old)
        self.vel = vel
        self.split = split
        # world advances
        self._pds = self._session.step()
        self.t_s += dt
        self.tick += 1
        tick = ms.radio.step(self.pos, self._pds.xyz, self._pds.mask, split)
        self.radio_tick = tick
        # energy of this step for the flying UAVs: computation + communication (Pw_ut + Pw_ur) + flight
        energy_j = self.energy.step(vel, dt, ms.radio.comm_power_w(tick), flying)
        cur = measure(self.pos, self.dest, flying, tick.sinr_ub_db, tick.qos, cfg.sinr_clip_db)
        # events, then the reward r term by term (finished UAVs get 0)
        z_surface = max_surface_along(ms.world.dsm, old, self.pos)
        ev = step_events(self.pos, flying, z_surface, cur["d_D"], cur["d_u"], self.energy.depleted, *self._box,
                         sc.episode.d_end_m, cfg.uav_collision_m)
        terms = weighted_terms(cfg, self._prev, cur, energy_j, self.pos[:, 2], z_surface, flying, ev)
        r = np.where(flying, total(terms), 0.0)
        done = ev.done
        truncate = self.t_s >= sc.episode.t_end_s - 1e-9
        self.uav_ec_j = self.energy.ec_j
        self.metrics.record(flying, cur["qos"], self.uav_ec_j, ev, self.t_s)
        self._prev = cur
        self.alive = flying & ~done
        self.uav_soc = self.energy.soc
        return self._outputs(r, terms, flying, done, truncate)

    def _outputs(self, r: np.ndarray, terms: np.ndarray, flying: np.ndarray, done: np.ndarray, truncate: bool):
        """The step's (observations, rewards, terminations, truncations, infos) by agent; ends the episode's
        agent list when every UAV has finished or at T_end. ``terms``: :func:`~.reward.weighted_terms`' rows."""
        cfg = self.config
        mt = self.metrics
        cur = self._prev
        obs = self._observe()
        agents = self.agents
        if cfg.keep_finished:  # terminal flags only when the whole episode ends
            over = truncate or not self.alive.any()
            ended = np.array([bool(o) and o != "timeout" for o in mt.outcome])
            term_v = ended & over
            trunc_v = ~ended & over
        else:
            term_v = done
            trunc_v = ~done & truncate
        # per-agent values as Python scalars, converted once per array
        r_l, term_l, trunc_l, done_l = r.tolist(), term_v.tolist(), trunc_v.tolist(), done.tolist()
        qos_l, sinr_l, d_l = cur["qos"].tolist(), self.radio_tick.sinr_ub_db.tolist(), cur["d_D"].tolist()
        terms_l = terms.T.tolist()  # (per UAV: its terms in TERMS order)
        fly_l = flying.tolist()
        ec_l, soc_l = self.uav_ec_j.tolist(), self.uav_soc.tolist()
        rewards: dict[str, float] = {}
        terms_d: dict[str, bool] = {}
        truncs: dict[str, bool] = {}
        infos: dict[str, dict[str, Any]] = {}
        for a in agents:
            i = self._index[a]
            rewards[a], terms_d[a], truncs[a] = r_l[i], term_l[i], trunc_l[i]
            breakdown = dict(zip(TERMS, terms_l[i], strict=True)) if fly_l[i] else dict.fromkeys(TERMS, 0.0)
            infos[a] = {"reward_secondary": qos_l[i], "qos": qos_l[i], "sinr_ub_db": sinr_l[i], "energy_j": ec_l[i],
                        "battery_frac": soc_l[i], "distance_m": d_l[i], "reward_terms": breakdown}
            if done_l[i] or truncate:
                infos[a]["outcome"] = mt.outcome[i] or "timeout"
        if truncate:
            mt.time_out()
            self.agents = []
        elif cfg.keep_finished:
            self.agents = [] if not self.alive.any() else agents
        else:
            self.agents = [a for a in agents if not done_l[self._index[a]]]
        if not self.agents:
            summary = mt.summary()
            for a in agents:
                infos[a]["episode_metrics"] = summary  # not "episode": SB3/Gymnasium reserve it for {"r", "l", "t"}
        return obs, rewards, terms_d, truncs, infos

    def _observe(self) -> dict[str, np.ndarray]:
        obs = observe(self.obs_layout, self.obs_dim, self._area, self.config.destination_obs, self.pos, self.dest,
                      self.alive, self._prev, self.radio_tick, np.concatenate([self.current.gd_xyz, self._pds.xyz]),
                      self._features)
        return {a: obs[self._index[a]].copy() for a in self.agents}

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

    # ---- features, entity sets, accessors ---------------------------------------------------------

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
                    "battery_frac": self.uav_soc.copy(), "alive": self.alive.copy()},
            "bs": {"xyz": sites.antenna_xyz_m, "azimuth_deg": sites.antenna_azimuth_deg, "site": sites.antenna_site},
            "gd": {"xyz": ms.gd_xyz.copy(), "service": types[:n_gd].copy()},
            "pd": {"xyz": self._pds.xyz.copy(), "mask": self._pds.mask.copy(), "service": types[n_gd:].copy()},
            "area": {"bounds": np.array(sc.area.bounds), "altitude": np.array([sc.uavs.altitude_min_m,
                                                                                 sc.uavs.altitude_max_m])},
        }

    def velocity_limits(self) -> tuple[float, float]:
        """(v_xy, v_z) in m/s on the current map: the config's limits, else the UAV type's."""
        t = self.current.uav
        return (self.config.v_xy_mps or t.v_max_h, self.config.v_z_mps or t.v_max_z)

    def map_world(self, name: str | None = None) -> World:
        """The :class:`~cosim.world.world.World` of map ``name`` (default: the current one), loaded on demand."""
        return self.current.world if name is None else self._maps[name].world

    @property
    def pedestrians(self) -> Any:
        """This step's PD slots from the SUMO session (``xyz`` (pd_max, 3), ``mask`` (pd_max,))."""
        return self._pds

