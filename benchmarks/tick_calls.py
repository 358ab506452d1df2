"""Python function calls per co-simulation tick (cProfile's counts: deterministic, unlike the timings of
``benchmarks/tick.py`` on a shared VM): the full tick, the tick with MAVLink and MCAP off, and each part of
the MAVLink + MCAP path. Inside the tick a call costs far more than its isolated time (the env's step leaves
the caches cold; docs/MAVLINK.md, Cost); a deterministic figure to watch beside the drifting timings (it
is not the whole cost: cutting it by 27 % did not move tick.py's figures beyond their drift).

Paper scale, the direct policy, as in ``benchmarks/tick.py``. Run: ``python benchmarks/tick_calls.py``.
"""

from __future__ import annotations

import argparse
import cProfile
import functools
import pstats
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from env_step import build  # noqa: E402


def _calls(fn: Callable[[], Any]) -> tuple[Any, int]:
    pr = cProfile.Profile()
    pr.enable()
    try:
        out = fn()
    finally:
        pr.disable()
    try:
        return out, pstats.Stats(pr).total_calls
    except TypeError:  # nothing was called
        return out, 0


def _median_per_tick(step: Callable[[], Any], n: int) -> float:
    """The median over ``n`` ticks of the calls in one tick (the UDP telemetry follows the wall clock, so a few
    ticks carry a burst of it)."""
    return float(np.median([_calls(step)[1] for _ in range(n)]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=10, help="ticks counted per variant (default 10)")
    args = ap.parse_args()
    from cosim.loop import CoSimulation, RunConfig

    with tempfile.TemporaryDirectory() as tmp:
        on = CoSimulation(RunConfig(scenario=str(build(Path(tmp) / "paper-scale")), seed=0, out=Path(tmp) / "b.mcap",
                                    endpoints=("gcs=udpout:127.0.0.1:24550", "api=udpout:127.0.0.1:24540")))
        env = on.env
        for _ in range(3):
            on.step()
        full = _median_per_tick(on.step, args.ticks)  # (before the parts are wrapped: one profiler at a time)
        on.new_episode(0, Path(tmp) / "b2.mcap")  # the same episode again (an episode is ~30 ticks)

        per_tick: dict[str, list[int]] = {}

        def wrap(obj: Any, name: str) -> None:
            f = getattr(obj, name)
            per_tick[name] = []

            @functools.wraps(f)
            def g(*a: Any, **k: Any) -> Any:
                out, n = _calls(lambda: f(*a, **k))
                per_tick[name][-1] += n
                return out

            setattr(obj, name, g)

        for obj, name in ((on.link, "send_actions"), (on.fleet, "poll"), (on.fleet, "commands"), (on, "_publish"),
                          (on, "tick_record"), (on.recorder, "write_tick"), (on.fleet, "drain_frames")):
            wrap(obj, name)
        for _ in range(3 + args.ticks):
            for v in per_tick.values():
                v.append(0)
            on.step()
        parts = {name: float(np.median(v[3:])) for name, v in per_tick.items()}

        def off() -> None:
            n = env.n_uav
            obs = np.zeros((n, env.obs_dim), np.float32)
            for a, o in on.obs.items():
                obs[env.agent_index[a]] = o
            act = on.policy.act(obs, env.entities())
            on.obs, *_ = env.step({a: act[env.agent_index[a]] for a in env.agents})

        on.new_episode(0)
        for _ in range(3):
            off()
        off_calls = _median_per_tick(off, args.ticks)
        on.close()
    print(f"Python calls per tick (median of {args.ticks} ticks): full {full:.0f}, MAVLink + MCAP off {off_calls:.0f}, "
          f"the difference {full - off_calls:.0f}")
    for name, c in parts.items():
        print(f"  {name:<22} {c:5.0f}")


if __name__ == "__main__":
    main()
