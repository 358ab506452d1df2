"""Benchmark of the SUMO pedestrian session (issue 4).

Per-tick cost with 50 and 500 pedestrians on the bundled city-0 (1 s step, striping model): the bare
``libsumo.simulationStep``, step + positions by our session (ids, slots, getPosition3D loop, frame
map), and the full session step (with the demand that holds the count); the target is that fetching
positions adds at most 50 % to the bare step. Then the cost of an episode restart (``load`` with a
new seed) and the memory after 1,000 restarts and after 100,000 ticks of continuous demand.

Run: ``PYTHONPATH=. python benchmarks/traffic.py [--quick]`` (``--quick``: 100 restarts, 10,000 ticks).
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent


def rss_mb() -> float:
    """Resident set size of this process now (Linux /proc; else peak RSS)."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except OSError:
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def per_tick(scenario, n: int, blocks: int, block: int) -> dict[str, float]:
    import libsumo

    from cosim.traffic import PedestrianSession

    s = PedestrianSession.from_scenario(scenario, seed=1, pd_min=n, pd_max=n)  # hold exactly n persons
    s.start()
    for _ in range(120):  # let the population spread over the network
        s.step()
    step = libsumo.simulationStep
    bare, fetch, full = [], [], []
    pc = time.perf_counter
    for _ in range(blocks):  # interleaved blocks; the demand runs (untimed) in all, holding n persons
        for _ in range(block):
            t = pc()
            step()
            bare.append(pc() - t)
            s.observe()
            s.tick_demand()
        for _ in range(block):
            t = pc()
            step()
            s.observe()
            fetch.append(pc() - t)
            s.tick_demand()
        for _ in range(block):
            t = pc()
            s.step()
            full.append(pc() - t)
            assert s.state.n == n
    active = s.state.n
    h = s._hold
    cache = (len(h._routes), h.route_hits / max(1, h.route_lookups)) if h else (0, 0.0)
    s.close()
    med = {k: float(np.median(v)) * 1e6 for k, v in (("bare", bare), ("fetch", fetch), ("full", full))}
    med["active"] = active
    med["cache"], med["hit"] = cache
    return med


def restarts(scenario, count: int) -> tuple[float, float, float, int]:
    from cosim.traffic import PedestrianSession

    s = PedestrianSession.from_scenario(scenario, seed=0)
    s.start()
    times = []
    for k in range(min(20, count)):
        t = time.perf_counter()
        s.reset(k)
        times.append(time.perf_counter() - t)
    before = rss_mb()
    for k in range(count):
        s.reset(1000 + k)
        s.step()
    after = rss_mb()
    cached = len(s._hold._routes) if s._hold else 0
    s.close()
    return float(np.median(times)) * 1e3, before, after, cached


def long_run(scenario, ticks: int) -> list[tuple[int, float, int]]:
    from cosim.traffic import PedestrianSession

    s = PedestrianSession.from_scenario(scenario, seed=3)
    s.start()
    marks = sorted({1000, ticks // 10, ticks // 2, ticks})
    out = []
    lo, hi = 10**9, -1
    for t in range(1, ticks + 1):
        n = s.step().n
        lo, hi = min(lo, n), max(hi, n)
        if t in marks:
            out.append((t, rss_mb(), s._hold._serial if s._hold else 0))
    s.close()
    out.append((lo, hi, 0))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="100 restarts and 10,000 ticks instead of 1,000/100,000")
    ap.add_argument("--scenario", default=str(REPO / "sumo_scenarios" / "city-0" / "scenario.toml"))
    args = ap.parse_args()
    from cosim.config import load_scenario

    sc = load_scenario(args.scenario)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"python {platform.python_version()}; scenario {sc.name}, step {sc.episode.tick_s:g} s")
    print("\nper tick (median us)    bare step   step+positions   (+%)    full session step   (+%)")
    for n in (50, 500):
        m = per_tick(sc, n, blocks=30, block=20)
        fetch, full = 100 * (m["fetch"] / m["bare"] - 1), 100 * (m["full"] / m["bare"] - 1)
        print(f"  {n:>3} pedestrians ({m['active']:>3.0f})  {m['bare']:9.1f}   {m['fetch']:14.1f}   {fetch:+5.0f}%   "
              f"{m['full']:17.1f}   {full:+5.0f}%   (route cache {m['cache']:.0f}, hit rate {100 * m['hit']:.0f}%)")
    print("  (target: step+positions within +50% of the bare step)")

    n_restart = 100 if args.quick else 1000
    ms, before, after, cached = restarts(sc, n_restart)
    print(f"\nrestart (load with a new seed + first step): {ms:.1f} ms median")
    print(f"memory: {before:.0f} MB before, {after:.0f} MB after {n_restart} restarts "
          f"({after - before:+.1f} MB, {1024 * (after - before) / n_restart:+.2f} KB per restart; the route cache "
          f"holds {cached} walks, bounded at 50,000)")

    n_ticks = 10_000 if args.quick else 100_000
    t0 = time.perf_counter()
    marks = long_run(sc, n_ticks)
    dt = time.perf_counter() - t0
    (lo, hi, _) = marks.pop()
    print(f"\ncontinuous demand, {n_ticks} ticks ({dt:.1f} s, {1e6 * dt / n_ticks:.0f} us/tick), PDs held in "
          f"[{sc.sumo.pd_min}, {sc.sumo.pd_max}]: observed {lo}..{hi}")
    for t, mb, made in marks:
        print(f"  tick {t:>7}: {mb:6.1f} MB, {made} persons created so far")
    first, last = marks[0][1], marks[-1][1]
    print(f"  memory growth from tick {marks[0][0]} to {marks[-1][0]}: {last - first:+.1f} MB")


if __name__ == "__main__":
    main()
