"""The in-process MAVLink path of one co-simulation tick, isolated: per phase and per tick, in microseconds.

A fleet of ``--n`` UAVs with a power split of width ``--m`` and no UDP endpoint; per tick
``publish_state``, ``policy.send_actions``, ``poll``, ``commands``, ``drain_frames``, as the loop calls them
(docs/MAVLINK.md). Each phase is timed on its own with ``perf_counter``; the figure is the best block's mean
(``--blocks`` blocks of ``--ticks`` ticks after a warm-up), so other work on the machine inflates it less.

Uses only the public API that the code before issue 14 had too, so the two can be compared::

    python benchmarks/mavlink_tick.py
    PYTHONPATH=/work/base python benchmarks/mavlink_tick.py
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np

from cosim.mavlink import Fleet
from cosim.world.geo import GeoFrame

PHASES = ("publish_state", "send_actions", "poll", "commands", "drain_frames")


def build(n: int, m: int, seed: int = 0) -> dict[str, Callable[[], object]]:
    """The fleet, its policy link engaged, and one callable per phase."""
    home = np.zeros((n, 3))
    home[:, 0] = np.arange(n) * 10.0
    home[:, 2] = 20.0
    fleet = Fleet(GeoFrame(43.26, -2.93, 0.0), home, endpoints=(), n_power=m)
    link = fleet.policy_link()
    pos, vel, soc = home.copy(), np.zeros((n, 3)), np.ones(n)
    fleet.publish_state(0.0, pos, vel, soc)
    if not link.engage().all():
        raise SystemExit("engage failed")
    rng = np.random.default_rng(seed)
    v_action = rng.uniform(-1.0, 1.0, (n, 3))
    split = rng.dirichlet(np.ones(m), n) if m > 0 else None
    t = [0.0]

    def publish_state() -> None:
        t[0] += 1.0
        fleet.publish_state(t[0], pos, vel, soc)

    return {"publish_state": publish_state, "send_actions": lambda: link.send_actions(v_action, split),
            "poll": fleet.poll, "commands": fleet.commands, "drain_frames": fleet.drain_frames}


def measure(n: int, m: int, blocks: int, ticks: int) -> dict[str, float]:
    """Best block's mean per phase and per tick (the sum of the phases), us."""
    phases = build(n, m)
    calls = [phases[p] for p in PHASES]
    clock = time.perf_counter
    for _ in range(ticks):  # warm-up
        for f in calls:
            f()
    best = [float("inf")] * (len(PHASES) + 1)
    for _ in range(blocks):
        acc = [0.0] * len(PHASES)
        for _ in range(ticks):
            for k, f in enumerate(calls):
                t0 = clock()
                f()
                acc[k] += clock() - t0
        per = [a / ticks * 1e6 for a in acc]
        best = [min(b, x) for b, x in zip(best, [*per, sum(per)], strict=True)]
    return dict(zip([*PHASES, "tick"], best, strict=True))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=4, help="UAVs (default 4)")
    ap.add_argument("--m", type=int, default=5, help="power split width (default 5)")
    ap.add_argument("--blocks", type=int, default=7, help="timed blocks (default 7)")
    ap.add_argument("--ticks", type=int, default=300, help="ticks per block (default 300)")
    a = ap.parse_args()
    res = measure(a.n, a.m, a.blocks, a.ticks)
    print(f"n={a.n} m={a.m}, best of {a.blocks} x {a.ticks} ticks, us: "
          + "  ".join(f"{k} {v:.1f}" for k, v in res.items()))


if __name__ == "__main__":
    main()
