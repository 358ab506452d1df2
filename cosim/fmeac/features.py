"""Feature models: anything that maps the env's entity sets to per-UAV environment features f_e.

Paper, "GNN, PAN, and BPN Sub-networks". A :class:`FeatureModel` is an ``nn.Module`` with

- ``dim``: the width of f_e (0 for none),
- ``trainable``: whether the RL losses train it (GNN, eq. 9) or it is frozen (PAN after Algorithm 2,
  a fixed matrix, none),
- ``forward(ent, snap, uav) -> (B, dim)``: ``ent`` an :class:`EntityBatch` of S snapshots, ``snap``
  and ``uav`` (B,) long tensors: the features of UAV ``uav[b]`` in snapshot ``snap[b]``.

Implemented: :class:`NoFeatures` (NFM), :class:`FixedFeatures` (a user-supplied (n_uav, dim) matrix),
:class:`PANFeatures` (a point-array network over GD/PD points, pre-trained then frozen; eq. 11/12)
and :class:`GNNFeatures` (dense GCN over UAVs, BSs, GDs and PDs with mean pooling; eq. 8-10).
Entity sets of any size work at inference; padding to fixed caps happens only in the replay buffer.
"""

from __future__ import annotations

import hashlib
import io
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812 - the torch convention
from torch import Tensor, nn

from cosim.errors import CosimError

N_SERVICE = 4  # cosim.radio.qos.DEFAULT_SERVICES (telemetry, offload, video, ar)


@dataclass
class EntityBatch:
    """S padded entity snapshots as tensors (positions in local metres)."""

    uav_xyz: Tensor  # (S, U, 3)
    uav_alive: Tensor  # (S, U) bool
    bs_xyz: Tensor  # (S, NB, 3)
    bs_mask: Tensor  # (S, NB) bool
    dev_xyz: Tensor  # (S, ND, 3): GDs then PDs
    dev_mask: Tensor  # (S, ND) bool
    dev_service: Tensor  # (S, ND) long, service type index (0 where masked)
    dev_is_pd: Tensor  # (S, ND) bool
    area: Tensor  # (S, 6): x_min, y_min, x_max, y_max, alt_min, alt_max

    @property
    def n(self) -> int:
        return self.uav_xyz.shape[0]

    def frame(self) -> tuple[Tensor, Tensor]:
        """Per-snapshot normalisation: centre (S, 1, 3) and half-size (S, 1, 3) of the task box."""
        a = self.area
        centre = torch.stack([(a[:, 0] + a[:, 2]) / 2, (a[:, 1] + a[:, 3]) / 2, torch.zeros_like(a[:, 0])], -1)
        half_xy = torch.maximum(a[:, 2] - a[:, 0], a[:, 3] - a[:, 1]) / 2
        half = torch.stack([half_xy, half_xy, a[:, 5].clamp_min(1.0)], -1)
        return centre[:, None, :], half[:, None, :]


def entity_batch(entities: list[dict[str, dict[str, np.ndarray]]]) -> EntityBatch:
    """Stack env :meth:`~cosim.envs.urban.UrbanEnv.entities` dicts into an :class:`EntityBatch` (padding)."""
    S = len(entities)
    U = max(len(e["uav"]["xyz"]) for e in entities)
    NB = max(len(e["bs"]["xyz"]) for e in entities)
    NG = [len(e["gd"]["xyz"]) for e in entities]
    NP = [len(e["pd"]["xyz"]) for e in entities]
    ND = max(g + p for g, p in zip(NG, NP, strict=True))
    out = {
        "uav_xyz": np.zeros((S, U, 3), np.float32), "uav_alive": np.zeros((S, U), bool),
        "bs_xyz": np.zeros((S, NB, 3), np.float32), "bs_mask": np.zeros((S, NB), bool),
        "dev_xyz": np.zeros((S, ND, 3), np.float32), "dev_mask": np.zeros((S, ND), bool),
        "dev_service": np.zeros((S, ND), np.int64), "dev_is_pd": np.zeros((S, ND), bool),
        "area": np.zeros((S, 6), np.float32),
    }
    for s, e in enumerate(entities):
        u = len(e["uav"]["xyz"])
        out["uav_xyz"][s, :u] = e["uav"]["xyz"]
        out["uav_alive"][s, :u] = e["uav"]["alive"]
        b = len(e["bs"]["xyz"])
        out["bs_xyz"][s, :b] = e["bs"]["xyz"]
        out["bs_mask"][s, :b] = True
        g, p = NG[s], NP[s]
        out["dev_xyz"][s, :g] = e["gd"]["xyz"]
        out["dev_xyz"][s, g:g + p] = e["pd"]["xyz"]
        out["dev_mask"][s, :g] = True
        out["dev_mask"][s, g:g + p] = e["pd"]["mask"]
        out["dev_service"][s, :g] = e["gd"]["service"]
        out["dev_service"][s, g:g + p] = e["pd"]["service"]
        out["dev_is_pd"][s, g:g + p] = True
        out["area"][s, :4] = e["area"]["bounds"]
        out["area"][s, 4:] = e["area"]["altitude"]
    out["dev_service"] = np.where(out["dev_mask"], np.clip(out["dev_service"], 0, N_SERVICE - 1), 0)
    return EntityBatch(**{k: torch.from_numpy(v) for k, v in out.items()})


class FeatureModel(nn.Module):
    """Base of the feature models (see the module doc)."""

    kind: str = "base"
    dim: int = 0
    trainable: bool = False

    def forward(self, ent: EntityBatch, snap: Tensor, uav: Tensor) -> Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def for_entities(self, entities: dict[str, dict[str, np.ndarray]]) -> Tensor:
        """Features of every UAV of one env snapshot, (n_uav, dim) (the acting path)."""
        ent = entity_batch([entities])
        U = ent.uav_xyz.shape[1]
        return self(ent, torch.zeros(U, dtype=torch.long), torch.arange(U))


class NoFeatures(FeatureModel):
    """NFM: no environment features (f_e is empty)."""

    kind = "none"

    def forward(self, ent: EntityBatch, snap: Tensor, uav: Tensor) -> Tensor:
        return torch.zeros(len(uav), 0)


class FixedFeatures(FeatureModel):
    """A user-supplied feature matrix (n_uav, dim): f_e of UAV i is row i, whatever the entities."""

    kind = "fixed"

    def __init__(self, matrix: np.ndarray | list[list[float]]):
        super().__init__()
        m = torch.as_tensor(np.asarray(matrix, np.float32))
        if m.ndim != 2:
            raise CosimError(f"a fixed feature matrix must be 2-D (n_uav, dim), got shape {tuple(m.shape)}")
        self.register_buffer("matrix", m)
        self.dim = m.shape[1]

    def forward(self, ent: EntityBatch, snap: Tensor, uav: Tensor) -> Tensor:
        if int(uav.max()) >= len(self.matrix):
            raise CosimError(f"the fixed feature matrix has {len(self.matrix)} rows; UAV {int(uav.max())} needs one")
        return self.matrix[uav]


# ---- PAN: point-array network (Algorithm 2, eq. 11/12) -------------------------------------------------

PAN_POS_DIM = 3
PAN_IND_DIM = N_SERVICE + 2  # indicator x~: service type one-hot, is-PD, local device density
PAN_DENSITY_M = 100.0  # density: other devices within this distance, / 10


def pan_points(ent: EntityBatch, snap: Tensor, uav: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """The point array P_A(s~, x~) of each (snapshot, UAV): GD/PD positions relative to the UAV, normalised
    by the task box (s~, (B, ND, 3)), the indicator (x~: service one-hot, is-PD and the local density of
    devices, (B, ND, 6)) and the mask. The density makes eq. 11 need the layout, not just the point."""
    centre, half = ent.frame()
    xyz = ent.dev_xyz[snap]
    mask = ent.dev_mask[snap]
    rel = (xyz - ent.uav_xyz[snap, uav][:, None, :]) / half[snap]
    uniq, inv = torch.unique(snap, return_inverse=True)  # per snapshot (it does not depend on the UAV)
    density = device_density(ent.dev_xyz[uniq], ent.dev_mask[uniq])[inv]
    ind = torch.cat([F.one_hot(ent.dev_service[snap], N_SERVICE).float(), ent.dev_is_pd[snap, :, None].float(),
                     density[..., None]], -1)
    rel = rel * mask[..., None]
    ind = ind * mask[..., None]
    return rel, ind, mask


def device_density(xyz: Tensor, mask: Tensor) -> Tensor:
    """Other valid devices within ``PAN_DENSITY_M`` of each device, / 10; (S, ND). O(ND^2) per snapshot."""
    mf = mask.float()
    near = (torch.cdist(xyz, xyz) < PAN_DENSITY_M).float() * mf[:, None, :]
    return (near.sum(-1) - 1.0).clamp_min(0.0) * mf / 10.0


class PointArrayEncoder(nn.Module):
    """F_PAN: a PointNet/Deep-Sets encoder, shared per-point MLP then masked max and mean pooling, then a
    linear map to the latent (permutation invariant, padding invariant)."""

    def __init__(self, in_dim: int = PAN_POS_DIM + PAN_IND_DIM, hidden: int = 64, latent: int = 16):
        super().__init__()
        self.phi = nn.Sequential(nn.Linear(in_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())
        self.rho = nn.Linear(2 * hidden, latent)
        self.latent = latent

    def forward(self, pts: Tensor, mask: Tensor) -> Tensor:
        h = self.phi(pts)  # (B, N, h)
        m = mask[..., None]
        h_max = h.masked_fill(~m, -torch.inf).amax(1)
        h_max = torch.where(mask.any(1, keepdim=True), h_max, torch.zeros_like(h_max))
        h_mean = (h * m).sum(1) / m.sum(1).clamp_min(1)
        return self.rho(torch.cat([h_max, h_mean], -1))


class PointArrayDecoder(nn.Module):
    """F_SN: the sequential network of Algorithm 2, predicting each point's indicator x~' from the latent
    and the point's position s~ (used only in pre-training, then removed)."""

    def __init__(self, latent: int = 16, hidden: int = 64, out_dim: int = PAN_IND_DIM):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(latent + PAN_POS_DIM, hidden), nn.ReLU(), nn.Linear(hidden, hidden),
                                 nn.ReLU(), nn.Linear(hidden, out_dim))

    def forward(self, z: Tensor, pos: Tensor) -> Tensor:
        zz = z[:, None, :].expand(-1, pos.shape[1], -1)
        return self.net(torch.cat([zz, pos], -1))


def pan_loss(enc: PointArrayEncoder, dec: PointArrayDecoder, ent: EntityBatch, snap: Tensor, uav: Tensor) -> Tensor:
    """Eq. 11: || {S, X} - {S, X'} ||^2 = the masked squared error of the predicted indicator."""
    pos, ind, mask = pan_points(ent, snap, uav)
    z = enc(torch.cat([pos, ind], -1), mask)
    pred = dec(z, pos)
    err = ((pred - ind) ** 2).sum(-1) * mask
    return err.sum() / mask.sum().clamp_min(1)


class PANFeatures(FeatureModel):
    """PAN-EAC's f_e = beta_P * F_PAN(P_A) (eq. 12), frozen (``requires_grad_(False)``, ``eval()``)."""

    kind = "pan"

    def __init__(self, encoder: PointArrayEncoder, beta: float = 1.0, weights_hash: str = ""):
        super().__init__()
        self.encoder = encoder
        self.beta = float(beta)
        self.dim = encoder.latent
        self.weights_hash = weights_hash
        self.encoder.requires_grad_(False)
        self.eval()

    def train(self, mode: bool = True) -> PANFeatures:  # always frozen
        return super().train(False)

    def forward(self, ent: EntityBatch, snap: Tensor, uav: Tensor) -> Tensor:
        pos, ind, mask = pan_points(ent, snap, uav)
        return self.beta * self.encoder(torch.cat([pos, ind], -1), mask)


def save_pan(path: str | Path, enc: PointArrayEncoder, beta: float, meta: dict[str, Any]) -> str:
    """Write PAN weights atomically; returns their sha256 (stored in EAC checkpoints)."""
    from cosim.fmeac.checkpoint import atomic_torch_save

    payload = {"format": "cosim-pan-1", "latent": enc.latent, "hidden": enc.phi[0].out_features, "beta": beta,
               "state_dict": enc.state_dict(), "meta": meta}
    atomic_torch_save(payload, path)
    return file_sha256(path)


def file_sha256(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def load_pan(path: str | Path, beta: float | None = None) -> PANFeatures:
    """Load ``cosim train-features pan`` weights as a frozen :class:`PANFeatures`."""
    p = Path(path)
    if not p.is_file():
        raise CosimError(f"PAN weights not found: {p} (make them with `cosim train-features pan`)")
    raw = p.read_bytes()
    try:
        payload = torch.load(io.BytesIO(raw), map_location="cpu", weights_only=False)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure is a bad file
        raise CosimError(f"cannot read PAN weights: {exc}", file=p) from None
    if not isinstance(payload, dict) or payload.get("format") != "cosim-pan-1":
        raise CosimError("not a cosim PAN weights file", file=p)
    enc = PointArrayEncoder(hidden=payload["hidden"], latent=payload["latent"])
    enc.load_state_dict(payload["state_dict"])
    return PANFeatures(enc, payload["beta"] if beta is None else beta, hashlib.sha256(raw).hexdigest())


# ---- GNN: dense GCN (eq. 8-10) -------------------------------------------------------------------------

GNN_NODE_DIM = 3 + 4 + N_SERVICE + 1  # position, node type (uav, bs, gd, pd), service one-hot, alive


def normalized_adjacency(xyz: Tensor, mask: Tensor, radius: float) -> Tensor:
    """D^-1/2 (A + I) D^-1/2 with A_ij = [|x_i - x_j| < radius] between valid nodes (eq. 8); (S, N, N).

    Built from positions inside the model, so the buffer never stores adjacency. Masked nodes get an
    all-zero row and column (no self-loop), so they neither send nor receive messages.
    """
    d2 = torch.cdist(xyz, xyz).square()
    valid = mask[:, :, None] & mask[:, None, :]
    A = ((d2 < radius * radius) & valid).float()  # the diagonal is included: A + I on valid nodes
    deg = A.sum(-1)
    dinv = torch.where(deg > 0, deg.clamp_min(1e-12).rsqrt(), torch.zeros_like(deg))
    return dinv[:, :, None] * A * dinv[:, None, :]


class GNNFeatures(FeatureModel):
    """GNN-EAC's f_e = beta_G * F_GNN(G): GCN layers H' = ReLU(A_hat H W) over the graph of UAVs, BSs, GDs and
    PDs, masked mean pooling, and a linear readout of [pooled graph, the UAV's own node] (eq. 8-10).

    Trained end to end by the critic and actor losses (eq. 9); the algorithm keeps a Polyak target copy
    for the target critics.
    """

    kind = "gnn"
    trainable = True

    def __init__(self, dim: int = 16, hidden: int = 32, layers: int = 2, radius_m: float = 200.0, beta: float = 1.0):
        super().__init__()
        self.dim = dim
        self.radius_m = float(radius_m)
        self.beta = float(beta)
        dims = [GNN_NODE_DIM] + [hidden] * layers
        self.convs = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:], strict=True))
        self.readout = nn.Linear(2 * hidden, dim)

    def graph(self, ent: EntityBatch) -> tuple[Tensor, Tensor, Tensor]:
        """Node features H (S, N, d), positions (S, N, 3) in metres and the node mask (S, N); UAVs come first."""
        S, U = ent.uav_xyz.shape[:2]
        NB, ND = ent.bs_xyz.shape[1], ent.dev_xyz.shape[1]
        xyz = torch.cat([ent.uav_xyz, ent.bs_xyz, ent.dev_xyz], 1)
        mask = torch.cat([torch.ones(S, U, dtype=torch.bool), ent.bs_mask, ent.dev_mask], 1)
        centre, half = ent.frame()
        pos = (xyz - centre) / half
        ntype = torch.cat([torch.zeros(S, U, dtype=torch.long), torch.ones(S, NB, dtype=torch.long),
                           2 + ent.dev_is_pd.long()], 1)
        serv = torch.cat([torch.zeros(S, U + NB, N_SERVICE), F.one_hot(ent.dev_service, N_SERVICE).float()], 1)
        alive = torch.cat([ent.uav_alive.float(), torch.ones(S, NB + ND)], 1)
        H = torch.cat([pos, F.one_hot(ntype, 4).float(), serv, alive[..., None]], -1) * mask[..., None]
        return H, xyz, mask

    def node_embeddings(self, ent: EntityBatch) -> tuple[Tensor, Tensor]:
        """GCN layers with A_hat = D^-1/2 (A + I) D^-1/2, fused: A_hat H = d * (A @ (d * H)) with d = deg^-1/2.

        Masked nodes are moved far apart (> radius from everything), so the one ``cdist < radius`` pass
        gives A + I over the valid nodes and only self-loops for the padding (equal to
        :func:`normalized_adjacency` on the valid block; padding is left out of the pooling).
        """
        H, xyz, mask = self.graph(ent)
        far = 10.0 * self.radius_m + 1e4
        park = torch.zeros_like(xyz)
        park[..., 0] = far + 2.0 * self.radius_m * torch.arange(xyz.shape[1], dtype=xyz.dtype)
        xm = torch.where(mask[..., None], xyz, park)
        A = (torch.cdist(xm, xm) < self.radius_m).to(H.dtype)
        dinv = A.sum(-1, keepdim=True).clamp_min(1.0).rsqrt()
        for conv in self.convs:
            H = F.relu(conv(dinv * (A @ (dinv * H))))  # A_hat H W + b
        return H, mask

    def forward(self, ent: EntityBatch, snap: Tensor, uav: Tensor) -> Tensor:
        H, mask = self.node_embeddings(ent)
        m = mask[..., None].float()
        pooled = (H * m).sum(1) / m.sum(1).clamp_min(1.0)  # mean pooling over the valid nodes
        own = H[snap, uav]
        return self.beta * self.readout(torch.cat([pooled[snap], own], -1))


# ---- configuration -------------------------------------------------------------------------------------


@dataclass
class FeatureConfig:
    """Which feature model and its parameters (stored in checkpoints)."""

    kind: str = "none"  # none | pan | gnn | fixed
    pan_weights: str = ""  # pan: the `cosim train-features pan` file
    beta: float | None = None  # beta_P / beta_G; None: the PAN file's (1 / RMS of its latent) or 1.0 for the GNN
    dim: int = 16  # gnn: width of f_e (PAN: the latent of its weights)
    hidden: int = 32  # gnn
    layers: int = 2  # gnn
    radius_m: float = 200.0  # gnn: edge when closer than this
    matrix: list[list[float]] = field(default_factory=list)  # fixed

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FeatureConfig:
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in known})


def make_feature_model(cfg: FeatureConfig) -> FeatureModel:
    """Build the feature model a :class:`FeatureConfig` names."""
    if cfg.kind == "none":
        return NoFeatures()
    if cfg.kind == "fixed":
        return FixedFeatures(cfg.matrix)
    if cfg.kind == "pan":
        return load_pan(cfg.pan_weights, cfg.beta)
    if cfg.kind == "gnn":
        return GNNFeatures(cfg.dim, cfg.hidden, cfg.layers, cfg.radius_m, 1.0 if cfg.beta is None else cfg.beta)
    raise CosimError(f"unknown feature model {cfg.kind!r} (expected none, pan, gnn or fixed)")


def describe(fm: FeatureModel) -> dict[str, Any]:
    """What :func:`rebuild` needs to make an empty model of the same shape (weights come from a state dict)."""
    if isinstance(fm, PANFeatures):
        return {"kind": "pan", "latent": fm.encoder.latent, "hidden": fm.encoder.phi[0].out_features,
                "beta": fm.beta, "weights_hash": fm.weights_hash}
    if isinstance(fm, GNNFeatures):
        return {"kind": "gnn", "dim": fm.dim, "hidden": fm.convs[0].out_features, "layers": len(fm.convs),
                "radius_m": fm.radius_m, "beta": fm.beta}
    if isinstance(fm, FixedFeatures):
        return {"kind": "fixed", "shape": list(fm.matrix.shape)}
    return {"kind": "none"}


def rebuild(info: dict[str, Any]) -> FeatureModel:
    """An untrained feature model of the shape :func:`describe` recorded (checkpoints embed the weights)."""
    kind = info.get("kind", "none")
    if kind == "pan":
        return PANFeatures(PointArrayEncoder(hidden=info["hidden"], latent=info["latent"]), info["beta"],
                           info.get("weights_hash", ""))
    if kind == "gnn":
        return GNNFeatures(info["dim"], info["hidden"], info["layers"], info["radius_m"], info["beta"])
    if kind == "fixed":
        return FixedFeatures(np.zeros(info["shape"], np.float32))
    return NoFeatures()
