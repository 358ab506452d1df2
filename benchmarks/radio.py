"""Radio model benchmark at paper scale: 4 UAVs, 10 sites x 3 sectors, 50 GDs, 50 moving PDs, an
800 m x 800 m DSM at 1 m (a seeded synthetic Manhattan city).

Prints, in one run, the time per tick of the whole radio model (LoS included) and of the reference
ray-march (0.25 m steps over all UAV links), their ratio, and the LoS mismatch between the two.
Single-threaded. Usage: python benchmarks/radio.py [--ticks N] [--ref-ticks N] [--seed S]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from cosim.radio.model import RadioModel  # noqa: E402
from tests.reference.los import los_reference  # noqa: E402
from tests.reference.synthetic_city import manhattan_dsm, open_points, rooftop_sites  # noqa: E402

N_UAV, N_SITE, N_GD, N_PD = 4, 10, 50, 50
AREA_M = 800.0


def trajectories(dsm, rng: np.random.Generator, ticks: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """UAVs at 10 m/s with wandering headings and altitudes in [30, 120] m; PDs walking 1.3 m/s on open cells."""
    uav = np.column_stack([rng.uniform(50, 750, (N_UAV, 2)), rng.uniform(30, 120, N_UAV)])
    head = rng.uniform(0, 2 * np.pi, N_UAV)
    pd = open_points(rng, dsm, N_PD, 1.5)
    walk = rng.uniform(0, 2 * np.pi, N_PD)
    out = []
    for _ in range(ticks):
        head += rng.normal(0, 0.15, N_UAV)
        step = np.column_stack([10 * np.cos(head), 10 * np.sin(head), rng.normal(0, 1.5, N_UAV)])
        uav = uav + step
        hit = (uav[:, 0] < 10) | (uav[:, 0] > AREA_M - 10) | (uav[:, 1] < 10) | (uav[:, 1] > AREA_M - 10)
        head = np.where(hit, head + np.pi, head)
        uav[:, :2] = np.clip(uav[:, :2], 10, AREA_M - 10)
        uav[:, 2] = np.clip(uav[:, 2], 30, 120)
        walk += rng.normal(0, 0.3, N_PD)
        cand = pd[:, :2] + 1.3 * np.column_stack([np.cos(walk), np.sin(walk)])
        cand = np.clip(cand, 0.5, AREA_M - 0.5)
        ok = dsm.surface_at(cand[:, 0], cand[:, 1], 1e9) - dsm.ground_at(cand[:, 0], cand[:, 1], 0) < 0.5
        pd[ok, :2] = cand[ok]
        walk = np.where(ok, walk, walk + rng.uniform(np.pi / 2, 3 * np.pi / 2, N_PD))
        out.append((uav.copy(), pd.copy()))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=300, help="ticks of the fast model (default 300)")
    ap.add_argument("--ref-ticks", type=int, default=60, help="ticks also run through the reference (default 60)")
    ap.add_argument("--repeat", type=int, default=3, help="repeat the fast run, keep the best median (default 3)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)

    t0 = time.perf_counter()
    dsm = manhattan_dsm(rng, size_m=AREA_M, res_m=1.0)
    sites = rooftop_sites(rng, dsm, N_SITE)
    ant = np.repeat(sites, 3, axis=0)
    az = np.tile([30.0, 150.0, 270.0], N_SITE)
    gd = open_points(rng, dsm, N_GD, 1.0)
    seq = trajectories(dsm, rng, max(args.ticks, args.ref_ticks))
    t_city = time.perf_counter() - t0
    t0 = time.perf_counter()
    model = RadioModel(dsm, ant, az, gd, N_PD, rng=np.random.default_rng(args.seed + 1))
    t_build = time.perf_counter() - t0
    mask = np.ones(N_PD, bool)

    # fast path: the whole model, and its LoS part alone
    best = None
    for _ in range(args.repeat):
        model.reset()
        step_t, los_t = [], []
        c0 = time.process_time()
        for uav, pd in seq[: args.ticks]:
            t = time.perf_counter()
            model.step(uav, pd, mask)
            step_t.append(time.perf_counter() - t)
        cpu = (time.process_time() - c0) / args.ticks
        model.reset()
        for uav, pd in seq[: args.ticks]:
            t = time.perf_counter()
            model.los(uav, pd, mask)
            los_t.append(time.perf_counter() - t)
        run = (np.median(step_t[1:]), np.mean(step_t[1:]), np.percentile(step_t[1:], 95), step_t[0],
               np.median(los_t[1:]), cpu)
        if best is None or run[0] < best[0]:
            best = run
    med, mean, p95, first, los_med, cpu = best

    # reference: ray-march every UAV link at 0.25 m steps, and the LoS mismatch against the fast path
    model.reset()
    ends = None
    ref_t, bad, total = [], 0, 0
    for uav, pd in seq[: args.ref_ticks]:
        bs_los, dev_los = model.los(uav, pd, mask)
        ends = np.concatenate([ant, gd, pd])
        a = np.repeat(ends[None], N_UAV, axis=0).reshape(-1, 3)
        b = np.repeat(uav[:, None], len(ends), axis=1).reshape(-1, 3)
        t = time.perf_counter()
        ref = los_reference(dsm, a, b).reshape(N_UAV, -1)
        ref_t.append(time.perf_counter() - t)
        fast = np.concatenate([bs_los, dev_los], axis=1)
        bad += int((fast != ref).sum())
        total += ref.size
    ref_med = float(np.median(ref_t))
    n_links = N_UAV * (len(ends) if ends is not None else 0)

    print(f"cosim radio benchmark (python {platform.python_version()}, numpy {np.__version__}, "
          f"{platform.processor() or platform.machine()}, 1 thread)")
    print(f"  world: {dsm.shape[1]} x {dsm.shape[0]} DSM at {dsm.res_m:g} m, {N_SITE} sites x 3 sectors, {N_GD} GDs, "
          f"{N_PD} PDs, {N_UAV} UAVs = {n_links} UAV links per tick")
    print(f"  setup: city {t_city:.2f} s, radio model (LoS slope maps for {model.slopes.slopes.shape[0]} static "
          f"endpoints, {model.slopes.slopes.nbytes / 2**20:.0f} MiB) {t_build:.2f} s")
    print(f"  fast model, whole tick: median {med * 1e3:.3f} ms, mean {mean * 1e3:.3f} ms, p95 {p95 * 1e3:.3f} ms "
          f"(first tick {first * 1e3:.2f} ms), over {args.ticks} ticks; CPU time {cpu * 1e3:.3f} ms per tick")
    print(f"    of which LoS: median {los_med * 1e3:.3f} ms")
    print(f"  reference ray-march (0.25 m) over all {n_links} links: median {ref_med * 1e3:.1f} ms per tick, "
          f"over {args.ref_ticks} ticks")
    print(f"  ratio reference / fast model: {ref_med / med:.0f}x")
    print(f"  LoS mismatch fast vs reference: {bad} of {total} links ({100.0 * bad / max(total, 1):.3f} %)")
    print(f"  target: >= 10x and < 1 ms per tick -> {'met' if ref_med / med >= 10 and med < 1e-3 else 'NOT met'}")


if __name__ == "__main__":
    main()
