"""Same-run A/B of a benchmark script: an older commit against the working tree, run in turn.

The older commit is checked out into a temporary git worktree; each run is a fresh process of that tree's own
``benchmarks/<bench>.py`` with ``PYTHONPATH`` set to the tree (so ``import cosim`` is that tree's code, the installed
dependencies shared). The variants alternate (base, head, base, head, ...) after one untimed warm-up run of each
(numba's on-disk cache, SUMO's first start), so both see the same drift of a shared VM. The figures named by
``--figure`` are parsed from each run's output; the table gives every run, the median and the spread.

Run: ``python benchmarks/ab.py --base 7fe3f41 --bench tick --runs 6 [-- extra args for the benchmark]``.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

#: per benchmark, the figures to read: name -> regex with one group (a number)
FIGURES = {
    "tick": {
        "full/bare x": r"full / bare SUMO\s+([\d.]+)x",
        "overhead %": r"MAVLink \+ MCAP overhead\s+([+-][\d.]+) %",
        "full ms": r"full tick \(MAVLink \+ MCAP on\)\s+median ([\d.]+) ms",
        "off ms": r"tick, MAVLink and MCAP off\s+median ([\d.]+) ms",
        "bare ms": r"bare SUMO step\s+median ([\d.]+) ms",
    },
    "env_step": {
        "env/bare x": r"ratio env / SUMO\s+([\d.]+)x",
        "env ms": r"env step\s+median ([\d.]+) ms",
        "bare ms": r"bare SUMO step\s+median ([\d.]+) ms",
    },
}


def run_once(tree: Path, bench: str, extra: list[str]) -> dict[str, float]:
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    out = subprocess.run([sys.executable, str(tree / "benchmarks" / f"{bench}.py"), *extra], env=env, cwd=tree,
                         capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise SystemExit(f"{tree}: {bench}.py failed ({out.returncode}):\n{out.stderr[-3000:]}")
    got = {}
    for name, rx in FIGURES[bench].items():
        m = re.search(rx, out.stdout)
        if m is None:
            raise SystemExit(f"{tree}: no '{name}' in the output of {bench}.py:\n{out.stdout}")
        got[name] = float(m.group(1))
    return got


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="the older commit (any git revision)")
    ap.add_argument("--bench", choices=sorted(FIGURES), default="tick")
    ap.add_argument("--runs", type=int, default=6, help="timed runs per variant (default 6)")
    ap.add_argument("extra", nargs="*", help="arguments for the benchmark script (after --)")
    args = ap.parse_args()
    head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                          check=True).stdout.strip()
    dirty = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True, check=True).stdout.strip()
    with tempfile.TemporaryDirectory() as tmp:
        base_tree = Path(tmp) / "base"
        subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", "-q", str(base_tree), args.base],
                       check=True)
        try:
            variants = {"base": base_tree, "head": REPO}
            for tree in variants.values():  # untimed warm-up: numba's cache, SUMO's first start
                run_once(tree, args.bench, args.extra)
            rows: dict[str, list[dict[str, float]]] = {"base": [], "head": []}
            for i in range(args.runs):
                for name, tree in variants.items():
                    rows[name].append(run_once(tree, args.bench, args.extra))
                    print(f"run {i + 1} {name}: " + ", ".join(f"{k} {v:g}" for k, v in rows[name][-1].items()),
                          flush=True)
        finally:
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(base_tree)], check=False)
    print(f"\n{args.bench}.py, base {args.base} vs head {head}{' (+ uncommitted changes)' if dirty else ''}, "
          f"{args.runs} runs each in turn, {' '.join(args.extra) or 'default arguments'}")
    print(f"{'figure':<14} {'base median':>12} {'base range':>18} {'head median':>12} {'head range':>18}")
    for fig in FIGURES[args.bench]:
        b = [r[fig] for r in rows["base"]]
        h = [r[fig] for r in rows["head"]]
        print(f"{fig:<14} {statistics.median(b):>12.3f} {f'{min(b):.3f}-{max(b):.3f}':>18} "
              f"{statistics.median(h):>12.3f} {f'{min(h):.3f}-{max(h):.3f}':>18}")


if __name__ == "__main__":
    main()
