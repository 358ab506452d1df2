"""Benchmark of the full co-simulation tick (issue 7).

Paper scale (4 UAVs, 50 GDs, 50 PDs held, 10 sites x 3 sectors, 800 m x 800 m at 1 m; the procedural
builder, as in benchmarks/env_step.py), the direct baseline policy. In one run: the full tick with
MAVLink (in-process policy link + the two UDP endpoints on loopback) and MCAP recording on; the same
loop with both off (policy -> env.step); and the bare ``libsumo.simulationStep`` on the same SUMO state.
Each episode runs with MAVLink + MCAP on, then again (same seed) with both off, so both see the same ticks; the first
``--warmup`` pairs are not timed (in a process's first episodes numba loads its compiled kernels and the MCAP writer
process its lazily built parts: transients of a run's start, which the ~30-tick episodes here would overweight).
Timings drift +-10 % between runs on a shared VM: run it several times (``benchmarks/tick_calls.py`` counts
the Python calls per tick, which do not drift). Targets: full tick <= 20x the bare SUMO step; MAVLink + MCAP
add at most 30 % to the tick.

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
    ap.add_argument("--block", type=int, default=25, help="bare SUMO steps timed after each episode pair")
    ap.add_argument("--warmup", type=int, default=2,
                    help="episode pairs run untimed first (numba's cache loads, the writer process's first ticks)")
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
        seed, episodes = 0, 0
        size = ticks = 0
        while len(t_full) < args.ticks or len(t_off) < args.ticks:
            # one episode with MAVLink + MCAP on, then the same episode (same seed) with both off, so that the two
            # see the same mix of early and late ticks (an episode of the direct policy is ~30 ticks; blocks of
            # ticks taken in turn would give one variant the early ticks and the other the late ones)
            if episodes:
                on.new_episode(seed, Path(tmp) / f"bench-{seed}.mcap")  # (untimed)
            warm = episodes < args.warmup
            while env.agents:
                t = pc()
                on.step()
                if not warm:
                    t_full.append(pc() - t)
            if not warm:
                size += on.recorder.path.stat().st_size
                ticks += on.tick
            on.new_episode(seed)  # the recorder closed (untimed); the policy acts on the env directly
            n = env.n_uav
            while env.agents:
                obs = np.zeros((n, env.obs_dim), np.float32)
                t = pc()
                for a, o in on.obs.items():
                    obs[env.agent_index[a]] = o
                act = on.policy.act(obs, env.entities())
                on.obs, *_ = env.step({a: act[env.agent_index[a]] for a in env.agents})
                if not warm:
                    t_off.append(pc() - t)
            for _ in range(args.block if not warm else 0):  # the bare SUMO step, on the SUMO state the episode left
                t = pc()
                libsumo.simulationStep()
                t_bare.append(pc() - t)
            seed += 1
            episodes += 1
        on.close()
    full, off, bare = (np.median(x) * 1e3 for x in (t_full, t_off, t_bare))
    print(f"machine: {platform.machine()}, python {platform.python_version()}, 1 thread; >= {args.ticks} ticks each; "
          f"MCAP writer: {args.writer}")
    print(f"full tick (MAVLink + MCAP on)   median {full:.3f} ms  mean {np.mean(t_full) * 1e3:.3f} ms "
          f"-> {1e3 / full:.0f} ticks/s")
    print(f"tick, MAVLink and MCAP off      median {off:.3f} ms  mean {np.mean(t_off) * 1e3:.3f} ms "
          f"-> {1e3 / off:.0f} ticks/s")
    print(f"bare SUMO step                  median {bare:.3f} ms")
    print(f"full / bare SUMO                {full / bare:.1f}x  (target <= 20x)")
    print(f"MAVLink + MCAP overhead         {100 * (full / off - 1):+.1f} %  (target <= +30 %)")
    print(f"MCAP size                       {size / 1e6:.2f} MB for {ticks} ticks")
    print(f"episodes                        {episodes} (seeds 0..{episodes - 1}), each run on and off, the first "
          f"{args.warmup} pairs untimed; {len(t_full)} / {len(t_off)} / {len(t_bare)} ticks timed")


if __name__ == "__main__":
    main()
