"""The algorithm core: clipped double-Q targets, the actor loss variants (through ``EAC.update``),
feature-model training rules, presets (EAC, OAC, SAC, TD3, DDPG) and determinism of the first losses."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from cosim.errors import CosimError
from cosim.fmeac.buffer import Batch, EntityCaps, ReplayBuffer
from cosim.fmeac.eac import ALGOS, EAC, Spec, preset
from cosim.fmeac.features import FixedFeatures, GNNFeatures, NoFeatures, PANFeatures, PointArrayEncoder

OBS, M, U = 12, 3, 2
SPEC = Spec(obs_dim=OBS, n_gauss=3, n_split=M, mask_index=(9, 10, 11), n_agents=U)


def _ent(rng):
    return {"uav": {"xyz": rng.uniform(0, 200, (U, 3)), "alive": np.ones(U, bool)},
            "bs": {"xyz": rng.uniform(0, 200, (3, 3))},
            "gd": {"xyz": rng.uniform(0, 200, (4, 3)), "service": rng.integers(0, 4, 4)},
            "pd": {"xyz": rng.uniform(0, 200, (5, 3)), "mask": rng.random(5) < 0.6, "service": rng.integers(0, 4, 5)},
            "area": {"bounds": np.array([0, 0, 200, 200.0]), "altitude": np.array([30, 120.0])}}


def _buffer(fm, n=300, seed=0) -> ReplayBuffer:
    rng = np.random.default_rng(seed)
    store = fm.trainable
    buf = ReplayBuffer(1000, OBS, 3 + M, 0 if store else fm.dim, EntityCaps(n_uav=U, max_bs=4, max_gd=4, max_pd=5)
                       if store else None, seed=seed)
    e = _ent(rng)
    sid = buf.add_snapshot("m", e) if store else 0
    for _ in range(n // U):
        o = rng.normal(size=(U, OBS)).astype(np.float32)
        o[:, 9:] = rng.random((U, M)) < 0.7
        e["uav"]["xyz"] = rng.uniform(0, 200, (U, 3))
        nid = buf.add_snapshot("m", e) if store else 0
        f = rng.normal(size=(U, fm.dim)).astype(np.float32) if not store and fm.dim else None
        buf.add(o, rng.uniform(-1, 1, (U, 3 + M)).astype(np.float32), rng.normal(size=U), rng.random(U),
                rng.normal(size=(U, OBS)).astype(np.float32), (rng.random(U) < 0.1).astype(np.float32),
                np.arange(U), f, f, sid, nid)
        sid = nid
    return buf


def _small(algo: str, **kw):
    return preset(algo, hidden=(32, 32), batch_size=32, **kw)


@pytest.mark.parametrize("algo", ["nfm-eac", "sac", "td3", "ddpg", "eac-td3"])
def test_presets_update_and_report_per_critic_losses(algo):
    torch.manual_seed(0)
    cfg = _small(algo)
    a = EAC(cfg, SPEC, PANFeatures(PointArrayEncoder(latent=4)) if algo == "eac-td3" else NoFeatures())
    buf = _buffer(a.features)
    stats = {}
    for _ in range(3):
        stats.update(a.update(buf.sample(32)))
    names = a.critic_names()
    expect = {"nfm-eac": ["qp1", "qp2", "qs1", "qs2"], "sac": ["q1", "q2"], "td3": ["q1", "q2"], "ddpg": ["q1"],
              "eac-td3": ["qp1", "qp2", "qs1", "qs2"]}[algo]
    assert names == expect
    assert all(np.isfinite(stats[f"loss/{n}"]) for n in names)
    assert "loss/actor" in stats
    if cfg.policy == "gaussian":
        assert stats["alpha"] != 1.0  # the temperature moved (automatic alpha)
    out = a.act(np.zeros((U, OBS), np.float32), np.zeros((U, a.features.dim)), np.arange(U),
                rng=np.random.default_rng(0))
    assert out.shape == (U, 3 + M) and np.all(np.abs(out) <= 1)


def test_oac_has_one_pair_on_r_plus_r_hat_and_a_joint_head():
    a = EAC(_small("pan-oac"), SPEC, PANFeatures(PointArrayEncoder(latent=4)))
    assert a.critic_names() == ["q1", "q2"] and a.n_split == 0 and a.n_gauss == 3 + M
    assert a.target_entropy == -(3 + M)
    torch.testing.assert_close(a.reward_w, torch.tensor([[1.0, 1.0]]))
    e = EAC(_small("pan-eac"), SPEC, PANFeatures(PointArrayEncoder(latent=4)))
    assert e.n_split == M and e.target_entropy == -3 and e.critic.n == 4


def test_clipped_double_q_targets_on_a_tiny_case():
    torch.manual_seed(0)
    a = EAC(_small("nfm-eac", gamma=0.5, soft_target=False), SPEC, NoFeatures())
    B = 2
    batch = Batch(torch.zeros(B, OBS), torch.zeros(B, 3 + M), torch.tensor([1.0, 2.0]), torch.tensor([10.0, 20.0]),
                  torch.zeros(B, OBS), torch.tensor([0.0, 1.0]), torch.zeros(B, dtype=torch.long), None, None, None,
                  None)
    with torch.no_grad():  # target critics that answer Q'_P1, Q'_P2, Q'_S1, Q'_S2 = 3, 5, 7, 6 everywhere
        a.critic_target.out.weight.zero_()
        a.critic_target.out.bias.copy_(torch.tensor([3.0, 5.0, 7.0, 6.0]).view(4, 1, 1))
    y = a.targets(batch, torch.zeros(B, 0))
    # y_P = r + gamma (1 - d) min(Q'_P1, Q'_P2); y_S likewise with r_hat
    torch.testing.assert_close(y, torch.tensor([[1 + 0.5 * 3.0, 2.0], [10 + 0.5 * 6.0, 20.0]]))
    # the soft (SAC) variant subtracts alpha log pi' from the first group's target only
    a.cfg.soft_target = True
    y_soft = a.targets(batch, torch.zeros(B, 0), alpha=0.1)
    assert torch.allclose(y_soft[1], y[1]) and not torch.allclose(y_soft[0, 0], y[0, 0])
    assert torch.allclose(y_soft[0, 1], y[0, 1])  # terminal: no bootstrap, no entropy


def _update_against_hand_loss(cfg, q_pi_of):
    """Run ``EAC.update`` once; return (reported actor loss, actor gradients after update(), the same two for
    J_pi = E[alpha log pi - q_pi] computed by hand on a copy taken before the update: the same policy sample,
    the critics as update() leaves them (they step before the actor), alpha before its own step)."""
    torch.manual_seed(0)
    a = EAC(cfg, SPEC, NoFeatures())
    batch = _buffer(a.features).sample(32)
    ref = copy.deepcopy(a)
    ref.generator.set_state(a.generator.get_state())
    stats = a.update(batch)
    ref.critic.load_state_dict(a.critic.state_dict())
    f = torch.zeros(32, 0)
    _, a_pi, logp = ref.policy(batch.obs, f, batch.uav)
    names = ref.critic_names()

    def q(action, name):
        return ref.q(batch.obs, action, f, batch.uav)[names.index(name)]

    loss = (ref.log_alpha.detach().exp() * logp - q_pi_of(q, a_pi, ref.n_gauss)).mean()
    loss.backward()
    got = [p.grad for p in a.actor.parameters()]
    want = [p.grad for p in ref.actor.parameters()]
    assert all(g is not None for g in got + want)
    return stats["loss/actor"], got, float(loss.detach()), want


def _paper(q, a_pi, g):  # eq. 6: Q_P1 + Q_S1
    return q(a_pi, "qp1") + q(a_pi, "qs1")


def _min_of_pairs(q, a_pi, g):
    return torch.minimum(q(a_pi, "qp1"), q(a_pi, "qp2")) + torch.minimum(q(a_pi, "qs1"), q(a_pi, "qs2"))


def _per_task(q, a_pi, g):  # velocity <- Q_P, split <- Q_S (the other head's output detached)
    a_p = torch.cat([a_pi[:, :g], a_pi[:, g:].detach()], -1)
    a_s = torch.cat([a_pi[:, :g].detach(), a_pi[:, g:]], -1)
    return q(a_p, "qp1") + q(a_s, "qs1")


@pytest.mark.parametrize(("overrides", "rule", "other"), [
    ({}, _paper, _min_of_pairs),
    ({"actor_q": "min"}, _min_of_pairs, _paper),
    ({"actor_grad": "per-task"}, _per_task, _paper),
])
def test_update_steps_the_actor_on_the_papers_loss(overrides, rule, other):
    """update() reports and back-propagates J_pi = E[alpha log pi - (Q_P1 + Q_S1)] (eq. 6; or the min of each
    pair, or the per-task routing), with the critics it has just stepped and the alpha before its step; the
    gradient it leaves on the actor is that of the hand-computed loss, and not that of another rule."""
    cfg = _small("nfm-eac", alpha_init=0.3, **overrides)
    loss, got, want_loss, want = _update_against_hand_loss(cfg, rule)
    assert loss == pytest.approx(want_loss, rel=1e-6, abs=1e-7)
    for g, w in zip(got, want, strict=True):
        torch.testing.assert_close(g, w, rtol=1e-5, atol=1e-7)
    _, _, _, other_grads = _update_against_hand_loss(cfg, other)
    assert any(not torch.allclose(g, w, rtol=1e-5, atol=1e-7) for g, w in zip(got, other_grads, strict=True))


def test_actor_loss_options_are_checked():
    with pytest.raises(CosimError):
        preset("nfm-eac", actor_q="mean")
    with pytest.raises(CosimError):
        preset("nope")
    with pytest.raises(CosimError):
        preset("sac", actor_grad="per-task")  # one critic group: nothing to route
    with pytest.raises(CosimError):
        preset("nfm-eac", actor_grad="both")
    assert set(ALGOS) >= {"pan-eac", "gnn-eac", "nfm-eac", "pan-oac", "gnn-oac", "sac"}


def test_gnn_trains_with_the_rl_losses_and_pan_stays_frozen():
    torch.manual_seed(0)
    gnn = GNNFeatures(dim=4, hidden=8)
    a = EAC(_small("gnn-eac"), SPEC, gnn)
    buf = _buffer(gnn)
    w0 = [p.detach().clone() for p in gnn.parameters()]
    t0 = [p.detach().clone() for p in a.features_target.parameters()]
    a.update(buf.sample(32))
    assert any(not torch.equal(p, q) for p, q in zip(gnn.parameters(), w0, strict=True))
    moved = [p for p, q in zip(a.features_target.parameters(), t0, strict=True) if not torch.equal(p, q)]
    assert moved  # the target GNN follows by Polyak averaging
    pan = PANFeatures(PointArrayEncoder(latent=4))
    b = EAC(_small("pan-eac"), SPEC, pan)
    pbuf = _buffer(pan)
    p0 = [p.detach().clone() for p in pan.parameters()]
    for _ in range(3):
        b.update(pbuf.sample(32))
    assert all(torch.equal(p, q) for p, q in zip(pan.parameters(), p0, strict=True))
    assert b.features_target is None


def test_fixed_feature_matrix_is_a_valid_feature_model():
    fm = FixedFeatures(np.eye(U, 3))
    a = EAC(_small("nfm-eac", features={"kind": "fixed"}), SPEC, fm)
    buf = _buffer(fm)
    st = a.update(buf.sample(32))
    assert np.isfinite(st["loss/qp1"])
    assert a.actor.trunk[0].in_features == OBS + 3 + U


def _first_losses(seed: int) -> list[float]:
    torch.manual_seed(seed)
    a = EAC(_small("gnn-eac"), SPEC, GNNFeatures(dim=4, hidden=8))
    a.generator.manual_seed(seed)
    buf = _buffer(a.features, seed=seed)
    out = []
    for _ in range(3):
        st = a.update(buf.sample(32))
        out += [st["loss/qp1"], st["loss/qs2"], st["loss/actor"]]
    return out


def test_same_seed_same_first_losses():
    assert _first_losses(3) == _first_losses(3)
    assert _first_losses(3) != _first_losses(4)


def test_training_state_round_trip_continues_identically():
    torch.manual_seed(0)
    a = EAC(_small("nfm-eac"), SPEC, NoFeatures())
    buf = _buffer(a.features)
    a.update(buf.sample(32))
    st = copy.deepcopy(a.training_state())  # state_dict() shares storage with the live weights
    rng_state = buf.rng.bit_generator.state
    l1 = [a.update(buf.sample(32))["loss/qp1"] for _ in range(2)]
    b = EAC(_small("nfm-eac"), SPEC, NoFeatures())
    b.load_training_state(st)
    buf.rng.bit_generator.state = rng_state
    l2 = [b.update(buf.sample(32))["loss/qp1"] for _ in range(2)]
    assert l1 == l2


def test_sac_configuration_runs_on_gymnasium_pendulum_deterministically():
    pytest.importorskip("gymnasium")
    from cosim.fmeac.gym_loop import gym_spec, train_gym

    cfg = preset("sac", hidden=(32, 32), batch_size=32, learning_starts=50)
    r1 = train_gym("Pendulum-v1", cfg, 150, seed=0, eval_episodes=1)
    r2 = train_gym("Pendulum-v1", cfg, 150, seed=0, eval_episodes=1)
    assert r1["eval_returns"] == r2["eval_returns"] and np.isfinite(r1["eval_mean"])
    import gymnasium as gym

    spec = gym_spec(gym.make("Pendulum-v1"))
    assert spec.n_gauss == 1 and spec.action_scale == (2.0,) and spec.n_split == 0
