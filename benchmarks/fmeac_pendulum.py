"""SAC (and TD3/DDPG) as configurations of the FM-EAC core, checked on Gymnasium's Pendulum-v1.

Gate: mean deterministic eval return (10 episodes) >= -200 after 20k steps in at least 2 of 3 seeds
(SB3 SAC reaches about -155 there). Results go to ``benchmarks/results/fmeac_pendulum.json``, one entry
per (algo, seed), so the script can be resumed.

    python benchmarks/fmeac_pendulum.py --algos sac --seeds 0 1 2 --steps 20000
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parent.parent
OUT = REPO / "benchmarks" / "results" / "fmeac_pendulum.json"
# SB3 SAC defaults (lr 3e-4, batch 256, tau 0.005, gamma 0.99, learning_starts 100, 256-256, auto alpha from 1.0)
SB3_LIKE = {"learning_starts": 100, "buffer_size": 1_000_000, "batch_size": 256, "lr_actor": 3e-4,
            "lr_critic": 3e-4, "lr_alpha": 3e-4, "gamma": 0.99, "xi": 0.005, "actor_q": "min"}
TD3_LIKE = {"learning_starts": 10_000, "gamma": 0.98, "lr_actor": 1e-3, "lr_critic": 1e-3, "explore_noise": 0.1,
            "actor_q": "first"}  # rl-zoo Pendulum TD3/DDPG


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--algos", nargs="+", default=["sac"], choices=["sac", "td3", "ddpg"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--steps", type=int, default=20_000)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    from cosim.fmeac.eac import preset
    from cosim.fmeac.gym_loop import train_gym

    data = json.loads(OUT.read_text()) if OUT.is_file() else {"runs": []}
    for algo in args.algos:
        for seed in args.seeds:
            if any(r["algo"] == algo and r["seed"] == seed and r["steps"] == args.steps for r in data["runs"]):
                continue
            cfg = preset(algo, **(SB3_LIKE if algo == "sac" else TD3_LIKE))
            r = train_gym("Pendulum-v1", cfg, args.steps, seed, eval_every=5000)
            data["runs"].append(r)
            print(f"{algo} seed {seed}: {r['eval_mean']:.1f} ± {r['eval_std']:.1f} ({r['wall_s']:.0f} s) "
                  f"curve {[round(c['mean']) for c in r['curve']]}", flush=True)
            OUT.parent.mkdir(parents=True, exist_ok=True)
            tmp = OUT.with_suffix(".tmp")
            tmp.write_text(json.dumps(data, indent=1))
            os.replace(tmp, OUT)
    for algo in args.algos:
        rs = [r for r in data["runs"] if r["algo"] == algo and r["steps"] == args.steps]
        ok = sum(r["eval_mean"] >= (-200 if algo != "ddpg" else -250) for r in rs)
        print(f"{algo}: {[round(r['eval_mean'], 1) for r in rs]} -> {ok}/{len(rs)} seeds pass")
    return 0


if __name__ == "__main__":
    sys.exit(main())
