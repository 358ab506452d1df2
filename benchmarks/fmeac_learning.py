"""Learning benchmark: PAN-EAC, GNN-EAC, NFM-EAC, PAN-OAC, GNN-OAC and SAC trained on the train maps,
evaluated on the held-out test maps, several seeds each; mean and 95% CI (t, over seeds) per algorithm.

Resumable: each (algo, seed) trains in ``--workdir/ALGO-sSEED`` with checkpoints (an interrupted run
continues with ``--resume`` semantics) and, once evaluated, writes
``benchmarks/results/fmeac_learning/ALGO-sSEED.json``; finished entries are skipped, so the grid can be
completed over several separate invocations. ``--report`` only rebuilds the table
``benchmarks/results/fmeac_learning.md`` (``--results`` FOLDER: FOLDER.md) from the entries present.

    python benchmarks/fmeac_learning.py --steps 8000 --seeds 0 1 2 --jobs 2
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
RESULTS = REPO / "benchmarks" / "results" / "fmeac_learning"
TABLE = REPO / "benchmarks" / "results" / "fmeac_learning.md"
ALGOS = ("pan-eac", "gnn-eac", "nfm-eac", "pan-oac", "gnn-oac", "sac")
REFERENCE = "direct"  # the scripted straight-line controller of cosim.loop (no learning): a reference row
T975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262}


def _job(algo: str, seed: int, steps: int, workdir: str, eval_maps: str, eval_episodes: int,
         pan: str, overrides: dict, results: str = str(RESULTS)) -> str:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    from cosim.envs.maps import resolve_maps
    from cosim.fmeac.evaluate import evaluate
    from cosim.fmeac.policy import Policy
    from cosim.fmeac.train import TrainConfig, Trainer, make_env

    out = Path(workdir) / f"{algo}-s{seed}"
    tc = TrainConfig(algo=algo, maps="train", steps=steps, seed=seed, out=str(out), checkpoint_every=1000,
                     pan_weights=pan, progress=False, algo_overrides=dict(overrides))
    t0 = time.time()
    final = out / "final.pt"
    done_steps = 0
    if final.is_file():
        import torch as _t

        done_steps = _t.load(final, weights_only=False)["counters"]["step"]
    if done_steps < steps:
        resume = (out / "checkpoint.pt").is_file()
        Trainer(tc, resume=resume).run()
    train_s = time.time() - t0
    policy = Policy.load(final)
    maps = resolve_maps(eval_maps)
    env = make_env(",".join(maps), policy.feature_dim)
    try:
        res = evaluate(policy, env, maps, episodes=eval_episodes, seed=1000 + seed)
    finally:
        env.close()
    rows = [{k: v for k, v in r.items() if k not in ("paths", "dest")} for r in res["episodes"]]
    ck = torch.load(final, weights_only=False)
    entry = {"algo": algo, "seed": seed, "steps": ck["counters"]["step"], "episodes": ck["counters"]["episode"],
             "train_wall_s": ck["counters"]["wall_s"], "eval_maps": list(maps), "summary": res["summary"],
             "eval": rows, "overrides": overrides, "gamma": ck["config"]["gamma"],
             "wall_s_this_call": round(train_s, 1)}
    _write_entry(Path(results), entry)
    return f"{algo} s{seed}: reward {res['summary']['reward']:.1f} ({time.time() - t0:.0f} s)"


class _Direct:
    """:class:`cosim.loop.DirectPolicy` with the evaluation's policy interface (no features)."""

    def __init__(self, env):
        from cosim.loop import DirectPolicy

        self.inner = DirectPolicy(env)

    def features(self, ent):
        import numpy as np

        return np.zeros((len(ent["uav"]["xyz"]), 0), np.float32)

    def act(self, obs, ent, features=None):
        return self.inner.act(obs, ent)


def reference(seed: int, eval_maps: str, eval_episodes: int, results: Path) -> str:
    """The scripted straight-line controller on the test maps with run ``seed``'s evaluation seeds."""
    from cosim.envs.maps import resolve_maps
    from cosim.fmeac.evaluate import evaluate
    from cosim.fmeac.train import make_env

    maps = resolve_maps(eval_maps)
    env = make_env(",".join(maps), 0)
    try:
        res = evaluate(_Direct(env), env, maps, episodes=eval_episodes, seed=1000 + seed)
    finally:
        env.close()
    rows = [{k: v for k, v in r.items() if k not in ("paths", "dest")} for r in res["episodes"]]
    entry = {"algo": REFERENCE, "seed": seed, "steps": 0, "episodes": 0, "train_wall_s": 0.0,
             "eval_maps": list(maps), "summary": res["summary"], "eval": rows, "overrides": {}}
    _write_entry(results, entry)
    return f"{REFERENCE} s{seed}: reward {res['summary']['reward']:.1f}"


def _write_entry(results: Path, entry: dict) -> None:
    """``results/ALGO-sSEED.json``, written atomically (a killed run leaves no half entry)."""
    results.mkdir(parents=True, exist_ok=True)
    name = f"{entry['algo']}-s{entry['seed']}.json"
    tmp = results / f".{name}.tmp"
    tmp.write_text(json.dumps(entry, indent=1))
    os.replace(tmp, results / name)


def _job_star(args: tuple) -> str:
    try:
        return _job(*args)
    except Exception as exc:  # noqa: BLE001 - report and go on with the other runs
        import traceback

        return f"{args[0]} s{args[1]}: FAILED {exc!r}\n{traceback.format_exc()}"


def ci95(values: list[float]) -> tuple[float, float]:
    """Mean and the half-width of the t 95% interval (0 for one value)."""
    n = len(values)
    m = sum(values) / n
    if n < 2:
        return m, float("nan")
    sd = math.sqrt(sum((v - m) ** 2 for v in values) / (n - 1))
    return m, T975.get(n - 1, 1.96) * sd / math.sqrt(n)


def report(results: Path = RESULTS) -> str:
    entries = [json.loads(p.read_text()) for p in sorted(results.glob("*.json"))]
    lines = ["# FM-EAC learning benchmark (held-out maps)", "",
             "Trained on `train` (city-0..2), evaluated deterministically on `test` (city-3..9), one episode per "
             "map per seed. Per seed: the mean over the test maps; then mean ± 95% CI (t) over seeds. Reward = "
             "r summed over steps and UAVs; r_hat likewise; QoS = the env's mean QoS per UAV step; completion "
             "time over the UAVs that arrived (episodes where none arrived are left out).", "",
             "| algorithm | seeds | env steps | reward | r_hat | QoS | completion (s) | success | train wall (s) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for algo in (*ALGOS, REFERENCE):
        es = [e for e in entries if e["algo"] == algo]
        if not es:
            continue

        def fmt(key: str, digits: int = 1, es=es) -> str:
            v = [e["summary"][key] for e in es if e["summary"].get(key) is not None]
            if not v:
                return "-"
            m, h = ci95(v)
            return f"{m:.{digits}f} ± {h:.{digits}f}" if len(v) > 1 else f"{m:.{digits}f}"

        steps = sorted({e["steps"] for e in es})
        wall = sum(e["train_wall_s"] for e in es) / len(es)
        lines.append(f"| {algo} | {','.join(str(e['seed']) for e in es)} | {'/'.join(map(str, steps))} | "
                     f"{fmt('reward')} | {fmt('reward_secondary')} | {fmt('mean_qos', 3)} | "
                     f"{fmt('completion_time_s')} | {fmt('success_rate', 2)} | {wall:.0f} |")
    lines += ["", "Per seed (mean over the test maps):", "", "| run | reward | r_hat | QoS | success |",
              "|---|---|---|---|---|"]
    for e in entries:
        s = e["summary"]
        lines.append(f"| {e['algo']} s{e['seed']} | {s['reward']:.1f} | {s['reward_secondary']:.1f} | "
                     f"{s['mean_qos']:.3f} | {s['success_rate']:.2f} |")
    text = "\n".join(lines) + "\n"
    results.with_suffix(".md").write_text(text)
    return text


def phases(workdir: str, results: Path = RESULTS, bins: int = 1000) -> str:
    """Training success rate per ``bins`` env steps (mean over the seeds' training episodes) from the run
    folders, appended to the table: shows when each algorithm learns to arrive and whether it keeps it."""
    import csv

    rows_out = []
    width = 0
    for algo in ALGOS:
        runs = sorted(Path(workdir).glob(f"{algo}-s*/episodes.csv"))
        if not runs:
            continue
        eps = [r for p in runs for r in csv.DictReader(p.open()) if r.get("success_rate") not in (None, "")]
        if not eps:
            continue
        top = max(int(r["step"]) for r in eps)
        cells = []
        for lo in range(0, top, bins):
            ch = [float(r["success_rate"]) for r in eps if lo < int(r["step"]) <= lo + bins]
            cells.append(f"{sum(ch) / len(ch):.2f}" if ch else "-")
        width = max(width, len(cells))
        rows_out.append((f"{algo} ({len(runs)})", cells))
    if not rows_out:
        return ""
    head = "| algorithm (seeds) | " + " | ".join(f"{(k + 1) * bins // 1000}k" for k in range(width)) + " |"
    lines = ["", f"Training success rate per {bins} env steps (training maps, mean over the seeds' episodes):", "",
             head, "|---" * (width + 1) + "|"]
    lines += [f"| {name} | " + " | ".join(c + [""] * (width - len(c))) + " |" for name, c in rows_out]
    text = "\n".join(lines) + "\n"
    md = results.with_suffix(".md")
    if md.is_file():
        md.write_text(md.read_text() + text)
    return text


def curves(workdir: str, results: Path = RESULTS) -> None:
    """Training reward curves (episode reward vs env steps, 20-episode bins, mean over seeds) from the run
    folders, as ``benchmarks/results/fmeac_learning_curves.png``."""
    import csv

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for algo in ALGOS:
        runs = sorted(Path(workdir).glob(f"{algo}-s*/episodes.csv"))
        if not runs:
            continue
        grid = np.linspace(0, max(int(r["step"]) for p in runs for r in csv.DictReader(p.open())), 21)
        for ax, key in zip(axes, ("reward", "reward_secondary"), strict=True):
            ys = []
            for p in runs:
                rows = list(csv.DictReader(p.open()))
                st = np.array([int(r["step"]) for r in rows])
                v = np.array([float(r[key]) for r in rows])
                ys.append([v[(st > a) & (st <= b)].mean() if ((st > a) & (st <= b)).any() else np.nan
                           for a, b in zip(grid[:-1], grid[1:], strict=True)])
            ax.plot(grid[1:], np.nanmean(np.array(ys), 0), "-o", ms=3, label=f"{algo} ({len(runs)} seeds)")
    for ax, lab in zip(axes, ("training episode reward r (sum over UAVs)", "training episode r_hat"), strict=True):
        ax.set_xlabel("env steps")
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(results.parent / f"{results.name}_curves.png", dpi=110)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--algos", nargs="+", default=list(ALGOS), choices=ALGOS)
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--steps", type=int, default=8000)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--workdir", default=str(Path.home() / ".cache" / "cosim" / "fmeac_learning"))
    ap.add_argument("--eval-maps", default="test")
    ap.add_argument("--eval-episodes", type=int, default=1)
    ap.add_argument("--pan-weights", default=str(REPO / "checkpoints" / "pan.pt"))
    ap.add_argument("--set", action="append", default=[], metavar="KEY=JSON", help="algorithm overrides")
    ap.add_argument("--results", default=str(RESULTS), help="folder of per-run results (table: FOLDER.md)")
    ap.add_argument("--report", action="store_true", help="only rebuild the table")
    ap.add_argument("--reference", action="store_true",
                    help=f"also evaluate the scripted {REFERENCE!r} controller (cosim.loop.DirectPolicy) per seed")
    args = ap.parse_args(argv)
    results = Path(args.results)
    if args.report:
        print(report(results) + phases(args.workdir, results))
        curves(args.workdir, results)
        return 0
    overrides = {k: json.loads(v) for k, v in (s.split("=", 1) for s in args.set)}
    todo = []
    for seed in args.seeds:  # seed-major: every algorithm gets seed 0 before any gets seed 1
        for algo in args.algos:
            p = results / f"{algo}-s{seed}.json"
            if p.is_file() and json.loads(p.read_text())["steps"] >= args.steps:
                continue
            todo.append((algo, seed, args.steps, args.workdir, args.eval_maps, args.eval_episodes,
                         args.pan_weights, overrides, str(results)))
    if args.reference:
        for seed in args.seeds:
            print(reference(seed, args.eval_maps, args.eval_episodes, results), flush=True)
    print(f"{len(todo)} runs to do", flush=True)
    ctx = mp.get_context("spawn")
    with ctx.Pool(args.jobs, maxtasksperchild=1) as pool:
        for msg in pool.imap_unordered(_job_star, todo, chunksize=1):
            print(msg, flush=True)
    print(report(results) + phases(args.workdir, results))
    curves(args.workdir, results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
