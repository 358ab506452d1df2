"""Benchmark of the full co-simulation tick (issue 7).

Paper scale (4 UAVs, 50 GDs, 50 PDs held, 10 sites x 3 sectors, 800 m x 800 m at 1 m; the procedural
builder, as in benchmarks/env_step.py), the direct baseline policy. In one run: the full tick with
MAVLink (in-process policy link + the two UDP endpoints on loopback) and MCAP recording on; the same
loop with both off (policy -> env.step); and the bare ``libsumo.simulationStep`` on the same SUMO state.
Targets: full tick <= 20x the bare SUMO step; MAVLink + MCAP add at most 30 % to the tick.

Run: ``python benchmarks/tick.py [--ticks N]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from env_step import build  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=600, help="timed ticks per variant (default 600)")
    ap.add_argument("--block", type=int, default=25)
    ap.add_argument("--writer", choices=("process", "inline"), default="process",
                    help="MCAP writer: a writer process (default) or inline in the tick")
    args = ap.parse_args()
    import libsumo

    from cosim.loop import CoSimulation, RunConfig

    with tempfile.TemporaryDirectory() as tmp:
        path = build(Path(tmp) / "paper-scale")
        on = CoSimulation(RunConfig(scenario=str(path), seed=0, out=Path(tmp) / "bench.mcap", record_writer=args.writer,
                                    endpoints=("gcs=udpout:127.0.0.1:24550", "api=udpout:127.0.0.1:24540")))
        env = on.env
        t_full, t_bare, t_off = [], [], []
        pc = time.perf_counter
        seed = 1
        size = ticks = 0
        while len(t_full) < args.ticks:
            for _ in range(args.block):  # MAVLink + MCAP on
                if not env.agents:
                    break
                t = pc()
                on.step()
                t_full.append(pc() - t)
            for _ in range(args.block):  # both off: the policy acts on the env directly
                if not env.agents:
                    break
                n = env.n_uav
                obs = np.zeros((n, env.obs_dim), np.float32)
                t = pc()
                for a, o in on.obs.items():
                    obs[env.agent_index[a]] = o
                act = on.policy.act(obs, env.entities())
                on.obs, *_ = env.step({a: act[env.agent_index[a]] for a in env.agents})
                t_off.append(pc() - t)
            for _ in range(args.block):
                t = pc()
                libsumo.simulationStep()
                t_bare.append(pc() - t)
            if not env.agents:  # a new episode (untimed), recorded to its own log
                size += on.recorder.path.stat().st_size
                ticks += on.tick
                on.new_episode(seed, Path(tmp) / f"bench-{seed}.mcap")
                seed += 1
        on.recorder.close()
        size += on.recorder.path.stat().st_size
        ticks += on.tick
        on.close()
    full, off, bare = (np.median(x) * 1e3 for x in (t_full, t_off, t_bare))
    print(f"machine: {platform.machine()}, python {platform.python_version()}, 1 thread; {len(t_full)} ticks each; "
          f"MCAP writer: {args.writer}")
    print(f"full tick (MAVLink + MCAP on)   median {full:.3f} ms  mean {np.mean(t_full) * 1e3:.3f} ms "
          f"-> {1e3 / full:.0f} ticks/s")
    print(f"tick, MAVLink and MCAP off      median {off:.3f} ms  mean {np.mean(t_off) * 1e3:.3f} ms "
          f"-> {1e3 / off:.0f} ticks/s")
    print(f"bare SUMO step                  median {bare:.3f} ms")
    print(f"full / bare SUMO                {full / bare:.1f}x  (target <= 20x)")
    print(f"MAVLink + MCAP overhead         {100 * (full / off - 1):+.1f} %  (target <= +30 %)")
    print(f"MCAP size                       {size / 1e6:.2f} MB for {ticks} ticks")


if __name__ == "__main__":
    main()
