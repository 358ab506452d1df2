"""Evaluation on (held-out) maps with the deterministic policy, and the 3D trajectory figure.

Per episode: the episode reward (r summed over steps and UAVs), the same for r_hat, the env's
episode metrics (mean QoS, completion time of the UAVs that arrived, success rate, collisions).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from cosim.fmeac.policy import Policy


def run_episode(policy: Policy, env: Any, seed: int, map_name: str | None = None) -> dict[str, Any]:
    """One deterministic episode; returns metrics and the UAV paths (n_uav, T, 3)."""
    obs_d, info = env.reset(seed=seed, options={"map": map_name} if map_name else None)
    name = info[env.possible_agents[0]]["map"]
    n = env.n_uav
    obs = np.zeros((n, env.obs_dim), np.float32)
    paths = [env.pos.copy()]
    ep_r = ep_rh = 0.0
    metrics: dict[str, Any] = {}
    steps = 0
    while env.agents:
        ent = env.entities()
        f = policy.features(ent)
        if env.config.feature_dim and f.shape[1] == env.config.feature_dim:
            env.set_features(f)
        obs[:] = 0.0
        for a, o in obs_d.items():
            obs[env.agent_index[a]] = o
        act = policy.act(obs, ent, features=f)
        agents = list(env.agents)
        obs_d, rew, _, _, infos = env.step({a: act[env.agent_index[a]] for a in agents})
        ep_r += sum(rew.values())
        ep_rh += sum(infos[a]["reward_secondary"] for a in agents)
        paths.append(env.pos.copy())
        steps += 1
        for a in agents:
            if "episode_metrics" in infos[a]:
                metrics = infos[a]["episode_metrics"]
    return {"map": name, "seed": seed, "steps": steps, "reward": ep_r, "reward_secondary": ep_rh,
            "mean_qos": metrics.get("mean_qos"), "completion_time_s": metrics.get("completion_time_s"),
            "success_rate": metrics.get("success_rate"), "collisions": metrics.get("collisions"),
            "outcomes": list(env.metrics.outcome), "paths": np.stack(paths, 1), "dest": env.dest.copy()}


def evaluate(policy: Policy, env: Any, maps: tuple[str, ...] | list[str], episodes: int = 1,
             seed: int = 0) -> dict[str, Any]:
    """``episodes`` episodes on each map; returns ``{"episodes": [...], "summary": {...}}`` (paths kept)."""
    rows = []
    for mi, name in enumerate(maps):
        for ep in range(episodes):
            rows.append(run_episode(policy, env, seed=seed * 10_000 + mi * 100 + ep, map_name=name))
    return {"episodes": rows, "summary": summarize(rows)}


def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Means over episodes (completion time over the episodes where some UAV arrived)."""
    def mean(key: str) -> float | None:
        v = [float(r[key]) for r in rows if r.get(key) is not None]
        return float(np.mean(v)) if v else None

    return {"episodes": len(rows), "reward": mean("reward"), "reward_secondary": mean("reward_secondary"),
            "mean_qos": mean("mean_qos"), "completion_time_s": mean("completion_time_s"),
            "success_rate": mean("success_rate"), "collisions": mean("collisions")}


def plot_trajectories(env: Any, episode: dict[str, Any], path: str | Path, title: str = "") -> None:
    """A 3D figure like the paper's visualisation: buildings (DSM), base stations, UAV paths, start/goal."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    world = env.map_world(episode["map"])
    dsm = world.dsm
    fig = plt.figure(figsize=(8, 7))
    ax = fig.add_subplot(111, projection="3d")
    ax.computed_zorder = False  # draw BSs and paths over the DSM surface
    ny, nx = dsm.shape
    step = max(1, int(math.ceil(max(nx, ny) / 100)))
    xs, ys = dsm.cell_centres()
    X, Y = np.meshgrid(xs[::step], ys[::step])
    Z = dsm.surface_m[::step, ::step]
    ax.plot_surface(X, Y, Z, cmap="Greys", linewidth=0, antialiased=False, alpha=0.55, rstride=1, cstride=1,
                    vmin=float(Z.min()), vmax=float(Z.max()) * 1.6 + 1, zorder=0)
    bs = world.sites.antenna_xyz_m
    if len(bs):
        ax.scatter(bs[:, 0], bs[:, 1], bs[:, 2], marker="^", s=60, c="red", depthshade=False, label="BS",
                   zorder=5)
    paths = episode["paths"]
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i in range(paths.shape[0]):
        c = colors[i % len(colors)]
        p = paths[i]
        ax.plot(p[:, 0], p[:, 1], p[:, 2], "-", color=c, lw=2, label=f"uav_{i} ({episode['outcomes'][i]})",
                zorder=6)
        ax.scatter(*p[0], marker="o", s=40, color=c, depthshade=False, zorder=7)
        d = episode["dest"][i]
        ax.scatter(*d, marker="*", s=120, color=c, edgecolors="k", depthshade=False, zorder=7)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(title or f"{episode['map']}: reward {episode['reward']:.0f}, QoS {episode['mean_qos'] or 0:.2f}")
    ax.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    path = Path(path)
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)
