"""3-D trajectory plot of a log (matplotlib, Agg backend)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from cosim.errors import CosimError
from cosim.record.encode import PALETTE
from cosim.record.reader import LogReader

#: at most this many building boxes are drawn (the largest footprints first)
MAX_DRAWN_BOXES = 400


def plot_log(path: str | os.PathLike[str], out_png: str | os.PathLike[str], start_s: float | None = None,
             end_s: float | None = None) -> int:
    """Write a PNG of the UAV trajectories over buildings, BS sites and GDs; returns the ticks drawn."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise CosimError("--plot needs matplotlib (pip install matplotlib)") from None
    with LogReader(path) as r:
        static = r.static()
        pos = [t.uav_pos for t in r.ticks(start_s, end_s)]
    if not pos:
        raise CosimError("no ticks in the selected time window", file=path)
    traj = np.stack(pos)  # (ticks, n, 3)
    fig = plt.figure(figsize=(9, 7))
    ax = fig.add_subplot(projection="3d")
    boxes = static.building_boxes
    if len(boxes):
        area = (boxes[:, 3] - boxes[:, 0]) * (boxes[:, 4] - boxes[:, 1])
        b = boxes[np.argsort(-area, kind="stable")[:MAX_DRAWN_BOXES]]
        ax.bar3d(b[:, 0], b[:, 1], b[:, 2], b[:, 3] - b[:, 0], b[:, 4] - b[:, 1], b[:, 5] - b[:, 2],
                 color=(0.7, 0.72, 0.78, 0.25), shade=True, edgecolor=(0.4, 0.4, 0.45, 0.2), linewidth=0.2)
    if len(static.bs_xyz):
        ax.scatter(*static.bs_xyz.T, marker="^", s=50, c="k", label="BS sites", depthshade=False)
    if len(static.gd_xyz):
        ax.scatter(*static.gd_xyz.T, marker=".", s=8, c="tab:gray", label="GDs", depthshade=False)
    for i in range(traj.shape[1]):
        c = PALETTE[i % len(PALETTE)]
        ax.plot(*traj[:, i].T, color=c, lw=2, label=f"uav_{i}")
        ax.scatter(*traj[0, i], color=c, marker="o", s=30, depthshade=False)
        if i < len(static.uav_dest):
            ax.scatter(*static.uav_dest[i], color=c, marker="*", s=120, depthshade=False)
    pts = traj.reshape(-1, 3)
    lo = np.minimum(pts.min(axis=0), boxes[:, :3].min(axis=0)) if len(boxes) else pts.min(axis=0)
    hi = np.maximum(pts.max(axis=0), boxes[:, 3:].max(axis=0)) if len(boxes) else pts.max(axis=0)
    span = np.maximum(hi - lo, 1.0)
    ax.set_box_aspect((span[0], span[1], min(max(3 * span[2], 0.25 * max(span[0], span[1])), max(span[0], span[1]))))
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_zlabel("z up (m)")
    ax.set_title(f"{Path(path).name}: {len(pos)} ticks, o start, * destination")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    try:
        fig.savefig(out_png, dpi=110)
    except OSError as exc:
        raise CosimError(f"cannot write the plot: {exc.strerror}", file=out_png) from None
    finally:
        plt.close(fig)
    return len(pos)
