"""PAN pre-training (paper Algorithm 2): a point-array dataset from the maps, then the encoder F_PAN and the
sequential network F_SN trained on eq. 11; the SN is dropped and F_PAN is saved (then frozen in PAN-EAC).

Dataset: entity snapshots from episodes on the maps, UAVs flying towards their destinations with
noise; each (snapshot, UAV) is one point array of the GDs/PDs relative to the UAV, with a copy at a
uniformly random UAV position for coverage of the whole box. The indicator x~ is each device's
service type (one-hot) and whether it is a PD; F_SN predicts it from the latent and the point's position.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cosim.fmeac.features import (
    EntityBatch,
    PointArrayDecoder,
    PointArrayEncoder,
    entity_batch,
    pan_loss,
    pan_points,
    save_pan,
)


@dataclass
class PANTrainConfig:
    maps: str = "train"
    episodes_per_map: int = 6
    every: int = 2  # keep every n-th step's snapshot
    copies: int = 3  # copies of each snapshot with the UAVs at uniform random positions
    epochs: int = 40
    batch_size: int = 128
    lr: float = 1e-3
    latent: int = 16
    hidden: int = 64
    seed: int = 0
    holdout: float = 0.1
    out: str = "checkpoints/pan.pt"


def collect_snapshots(env: Any, maps: tuple[str, ...], episodes_per_map: int, every: int, seed: int,
                      progress: bool = False) -> list[dict[str, Any]]:
    """Entity snapshots from episodes on each map (towards-destination flight with noise)."""
    rng = np.random.default_rng(seed)
    snaps: list[dict[str, Any]] = []
    for mi, name in enumerate(maps):
        for ep in range(episodes_per_map):
            env.reset(seed=seed * 1000 + mi * 100 + ep, options={"map": name})
            vxy, vz = env.velocity_limits()
            noise = 0.3 + 0.4 * ep / max(episodes_per_map - 1, 1)
            k = 0
            while env.agents:
                if k % every == 0:
                    snaps.append(env.entities())
                ent = env.entities()["uav"]
                d = ent["dest"] - ent["xyz"]
                base = np.clip(d / np.array([vxy, vxy, vz]), -1, 1)
                acts = {}
                for a in env.agents:
                    i = env.agent_index[a]
                    v = np.concatenate([base[i] + rng.normal(0, noise, 3), rng.uniform(-1, 1, env.m)])
                    acts[a] = np.clip(v, -1, 1).astype(np.float32)
                env.step(acts)
                k += 1
            if progress:
                print(f"  {name} episode {ep}: {k} steps, {len(snaps)} snapshots", flush=True)
    return snaps


def _augment(snaps: list[dict[str, Any]], rng: np.random.Generator) -> list[dict[str, Any]]:
    """A copy of each snapshot with the UAVs at uniform positions in the task box."""
    out = []
    for s in snaps:
        x0, y0, x1, y1 = s["area"]["bounds"]
        zlo, zhi = s["area"]["altitude"]
        u = len(s["uav"]["xyz"])
        xyz = np.stack([rng.uniform(x0, x1, u), rng.uniform(y0, y1, u), rng.uniform(zlo, zhi, u)], 1)
        out.append({**s, "uav": {**s["uav"], "xyz": xyz}})
    return out


def train_pan(cfg: PANTrainConfig, env: Any | None = None, progress: bool = True) -> dict[str, Any]:
    """Run Algorithm 2 and write the encoder to ``cfg.out``; returns the metrics (also stored in the file)."""
    from cosim.fmeac.train import make_env

    t0 = time.perf_counter()
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    own = env is None
    env = env if env is not None else make_env(cfg.maps, 0)
    try:
        snaps = collect_snapshots(env, env.map_names, cfg.episodes_per_map, cfg.every, cfg.seed, progress)
    finally:
        if own:
            env.close()
    snaps = snaps + [s for _ in range(cfg.copies) for s in _augment(snaps, rng)]
    ent = entity_batch(snaps)
    U = ent.uav_xyz.shape[1]
    snap = torch.arange(ent.n).repeat_interleave(U)
    uav = torch.arange(U).repeat(ent.n)
    perm = torch.from_numpy(rng.permutation(len(snap)))
    n_hold = max(1, int(cfg.holdout * len(perm)))
    hold, train = perm[:n_hold], perm[n_hold:]
    enc = PointArrayEncoder(hidden=cfg.hidden, latent=cfg.latent)
    dec = PointArrayDecoder(latent=cfg.latent, hidden=cfg.hidden)
    opt = torch.optim.Adam([*enc.parameters(), *dec.parameters()], lr=cfg.lr)
    g = torch.Generator().manual_seed(cfg.seed)
    history = []
    for epoch in range(cfg.epochs):
        order = train[torch.randperm(len(train), generator=g)]
        tot, nb = 0.0, 0
        for b in range(0, len(order), cfg.batch_size):
            idx = order[b:b + cfg.batch_size]
            loss = pan_loss(enc, dec, ent, snap[idx], uav[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            tot += float(loss.detach())
            nb += 1
        with torch.no_grad():
            hl = float(pan_loss(enc, dec, ent, snap[hold], uav[hold]))
        history.append({"epoch": epoch, "train_loss": tot / max(nb, 1), "holdout_loss": hl})
        if progress and (epoch % 10 == 0 or epoch == cfg.epochs - 1):
            print(f"  epoch {epoch}: train {tot / max(nb, 1):.4f} holdout {hl:.4f}", flush=True)
    with torch.no_grad():
        base = _mean_indicator_loss(ent, snap[train], uav[train], snap[hold], uav[hold])
        pos, ind, mask = pan_points(ent, snap, uav)
        z = enc(torch.cat([pos, ind], -1), mask)
        rms = float(z.square().mean().sqrt())
    beta = 1.0 / max(rms, 1e-6)  # beta_P: unit-RMS features (eq. 12's normalisation coefficient)
    meta = {"config": asdict(cfg), "samples": len(snap), "snapshots": ent.n, "maps": list(env.map_names),
            "final_train_loss": history[-1]["train_loss"], "final_holdout_loss": history[-1]["holdout_loss"],
            "mean_predictor_holdout_loss": base, "latent_rms": rms, "wall_s": time.perf_counter() - t0,
            "history": history}
    Path(cfg.out).parent.mkdir(parents=True, exist_ok=True)
    meta["sha256"] = save_pan(cfg.out, enc.eval(), beta, meta)
    return meta


def _mean_indicator_loss(ent: EntityBatch, s_tr: torch.Tensor, u_tr: torch.Tensor, s_ho: torch.Tensor,
                         u_ho: torch.Tensor) -> float:
    """Eq. 11 on the holdout for the constant predictor (the training mean indicator): the bar PAN must beat."""
    _, ind, mask = pan_points(ent, s_tr, u_tr)
    mean = (ind * mask[..., None]).sum((0, 1)) / mask.sum()
    _, ind_h, mask_h = pan_points(ent, s_ho, u_ho)
    err = ((ind_h - mean) ** 2).sum(-1) * mask_h
    return float(err.sum() / mask_h.sum())
