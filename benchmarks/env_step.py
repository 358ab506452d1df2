"""Benchmark of the urban env step (issue 5).

Paper scale: 4 UAVs, 50 GDs, 50 PDs (held exactly), 10 rooftop sites x 3 sectors, 800 m x 800 m at
1 m, built by the procedural city builder into a temporary folder. Random actions (small, so that
UAVs keep flying); episode resets are not timed. In the same run and on the same SUMO state, the
bare ``libsumo.simulationStep`` is timed in interleaved blocks. Target: one env step at most 15x the
bare SUMO step.

Run: ``python benchmarks/env_step.py [--steps N]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402


def build(folder: Path) -> Path:
    from cosim.scenarios.city import CityParams, build_city

    build_city(folder, CityParams(seed=0, sites=10, gd_count=50, pd_min=50, pd_max=50), name="paper-scale")
    return folder / "scenario.toml"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000, help="timed env steps (default 2000)")
    ap.add_argument("--block", type=int, default=50)
    args = ap.parse_args()
    import libsumo

    from cosim.envs.urban import UrbanEnv

    with tempfile.TemporaryDirectory() as tmp:
        path = build(Path(tmp) / "paper-scale")
        t0 = time.perf_counter()
        env = UrbanEnv(str(path))
        t_init = time.perf_counter() - t0
        w = env.current.world
        rng = np.random.default_rng(0)
        t0 = time.perf_counter()
        env.reset(seed=0)
        t_reset = time.perf_counter() - t0
        for _ in range(60):  # let the pedestrians spread (untimed)
            env.step({a: rng.uniform(-0.1, 0.1, 8).astype(np.float32) for a in env.agents})
        env_t, sumo_t, pds = [], [], []
        pc = time.perf_counter
        done = 0
        while done < args.steps:
            for _ in range(args.block):
                if not env.agents:
                    env.reset(seed=int(rng.integers(1 << 30)))
                acts = {a: rng.uniform(-0.3, 0.3, 8).astype(np.float32) for a in env.agents}
                t = pc()
                env.step(acts)
                env_t.append(pc() - t)
                pds.append(int(env.pedestrians.mask.sum()))
            done += args.block
            for _ in range(args.block):
                t = pc()
                libsumo.simulationStep()
                sumo_t.append(pc() - t)
        env.close()
    e = np.median(env_t) * 1e3
    s = np.median(sumo_t) * 1e3
    print(f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}, 1 thread")
    print(f"scenario: {len(w.sites.site_xyz_m)} sites x 3 sectors, {len(env.current.gd_xyz)} GDs, "
          f"PDs per tick {np.mean(pds):.1f} (min {min(pds)}, max {max(pds)}), {env.n_uav} UAVs, "
          f"DSM {w.dsm.shape[1]} x {w.dsm.shape[0]} at {w.dsm.res_m:g} m")
    print(f"env construction {t_init:.2f} s, first reset {t_reset:.3f} s")
    p90 = np.quantile(env_t, 0.9) * 1e3
    print(f"env step          median {e:.3f} ms  (mean {np.mean(env_t) * 1e3:.3f}, p90 {p90:.3f}) "
          f"-> {1e3 / e:.0f} steps/s")
    print(f"bare SUMO step    median {s:.3f} ms  (mean {np.mean(sumo_t) * 1e3:.3f})")
    print(f"ratio env / SUMO  {e / s:.1f}x  (target <= 15x)")


if __name__ == "__main__":
    main()
