"""The co-simulation loop: SUMO + radio (the env) + policy + MAVLink vehicles + MCAP recorder.

Per tick (see docs/ARCHITECTURE.md):

1. the policy maps each UAV's observation (and the env's entity sets) to a normalised action;
2. the env decodes it into a velocity and a power split, which the policy's companion link encodes as
   MAVLink (SET_POSITION_TARGET_LOCAL_NED + the TUNNEL power split) to the vehicles;
3. the fleet reads every link (the policy's in-process link and the UDP endpoints of outside tools),
   decodes, applies PX4's mode rules and reports per UAV the velocity to fly and who commands it;
4. the env applies exactly that (``UrbanEnv.apply``): SUMO steps, radio links, energy, rewards;
5. the fleet publishes the new state as telemetry; the tick and every MAVLink frame go to the MCAP file.

With only the in-process link the run is deterministic: the same seed gives the same recording.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from cosim import __version__
from cosim.envs.urban import UrbanConfig, UrbanEnv, urban_config_from_dict


class Policy(Protocol):
    """Anything that flies the UAVs: observations (n, obs_dim) + entity sets -> actions (n, 3 + m) in [-1, 1]."""

    name: str

    def act(self, obs: np.ndarray, entities: dict[str, dict[str, np.ndarray]]) -> np.ndarray: ...


class DirectPolicy:
    """Baseline controller: fly straight at the destination at full speed, equal power split.

    It knows nothing of buildings, other UAVs or the radio map: a reference point, not a learned policy.
    """

    name = "direct"

    def __init__(self, env: UrbanEnv):
        self.env = env

    def act(self, obs: np.ndarray, entities: dict[str, dict[str, np.ndarray]]) -> np.ndarray:
        u = entities["uav"]
        d = u["dest"] - u["xyz"]
        vxy, vz = self.env.velocity_limits()
        a = np.zeros((len(d), 3 + self.env.m), np.float32)
        a[:, :3] = np.clip(d / np.array([vxy, vxy, vz]), -1.0, 1.0)
        return a


def read_policy(spec: str | None) -> tuple[Any, str, dict[str, Any] | None]:
    """``"direct"`` (None) or a checkpoint path -> (checkpoint policy or None, its sha256, the env config it was
    trained with)."""
    if spec in (None, "", "direct"):
        return None, "", None
    from cosim.errors import CosimError

    path = Path(spec)
    if not path.is_file():
        raise CosimError("policy checkpoint not found", file=path, field="--policy")
    import torch

    from cosim.fmeac.policy import Policy as FmeacPolicy

    # small nets, one decision per tick: one thread is fastest (more threads contend with SUMO and the radio model)
    torch.set_num_threads(int(os.environ.get("COSIM_TORCH_THREADS", "1")))
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    policy = FmeacPolicy.load(path)
    policy.name = str(policy.meta.get("algo", path.stem))
    return policy, digest, policy.env_config or None


def check_policy(policy: Any, env: UrbanEnv, spec: str) -> None:
    """A checkpoint policy must fit the env's observation and action layout."""
    from cosim.errors import CosimError

    s = policy.spec
    obs_dim = env.obs_dim - env.config.feature_dim
    if s.obs_dim != obs_dim or s.act_dim != 3 + env.m or env.n_uav > s.n_agents:
        raise CosimError(f"the policy expects obs {s.obs_dim} / action {s.act_dim} / up to {s.n_agents} UAVs; the "
                         f"scenario gives {obs_dim} / {3 + env.m} / {env.n_uav}", file=spec, field="--policy")


@dataclass
class RunConfig:
    """What ``cosim run`` runs."""

    scenario: str | None = None
    policy: str | None = None
    seed: int | None = None
    ticks: int | None = None  # default: the whole episode (until T_end or every UAV finished)
    realtime: float = 0.0  # 0 = as fast as possible; 1 = real time; 2 = twice as fast
    mavlink_udp: bool = True
    endpoints: tuple[str, ...] | None = None  # default cosim.mavlink.DEFAULT_ENDPOINTS
    sysid_base: int = 1
    allow_remote: bool = False
    signing: Any = None  # cosim.mavlink.Signing
    out: Path | None = None  # MCAP file; None = no recording
    foxglove_port: int | None = None  # also serve the run live to Foxglove (WebSocket) on 127.0.0.1:PORT
    record_writer: str = "process"  # "process": a writer process encodes and writes the MCAP file; "inline": here
    env_config: UrbanConfig = field(default_factory=UrbanConfig)


@dataclass
class RunSummary:
    scenario: str
    seed: int
    ticks: int
    sim_s: float
    wall_s: float
    outcome: list[str]
    completion_time_s: list[float | None]
    energy_j: list[float]
    mean_qos: list[float]
    controllers: list[str]
    out: Path | None
    mavlink_stats: dict[str, dict[str, int]]
    metrics: dict[str, Any]

    def table(self) -> list[str]:
        """Per-UAV rows and totals, for the terminal."""
        rows = [f"{'UAV':<6} {'outcome':<15} {'arrived':<8} {'time s':>7} {'energy kJ':>10} {'mean QoS':>9} "
                f"{'control':<9}"]
        for i, o in enumerate(self.outcome):
            t = self.completion_time_s[i]
            rows.append(f"uav_{i:<2} {o:<15} {'yes' if o == 'arrived' else 'no':<8} "
                        f"{'-' if t is None else f'{t:.0f}':>7} {self.energy_j[i] / 1e3:>10.2f} "
                        f"{self.mean_qos[i]:>9.3f} {self.controllers[i]:<9}")
        n_ok = sum(o == "arrived" for o in self.outcome)
        rows.append(f"total: {n_ok}/{len(self.outcome)} arrived, {sum(self.energy_j) / 1e3:.1f} kJ, "
                    f"mean QoS {self.metrics['mean_qos']:.3f}; {self.ticks} ticks = {self.sim_s:.0f} s simulated "
                    f"in {self.wall_s:.1f} s wall ({self.ticks / max(self.wall_s, 1e-9):.0f} ticks/s)")
        return rows


def _pkg_versions() -> dict[str, str]:
    out = {"cosim": __version__}
    for name in ("numpy", "torch", "libsumo", "eclipse-sumo", "pymavlink", "mcap"):
        with contextlib.suppress(PackageNotFoundError):
            out[name] = version(name)
    return out


class CoSimulation:
    """One run: env + policy + MAVLink fleet + recorder (see the module doc). Use as a context manager."""

    def __init__(self, cfg: RunConfig):
        from cosim.mavlink import DEFAULT_ENDPOINTS, Fleet

        self.cfg = cfg
        policy, self.policy_hash, trained_env = read_policy(cfg.policy)
        env_config = cfg.env_config
        if trained_env is not None and env_config == UrbanConfig():  # the env the policy was trained on
            env_config = urban_config_from_dict(trained_env)
        self.env = UrbanEnv(cfg.scenario or "city-0", config=env_config)
        if policy is not None:
            check_policy(policy, self.env, str(cfg.policy))
        self.policy = policy if policy is not None else DirectPolicy(self.env)
        sc = self.env.current.scenario
        self.seed = sc.seed if cfg.seed is None else int(cfg.seed)
        self.obs, _ = self.env.reset(seed=self.seed, options={"map": self.env.map_names[0]})
        endpoints = (cfg.endpoints if cfg.endpoints is not None else DEFAULT_ENDPOINTS) if cfg.mavlink_udp else ()
        self.fleet = Fleet(self.env.current.world.frame, self.env.pos.copy(), sysid_base=cfg.sysid_base,
                           endpoints=endpoints, signing=cfg.signing, n_power=self.env.m,
                           allow_remote=cfg.allow_remote)
        self.link = self.fleet.policy_link()
        self.recorder = None
        self.live = None
        try:
            if cfg.out is not None:
                self.recorder = self._open_recorder(cfg.out)
                if cfg.foxglove_port is not None:
                    from cosim.record.live import FoxgloveLive

                    self.live = FoxgloveLive(self.recorder.channel_specs(), port=cfg.foxglove_port)
                    self.recorder.mirror = self.live
            elif cfg.foxglove_port is not None:
                from cosim.errors import CosimError

                raise CosimError("the live view serves the recorded topics: drop --no-record", field="--foxglove")
            # after the recorder's start (a writer process: ~0.5 s): the engage's poll sends the UDP telemetry that
            # fell due meanwhile, so the first tick does not carry a burst of every stream of every vehicle
            self._engage()
        except BaseException:
            self.close()  # no writer process, socket or SUMO left behind
            raise
        self.tick = 0
        self._ids: dict[str, int] = {}  # SUMO person id -> record id (first seen, first numbered)
        self._last_tick = None  # the last tick's TickRecord (``last_record``)
        from cosim.record import TickRecord

        self._tick_record_cls = TickRecord  # (imported once: used every tick)

    # -- set-up ---------------------------------------------------------------------------------
    def _engage(self) -> None:
        self._publish()
        engaged = self.link.engage()
        if not np.all(engaged):
            raise RuntimeError(f"vehicles refused OFFBOARD at start: {np.nonzero(~engaged)[0].tolist()}")

    def new_episode(self, seed: int, out: Path | None = None) -> None:
        """Start another episode on the same map with ``seed``: env reset, vehicles re-homed and re-engaged, and
        (when recording) a new log ``out`` (MCAP time restarts with the episode)."""
        if self.recorder is not None:
            self.recorder.close()
            self.recorder = None
        self.seed = int(seed)
        self.obs, _ = self.env.reset(seed=self.seed, options={"map": self.env.current.scenario.name
                                                               if self.env.current.scenario.name in self.env.map_names
                                                               else self.env.map_names[0]})
        self.fleet.reset(self.env.pos.copy())
        self.tick = 0
        if out is not None:
            self.recorder = self._open_recorder(out)
            if self.live is not None:
                self.recorder.mirror = self.live
        self._engage()  # (after the recorder's start, as in __init__)

    def _open_recorder(self, out: Path):
        from cosim.record import Recorder
        from cosim.record.scene import static_scene_from_world

        env = self.env
        ms = env.current
        static = static_scene_from_world(ms.world, ms.gd_xyz, env.pos.copy(), env.dest.copy())
        meta = {
            "cosim.run": {"scenario": ms.scenario.name, "scenario_path": str(ms.scenario.path), "seed": str(self.seed),
                          "policy": getattr(self.policy, "name", "policy"), "policy_sha256": self.policy_hash,
                          "policy_spec": self.cfg.policy or "direct",
                          "episode_seed": str(env.episode_seed), "tick_s": str(ms.scenario.episode.tick_s)},
            "cosim.versions": _pkg_versions(),
        }
        attachments = [("scenario.toml", "application/toml", ms.scenario.path.read_bytes())]
        out.parent.mkdir(parents=True, exist_ok=True)
        return Recorder(out, frame=ms.world.frame, static=static, metadata=meta, attachments=attachments,
                        writer=self.cfg.record_writer)

    def _publish(self, soc: np.ndarray | None = None) -> None:
        env = self.env
        # the ground under the UAVs, looked up when landing detection asks for it (not on most ticks)
        self.fleet.publish_state(env.t_s, env.pos, env.vel, env.uav_soc if soc is None else soc,
                                 ground_z_m=self._ground_at)

    def _ground_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The current map's ground height at (x, y), the nearest edge cell off the grid."""
        return self.env.current.world.dsm.ground_at(x, y, outside=None)

    # -- the loop -------------------------------------------------------------------------------
    def step(self) -> bool:
        """One tick; returns False when the episode is over."""
        env = self.env
        if not env.agents:
            return False
        n = env.n_uav
        obs = np.zeros((n, env.obs_dim), np.float32)
        for a, o in self.obs.items():
            obs[env.agent_index[a]] = o
        action = np.asarray(self.policy.act(obs, env.entities()), np.float32).reshape(n, 3 + env.m)
        vel, split = env.decode_actions({a: action[env.agent_index[a]] for a in env.agents})
        self.link.send_actions(vel, split)
        self.fleet.poll()
        cmds = self.fleet.commands()
        # the vehicles' decoded commands are what the env applies; the split only comes from the policy link
        self.obs, rewards, _, _, infos = env.apply(cmds.vel_enu, cmds.power_split)
        soc = env.uav_soc  # (``energy.soc`` as the step computed it: once for the fleet and the record)
        self._publish(soc)  # its telemetry goes out with the next tick's poll (or while pacing)
        self._last_tick = record = self.tick_record(action, rewards, infos, cmds)
        frames = self.fleet.drain_frames()
        if self.recorder is not None:  # with the tick's MAVLink frames ("in": to the vehicles)
            self.recorder.write_tick(record, [("to_uav" if f.direction == "in" else "from_uav", f.sysid, f.data)
                                              for f in frames])
        self.tick += 1
        return bool(env.agents)

    @property
    def last_record(self):
        """The :class:`cosim.record.TickRecord` of the last tick, as recorded (normalized); None before the first
        tick."""
        return None if self._last_tick is None else self._last_tick.normalized()

    def tick_record(self, action: np.ndarray, rewards: dict, infos: dict, cmds):
        """The :class:`cosim.record.TickRecord` of the tick just simulated: the env's state, the present
        pedestrians, each link slot's device as the record numbers it, the policy's ``action``, the rewards, the
        vehicles' modes (``cmds``, the fleet's commands; a finished UAV's outcome instead)."""
        env = self.env
        radio = env.radio_tick
        pds = env.pedestrians
        gd = env.current.gd_xyz
        g = len(gd)
        slots, ids, dev_map = self._pd_ids(pds.ids, pds.mask, g)
        n = env.n_uav
        r, r_hat = np.zeros(n), np.zeros(n)
        index = env.agent_index
        for a, v in rewards.items():
            r[index[a]], r_hat[index[a]] = v, infos[a]["reward_secondary"]
        alive, outcome = env.alive.tolist(), env.metrics.outcome
        modes = np.array([m if alive[i] else outcome[i].upper() for i, m in enumerate(cmds.mode)], dtype=object)
        cm = radio.connected_mask
        # (in the canonical dtypes, so that ``normalized()`` passes the arrays through: the action as float64)
        return self._tick_record_cls(
            t_s=env.t_s, step=self.tick, uav_pos=env.pos, uav_vel=env.vel, uav_battery_frac=env.uav_soc,
            uav_energy_j=env.uav_ec_j, uav_mode=modes, pd_xyz=pds.xyz.take(slots, axis=0), pd_ids=ids, gd_xyz=gd,
            serving_antenna=radio.serving, sinr_ub_db=radio.sinr_ub_db,
            link_dev=dev_map[np.where(cm, radio.connected, -1)], link_mask=cm, link_capacity_bps=radio.capacity_bps,
            power_split=radio.split, action=np.asarray(action, np.float64), r=r, r_hat=r_hat,
            qos=np.add.reduce(radio.qos, axis=1))

    def _pd_ids(self, slot_ids: list, mask: np.ndarray, n_gd: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(present PD slots, their record ids, the device map) of this tick. Record ids are stable (first seen,
        first numbered), in slot order; the device map takes the radio model's device index (GDs, then PD slots) to
        the record's (GDs, then the present PDs), with -1 for absent PDs and at index -1 (the unused link slots)."""
        slots = np.flatnonzero(mask)
        known = self._ids
        ids = np.array([known.setdefault(slot_ids[s], len(known)) for s in slots.tolist()], np.int64)
        dev_map = np.full(n_gd + len(mask) + 1, -1, np.int64)
        dev_map[:n_gd] = np.arange(n_gd)
        dev_map[n_gd + slots] = np.arange(n_gd, n_gd + len(slots))
        return slots, ids, dev_map

    def run(self, on_tick: Callable[[CoSimulation], None] | None = None) -> RunSummary:
        """Run until the episode ends or ``cfg.ticks``; pace to ``cfg.realtime`` if set."""
        cfg = self.cfg
        dt = self.env.current.scenario.episode.tick_s
        t0 = time.perf_counter()
        while cfg.ticks is None or self.tick < cfg.ticks:
            if not self.step():
                break
            if on_tick is not None:
                on_tick(self)
            if cfg.realtime > 0:
                due = t0 + self.tick * dt / cfg.realtime
                while (left := due - time.perf_counter()) > 0:
                    self.fleet.wait(min(left, 0.05))  # keep serving the UDP links while pacing
        return self.summary(time.perf_counter() - t0)

    def summary(self, wall_s: float) -> RunSummary:
        env = self.env
        mt = env.metrics
        outcome = [o or ("flying" if env.alive[i] else "") for i, o in enumerate(mt.outcome)]
        qos = (mt.qos_sum / np.maximum(mt.qos_steps, 1)).tolist()
        ctrl = [c.value if hasattr(c, "value") else str(c) for c in self.fleet.commands().controller]
        times = [None if np.isnan(t) else float(t) for t in mt.completion_time_s]
        return RunSummary(env.current.scenario.name, self.seed, self.tick, env.t_s, wall_s, outcome, times,
                          mt.energy_j.tolist(), qos, ctrl, self.cfg.out, self.fleet.stats, mt.summary())

    def close(self) -> None:
        if self.recorder is not None:
            self.recorder.close()
            self.recorder = None
        if self.live is not None:
            self.live.close()
            self.live = None
        self.fleet.close()
        self.env.close()

    def __enter__(self) -> CoSimulation:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class VerifyReport:
    ticks: int
    matched: int
    first_mismatch: int | None
    fields: list[str]

    @property
    def ok(self) -> bool:
        return self.first_mismatch is None and self.matched == self.ticks


def verify_log(path: str | Path) -> VerifyReport:
    """Re-simulate a recorded run from its scenario, seed and policy (in-process MAVLink only) and compare every
    recorded tick with the new one. A run that outside tools commanded diverges where they took over."""
    from dataclasses import fields as dc_fields

    from cosim.errors import CosimError
    from cosim.record import LogReader, iter_ticks

    path = Path(path)
    with LogReader(path) as r:
        meta = r.metadata()
    run = meta.get("cosim.run")
    if not run:
        raise CosimError("no cosim.run metadata: not a cosim run log", file=path)
    spec = run.get("policy_spec", "direct")
    recorded = list(iter_ticks(path))
    cfg = RunConfig(scenario=run["scenario_path"], policy=None if spec == "direct" else spec, seed=int(run["seed"]),
                    ticks=len(recorded), mavlink_udp=False, out=None)
    with CoSimulation(cfg) as sim:
        if spec != "direct" and sim.policy_hash != run.get("policy_sha256"):
            raise CosimError("the policy checkpoint changed since the run (sha256 differs)", file=spec)
        matched = 0
        for rec in recorded:
            if not sim.env.agents:
                return VerifyReport(len(recorded), matched, rec.step, ["the re-simulated episode ended earlier"])
            sim.step()
            new = sim.last_record.normalized()
            if not new.equals(rec):
                bad = [f.name for f in dc_fields(rec) if not _same(getattr(new, f.name), getattr(rec, f.name))]
                return VerifyReport(len(recorded), matched, rec.step, bad)
            matched += 1
    return VerifyReport(len(recorded), matched, None, [])


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape:
            return False
        if a.dtype.kind in "fc" and b.dtype.kind in "fc":
            return bool(np.array_equal(a, b, equal_nan=True))
        return bool(np.array_equal(a, b))
    return a == b


class MavlinkReplay:
    """A replay tick sink that re-emits the recorded vehicles as live MAVLink on ``endpoints``."""

    def __init__(self, frame, endpoints: list[str], allow_remote: bool = False):
        self.frame = frame
        self.endpoints = endpoints
        self.allow_remote = allow_remote
        self.fleet = None

    def __call__(self, tick) -> None:
        from cosim.mavlink import Fleet

        if self.fleet is None:
            self.fleet = Fleet(self.frame, tick.uav_pos, endpoints=self.endpoints, allow_remote=self.allow_remote,
                               record_frames=False)
        self.fleet.publish_state(tick.t_s, tick.uav_pos, tick.uav_vel, np.clip(tick.uav_battery_frac, 0, 1))
        self.fleet.poll()

    def close(self) -> None:
        if self.fleet is not None:
            self.fleet.close()
