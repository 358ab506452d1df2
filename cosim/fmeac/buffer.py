"""The replay buffer D (paper step 2/3): preallocated numpy rings, one transition per UAV and step.

Stores o, a (the env action), r, r_hat, o', the termination flag (not truncation: time limits
bootstrap) and the UAV id. For frozen feature models (PAN, fixed, none) the features f_e and f_e'
computed while acting are stored (Algorithm 2 extracts them at each env step). For trainable ones
(GNN) the buffer stores raw entity snapshots instead, one per env step, shared by that step's UAV
transitions: UAV/PD positions and masks and service types; what is fixed per map (BS and GD
positions, the task box) lives in a per-map table. Never adjacency: the GNN builds it from positions.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

from cosim.errors import CosimError
from cosim.fmeac.features import N_SERVICE, EntityBatch


@dataclass(frozen=True)
class EntityCaps:
    """Padding sizes of stored entity snapshots (the buffer's only fixed sizes)."""

    n_uav: int = 4
    max_bs: int = 64
    max_gd: int = 64
    max_pd: int = 64


class Batch(NamedTuple):
    obs: torch.Tensor
    act: torch.Tensor
    r: torch.Tensor
    r_hat: torch.Tensor
    next_obs: torch.Tensor
    term: torch.Tensor
    uav: torch.Tensor
    feat: torch.Tensor | None  # cached f_e (frozen feature models)
    next_feat: torch.Tensor | None
    ent: EntityBatch | None  # snapshots of s (trainable feature models)
    next_ent: EntityBatch | None


class ReplayBuffer:
    """Ring buffer of ``capacity`` UAV transitions (see the module doc)."""

    def __init__(self, capacity: int, obs_dim: int, act_dim: int, feat_dim: int = 0,
                 caps: EntityCaps | None = None, seed: int = 0):
        self.capacity = int(capacity)
        self.obs_dim, self.act_dim, self.feat_dim = obs_dim, act_dim, feat_dim
        self.caps = caps
        n = self.capacity
        self.obs = np.zeros((n, obs_dim), np.float32)
        self.next_obs = np.zeros((n, obs_dim), np.float32)
        self.act = np.zeros((n, act_dim), np.float32)
        self.r = np.zeros(n, np.float32)
        self.r_hat = np.zeros(n, np.float32)
        self.term = np.zeros(n, np.float32)
        self.uav = np.zeros(n, np.int64)
        self.feat = np.zeros((n, feat_dim), np.float32)
        self.next_feat = np.zeros((n, feat_dim), np.float32)
        self.snap = np.zeros(n, np.int64)  # global snapshot ids of s and s'
        self.next_snap = np.zeros(n, np.int64)
        self.pos = 0
        self.full = False
        self.rng = np.random.default_rng(seed)
        self.maps: dict[str, int] = {}
        if caps is not None:
            u, nb, ng, npd = caps.n_uav, caps.max_bs, caps.max_gd, caps.max_pd
            self.s_uav_xyz = np.zeros((n, u, 3), np.float32)
            self.s_uav_alive = np.zeros((n, u), bool)
            self.s_pd_xyz = np.zeros((n, npd, 3), np.float32)
            self.s_pd_mask = np.zeros((n, npd), bool)
            self.s_service = np.zeros((n, ng + npd), np.int8)
            self.s_map = np.zeros(n, np.int16)
            self.n_snap = 0  # snapshots written so far (global id of the next one)
            self.m_bs_xyz = np.zeros((0, nb, 3), np.float32)
            self.m_bs_mask = np.zeros((0, nb), bool)
            self.m_gd_xyz = np.zeros((0, ng, 3), np.float32)
            self.m_gd_mask = np.zeros((0, ng), bool)
            self.m_area = np.zeros((0, 6), np.float32)

    def __len__(self) -> int:
        return self.capacity if self.full else self.pos

    # ---- entity snapshots (trainable feature models) ---------------------------------------------------

    def add_snapshot(self, map_name: str, entities: dict[str, dict[str, np.ndarray]]) -> int:
        """Store one env snapshot; returns its global id (transitions reference s and s' by id)."""
        caps = self.caps
        if caps is None:
            raise RuntimeError("this buffer stores no entity snapshots (caps=None)")
        if map_name not in self.maps:
            self._register_map(map_name, entities)
        i = self.n_snap % self.capacity
        pd = entities["pd"]
        npd, ng = len(pd["xyz"]), len(entities["gd"]["xyz"])
        if npd > caps.max_pd or len(entities["uav"]["xyz"]) != caps.n_uav:
            raise CosimError(f"map {map_name}: {npd} PD slots / {len(entities['uav']['xyz'])} UAVs exceed the "
                             f"buffer's caps ({caps.max_pd} PDs, {caps.n_uav} UAVs)")
        self.s_uav_xyz[i] = entities["uav"]["xyz"]
        self.s_uav_alive[i] = entities["uav"]["alive"]
        live = np.flatnonzero(pd["mask"])  # PDs compacted to the front (order is irrelevant to PAN and GNN)
        k = len(live)
        self.s_pd_xyz[i] = 0.0
        self.s_pd_xyz[i, :k] = pd["xyz"][live]
        self.s_pd_mask[i] = False
        self.s_pd_mask[i, :k] = True
        self.s_service[i] = 0
        self.s_service[i, :ng] = entities["gd"]["service"]
        self.s_service[i, caps.max_gd:caps.max_gd + k] = pd["service"][live]
        self.s_map[i] = self.maps[map_name]
        self.n_snap += 1
        return self.n_snap - 1

    def _register_map(self, name: str, entities: dict[str, dict[str, np.ndarray]]) -> None:
        caps = self.caps
        assert caps is not None
        bs, gd = entities["bs"]["xyz"], entities["gd"]["xyz"]
        if len(bs) > caps.max_bs or len(gd) > caps.max_gd:
            raise CosimError(f"map {name}: {len(bs)} BS antennas / {len(gd)} GDs exceed the buffer's caps "
                             f"({caps.max_bs} / {caps.max_gd})")
        k = len(self.maps)
        self.maps[name] = k
        grow = {"m_bs_xyz": (caps.max_bs, 3), "m_bs_mask": (caps.max_bs,), "m_gd_xyz": (caps.max_gd, 3),
                "m_gd_mask": (caps.max_gd,), "m_area": (6,)}
        for attr, shape in grow.items():
            old = getattr(self, attr)
            setattr(self, attr, np.concatenate([old, np.zeros((1, *shape), old.dtype)]))
        self.m_bs_xyz[k, :len(bs)] = bs
        self.m_bs_mask[k, :len(bs)] = True
        self.m_gd_xyz[k, :len(gd)] = gd
        self.m_gd_mask[k, :len(gd)] = True
        self.m_area[k, :4] = entities["area"]["bounds"]
        self.m_area[k, 4:] = entities["area"]["altitude"]

    def entities(self, ids: np.ndarray) -> EntityBatch:
        """The snapshots ``ids`` as an :class:`EntityBatch`, padding trimmed to what the batch uses."""
        caps = self.caps
        assert caps is not None
        i = ids % self.capacity
        mp = self.s_map[i].astype(np.int64)
        nb = max(int(self.m_bs_mask[mp].sum(1).max()), 1)
        ng = max(int(self.m_gd_mask[mp].sum(1).max()), 1)
        pm = self.s_pd_mask[i]
        npd = max(int(pm.sum(1).max()), 1)
        g = caps.max_gd
        dev_xyz = np.concatenate([self.m_gd_xyz[mp, :ng], self.s_pd_xyz[i, :npd]], 1)
        dev_mask = np.concatenate([self.m_gd_mask[mp, :ng], pm[:, :npd]], 1)
        serv = np.concatenate([self.s_service[i, :ng], self.s_service[i, g:g + npd]], 1).astype(np.int64)
        serv = np.where(dev_mask, np.clip(serv, 0, N_SERVICE - 1), 0)
        is_pd = np.zeros(dev_mask.shape, bool)
        is_pd[:, ng:] = True
        t = torch.from_numpy
        return EntityBatch(t(self.s_uav_xyz[i]), t(self.s_uav_alive[i]), t(self.m_bs_xyz[mp, :nb]),
                           t(self.m_bs_mask[mp, :nb]), t(dev_xyz), t(dev_mask), t(serv), t(is_pd), t(self.m_area[mp]))

    # ---- transitions ------------------------------------------------------------------------------

    def add(self, obs: np.ndarray, act: np.ndarray, r: np.ndarray, r_hat: np.ndarray, next_obs: np.ndarray,
            term: np.ndarray, uav: np.ndarray, feat: np.ndarray | None = None, next_feat: np.ndarray | None = None,
            snap: int = 0, next_snap: int = 0) -> None:
        """Add k transitions (one per UAV that was flying), arrays with a leading k axis."""
        k = len(r)
        idx = (self.pos + np.arange(k)) % self.capacity
        self.obs[idx] = obs
        self.act[idx] = act
        self.r[idx] = r
        self.r_hat[idx] = r_hat
        self.next_obs[idx] = next_obs
        self.term[idx] = term
        self.uav[idx] = uav
        if self.feat_dim:
            self.feat[idx] = feat
            self.next_feat[idx] = next_feat
        self.snap[idx] = snap
        self.next_snap[idx] = next_snap
        if self.pos + k >= self.capacity:
            self.full = True
        self.pos = (self.pos + k) % self.capacity

    def sample(self, batch_size: int) -> Batch:
        """A uniform batch (paper step 3), as tensors."""
        n = len(self)
        if n == 0:
            raise RuntimeError("sampling from an empty buffer")
        idx = self.rng.integers(0, n, size=batch_size)
        if self.caps is not None:  # transitions whose snapshot was overwritten (rare): draw again
            oldest = self.n_snap - self.capacity
            for _ in range(100):
                bad = self.snap[idx] < oldest
                if not bad.any():
                    break
                idx[bad] = self.rng.integers(0, n, size=int(bad.sum()))
        t = torch.from_numpy
        feat = t(self.feat[idx]) if self.feat_dim else None
        next_feat = t(self.next_feat[idx]) if self.feat_dim else None
        ent = next_ent = None
        if self.caps is not None:
            ent = self.entities(self.snap[idx])
            next_ent = self.entities(self.next_snap[idx])
        return Batch(t(self.obs[idx]), t(self.act[idx]), t(self.r[idx]), t(self.r_hat[idx]), t(self.next_obs[idx]),
                     t(self.term[idx]), t(self.uav[idx]), feat, next_feat, ent, next_ent)

    # ---- persistence ------------------------------------------------------------------------------

    _ARRAYS = ("obs", "next_obs", "act", "r", "r_hat", "term", "uav", "feat", "next_feat", "snap", "next_snap")
    _SNAP_ARRAYS = ("s_uav_xyz", "s_uav_alive", "s_pd_xyz", "s_pd_mask", "s_service", "s_map",
                    "m_bs_xyz", "m_bs_mask", "m_gd_xyz", "m_gd_mask", "m_area")

    def save(self, path: str | Path) -> None:
        """Write the filled part (npz, atomically: temp file + ``os.replace``)."""
        n = len(self)
        data: dict[str, np.ndarray] = {k: getattr(self, k)[:n] for k in self._ARRAYS}
        data["meta"] = np.array([self.capacity, self.pos, int(self.full), self.obs_dim, self.act_dim, self.feat_dim])
        data["maps"] = np.array(list(self.maps), dtype=str)
        rng_state = self.rng.bit_generator.state
        data["rng"] = np.array([repr(rng_state)])
        if self.caps is not None:
            ns = min(self.n_snap, self.capacity)
            for k in self._SNAP_ARRAYS:
                arr = getattr(self, k)
                data[k] = arr[:ns] if k.startswith("s_") else arr
            data["n_snap"] = np.array([self.n_snap])
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, **data)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    def load(self, path: str | Path) -> None:
        """Restore what :meth:`save` wrote into this (same-shaped) buffer."""
        with np.load(path, allow_pickle=False) as z:
            cap, pos, full, od, ad, fd = (int(v) for v in z["meta"])
            if (cap, od, ad, fd) != (self.capacity, self.obs_dim, self.act_dim, self.feat_dim):
                raise CosimError(f"buffer file {path} does not match this run's buffer shape")
            n = cap if full else pos
            for k in self._ARRAYS:
                getattr(self, k)[:n] = z[k]
            self.pos, self.full = pos, bool(full)
            self.maps = {str(m): i for i, m in enumerate(z["maps"])}
            import ast

            self.rng.bit_generator.state = ast.literal_eval(str(z["rng"][0]))
            if self.caps is not None:
                self.n_snap = int(z["n_snap"][0])
                ns = min(self.n_snap, self.capacity)
                for k in self._SNAP_ARRAYS:
                    if k.startswith("s_"):
                        getattr(self, k)[:ns] = z[k]
                    else:
                        setattr(self, k, z[k].copy())
