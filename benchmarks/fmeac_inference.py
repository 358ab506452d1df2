"""Online inference: milliseconds per decision for 4 UAVs (PAN-EAC vs GNN-EAC; the paper: 16.96 vs 35.94 ms
on an Apple M4), and PAN vs GNN feature inference time against the number of nodes, 50..2000 (the paper's
inference-time figure), with log-log slopes. 1 thread. Writes ``benchmarks/results/fmeac_inference.{json,md,png}``.

    python benchmarks/fmeac_inference.py
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parent.parent
RES = REPO / "benchmarks" / "results"
U, M, OBS = 4, 5, 37


def _entities(rng: np.random.Generator, n_dev: int, n_bs: int = 18, live: float = 1.0) -> dict:
    """4 UAVs, n_bs antennas, n_dev devices (40% GDs, 60% PDs) in an 800 m box."""
    n_gd = int(0.4 * n_dev)
    n_pd = n_dev - n_gd
    return {"uav": {"xyz": rng.uniform(0, 800, (U, 3)), "alive": np.ones(U, bool), "vel": np.zeros((U, 3)),
                    "dest": rng.uniform(0, 800, (U, 3)), "battery_frac": np.ones(U)},
            "bs": {"xyz": rng.uniform(0, 800, (n_bs, 3))},
            "gd": {"xyz": rng.uniform(0, 800, (n_gd, 3)), "service": rng.integers(0, 4, n_gd)},
            "pd": {"xyz": rng.uniform(0, 800, (n_pd, 3)), "mask": rng.random(n_pd) < live,
                   "service": rng.integers(0, 4, n_pd)},
            "area": {"bounds": np.array([0, 0, 800, 800.0]), "altitude": np.array([30, 120.0])}}


def _time(fn, reps: int) -> float:
    for _ in range(max(3, reps // 10)):
        fn()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return 1e3 * statistics.median(ts)


def _policy(kind: str):
    from cosim.fmeac.eac import EAC, Spec, preset
    from cosim.fmeac.features import GNNFeatures, PANFeatures, PointArrayEncoder
    from cosim.fmeac.policy import Policy

    torch.manual_seed(0)
    spec = Spec(obs_dim=OBS, n_gauss=3, n_split=M, mask_index=tuple(12 + 5 * j + 4 for j in range(M)), n_agents=U)
    fm = PANFeatures(PointArrayEncoder()) if kind == "pan" else GNNFeatures()
    return Policy(EAC(preset(f"{kind}-eac"), spec, fm))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reps", type=int, default=200)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    out: dict = {"threads": 1, "torch": torch.__version__}
    # 1. a full decision: f_e from the entity sets + the actor, for 4 UAVs, city-0-sized (30 GDs, 50 PD slots)
    ent = _entities(rng, 80, live=0.5)
    obs = rng.normal(size=(U, OBS + 16)).astype(np.float32)
    decision = {}
    for kind in ("pan", "gnn"):
        pol = _policy(kind)
        decision[kind] = _time(lambda pol=pol: pol.act(obs, ent), args.reps)
    pol = _policy("pan")
    f = pol.features(ent)
    decision["actor_only"] = _time(lambda: pol.act(obs, None, features=f), args.reps)
    out["decision_ms_4uav"] = decision
    # 2. feature inference vs number of devices/nodes
    sizes = [50, 100, 200, 500, 1000, 2000]
    from cosim.fmeac.features import entity_batch, pan_points

    pan, gnn = _policy("pan").feature_model, _policy("gnn").feature_model
    rows = []
    for n in sizes:
        e = _entities(rng, n)
        reps = max(10, args.reps // (1 + n // 200))
        with torch.no_grad():
            tp = _time(lambda e=e: pan.for_entities(e), reps)
            tg = _time(lambda e=e: gnn.for_entities(e), reps)
            eb = entity_batch([e])
            pos, ind, mask = pan_points(eb, torch.zeros(U, dtype=torch.long), torch.arange(U))
            pts = torch.cat([pos, ind], -1)
            te = _time(lambda pts=pts, mask=mask: pan.encoder(pts, mask), reps)
        rows.append({"devices": n, "pan_points": n, "gnn_nodes": n + U + 18, "pan_ms": tp, "gnn_ms": tg,
                     "pan_encoder_ms": te})
        print(f"N={n:5d}: PAN {tp:7.3f} ms (encoder {te:7.3f})  GNN {tg:7.3f} ms", flush=True)
    x = np.log([r["devices"] for r in rows])
    slopes = {}
    for key in ("pan_ms", "gnn_ms", "pan_encoder_ms"):
        y = np.log([r[key] for r in rows])
        big = np.array([r["devices"] >= 200 for r in rows])
        name = key.rsplit("_", 1)[0]
        slopes[name] = {"all": float(np.polyfit(x, y, 1)[0]), "n>=200": float(np.polyfit(x[big], y[big], 1)[0])}
    out["scaling"] = rows
    out["loglog_slopes"] = slopes
    RES.mkdir(parents=True, exist_ok=True)
    (RES / "fmeac_inference.json").write_text(json.dumps(out, indent=1))
    md = ["# FM-EAC inference time (1 thread)", "",
          f"One decision for 4 UAVs (f_e from the entity sets + actor, 30 GDs + 50 PD slots, 25 live): "
          f"PAN-EAC {decision['pan']:.2f} ms, GNN-EAC {decision['gnn']:.2f} ms, actor alone "
          f"{decision['actor_only']:.2f} ms (paper, Apple M4: 16.96 vs 35.94 ms).", "",
          "PAN = the point arrays (incl. the O(N^2) density indicator, once per snapshot) + the encoder for 4 UAVs; "
          "PAN encoder = the per-point MLP and pooling alone; GNN = graph, adjacency, 2 GCN layers, pooling.", "",
          "| devices | GNN nodes | PAN (ms) | PAN encoder (ms) | GNN (ms) | GNN / PAN |", "|---|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['devices']} | {r['gnn_nodes']} | {r['pan_ms']:.3f} | {r['pan_encoder_ms']:.3f} | "
                  f"{r['gnn_ms']:.3f} | {r['gnn_ms'] / r['pan_ms']:.1f} |")
    md += ["", "Log-log slopes of time against devices: "
           f"PAN {slopes['pan']['all']:.2f} (N >= 200: {slopes['pan']['n>=200']:.2f}), "
           f"GNN {slopes['gnn']['all']:.2f} (N >= 200: {slopes['gnn']['n>=200']:.2f}), PAN encoder "
           f"{slopes['pan_encoder']['all']:.2f} (N >= 200: {slopes['pan_encoder']['n>=200']:.2f})."]
    (RES / "fmeac_inference.md").write_text("\n".join(md) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4))
    n = [r["devices"] for r in rows]
    ax.loglog(n, [r["pan_ms"] for r in rows], "o-", label=f"PAN (slope {slopes['pan']['n>=200']:.2f})")
    ax.loglog(n, [r["gnn_ms"] for r in rows], "s-", label=f"GNN (slope {slopes['gnn']['n>=200']:.2f})")
    ax.loglog(n, [r["pan_encoder_ms"] for r in rows], "^--",
              label=f"PAN encoder only (slope {slopes['pan_encoder']['n>=200']:.2f})")
    ax.set_xlabel("number of devices (points / nodes)")
    ax.set_ylabel("feature inference, 4 UAVs (ms)")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    fig.tight_layout()
    fig.savefig(RES / "fmeac_inference.png", dpi=110)
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
