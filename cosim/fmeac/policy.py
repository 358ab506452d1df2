"""Inference: observations + entity sets -> actions for all UAVs in one batch (what ``cosim run`` calls).

    policy = Policy.load("checkpoints/pan-eac.pt")
    f = policy.features(env.entities())          # (n_uav, dim): optional, for env.set_features
    act = policy.act(obs, env.entities())        # (n_uav, 3 + m) deterministic env actions in [-1, 1]

``obs`` is the env's observation matrix (rows in ``possible_agents`` order); only its first
``spec.obs_dim`` columns are read (the env's own features slot is replaced by freshly computed f_e).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from cosim.errors import CosimError
from cosim.fmeac.checkpoint import load_checkpoint
from cosim.fmeac.eac import EAC, EACConfig, Spec
from cosim.fmeac.features import FeatureModel, rebuild


def algorithm_from_checkpoint(ck: dict[str, Any]) -> EAC:
    """Rebuild the :class:`EAC` module (weights included) from a checkpoint dict."""
    cfg = EACConfig.from_dict(ck["config"])
    spec = Spec(**ck["spec"])
    fm = rebuild(ck["feature_model"])
    algo = EAC(cfg, spec, fm)
    sd = ck["state"]["model"]
    if ck.get("policy_only"):  # shipped files hold the actor and the feature model only
        missing, unexpected = algo.load_state_dict(sd, strict=False)
        bad = [k for k in missing if k.startswith(POLICY_PREFIXES)] + list(unexpected)
        if bad:
            raise CosimError(f"policy file lacks or has unknown weights: {', '.join(bad[:5])}")
    else:
        algo.load_state_dict(sd)
    return algo


POLICY_PREFIXES = ("actor.", "features.", "mask_index")


def export_policy(checkpoint: str | Path, out: str | Path, meta: dict[str, Any] | None = None) -> int:
    """Write a small policy-only file (actor + feature model + configs + meta) from a training checkpoint;
    returns its size in bytes. ``Policy.load`` reads both kinds."""
    from cosim.fmeac.checkpoint import save_checkpoint

    ck = load_checkpoint(checkpoint)
    sd = {k: v for k, v in ck["state"]["model"].items() if k.startswith(POLICY_PREFIXES)}
    payload = {k: ck[k] for k in ("config", "spec", "feature_model", "env_config", "counters") if k in ck}
    payload["meta"] = {**ck.get("meta", {}), **(meta or {})}
    payload["state"] = {"model": sd}
    payload["policy_only"] = True
    save_checkpoint(out, payload)
    return Path(out).stat().st_size


class Policy:
    """A trained actor with its feature model, for deterministic decisions."""

    def __init__(self, algo: EAC, env_config: dict[str, Any] | None = None, meta: dict[str, Any] | None = None):
        self.algo = algo.eval()
        self.spec: Spec = algo.spec
        self.env_config = env_config or {}
        self.meta = meta or {}

    @classmethod
    def load(cls, path: str | Path) -> Policy:
        ck = load_checkpoint(path)
        return cls(algorithm_from_checkpoint(ck), ck.get("env_config"), ck.get("meta"))

    @property
    def feature_model(self) -> FeatureModel:
        return self.algo.features

    @property
    def feature_dim(self) -> int:
        return self.algo.features.dim

    @property
    def n_uav(self) -> int:
        return self.spec.n_agents

    @torch.no_grad()
    def features(self, entities: dict[str, dict[str, np.ndarray]] | None) -> np.ndarray:
        """f_e of every UAV, (n_uav, dim) (zeros-width for NFM/SAC)."""
        fm = self.algo.features
        if fm.dim == 0:
            return np.zeros((self.spec.n_agents, 0), np.float32)
        if entities is None:
            if fm.kind == "fixed":
                return fm(None, None, torch.arange(self.spec.n_agents)).numpy()  # type: ignore[arg-type]
            raise CosimError(f"the {fm.kind} feature model needs the env's entity sets (env.entities())")
        return fm.for_entities(entities).numpy()

    @torch.no_grad()
    def act(self, obs: np.ndarray, entities: dict[str, dict[str, np.ndarray]] | None = None,
            deterministic: bool = True, features: np.ndarray | None = None) -> np.ndarray:
        """Actions (n, 3 + m) for the n = len(obs) UAVs (ids 0..n-1). Pass ``features`` to reuse f_e."""
        o = np.asarray(obs, np.float32)
        if o.ndim != 2 or o.shape[1] < self.spec.obs_dim:
            raise CosimError(f"obs must be (n_uav, >= {self.spec.obs_dim}), got shape {o.shape}")
        n = len(o)
        f = self.features(entities) if features is None else np.asarray(features, np.float32)
        return self.algo.act(o[:, : self.spec.obs_dim], f[:n], np.arange(n), deterministic=deterministic)
