"""Training: one :class:`~cosim.envs.urban.UrbanEnv`, all UAVs' transitions into one buffer (Algorithm 4).

Each env step: f_e for every UAV from the feature model (and ``env.set_features``), one shared actor
acts for all flying UAVs at once, every flying UAV's transition goes into the buffer, then
``gradient_steps`` updates. Episodes are seeded from (seed, episode index), so a run resumed from a
checkpoint (written atomically at episode ends) continues exactly as the uninterrupted run would.

Logs in the run folder: ``episodes.csv`` (per episode: r, r_hat, QoS, completion time, success, SPS),
``updates.csv`` (losses per critic, alpha, every ``log_every`` updates), TensorBoard scalars in ``tb/``
(when the tensorboard package is installed), ``checkpoint.pt`` + ``buffer.npz`` (resume),
``final.pt`` (the policy) and ``reward_curve.png``.
"""

from __future__ import annotations

import csv
import json
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cosim.errors import CosimError
from cosim.fmeac.buffer import EntityCaps, ReplayBuffer
from cosim.fmeac.checkpoint import load_checkpoint, save_checkpoint
from cosim.fmeac.eac import EAC, EACConfig, Spec, preset
from cosim.fmeac.features import FeatureModel, describe, make_feature_model

DEFAULT_PAN = "checkpoints/pan.pt"

EPISODE_FIELDS = ["episode", "step", "map", "length", "reward", "reward_secondary", "mean_qos", "completion_time_s",
                  "success_rate", "collisions", "sps", "wall_s"]


#: the discount for the urban task, unless ``algo_overrides`` sets one. The paper gives none; with SB3's 0.99 every
#: algorithm's critic came to overvalue hovering short of the destination and training success collapsed after
#: 5k env steps; 0.95 keeps it (docs/COLLAPSE.md). The EAC core's own default stays 0.99 (Gymnasium tasks).
URBAN_GAMMA = 0.95


@dataclass
class TrainConfig:
    """One training run."""

    algo: str = "pan-eac"
    maps: str = "train"
    steps: int = 20_000  # env steps (each gives one transition per flying UAV)
    seed: int = 0
    out: str = "runs/pan-eac-s0"
    checkpoint_every: int = 2_000  # env steps; written at the first episode end past each multiple
    log_every: int = 100  # updates between updates.csv rows
    pan_weights: str = DEFAULT_PAN
    env: dict[str, Any] = field(default_factory=dict)  # UrbanConfig overrides
    algo_overrides: dict[str, Any] = field(default_factory=dict)  # EACConfig overrides
    progress: bool = True
    tensorboard: bool = True
    plot: bool = True

    def algo_config(self) -> EACConfig:
        ov = {"gamma": URBAN_GAMMA, **self.algo_overrides}
        cfg = preset(self.algo, **ov)
        if cfg.features.kind == "pan" and not cfg.features.pan_weights:
            cfg.features.pan_weights = self.pan_weights
        return cfg


def episode_seed(seed: int, episode: int) -> int:
    """The env reset seed of an episode: a function of (run seed, episode index) only."""
    return int(np.random.SeedSequence([int(seed), int(episode)]).generate_state(1)[0])


def set_seed(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)


class _Progress:
    """tqdm when installed and wanted, else a line every few percent on stderr."""

    def __init__(self, total: int, initial: int, enabled: bool, desc: str):
        self.bar = None
        self.enabled = enabled
        self.total, self.n, self.desc = total, initial, desc
        self._last = -1
        if enabled:
            try:
                from tqdm import tqdm

                self.bar = tqdm(total=total, initial=initial, desc=desc, unit="step", dynamic_ncols=True,
                                file=sys.stderr)
            except ImportError:
                pass

    def update(self, k: int, postfix: dict[str, Any] | None = None) -> None:
        self.n += k
        if self.bar is not None:
            self.bar.update(k)
            if postfix:
                self.bar.set_postfix(postfix, refresh=False)
        elif self.enabled:
            pct = int(100 * self.n / max(self.total, 1))
            if pct // 5 != self._last:
                self._last = pct // 5
                extra = " ".join(f"{k}={v}" for k, v in (postfix or {}).items())
                print(f"{self.desc}: {self.n}/{self.total} ({pct}%) {extra}", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


class _Scalars:
    """TensorBoard scalars (optional dependency): no-ops when tensorboard is absent or disabled."""

    def __init__(self, folder: Path, enabled: bool, purge_step: int | None):
        self.w = None
        if enabled:
            try:
                from torch.utils.tensorboard import SummaryWriter

                self.w = SummaryWriter(str(folder), purge_step=purge_step)
            except ImportError:
                print("note: tensorboard is not installed; CSV logs only", file=sys.stderr)

    def add(self, tag: str, value: float, step: int) -> None:
        if self.w is not None and value is not None and np.isfinite(value):
            self.w.add_scalar(tag, float(value), step)

    def close(self) -> None:
        if self.w is not None:
            self.w.close()


def make_env(maps: str, feature_dim: int, overrides: dict[str, Any] | None = None):
    from cosim.envs.urban import RewardWeights, UrbanConfig, UrbanEnv

    ov = dict(overrides or {})
    if isinstance(ov.get("reward"), dict):
        ov["reward"] = RewardWeights(**ov["reward"])
    cfg = UrbanConfig(**{**ov, "feature_dim": feature_dim, "keep_finished": False})
    return UrbanEnv(maps, config=cfg)


class Trainer:
    """A run: env, algorithm, buffer, logs; :meth:`run` trains to ``cfg.steps`` (resuming when asked)."""

    def __init__(self, cfg: TrainConfig, env: Any | None = None, resume: bool = False):
        self.cfg = cfg
        self.out = Path(cfg.out)
        self.ck_path = self.out / "checkpoint.pt"
        self.buf_path = self.out / "buffer.npz"
        ck = None
        if resume:
            if not self.ck_path.is_file():
                raise CosimError(f"--resume: no checkpoint in {self.out} (start without --resume)")
            ck = load_checkpoint(self.ck_path)
            saved = ck["meta"]["train_config"]
            for k in ("algo", "maps", "seed"):
                if saved[k] != getattr(cfg, k):
                    raise CosimError(f"--resume: the checkpoint was made with {k} = {saved[k]!r}, "
                                     f"not {getattr(cfg, k)!r}")
        elif self.ck_path.exists():
            raise CosimError(f"{self.out} already holds a run (use --resume to continue it, or another --out)")
        self.acfg = EACConfig.from_dict(ck["config"]) if ck else cfg.algo_config()
        set_seed(cfg.seed)
        fm: FeatureModel = make_feature_model(self.acfg.features)
        self._own_env = env is None
        self.env = env if env is not None else make_env(cfg.maps, fm.dim, cfg.env)
        if env is not None and env.config.feature_dim != fm.dim:
            raise CosimError(f"the env has feature_dim {env.config.feature_dim}, the feature model {fm.dim}")
        if ck is not None:  # a run continues on the observation encoding it started with
            from cosim.envs.urban import urban_config_from_dict

            was = urban_config_from_dict(ck.get("env_config", {})).destination_obs
            if was != self.env.config.destination_obs:
                raise CosimError(f"--resume: the run was trained with destination_obs = {was!r}, this env uses "
                                 f"{self.env.config.destination_obs!r} (pass it in the env overrides)",
                                 file=self.ck_path)
        self.spec = Spec.from_env(self.env)
        self.algo = EAC(self.acfg, self.spec, fm)
        self.algo.generator.manual_seed(cfg.seed)
        self.store_entities = fm.trainable
        caps = EntityCaps(n_uav=self.env.n_uav) if self.store_entities else None
        feat_cache = 0 if fm.trainable else fm.dim
        self.buffer = ReplayBuffer(self.acfg.buffer_size, self.spec.obs_dim, self.spec.act_dim, feat_cache, caps,
                                   seed=cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        self.step = 0
        self.episode = 0
        self.rows: list[dict[str, Any]] = []
        self.wall0 = 0.0
        if ck is not None:
            self._restore(ck)

    # ---- checkpoints --------------------------------------------------------------------------

    def payload(self) -> dict[str, Any]:
        from cosim.envs.urban import env_config_dict

        return {
            "config": self.acfg.to_dict(), "spec": self.spec.to_dict(), "feature_model": describe(self.algo.features),
            "env_config": env_config_dict(self.env.config), "state": self.algo.training_state(),
            "rng": {"torch": torch.get_rng_state(), "numpy_global": np.random.get_state(),
                    "trainer": self.rng.bit_generator.state},
            "counters": {"step": self.step, "episode": self.episode, "updates": self.algo.n_updates,
                         "wall_s": self.wall0},
            "meta": {"train_config": asdict(self.cfg), "command": " ".join(sys.argv), "steps": self.step,
                     "episodes": self.episode, "maps": list(self.env.map_names), "algo": self.cfg.algo,
                     "seed": self.cfg.seed, "feature_weights_sha256": getattr(self.algo.features, "weights_hash", ""),
                     "torch": torch.__version__},
        }

    def save(self, final: bool = False) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        if not final:
            self.buffer.save(self.buf_path)  # first the buffer, then the checkpoint that points at it
            save_checkpoint(self.ck_path, self.payload())
        else:
            p = self.payload()
            p["state"] = {"model": p["state"]["model"], "optim": {}, "n_updates": self.algo.n_updates,
                          "generator": p["state"]["generator"]}
            save_checkpoint(self.out / "final.pt", p)

    def _restore(self, ck: dict[str, Any]) -> None:
        self.algo.load_training_state(ck["state"])
        torch.set_rng_state(ck["rng"]["torch"])
        np.random.set_state(ck["rng"]["numpy_global"])
        self.rng.bit_generator.state = ck["rng"]["trainer"]
        c = ck["counters"]
        self.step, self.episode, self.wall0 = int(c["step"]), int(c["episode"]), float(c["wall_s"])
        if not self.buf_path.is_file():
            raise CosimError(f"--resume: {self.buf_path} is missing")
        self.buffer.load(self.buf_path)
        path = self.out / "episodes.csv"
        if path.is_file():  # drop the rows a killed run wrote after its last checkpoint
            with path.open(newline="") as f:
                self.rows = [r for r in csv.DictReader(f) if int(r["episode"]) < self.episode]
        up = self.out / "updates.csv"
        if up.is_file() and up.stat().st_size:
            with up.open(newline="") as f:
                rd = csv.DictReader(f)
                keep = [r for r in rd if int(r["update"]) <= self.algo.n_updates]
                names = rd.fieldnames or []
            with up.open("w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=names)
                w.writeheader()
                w.writerows(keep)

    # ---- the loop -----------------------------------------------------------------------------

    def _features(self, ent: dict[str, Any]) -> np.ndarray:
        fm = self.algo.features
        if fm.dim == 0:
            return np.zeros((self.env.n_uav, 0), np.float32)
        with torch.no_grad():
            return fm.for_entities(ent).numpy()

    def run(self) -> dict[str, Any]:
        cfg, env, algo, buf = self.cfg, self.env, self.algo, self.buffer
        acfg = self.acfg
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "config.json").write_text(json.dumps({"train": asdict(cfg), "algo": acfg.to_dict()}, indent=2,
                                                         default=str))
        tb = _Scalars(self.out / "tb", cfg.tensorboard, purge_step=self.step if self.step else None)
        ep_file = (self.out / "episodes.csv").open("w", newline="")
        ep_csv = csv.DictWriter(ep_file, fieldnames=EPISODE_FIELDS)
        ep_csv.writeheader()
        for r in self.rows:
            ep_csv.writerow({k: r.get(k, "") for k in EPISODE_FIELDS})
        up_path = self.out / "updates.csv"
        up_file = up_path.open("a", newline="")
        up_csv: csv.DictWriter | None = None
        bar = _Progress(cfg.steps, self.step, cfg.progress, cfg.algo)
        n = env.n_uav
        next_ck = (self.step // cfg.checkpoint_every + 1) * cfg.checkpoint_every
        t_start = time.perf_counter() - self.wall0
        last = {}
        try:
            while self.step < cfg.steps:
                t_ep = time.perf_counter()
                obs_d, info = env.reset(seed=episode_seed(cfg.seed, self.episode))
                map_name = info[env.possible_agents[0]]["map"]
                ent = env.entities()
                f = self._features(ent)
                if f.shape[1]:
                    env.set_features(f)
                snap = buf.add_snapshot(map_name, ent) if self.store_entities else 0
                obs = np.zeros((n, env.obs_dim), np.float32)
                ep_r = ep_rh = 0.0
                length = 0
                metrics: dict[str, Any] = {}
                while env.agents:
                    agents = list(env.agents)
                    idx = np.array([env.agent_index[a] for a in agents])
                    obs[:] = 0.0
                    for a in agents:
                        obs[env.agent_index[a]] = obs_d[a]
                    o = obs[idx, : self.spec.obs_dim]
                    if self.step < acfg.learning_starts:
                        act = self.rng.uniform(-1.0, 1.0, (len(idx), self.spec.act_dim)).astype(np.float32)
                    else:
                        act = algo.act(o, f[idx], idx, rng=self.rng)
                    obs_d, rew, term, trunc, infos = env.step({a: act[k] for k, a in enumerate(agents)})
                    ent = env.entities()
                    f_next = self._features(ent)
                    if f_next.shape[1]:
                        env.set_features(f_next)
                    nsnap = buf.add_snapshot(map_name, ent) if self.store_entities else 0
                    r = np.array([rew[a] for a in agents], np.float32)
                    rh = np.array([infos[a]["reward_secondary"] for a in agents], np.float32)
                    no = np.stack([obs_d[a][: self.spec.obs_dim] for a in agents])
                    d = np.array([term[a] for a in agents], np.float32)
                    cached = not self.store_entities and f.shape[1] > 0
                    buf.add(o, act, r, rh, no, d, idx, f[idx] if cached else None, f_next[idx] if cached else None,
                            snap, nsnap)
                    f, snap = f_next, nsnap
                    ep_r += float(r.sum())
                    ep_rh += float(rh.sum())
                    length += 1
                    self.step += 1
                    for a in agents:
                        if "episode_metrics" in infos[a]:
                            metrics = infos[a]["episode_metrics"]
                    if self.step >= acfg.learning_starts and len(buf) >= acfg.batch_size:
                        for _ in range(acfg.gradient_steps):
                            last = algo.update(buf.sample(acfg.batch_size))
                            if algo.n_updates % cfg.log_every == 0:
                                row = {"update": algo.n_updates, "step": self.step, **last}
                                if up_csv is None:
                                    up_csv = csv.DictWriter(up_file, fieldnames=list(row))
                                    if up_path.stat().st_size == 0:
                                        up_csv.writeheader()
                                up_csv.writerow(row)
                                for k, v in last.items():
                                    tb.add(k if "/" in k else f"train/{k}", v, self.step)
                    bar.update(1)
                    if self.step >= cfg.steps:
                        break
                wall = time.perf_counter() - t_ep
                row = {"episode": self.episode, "step": self.step, "map": map_name, "length": length,
                       "reward": round(ep_r, 4), "reward_secondary": round(ep_rh, 4),
                       "mean_qos": metrics.get("mean_qos"), "completion_time_s": metrics.get("completion_time_s"),
                       "success_rate": metrics.get("success_rate"), "collisions": metrics.get("collisions"),
                       "sps": round(length / max(wall, 1e-9), 2), "wall_s": round(time.perf_counter() - t_start, 2)}
                if not metrics:  # the run's step budget cut the episode short
                    row["success_rate"] = float(env.metrics.success.mean())
                self.rows.append(row)
                ep_csv.writerow(row)
                ep_file.flush()
                up_file.flush()
                for k in ("reward", "reward_secondary", "mean_qos", "completion_time_s", "success_rate", "sps"):
                    if row[k] is not None:
                        tb.add(f"episode/{k}", row[k], self.step)
                bar.update(0, {"R": f"{ep_r:.0f}", "Rh": f"{ep_rh:.0f}", "alpha": f"{last.get('alpha', 1):.3f}"})
                self.episode += 1
                self.wall0 = time.perf_counter() - t_start
                if self.step >= next_ck and self.step < cfg.steps:
                    self.save()
                    next_ck = (self.step // cfg.checkpoint_every + 1) * cfg.checkpoint_every
            self.wall0 = time.perf_counter() - t_start
            self.save()
            self.save(final=True)
        finally:
            bar.close()
            tb.close()
            if self._own_env:
                env.close()
            ep_file.close()
            up_file.close()
        if cfg.plot:
            plot_reward_curve(self.rows, self.out / "reward_curve.png", f"{cfg.algo} seed {cfg.seed}")
        return {"steps": self.step, "episodes": self.episode, "final": str(self.out / "final.pt"),
                "wall_s": self.wall0}


def plot_reward_curve(rows: list[dict[str, Any]], path: Path, title: str) -> None:
    """Episode reward r and r_hat against env steps (a moving average over 10 episodes on top)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not rows:
        return
    x = np.array([float(r["step"]) for r in rows])
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, key, label in ((axes[0], "reward", "episode reward r (sum over UAVs)"),
                           (axes[1], "reward_secondary", "episode r_hat (sum over UAVs)")):
        y = np.array([float(r[key]) for r in rows])
        ax.plot(x, y, ".", alpha=0.35, ms=3)
        k = min(10, len(y))
        if k > 1:
            ax.plot(x[k - 1:], np.convolve(y, np.ones(k) / k, mode="valid"), "-", lw=1.5)
        ax.set_xlabel("env steps")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)
