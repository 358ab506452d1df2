"""Probe of the late collapse (docs/COLLAPSE.md): critic Q(o, a) against the realised return, per phase of flight.

Loads training checkpoints (critics included), runs episodes on the training maps with the checkpoint's
actor (deterministic, and stochastic = as in training), and records per UAV step the observation, action,
reward r and r_hat, the reward r split into the env's terms (``infos[agent]["reward_terms"]``; the four terminal
terms as one), the distance and height offset to the destination, whether the straight move
of the step passed within d_end of the destination without ending there ("fly-through"), and log pi.
Then per phase (``arrived``: UAVs that arrive; ``loiter``: UAVs that time out at T_end, after ``--loiter-after``
s; ``all``) it compares

- Q: the critics of each group (min of the pair, as in the target) at the taken action,
- G: the realised discounted return of the group's reward mix from that step (gamma from the config; for
  the stochastic rollouts the soft return with -alpha log pi of the following steps, as the soft target
  defines Q), without a tail at T_end, and with the critic's own value at the last state as the tail,
- Q at the "direct" action (full speed straight at the destination, capped to land on it; the policy's
  power split) and Q at "hover" (zero velocity), in the same states.

    python benchmarks/fmeac_qprobe.py --run sac-5k-s0=~/.cache/cosim/fmeac_5k/sac-s0/final.pt ...
    python benchmarks/fmeac_qprobe.py            # the default set: SAC 5k and 10k, seeds 0-2

Writes ``benchmarks/results/fmeac_qprobe.json`` and ``.md`` (``--out`` stem).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
CACHE = Path.home() / ".cache" / "cosim"
DEFAULT_RUNS = [f"sac-{tag}-s{s}={CACHE / d / f'sac-s{s}' / 'final.pt'}"
                for tag, d in (("5k", "fmeac_5k"), ("10k", "fmeac_dir")) for s in (0, 1, 2)]
TERMS = ("progress", "height", "sinr", "energy", "qos", "risk", "separation", "time", "terminal")


def rollout(algo, env, map_name: str, seed: int, stochastic: bool) -> dict[str, np.ndarray]:
    """One episode; per-UAV-step arrays (rows in time order, UAVs interleaved; ``uav``/``t`` say which)."""
    import torch

    from cosim.envs.urban.events import max_surface_along

    obs_d, _ = env.reset(seed=seed, options={"map": map_name})
    dsm = env.map_world(map_name).dsm
    d_end = env.current.scenario.episode.d_end_m
    od = algo.spec.obs_dim
    rows: dict[str, list] = {k: [] for k in ("uav", "t", "obs", "act", "r", "rh", "d", "dh", "dz", "clear", "speed",
                                             "logp", "flythrough", "term", "trunc", "next_obs", *TERMS)}
    outcome: dict[int, str] = {}
    vxy, vz = env.velocity_limits()
    while env.agents:
        agents = list(env.agents)
        idx = np.array([env.agent_index[a] for a in agents])
        o = np.stack([obs_d[a][:od] for a in agents]).astype(np.float32)
        with torch.no_grad():
            a_env, _, logp = algo.policy(torch.as_tensor(o), torch.zeros(len(idx), 0), torch.as_tensor(idx),
                                         deterministic=not stochastic)
        act = a_env.numpy().astype(np.float32)
        p0 = env.pos.copy()
        obs_d, rew, term, trunc, infos = env.step({a: act[k] for k, a in enumerate(agents)})
        p1 = env.pos
        # closest approach to the destination along the straight move of this step
        seg = p1 - p0
        ll = np.maximum((seg * seg).sum(1), 1e-12)
        s = np.clip(((env.dest - p0) * seg).sum(1) / ll, 0.0, 1.0)
        dmin = np.linalg.norm(p0 + s[:, None] * seg - env.dest, axis=1)
        zs = max_surface_along(dsm, p0, p1)
        for k, a in enumerate(agents):
            i = env.agent_index[a]
            r = float(rew[a])
            bd = infos[a]["reward_terms"]  # the weighted terms of r (their sum is r)
            out = infos[a].get("outcome", "")
            for key in TERMS[:-1]:
                rows[key].append(bd[key])
            rows["terminal"].append(bd["arrival"] + bd["crash"] + bd["battery"] + bd["out_of_box"])
            rows["uav"].append(i)
            rows["t"].append(env.tick)
            rows["obs"].append(o[k])
            rows["next_obs"].append(obs_d[a][:od] if a in obs_d else np.zeros(od, np.float32))
            rows["act"].append(act[k])
            rows["r"].append(r)
            rows["rh"].append(float(infos[a]["reward_secondary"]))
            rel = env.dest[i] - p1[i]
            d = float(np.linalg.norm(rel))
            rows["d"].append(d)
            rows["dh"].append(float(np.hypot(rel[0], rel[1])))
            rows["dz"].append(float(-rel[2]))  # UAV z - destination z
            rows["clear"].append(float(p1[i, 2] - zs[i]))
            rows["speed"].append(float(np.linalg.norm(env.vel[i])))
            rows["logp"].append(float(logp[k]) if logp is not None else np.nan)
            rows["flythrough"].append(bool(dmin[i] <= d_end and d > d_end))
            rows["term"].append(bool(term[a]))
            rows["trunc"].append(bool(trunc[a]))
            if out:
                outcome[i] = out
    res = {k: np.array(v) for k, v in rows.items()}
    res["outcome"] = np.array([outcome.get(int(u), "") for u in res["uav"]])
    res["vmax"] = np.array([vxy, vz])
    return res


def q_values(algo, obs: np.ndarray, act: np.ndarray, uav: np.ndarray) -> np.ndarray:
    """min over each group's pair, (G, B)."""
    import torch

    o = torch.as_tensor(obs, dtype=torch.float32)
    a = torch.as_tensor(act, dtype=torch.float32)
    u = torch.as_tensor(uav, dtype=torch.long)
    f = torch.zeros(len(o), algo.features.dim)
    with torch.no_grad():
        return algo.pick(algo.q(o, algo.critic_action(a, o), f, u), "min").numpy()


def v_values(algo, obs: np.ndarray, uav: np.ndarray, alpha: float, stochastic: bool) -> np.ndarray:
    """V(s) = Q(s, pi(s)) (- alpha log pi in group 0 when stochastic), (G, B); deterministic mean action."""
    import torch

    o = torch.as_tensor(obs, dtype=torch.float32)
    u = torch.as_tensor(uav, dtype=torch.long)
    f = torch.zeros(len(o), algo.features.dim)
    with torch.no_grad():
        _, a_c, logp = algo.policy(o, f, u, deterministic=not stochastic)
        v = algo.pick(algo.q(o, a_c, f, u), "min").numpy()
    if stochastic and logp is not None and algo.cfg.soft_target:
        v[0] -= alpha * logp.numpy()
    return v


def returns(ep: dict[str, np.ndarray], algo, gamma: float, alpha: float, stochastic: bool) -> dict[str, np.ndarray]:
    """Per step and group: realised return G (no tail) and G with the critic's value as the tail at T_end."""
    W = algo.cfg.critic_rewards
    n = len(ep["r"])
    G0 = np.zeros((len(W), n))
    Gt = np.zeros((len(W), n))
    soft = stochastic and algo.cfg.soft_target
    for u in np.unique(ep["uav"]):
        ix = np.nonzero(ep["uav"] == u)[0]  # in time order
        last = ix[-1]
        tail = np.zeros(len(W))
        if ep["trunc"][last]:
            tail = v_values(algo, ep["next_obs"][last:last + 1], ep["uav"][last:last + 1], alpha, stochastic)[:, 0]
        for g, (wr, wh) in enumerate(W):
            R = wr * ep["r"][ix] + wh * ep["rh"][ix]
            ent = -alpha * ep["logp"][ix] if (soft and g == 0) else np.zeros(len(ix))
            acc0, acct = 0.0, tail[g]
            for j in range(len(ix) - 1, -1, -1):
                # Q(s_j, a_j) = R_j + gamma (ent_{j+1} + Q(s_{j+1}, a_{j+1}))
                nxt_ent = ent[j + 1] if j + 1 < len(ix) else 0.0
                acc0 = R[j] + gamma * (nxt_ent + acc0) if j + 1 < len(ix) else R[j]
                acct = R[j] + gamma * (nxt_ent + acct) if j + 1 < len(ix) else R[j] + gamma * tail[g]
                G0[g, ix[j]] = acc0
                Gt[g, ix[j]] = acct
    return {"G": G0, "G_tail": Gt}


def phase_of(ep: dict[str, np.ndarray], loiter_after_s: float) -> np.ndarray:
    """Per step: "arrived" (a UAV that arrives), "timeout-early" / "loiter" (a UAV that times out, before / after
    ``loiter_after_s``; arrivals take 30-60 s), "other" (crashes, leaving the box)."""
    ph = np.full(len(ep["r"]), "other", dtype=object)
    for u in np.unique(ep["uav"]):
        ix = np.nonzero(ep["uav"] == u)[0]
        out = ep["outcome"][ix[-1]]
        if out == "arrived":
            ph[ix] = "arrived"
        elif out == "timeout":
            ph[ix] = np.where(ep["t"][ix] > loiter_after_s, "loiter", "timeout-early")
    return ph


def probe(label: str, path: str, maps: list[str], seeds: list[int], loiter_s: float, modes: list[str]) -> dict:
    from cosim.fmeac.checkpoint import load_checkpoint
    from cosim.fmeac.policy import algorithm_from_checkpoint
    from cosim.fmeac.train import make_env

    ck = load_checkpoint(path)
    algo = algorithm_from_checkpoint(ck).eval()
    algo.generator.manual_seed(0)
    gamma = algo.cfg.gamma
    alpha = algo.alpha
    env_cfg = dict(ck.get("env_config", {}))
    env_cfg.pop("feature_dim", None)
    env_cfg.pop("keep_finished", None)
    env = make_env(",".join(maps), algo.features.dim, env_cfg)
    vxy, vz = env.velocity_limits()
    out: dict = {"label": label, "path": str(path), "steps": ck["counters"]["step"], "alpha": alpha, "gamma": gamma,
                 "critic_rewards": [list(w) for w in algo.cfg.critic_rewards], "modes": {}}
    try:
        for mode in modes:
            stoch = mode == "stochastic"
            eps = []
            for name in maps:
                for sd in seeds:
                    ep = rollout(algo, env, name, sd, stoch)
                    ep.update(returns(ep, algo, gamma, alpha, stoch))
                    ep["Q"] = q_values(algo, ep["obs"], ep["act"], ep["uav"])
                    # alternative actions in the same states: direct (capped to land on the destination), hover
                    L = env.obs_layout
                    u = ep["obs"][:, L["destination"]].astype(np.float64)
                    # the state's distance is in the obs (log scale): invert it
                    bx = env.current.scenario.area.bounds
                    scale = max(bx[2] - bx[0], bx[3] - bx[1])
                    d_end = env.current.scenario.episode.d_end_m
                    d_state = d_end * np.expm1(ep["obs"][:, L["distance"].start] * np.log1p(scale / d_end))
                    unit = u / np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-9)
                    vel = unit * np.minimum(d_state, vxy)[:, None]  # lands on the destination when d < v
                    vel[:, 2] = np.clip(vel[:, 2], -vz, vz)
                    a_dir = ep["act"].copy()
                    a_dir[:, :3] = vel / np.array([vxy, vxy, vz])
                    a_hov = ep["act"].copy()
                    a_hov[:, :3] = 0.0
                    ep["Q_direct"] = q_values(algo, ep["obs"], a_dir, ep["uav"])
                    ep["Q_hover"] = q_values(algo, ep["obs"], a_hov, ep["uav"])
                    ep["phase"] = phase_of(ep, loiter_s)
                    ep["map"] = np.full(len(ep["r"]), name)
                    eps.append(ep)
            out["modes"][mode] = summarize(eps, algo)
    finally:
        env.close()
    return out


def summarize(eps: list[dict], algo) -> dict:
    cat = {k: np.concatenate([e[k] for e in eps], axis=-1 if np.ndim(eps[0][k]) == 2 and k in (
        "Q", "Q_direct", "Q_hover", "G", "G_tail") else 0) for k in eps[0] if k not in ("vmax",)}
    outcomes: dict[str, int] = {}
    for e in eps:
        for u in np.unique(e["uav"]):
            o = str(e["outcome"][e["uav"] == u][-1])
            outcomes[o] = outcomes.get(o, 0) + 1
    res: dict = {"episodes": len(eps), "uav_outcomes": outcomes, "phases": {}}
    for ph in ("all", "arrived", "timeout-early", "loiter", "other"):
        m = np.ones(len(cat["phase"]), bool) if ph == "all" else cat["phase"] == ph
        if not m.any():
            continue
        d: dict = {"steps": int(m.sum())}
        for g in range(len(algo.cfg.critic_rewards)):
            d[f"g{g}"] = {k: float(cat[k][g][m].mean()) for k in ("Q", "G", "G_tail", "Q_direct", "Q_hover")}
            d[f"g{g}"]["Q_minus_G_tail"] = d[f"g{g}"]["Q"] - d[f"g{g}"]["G_tail"]
            dq = cat["Q_direct"][g][m] - cat["Q_hover"][g][m]
            d[f"g{g}"]["direct_minus_hover"] = float(dq.mean())
            d[f"g{g}"]["direct_gt_hover_frac"] = float((dq > 0).mean())
            # Q against the distance: slope of a least-squares line (1 = the critic's Q moves metre for metre)
            d[f"g{g}"]["dQ_dd"] = float(np.polyfit(cat["d"][m], cat["Q"][g][m], 1)[0]) if m.sum() > 2 else None
        for k in ("r", "rh", "d", "dh", "dz", "clear", "speed", "logp", *TERMS):
            d[k] = float(np.nanmean(cat[k][m])) if np.isfinite(cat[k][m]).any() else None
        d["flythrough_frac"] = float(cat["flythrough"][m].mean())
        d["d_quartiles"] = [float(x) for x in np.percentile(cat["d"][m], [25, 50, 75])]
        d["dh_quartiles"] = [float(x) for x in np.percentile(cat["dh"][m], [25, 50, 75])]
        d["dz_quartiles"] = [float(x) for x in np.percentile(cat["dz"][m], [25, 50, 75])]
        d["clear_min"] = float(cat["clear"][m].min())
        d["risk_steps_frac"] = float((cat["risk"][m] < -1e-6).mean())
        res["phases"][ph] = d
    return res


def fmt_md(results: list[dict]) -> str:
    lines = ["# Q probe of the late collapse", "",
             "`benchmarks/fmeac_qprobe.py` (docs/COLLAPSE.md); training maps city-0..2, one episode per map; group-0 "
             "critic (SAC: r). Phases: `arrived` = steps of UAVs that arrive, `loiter` = steps after 60 s of UAVs "
             "that time out at T_end (`timeout-early`: their first 60 s), `all` = every step. Q = min of the "
             "critic pair at the taken action; G = realised discounted return from the step (stochastic: the soft "
             "return with -alpha log pi, as the soft target defines Q), no tail at T_end; G_tail = the same with "
             "the critic's own V at the last state as the tail (so Q - G_tail is a lower bound of the "
             "overestimate); Q_dir - Q_hov = Q at the direct action (straight at the destination, landing on it "
             "when closer than a step) minus Q at zero velocity, same state and split, and P = the fraction of "
             "steps where it is > 0; dQ/dd = least-squares slope of Q against the distance d_D; d, dh, dz = "
             "median distance, horizontal distance, UAV z - destination z after the step (m); fly = fraction of "
             "steps whose straight move passed within d_end of the destination without ending inside; r terms "
             "per step.", "",
             "| run | mode | phase | steps | Q | G | G_tail | Q-G_tail | Q_dir-Q_hov | P | dQ/dd | r/step | d | dh | "
             "dz | speed | fly | progress | risk | energy | time | log pi |",
             "|---" * 22 + "|"]
    for res in results:
        for mode, m in res["modes"].items():
            for ph, d in m["phases"].items():
                g = d["g0"]
                lp = "-" if d["logp"] is None else f"{d['logp']:.1f}"
                sl = "-" if g["dQ_dd"] is None else f"{g['dQ_dd']:.2f}"
                lines.append(
                    f"| {res['label']} | {mode} | {ph} | {d['steps']} | {g['Q']:.1f} | {g['G']:.1f} | "
                    f"{g['G_tail']:.1f} | {g['Q_minus_G_tail']:.1f} | {g['direct_minus_hover']:.1f} | "
                    f"{g['direct_gt_hover_frac']:.2f} | {sl} | {d['r']:.2f} | {d['d_quartiles'][1]:.0f} | "
                    f"{d['dh_quartiles'][1]:.0f} | {d['dz_quartiles'][1]:.1f} | {d['speed']:.1f} | "
                    f"{d['flythrough_frac']:.2f} | {d['progress']:.2f} | {d['risk']:.2f} | {d['energy']:.2f} | "
                    f"{d['time']:.2f} | {lp} |")
    lines += ["", "UAV outcomes per run and mode:", ""]
    for res in results:
        for mode, m in res["modes"].items():
            lines.append(f"- {res['label']} {mode}: {m['uav_outcomes']} (alpha {res['alpha']:.3f}, gamma "
                         f"{res['gamma']})")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", action="append", default=[], metavar="LABEL=PATH")
    ap.add_argument("--maps", nargs="+", default=["city-0", "city-1", "city-2"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0])
    ap.add_argument("--loiter-after", type=float, default=60.0, help="s: steps of timed-out UAVs after this are loiter")
    ap.add_argument("--modes", nargs="+", default=["deterministic", "stochastic"])
    ap.add_argument("--out", default=str(REPO / "benchmarks" / "results" / "fmeac_qprobe"))
    args = ap.parse_args(argv)
    runs = args.run or DEFAULT_RUNS
    results = []
    for spec in runs:
        label, path = spec.split("=", 1)
        res = probe(label, os.path.expanduser(path), args.maps, args.seeds, args.loiter_after, args.modes)
        results.append(res)
        print(json.dumps({label: {m: v["uav_outcomes"] for m, v in res["modes"].items()}}), flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(results, indent=1))
    md = fmt_md(results)
    out.with_suffix(".md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
