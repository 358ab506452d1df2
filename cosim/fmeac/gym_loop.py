"""A single-agent Gymnasium loop over the same core (for checking SAC/TD3/DDPG on Pendulum-v1 etc.)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch

from cosim.fmeac.buffer import ReplayBuffer
from cosim.fmeac.eac import EAC, EACConfig, Spec
from cosim.fmeac.features import NoFeatures


def gym_spec(env: Any) -> Spec:
    """A Box-action env as a spec: every action variable in the Gaussian (or deterministic) head."""
    lo, hi = env.action_space.low.astype(float), env.action_space.high.astype(float)
    return Spec(obs_dim=int(np.prod(env.observation_space.shape)), n_gauss=int(np.prod(env.action_space.shape)),
                action_scale=tuple((hi - lo) / 2), action_bias=tuple((hi + lo) / 2))


def evaluate_gym(algo: EAC, env_id: str, episodes: int, seed: int) -> list[float]:
    import gymnasium as gym

    env = gym.make(env_id)
    out = []
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        done, ret = False, 0.0
        while not done:
            a = algo.act(obs[None].astype(np.float32), np.zeros((1, 0)), np.zeros(1, np.int64), deterministic=True)
            obs, r, term, trunc, _ = env.step(a[0])
            ret += float(r)
            done = term or trunc
        out.append(ret)
    env.close()
    return out


def train_gym(env_id: str, cfg: EACConfig, steps: int, seed: int, eval_every: int = 0,
              eval_episodes: int = 10) -> dict[str, Any]:
    """Train on a Gymnasium env (terminations stop bootstrapping, truncations do not); returns eval returns."""
    import gymnasium as gym

    torch.manual_seed(seed)
    env = gym.make(env_id)
    env.action_space.seed(seed)
    spec = gym_spec(env)
    algo = EAC(cfg, spec, NoFeatures())
    algo.generator.manual_seed(seed)
    buf = ReplayBuffer(min(cfg.buffer_size, steps), spec.obs_dim, spec.act_dim, seed=seed)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    t0 = time.perf_counter()
    curve = []
    zero_f, uid = np.zeros((1, 0), np.float32), np.zeros(1, np.int64)
    for step in range(1, steps + 1):
        if step <= cfg.learning_starts:
            a = env.action_space.sample()[None]
        else:
            a = algo.act(obs[None].astype(np.float32), zero_f, uid, rng=rng)
        nobs, r, term, trunc, _ = env.step(a[0])
        buf.add(obs[None], a, np.array([r]), np.zeros(1), nobs[None], np.array([float(term)]), uid)
        obs = nobs
        if term or trunc:
            obs, _ = env.reset()
        if step > cfg.learning_starts:
            for _ in range(cfg.gradient_steps):
                algo.update(buf.sample(cfg.batch_size))
        if eval_every and step % eval_every == 0 and step < steps:
            curve.append({"step": step, "mean": float(np.mean(evaluate_gym(algo, env_id, 5, 10_000 + seed)))})
    final = evaluate_gym(algo, env_id, eval_episodes, 10_000 + seed)
    env.close()
    return {"env": env_id, "seed": seed, "steps": steps, "eval_returns": final, "eval_mean": float(np.mean(final)),
            "eval_std": float(np.std(final)), "curve": curve, "wall_s": time.perf_counter() - t0,
            "algo": cfg.algo}
