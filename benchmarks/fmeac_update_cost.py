"""Update cost: one gradient step (batch 256, 1 thread) of our SAC, EAC-SAC (4 critics + PAN) and GNN-EAC,
against Stable-Baselines3 SAC's ``train(gradient_steps=1)`` on the same machine, in one run.

Problem sizes are the urban env's (city-0: 4 UAVs, m = 5): obs 37 (+ 4 one-hot UAV id), action 8;
SB3 gets a dummy Box env with obs 41 and action 8, the same 256-256 nets. Both sides include sampling
the batch from their replay buffer. Writes ``benchmarks/results/fmeac_update_cost.json``.

    python benchmarks/fmeac_update_cost.py [--reps 200]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parent.parent
OUT = REPO / "benchmarks" / "results" / "fmeac_update_cost.json"
OBS, M, U, BATCH = 37, 5, 4, 256


def _time(fn, reps: int, warm: int = 20) -> dict[str, float]:
    for _ in range(warm):
        fn()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    ts_ms = [1e3 * x for x in ts]
    return {"median_ms": statistics.median(ts_ms), "mean_ms": statistics.fmean(ts_ms),
            "p10_ms": float(np.percentile(ts_ms, 10)), "p90_ms": float(np.percentile(ts_ms, 90))}


def sb3_step(reps: int) -> dict[str, float]:
    import gymnasium as gym
    from stable_baselines3 import SAC

    class Dummy(gym.Env):
        observation_space = gym.spaces.Box(-10, 10, (OBS + U,), np.float32)
        action_space = gym.spaces.Box(-1, 1, (3 + M,), np.float32)

        def reset(self, seed=None, options=None):
            return np.zeros(OBS + U, np.float32), {}

        def step(self, a):
            return np.zeros(OBS + U, np.float32), 0.0, False, False, {}

    model = SAC("MlpPolicy", Dummy(), batch_size=BATCH, learning_starts=0, seed=0, device="cpu", verbose=0)
    rng = np.random.default_rng(0)
    rb = model.replay_buffer
    for _ in range(5000):
        o = rng.normal(size=(1, OBS + U)).astype(np.float32)
        rb.add(o, o, rng.uniform(-1, 1, (1, 3 + M)).astype(np.float32), np.array([rng.normal()]),
               np.array([False]), [{}])
    from stable_baselines3.common.logger import configure

    model.set_logger(configure(None, [""]))
    model._current_progress_remaining = 1.0
    return _time(lambda: model.train(gradient_steps=1, batch_size=BATCH), reps)


def ours(algo: str, reps: int, pan_in_update: bool = False) -> dict[str, float]:
    from cosim.fmeac.buffer import EntityCaps, ReplayBuffer
    from cosim.fmeac.eac import EAC, Spec, preset
    from cosim.fmeac.features import PANFeatures, PointArrayEncoder, make_feature_model

    torch.manual_seed(0)
    cfg = preset(algo)
    spec = Spec(obs_dim=OBS, n_gauss=3, n_split=M, mask_index=tuple(12 + 5 * j + 4 for j in range(M)), n_agents=U)
    if cfg.features.kind == "pan":
        fm = PANFeatures(PointArrayEncoder(), 1.0)
    else:
        fm = make_feature_model(cfg.features)
    store = fm.trainable or pan_in_update
    caps = EntityCaps(n_uav=U) if store else None
    buf = ReplayBuffer(20_000, OBS, 3 + M, 0 if store else fm.dim, caps, seed=0)
    algo_ = EAC(cfg, spec, fm)
    rng = np.random.default_rng(0)
    ent = _entities(rng)
    sid = buf.add_snapshot("synthetic", ent) if store else 0
    for _ in range(5000 // U):
        o = rng.normal(size=(U, OBS)).astype(np.float32)
        o[:, list(spec.mask_index)] = rng.random((U, M)) < 0.7
        f = rng.normal(size=(U, fm.dim)).astype(np.float32) if not store and fm.dim else None
        if store:
            ent["uav"]["xyz"] = rng.uniform(0, 800, (U, 3))
            nid = buf.add_snapshot("synthetic", ent)
        else:
            nid = 0
        buf.add(o, rng.uniform(-1, 1, (U, 3 + M)).astype(np.float32), rng.normal(size=U), rng.normal(size=U), o,
                np.zeros(U), np.arange(U), f, f, sid, nid)
        sid = nid
    return _time(lambda: algo_.update(buf.sample(BATCH)), reps)


def _entities(rng: np.random.Generator) -> dict:
    """A city-0-sized snapshot: 4 UAVs, 18 BS antennas, 30 GDs, 50 PD slots (about 20 live)."""
    return {"uav": {"xyz": rng.uniform(0, 800, (U, 3)), "alive": np.ones(U, bool)},
            "bs": {"xyz": rng.uniform(0, 800, (18, 3))},
            "gd": {"xyz": rng.uniform(0, 800, (30, 3)), "service": rng.integers(0, 4, 30)},
            "pd": {"xyz": rng.uniform(0, 800, (50, 3)), "mask": rng.random(50) < 0.4,
                   "service": rng.integers(0, 4, 50)},
            "area": {"bounds": np.array([0, 0, 800, 800.0]), "altitude": np.array([30, 120.0])}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reps", type=int, default=200)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    res: dict[str, dict[str, float]] = {}
    # interleave the measurements twice to average out drift on a shared machine
    for rnd in range(2):
        for name, fn in (("sb3_sac", lambda: sb3_step(args.reps)), ("sac", lambda: ours("sac", args.reps)),
                         ("pan_eac", lambda: ours("pan-eac", args.reps)),
                         ("pan_eac_pan_in_update", lambda: ours("pan-eac", args.reps, pan_in_update=True)),
                         ("gnn_eac", lambda: ours("gnn-eac", args.reps // 2))):
            r = fn()
            prev = res.get(name)
            res[name] = r if prev is None or r["median_ms"] < prev["median_ms"] else prev
            print(f"round {rnd} {name:>22}: median {r['median_ms']:.2f} ms", flush=True)
    base = res["sb3_sac"]["median_ms"]
    ratios = {k: v["median_ms"] / base for k, v in res.items()}
    out = {"batch": BATCH, "threads": 1, "obs": OBS, "action": 3 + M, "n_uav": U, "reps": args.reps,
           "machine": platform.processor() or platform.machine(), "torch": torch.__version__,
           "results": res, "ratio_to_sb3": ratios,
           "targets": {"sac": 1.0, "pan_eac": 1.5}}
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(out, indent=1))
    for k, r in ratios.items():
        print(f"{k:>22}: {res[k]['median_ms']:.2f} ms = {r:.2f} x SB3")
    return 0


if __name__ == "__main__":
    sys.exit(main())
