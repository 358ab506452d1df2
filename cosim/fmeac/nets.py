"""Networks of the enhanced actor-critic: MLPs, the batched critic ensemble, the actors.

Paper, "Enhanced Actor-Critic Framework": the actor has a linear layer giving the Gaussian
parameters (mu, sigma^2) of the independent action variables (the velocity) and a softmax layer
giving the unit vector delta_r of the correlated ones (the power split); the critics take
[o, a, f_e]. The four critics Q_P1, Q_P2, Q_S1, Q_S2 are one :class:`CriticEnsemble` whose weights
are stacked ``(E, in, out)`` and applied with one batched matmul per layer.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F  # noqa: N812 - the torch convention
from torch import Tensor, nn

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0  # SB3's clamp


def mlp(in_dim: int, hidden: tuple[int, ...], out_dim: int, act: type[nn.Module] = nn.ReLU) -> nn.Sequential:
    """Linear-act-...-Linear."""
    layers: list[nn.Module] = []
    d = in_dim
    for h in hidden:
        layers += [nn.Linear(d, h), act()]
        d = h
    layers.append(nn.Linear(d, out_dim))
    return nn.Sequential(*layers)


def masked_softmax(logits: Tensor, mask: Tensor | None, total: float = 1.0) -> Tensor:
    """Row-wise ``total * softmax`` over the entries where ``mask`` is true; all-masked rows give zeros.

    This is the env's power split (sum = epsilon over the connected slots) when ``logits`` are the
    scaled power logits and ``mask`` the connected-slot mask of the observation.
    """
    if mask is None:
        return total * torch.softmax(logits, dim=-1)
    m = mask > 0.5
    z = logits.masked_fill(~m, -torch.inf)
    mx = z.amax(dim=-1, keepdim=True).clamp_min(-1e30)  # all-masked rows: -inf -> finite
    e = torch.exp(z - mx) * m
    s = e.sum(dim=-1, keepdim=True)
    return total * e / s.clamp_min(1e-30)


class EnsembleLinear(nn.Module):
    """E independent linear layers as one ``(E, in, out)`` weight; input ``(E, B, in)`` -> ``(E, B, out)``."""

    def __init__(self, n: int, in_dim: int, out_dim: int):
        super().__init__()
        self.n, self.in_dim, self.out_dim = n, in_dim, out_dim
        self.weight = nn.Parameter(torch.empty(n, in_dim, out_dim))
        self.bias = nn.Parameter(torch.empty(n, 1, out_dim))
        bound = 1.0 / math.sqrt(in_dim)  # nn.Linear's default init, per member
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: Tensor, detach: bool = False) -> Tensor:
        w, b = (self.weight.detach(), self.bias.detach()) if detach else (self.weight, self.bias)
        return torch.baddbmm(b, x, w)


class CriticEnsemble(nn.Module):
    """``n`` Q-networks over the same input ``[o, a, f_e, id]``, as one batched module.

    The first layer is shared input -> all members at once (one ``(in, E*h)`` matmul, which equals E
    separate first layers); the others are :class:`EnsembleLinear`. ``forward(x)`` returns ``(E, B)``.
    ``detach=True`` evaluates with detached weights (the actor loss must not move the critics).
    """

    def __init__(self, n: int, in_dim: int, hidden: tuple[int, ...] = (256, 256)):
        super().__init__()
        if not hidden:
            raise ValueError("the critic needs at least one hidden layer")
        self.n = n
        self.hidden = hidden
        self.first = EnsembleLinear(n, in_dim, hidden[0])
        self.layers = nn.ModuleList(EnsembleLinear(n, a, b) for a, b in zip(hidden[:-1], hidden[1:], strict=True))
        self.out = EnsembleLinear(n, hidden[-1], 1)

    def forward(self, x: Tensor, detach: bool = False, members: Tensor | None = None) -> Tensor:
        """Q of all members (E, B), or of ``members`` only (len(members), B)."""
        B = x.shape[0]

        def wb(layer: EnsembleLinear) -> tuple[Tensor, Tensor]:
            w, b = layer.weight, layer.bias
            if members is not None:
                w, b = w[members], b[members]
            return (w.detach(), b.detach()) if detach else (w, b)

        w, b = wb(self.first)
        n = w.shape[0]
        # one (B, in) @ (in, E*h) matmul for the first layer of all members
        h = F.relu((x @ w.permute(1, 0, 2).reshape(self.first.in_dim, -1)).view(B, n, -1).transpose(0, 1) + b)
        for layer in self.layers:
            w, b = wb(layer)
            h = F.relu(torch.baddbmm(b, h, w))
        w, b = wb(self.out)
        return torch.baddbmm(b, h, w).squeeze(-1)

    def member(self, i: int) -> nn.Sequential:
        """Member ``i`` as a plain ``nn.Sequential`` (a copy; for tests and export)."""
        dims = [self.first.in_dim, *self.hidden, 1]
        seq = mlp(dims[0], tuple(dims[1:-1]), 1)
        lins = [m for m in seq if isinstance(m, nn.Linear)]
        src = [self.first, *self.layers, self.out]
        with torch.no_grad():
            for lin, s in zip(lins, src, strict=True):
                lin.weight.copy_(s.weight[i].T)
                lin.bias.copy_(s.bias[i, 0])
        return seq


class Actor(nn.Module):
    """The enhanced actor (EAC) or the original one (OAC), stochastic or deterministic.

    - ``n_gauss`` action variables come from the linear head: tanh-squashed Gaussian (``stochastic``,
      maximum entropy, SAC) or ``tanh(mu)`` (deterministic, TD3/DDPG);
    - ``n_split`` power logits come from the softmax head (EAC): ``l = tanh(W h)`` is the env action
      and ``delta_r = masked_softmax(logit_scale * l, mask)`` (sum 1 over the connected slots) is what
      the critics see, exactly the split the env applies (up to epsilon).
    OAC has ``n_split = 0`` and all ``3 + m`` action variables in the Gaussian head.
    """

    def __init__(self, in_dim: int, n_gauss: int, n_split: int = 0, hidden: tuple[int, ...] = (256, 256),
                 stochastic: bool = True, logit_scale: float = 3.0, action_scale: Tensor | None = None,
                 action_bias: Tensor | None = None):
        super().__init__()
        self.n_gauss, self.n_split, self.stochastic, self.logit_scale = n_gauss, n_split, stochastic, logit_scale
        layers: list[nn.Module] = []
        d = in_dim
        for h in hidden:
            layers += [nn.Linear(d, h), nn.ReLU()]
            d = h
        self.trunk = nn.Sequential(*layers)
        self.mu = nn.Linear(d, n_gauss)
        self.log_std = nn.Linear(d, n_gauss) if stochastic else None
        self.split = nn.Linear(d, n_split) if n_split else None
        scale = torch.ones(n_gauss) if action_scale is None else torch.as_tensor(action_scale, dtype=torch.float32)
        bias = torch.zeros(n_gauss) if action_bias is None else torch.as_tensor(action_bias, dtype=torch.float32)
        self.register_buffer("action_scale", scale.reshape(n_gauss))
        self.register_buffer("action_bias", bias.reshape(n_gauss))

    def forward(self, x: Tensor, mask: Tensor | None = None, deterministic: bool = False,
                generator: torch.Generator | None = None) -> tuple[Tensor, Tensor, Tensor | None]:
        """-> (env action (B, n_gauss + n_split), critic action (same width), log pi (B,) or None).

        The critic action differs from the env action only in the split part (delta_r instead of the
        logits). ``log pi`` covers the Gaussian variables only (the split is a deterministic function).
        """
        h = self.trunk(x)
        mu = self.mu(h)
        logp = None
        if self.stochastic:
            log_std = self.log_std(h).clamp(LOG_STD_MIN, LOG_STD_MAX)
            std = log_std.exp()
            if deterministic:
                u = mu
            else:
                eps = torch.randn(mu.shape, generator=generator, dtype=mu.dtype, device=mu.device)
                u = mu + std * eps
            y = torch.tanh(u)
            # log N(u; mu, std) - sum log(scale * (1 - tanh(u)^2)); numerically stable tanh correction
            logp = (-0.5 * ((u - mu) / std) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
            logp = logp - (torch.log(self.action_scale) + 2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))).sum(-1)
        else:
            y = torch.tanh(mu)
        a = y * self.action_scale + self.action_bias
        if self.split is None:
            return a, a, logp
        logits = torch.tanh(self.split(h))
        delta = masked_softmax(self.logit_scale * logits, mask)
        return torch.cat([a, logits], -1), torch.cat([a, delta], -1), logp


def polyak_update(online: list[Tensor], target: list[Tensor], xi: float) -> None:
    """phi' <- xi phi + (1 - xi) phi' in place (paper eq. 7/8; SB3's ``polyak_update``)."""
    if len(online) != len(target):
        raise ValueError("online and target parameter lists differ in length")
    with torch.no_grad():
        torch._foreach_lerp_(target, online, xi)
