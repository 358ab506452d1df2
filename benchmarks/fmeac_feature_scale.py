"""Scale of FM-EAC's PAN features f_e against the observation entries the critic sees beside them (issue 6:
"feature normalisation" as a reason FM-EAC might not beat SAC).

Random actions on the training maps (city-0..2), 3 episodes x up to 60 steps; prints mean |.|, mean per-dim
std and max |.| of f_e = beta_P * PAN(P_A) and of the observation (without the feature slots), the number of
f_e dimensions that never move, and how much f_e differs between the UAVs of one step.

Run: ``python benchmarks/fmeac_feature_scale.py [--episodes N] [--steps N]``.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from cosim.envs.urban import UrbanEnv
from cosim.fmeac.features import load_pan
from cosim.fmeac.train import DEFAULT_PAN


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--pan-weights", default=DEFAULT_PAN)
    args = ap.parse_args()
    torch.set_num_threads(1)
    pan = load_pan(args.pan_weights)
    env = UrbanEnv(maps="train")
    rng = np.random.default_rng(0)
    feats, obs_rows, spread = [], [], []
    for ep in range(args.episodes):
        obs, _ = env.reset(seed=ep, options={"map": env.map_names[ep % len(env.map_names)]})
        for _ in range(args.steps):
            if not env.agents:
                break
            with torch.no_grad():
                f = pan.for_entities(env.entities()).numpy()
            feats.append(f)
            spread.append(f.std(0).mean())
            obs_rows.append(np.stack([obs[a] for a in env.agents]))
            obs, *_ = env.step({a: rng.uniform(-1, 1, env.action_space(a).shape).astype(np.float32)
                                for a in env.agents})
    env.close()
    f, o = np.concatenate(feats), np.concatenate(obs_rows)
    if env.config.feature_dim:
        o = o[:, :o.shape[1] - env.config.feature_dim]
    print(f"PAN: beta_P {pan.beta:.3f}, {pan.dim} dims; {len(f)} UAV samples")
    for name, a in (("f_e", f), ("obs", o)):
        print(f"{name:<4} mean |.| {np.abs(a).mean():.3f}  per-dim std (mean) {a.std(0).mean():.3f}  "
              f"max |.| {np.abs(a).max():.2f}  dims with std < 1e-3: {(a.std(0) < 1e-3).sum()}/{a.shape[1]}")
    print(f"f_e std across the UAVs of one step (mean over steps): {np.mean(spread):.3f}")
    print(f"ratio f_e / obs: mean |.| {np.abs(f).mean() / np.abs(o).mean():.1f}x, per-dim std "
          f"{f.std(0).mean() / o.std(0).mean():.1f}x")


if __name__ == "__main__":
    main()
