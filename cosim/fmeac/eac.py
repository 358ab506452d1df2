"""The algorithm core: EAC-SAC (paper steps 1-8), its ablations and baselines as configurations.

One :class:`EAC` class, configured by :class:`EACConfig`:

- ``actor="split"``: the enhanced actor, a Gaussian (or deterministic) head for the velocity and a
  softmax head for the power split; ``actor="joint"``: the original actor, one head for all variables;
- ``critic_rewards``: one critic *pair* per entry, each trained on its own reward mix ``(w_r, w_r_hat)``.
  EAC: ``((1, 0), (0, 1))`` = Q_P1, Q_P2 on r and Q_S1, Q_S2 on r_hat; OAC: ``((1, 1),)``; SAC: ``((1, 0),)``.
  All critics are one batched :class:`~cosim.fmeac.nets.CriticEnsemble`, each pair with clipped
  double-Q targets (eq. 1/2) from the target ensemble, Polyak-averaged with ``xi`` (eq. 7/8);
- ``policy="gaussian"`` (SAC family, max-entropy, automatic temperature) or ``"deterministic"``
  (TD3 with ``policy_delay=2`` and target smoothing; DDPG: ``critics_per_group=1``, delay 1, no smoothing);
- ``actor_q="first"``: the actor loss uses Q_P1 + Q_S1 exactly as eq. 6/7 print it; ``"min"``: the min of
  each pair (the SB3/CleanRL convention);
- ``actor_grad="joint"``: both heads follow the gradient of Q_P + Q_S (the paper's loss); ``"per-task"``
  (split actor with two critic groups only): the velocity head follows Q_P alone and the power-split head
  Q_S alone (each critic sees the other head's output detached), so the secondary task's per-step QoS
  cannot pull the velocity away from the primary task (docs/FMEAC.md, "per-task actor gradients").

Presets: :func:`preset` (``pan-eac``, ``gnn-eac``, ``nfm-eac``, ``pan-oac``, ``gnn-oac``, ``sac``, ``td3``, ``ddpg``,
``eac-td3``). Feature models plug in through :mod:`cosim.fmeac.features`; a trainable one (GNN) is updated by
the sum of the critic and actor losses (eq. 9) and has a Polyak target copy.
"""

from __future__ import annotations

import copy
import math
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812 - the torch convention
from torch import Tensor, nn

from cosim.errors import CosimError
from cosim.fmeac.buffer import Batch
from cosim.fmeac.features import FeatureConfig, FeatureModel
from cosim.fmeac.nets import Actor, CriticEnsemble, masked_softmax, polyak_update


@dataclass
class EACConfig:
    """Hyperparameters (SB3 SAC defaults where the paper gives none)."""

    algo: str = "pan-eac"
    actor: str = "split"  # split (EAC) | joint (OAC, SAC)
    policy: str = "gaussian"  # gaussian | deterministic
    critic_rewards: tuple[tuple[float, float], ...] = ((1.0, 0.0), (0.0, 1.0))
    critics_per_group: int = 2
    actor_q: str = "first"  # first (paper eq. 6) | min
    actor_grad: str = "joint"  # joint (paper eq. 6) | per-task (velocity <- Q_P, split <- Q_S)
    soft_target: bool = True  # SAC's -alpha log pi' in the (first group's) target; eq. 1 as printed has none
    gamma: float = 0.99
    xi: float = 0.005  # soft update parameter
    lr_actor: float = 3e-4
    lr_critic: float = 3e-4
    lr_alpha: float = 3e-4
    lr_features: float = 3e-4
    hidden: tuple[int, ...] = (256, 256)
    batch_size: int = 256
    buffer_size: int = 200_000
    learning_starts: int = 1000  # env steps of uniform random actions
    gradient_steps: int = 1  # per env step
    alpha_init: float = 1.0
    auto_alpha: bool = True
    target_entropy: float | None = None  # None: -(number of Gaussian action variables)
    policy_delay: int = 1  # deterministic: actor and target updates every policy_delay critic updates
    target_noise: float = 0.2
    noise_clip: float = 0.5
    explore_noise: float = 0.1
    reward_scale: float = 1.0  # multiplies r and r_hat before the targets
    features: FeatureConfig = field(default_factory=FeatureConfig)

    def __post_init__(self) -> None:
        if self.actor not in ("split", "joint"):
            raise CosimError(f"actor must be split or joint, got {self.actor!r}")
        if self.policy not in ("gaussian", "deterministic"):
            raise CosimError(f"policy must be gaussian or deterministic, got {self.policy!r}")
        if self.actor_q not in ("first", "min"):
            raise CosimError(f"actor_q must be first or min, got {self.actor_q!r}")
        if self.actor_grad not in ("joint", "per-task"):
            raise CosimError(f"actor_grad must be joint or per-task, got {self.actor_grad!r}")
        if self.actor_grad == "per-task" and (self.actor != "split" or len(self.critic_rewards) != 2):
            raise CosimError("actor_grad=per-task needs the split actor and two critic groups (EAC)")
        self.critic_rewards = tuple(tuple(float(x) for x in w) for w in self.critic_rewards)  # type: ignore[assignment]
        self.hidden = tuple(int(h) for h in self.hidden)
        if isinstance(self.features, dict):
            self.features = FeatureConfig.from_dict(self.features)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EACConfig:
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in known})


ALGOS = ("pan-eac", "gnn-eac", "nfm-eac", "pan-oac", "gnn-oac", "sac", "td3", "ddpg", "eac-td3")


def preset(algo: str, **overrides: Any) -> EACConfig:
    """The configuration of a named algorithm (the paper's main and ablation rows, and the baselines)."""
    eac = {"actor": "split", "critic_rewards": ((1.0, 0.0), (0.0, 1.0))}
    oac = {"actor": "joint", "critic_rewards": ((1.0, 1.0),)}
    sac = {"actor": "joint", "critic_rewards": ((1.0, 0.0),), "actor_q": "min"}  # standard SAC: min of the pair
    td3 = {"policy": "deterministic", "policy_delay": 2, "learning_starts": 1000, "actor_q": "first"}  # TD3: Q1
    table: dict[str, dict[str, Any]] = {
        "pan-eac": {**eac, "features": FeatureConfig("pan")},
        "gnn-eac": {**eac, "features": FeatureConfig("gnn")},
        "nfm-eac": {**eac, "features": FeatureConfig("none")},
        "pan-oac": {**oac, "features": FeatureConfig("pan")},
        "gnn-oac": {**oac, "features": FeatureConfig("gnn")},
        "sac": {**sac, "features": FeatureConfig("none")},
        "td3": {**sac, **td3, "features": FeatureConfig("none")},
        "ddpg": {**sac, **td3, "policy_delay": 1, "critics_per_group": 1, "target_noise": 0.0,
                 "features": FeatureConfig("none")},
        "eac-td3": {**eac, **td3, "features": FeatureConfig("pan")},
    }
    if algo not in table:
        raise CosimError(f"unknown algorithm {algo!r} (expected one of {', '.join(ALGOS)})")
    kw = {**table[algo], **overrides}
    if "features" in overrides and isinstance(overrides["features"], dict):
        kw["features"] = replace(table[algo]["features"], **overrides["features"])
    return EACConfig(algo=algo, **kw)


@dataclass(frozen=True)
class Spec:
    """What the networks need to know about the problem.

    ``obs_dim`` excludes the env's features slot (f_e is recomputed and appended); ``n_gauss`` action
    variables come first in the env action, then ``n_split`` power logits (EAC only; OAC puts all in
    the Gaussian head); ``mask_index``: obs indices of the connected-slot mask of the split;
    ``n_agents`` > 1 adds a one-hot UAV id to the inputs.
    """

    obs_dim: int
    n_gauss: int
    n_split: int = 0
    mask_index: tuple[int, ...] = ()
    logit_scale: float = 3.0
    n_agents: int = 1
    action_scale: tuple[float, ...] = ()
    action_bias: tuple[float, ...] = ()

    @property
    def act_dim(self) -> int:
        return self.n_gauss + self.n_split

    @classmethod
    def from_env(cls, env: Any) -> Spec:
        """The spec of a :class:`~cosim.envs.urban.UrbanEnv` (velocity 3 + m power logits)."""
        L = env.obs_layout
        dev = L["devices"]
        mask = tuple(dev.start + 5 * j + 4 for j in range(env.m))
        return cls(obs_dim=L["features"].start, n_gauss=3, n_split=env.m, mask_index=mask,
                   logit_scale=float(env.config.logit_scale), n_agents=env.n_uav)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class EAC(nn.Module):
    """The actor, the critic ensemble (+ target), the feature model (+ target when trainable), alpha."""

    def __init__(self, cfg: EACConfig, spec: Spec, features: FeatureModel):
        super().__init__()
        self.cfg, self.spec, self.features = cfg, spec, features
        split = cfg.actor == "split" and spec.n_split > 0
        self.n_gauss = spec.n_gauss if split else spec.act_dim
        self.n_split = spec.n_split if split else 0
        self.id_dim = spec.n_agents if spec.n_agents > 1 else 0
        fd = features.dim
        scale = torch.ones(self.n_gauss)
        bias = torch.zeros(self.n_gauss)
        if spec.action_scale:
            scale[: len(spec.action_scale)] = torch.tensor(spec.action_scale)
        if spec.action_bias:
            bias[: len(spec.action_bias)] = torch.tensor(spec.action_bias)
        self.actor = Actor(spec.obs_dim + fd + self.id_dim, self.n_gauss, self.n_split, cfg.hidden,
                           stochastic=cfg.policy == "gaussian", logit_scale=spec.logit_scale,
                           action_scale=scale, action_bias=bias)
        self.n_groups = len(cfg.critic_rewards)
        E = self.n_groups * cfg.critics_per_group
        self.first_members = torch.arange(self.n_groups) * cfg.critics_per_group
        self.critic = CriticEnsemble(E, spec.obs_dim + spec.act_dim + fd + self.id_dim, cfg.hidden)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor_target = (copy.deepcopy(self.actor).requires_grad_(False)
                             if cfg.policy == "deterministic" else None)
        self.features_target = (copy.deepcopy(features).requires_grad_(False) if features.trainable else None)
        self.register_buffer("reward_w", torch.tensor(cfg.critic_rewards, dtype=torch.float32))  # (G, 2)
        self.register_buffer("mask_index", torch.tensor(spec.mask_index, dtype=torch.long))
        self.log_alpha = nn.Parameter(torch.tensor(math.log(cfg.alpha_init)))
        self.target_entropy = float(-self.n_gauss if cfg.target_entropy is None else cfg.target_entropy)
        self.opt_actor = torch.optim.Adam(self.actor.parameters(), lr=cfg.lr_actor, foreach=True)
        self.opt_critic = torch.optim.Adam(self.critic.parameters(), lr=cfg.lr_critic, foreach=True)
        self.opt_alpha = torch.optim.Adam([self.log_alpha], lr=cfg.lr_alpha)
        self.opt_features = (torch.optim.Adam(features.parameters(), lr=cfg.lr_features, foreach=True)
                             if features.trainable else None)
        self.n_updates = 0
        self.generator = torch.Generator().manual_seed(0)

    # ---- pieces ---------------------------------------------------------------------------------

    def critic_names(self) -> list[str]:
        """Q_P1, Q_P2, Q_S1, Q_S2 for EAC; Q1, Q2 for one group."""
        n = self.cfg.critics_per_group
        if self.n_groups == 2:
            return [f"q{g}{i + 1}" for g in ("p", "s") for i in range(n)]
        return [f"q{g + 1}_{i + 1}" if self.n_groups > 1 else f"q{i + 1}"
                for g in range(self.n_groups) for i in range(n)]

    def split_mask(self, obs: Tensor) -> Tensor | None:
        return obs[:, self.mask_index] if self.n_split else None

    def _ids(self, uav: Tensor) -> Tensor:
        return F.one_hot(uav, self.id_dim).float() if self.id_dim else uav.new_zeros((len(uav), 0), dtype=torch.float)

    def critic_action(self, act: Tensor, obs: Tensor) -> Tensor:
        """The env action as the critics see it: the split logits become delta_r (masked softmax)."""
        if not self.n_split:
            return act
        g = self.n_gauss
        return torch.cat([act[:, :g], masked_softmax(self.spec.logit_scale * act[:, g:], self.split_mask(obs))], -1)

    def policy(self, obs: Tensor, feat: Tensor, uav: Tensor, deterministic: bool = False,
               target: bool = False) -> tuple[Tensor, Tensor, Tensor | None]:
        actor = self.actor_target if target and self.actor_target is not None else self.actor
        x = torch.cat([obs, feat, self._ids(uav)], -1)
        return actor(x, self.split_mask(obs), deterministic=deterministic, generator=self.generator)

    def q(self, obs: Tensor, a_critic: Tensor, feat: Tensor, uav: Tensor, target: bool = False,
          detach: bool = False, members: Tensor | None = None) -> Tensor:
        """All critics (E, B), or the ``members`` only."""
        net = self.critic_target if target else self.critic
        return net(torch.cat([obs, a_critic, feat, self._ids(uav)], -1), detach=detach, members=members)

    def batch_features(self, batch: Batch, target: bool) -> Tensor:
        n = len(batch.r)
        cached = batch.next_feat if target else batch.feat
        ent = batch.next_ent if target else batch.ent
        if cached is not None:  # frozen models: f_e stored while acting
            return cached
        if self.features.dim == 0 or ent is None:
            return torch.zeros(n, self.features.dim)
        fm = self.features_target if target and self.features_target is not None else self.features
        return fm(ent, torch.arange(n), batch.uav)

    @property
    def alpha(self) -> float:
        return float(self.log_alpha.detach().exp())

    def group_of_member(self) -> Tensor:
        return torch.arange(self.critic.n) // self.cfg.critics_per_group

    def pick(self, q: Tensor, how: str) -> Tensor:
        """Per group: the min of its members (clipped double Q) or its first member; (G, B)."""
        qg = q.view(self.n_groups, self.cfg.critics_per_group, -1)
        return qg.amin(1) if how == "min" else qg[:, 0]

    def targets(self, batch: Batch, next_feat: Tensor, alpha: Tensor | float = 0.0) -> Tensor:
        """y_g = R_g + gamma (1 - d) min_i Q'_gi(s', a') (eq. 1/2), soft (SAC) or with target smoothing (TD3)."""
        cfg = self.cfg
        rew = torch.stack([batch.r, batch.r_hat], -1) * cfg.reward_scale  # (B, 2)
        R = rew @ self.reward_w.T  # (B, G)
        with torch.no_grad():
            if cfg.policy == "gaussian":
                a_env, a_c, logp = self.policy(batch.next_obs, next_feat, batch.uav)
            else:
                a_env, a_c, _ = self.policy(batch.next_obs, next_feat, batch.uav, deterministic=True, target=True)
                logp = None
                if cfg.target_noise > 0:
                    g = self.n_gauss
                    noise = (torch.randn(a_env[:, :g].shape, generator=self.generator) * cfg.target_noise).clamp(
                        -cfg.noise_clip, cfg.noise_clip)
                    lo, hi = self._bounds()
                    a_g = torch.maximum(torch.minimum(a_env[:, :g] + noise * self.actor.action_scale, hi), lo)
                    a_env = torch.cat([a_g, a_env[:, g:]], -1)
                    a_c = self.critic_action(a_env, batch.next_obs)
            qn = self.pick(self.q(batch.next_obs, a_c, next_feat, batch.uav, target=True), "min")  # (G, B)
            if logp is not None and cfg.soft_target:
                qn = qn.clone()
                qn[0] = qn[0] - alpha * logp  # entropy once: in the first (primary) group only
            y = R.T + cfg.gamma * (1.0 - batch.term)[None, :] * qn
        return y  # (G, B)

    def _bounds(self) -> tuple[Tensor, Tensor]:
        s, b = self.actor.action_scale, self.actor.action_bias
        return b - s, b + s

    # ---- the update (paper steps 3-7) --------------------------------------------------------------

    def update(self, batch: Batch) -> dict[str, float]:
        """One gradient step on a sampled batch; returns the losses (per critic), alpha, mean Q."""
        cfg = self.cfg
        stats: dict[str, float] = {}
        trainable = self.features.trainable
        # f_e of s: computed once; with a trainable model, the critic and actor losses both send their
        # gradients into it through a leaf (eq. 9), and one backward pass then reaches the GNN
        f_raw = self.batch_features(batch, target=False)
        f = f_raw.detach().requires_grad_(True) if trainable else f_raw.detach()
        with torch.no_grad():
            nf = self.batch_features(batch, target=True)
        gaussian = cfg.policy == "gaussian"
        alpha = torch.zeros(())
        # alpha (SB3 order: the temperature step uses the current policy's sample)
        if gaussian:
            a_env, a_pi, logp = self.policy(batch.obs, f, batch.uav)
            alpha = self.log_alpha.exp().detach()
            if cfg.auto_alpha:
                alpha_loss = -(self.log_alpha * (logp.detach() + self.target_entropy)).mean()
                self.opt_alpha.zero_grad(set_to_none=True)
                alpha_loss.backward()
                self.opt_alpha.step()
                stats["loss/alpha"] = float(alpha_loss.detach())
        # critics (steps 4-5): all E members in one batched forward
        y = self.targets(batch, nf, alpha if gaussian else 0.0)  # (G, B)
        a_c = self.critic_action(batch.act, batch.obs)
        q = self.q(batch.obs, a_c, f, batch.uav)  # (E, B)
        yq = y[self.group_of_member()]  # (E, B)
        per = ((q - yq) ** 2).mean(1)  # J_Q per member
        critic_loss = per.sum()
        self.opt_critic.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.opt_critic.step()
        for name, v in zip(self.critic_names(), per.detach().tolist(), strict=True):
            stats[f"loss/{name}"] = v
        stats["q/mean"] = float(q.detach().mean())
        self.n_updates += 1
        do_actor = gaussian or self.n_updates % cfg.policy_delay == 0
        # actor (step 6): J_pi = E[Q_P1 + Q_S1 - alpha log pi] (or min of each pair), critics frozen
        if do_actor:
            if not gaussian:
                a_env, a_pi, logp = self.policy(batch.obs, f, batch.uav, deterministic=True)
            if cfg.actor_grad == "per-task" and self.n_split:
                q_pi = self._q_per_task(batch, a_pi, f)
            elif cfg.actor_q == "first":  # Q_P1 + Q_S1: only the first member of each group is evaluated
                q_pi = self.q(batch.obs, a_pi, f, batch.uav, detach=True, members=self.first_members).sum(0)
            else:
                q_pi = self.pick(self.q(batch.obs, a_pi, f, batch.uav, detach=True), "min").sum(0)  # (B,)
            actor_loss = (alpha * logp - q_pi).mean() if gaussian else (-q_pi).mean()
            self.opt_actor.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.opt_actor.step()
            stats["loss/actor"] = float(actor_loss.detach())
            if gaussian:
                stats["entropy"] = float(-logp.detach().mean())
        if trainable and f.grad is not None:  # eq. 9: J_FG = J_QP + J_QS + J_pi through f_e
            assert self.opt_features is not None
            self.opt_features.zero_grad(set_to_none=True)
            f_raw.backward(f.grad)
            self.opt_features.step()
        # soft target updates (step 7)
        if gaussian or do_actor:
            self.soft_update()
        stats["alpha"] = self.alpha
        return stats

    def _q_per_task(self, batch: Batch, a_pi: Tensor, f: Tensor) -> Tensor:
        """Q_P(s, [v, sg(delta)]) + Q_S(s, [sg(v), delta]) (B,): each head gets its own task's gradient."""
        g = self.n_gauss
        a_p = torch.cat([a_pi[:, :g], a_pi[:, g:].detach()], -1)
        a_s = torch.cat([a_pi[:, :g].detach(), a_pi[:, g:]], -1)
        k = self.cfg.critics_per_group
        out = []
        for grp, a in ((0, a_p), (1, a_s)):
            if self.cfg.actor_q == "first":
                members = self.first_members[grp: grp + 1]
                out.append(self.q(batch.obs, a, f, batch.uav, detach=True, members=members)[0])
            else:
                members = torch.arange(grp * k, (grp + 1) * k)
                out.append(self.q(batch.obs, a, f, batch.uav, detach=True, members=members).amin(0))
        return out[0] + out[1]

    def soft_update(self) -> None:
        xi = self.cfg.xi
        polyak_update(list(self.critic.parameters()), list(self.critic_target.parameters()), xi)
        if self.actor_target is not None:
            polyak_update(list(self.actor.parameters()), list(self.actor_target.parameters()), xi)
        if self.features_target is not None:
            polyak_update(list(self.features.parameters()), list(self.features_target.parameters()), xi)

    # ---- acting ---------------------------------------------------------------------------------

    @torch.no_grad()
    def act(self, obs: np.ndarray, feat: np.ndarray | Tensor, uav: np.ndarray, deterministic: bool = False,
            rng: np.random.Generator | None = None) -> np.ndarray:
        """Env actions (k, act_dim) for k UAVs; deterministic: tanh(mu) and the split logits."""
        o = torch.as_tensor(obs, dtype=torch.float32)
        fe = torch.as_tensor(feat, dtype=torch.float32)
        u = torch.as_tensor(uav, dtype=torch.long)
        stochastic = self.cfg.policy == "gaussian" and not deterministic
        a, _, _ = self.policy(o, fe, u, deterministic=not stochastic)
        out = a.numpy().astype(np.float32)
        if self.cfg.policy == "deterministic" and not deterministic:
            g = self.n_gauss
            r = rng if rng is not None else np.random.default_rng()
            s = self.actor.action_scale.numpy()
            noise = r.normal(0.0, self.cfg.explore_noise, size=(len(out), g)) * s
            lo, hi = (t.numpy() for t in self._bounds())
            out[:, :g] = np.clip(out[:, :g] + noise, lo, hi)
        return out

    # ---- state --------------------------------------------------------------------------------

    def training_state(self) -> dict[str, Any]:
        """Weights, optimizer states and counters (checkpoint contents)."""
        opts = {"actor": self.opt_actor, "critic": self.opt_critic, "alpha": self.opt_alpha}
        if self.opt_features is not None:
            opts["features"] = self.opt_features
        return {"model": self.state_dict(), "optim": {k: o.state_dict() for k, o in opts.items()},
                "n_updates": self.n_updates, "generator": self.generator.get_state()}

    def load_training_state(self, st: dict[str, Any]) -> None:
        self.load_state_dict(st["model"])
        opts = {"actor": self.opt_actor, "critic": self.opt_critic, "alpha": self.opt_alpha}
        if self.opt_features is not None:
            opts["features"] = self.opt_features
        for k, o in opts.items():
            o.load_state_dict(st["optim"][k])
        self.n_updates = int(st["n_updates"])
        self.generator.set_state(st["generator"])
