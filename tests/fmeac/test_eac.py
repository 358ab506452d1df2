"""The algorithm core: clipped double-Q targets, the actor loss variants, feature-model training rules,
presets (EAC, OAC, SAC, TD3, DDPG) and determinism of the first losses."""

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
    fixed = torch.tensor([[3.0, 4.0], [5.0, 1.0], [7.0, 8.0], [6.0, 9.0]])  # Q'_P1, Q'_P2, Q'_S1, Q'_S2 (E, B)
    a.q = lambda *args, **kw: fixed  # type: ignore[method-assign]
    y = a.targets(batch, torch.zeros(B, 0))
    # y_P = r + gamma (1 - d) min(Q'_P1, Q'_P2); y_S likewise with r_hat
    torch.testing.assert_close(y, torch.tensor([[1 + 0.5 * 3.0, 2.0], [10 + 0.5 * 6.0, 20.0]]))
    # the soft (SAC) variant subtracts alpha log pi' from the first group's target only
    a.cfg.soft_target = True
    y_soft = a.targets(batch, torch.zeros(B, 0), alpha=0.1)
    assert torch.allclose(y_soft[1], y[1]) and not torch.allclose(y_soft[0, 0], y[0, 0])
    assert torch.allclose(y_soft[0, 1], y[0, 1])  # terminal: no bootstrap, no entropy


def test_actor_loss_uses_q_p1_plus_q_s1_or_the_min():
    torch.manual_seed(0)
    for how in ("first", "min"):
        a = EAC(_small("nfm-eac", actor_q=how), SPEC, NoFeatures())
        q = torch.tensor([[1.0], [0.0], [5.0], [7.0]])
        torch.testing.assert_close(a.pick(q, how).sum(0), torch.tensor([6.0 if how == "first" else 5.0]))
    with pytest.raises(CosimError):
        preset("nfm-eac", actor_q="mean")
    with pytest.raises(CosimError):
        preset("nope")
    assert set(ALGOS) >= {"pan-eac", "gnn-eac", "nfm-eac", "pan-oac", "gnn-oac", "sac"}


def test_per_task_actor_gradients_route_q_p_to_the_velocity_and_q_s_to_the_split():
    torch.manual_seed(0)
    a = EAC(_small("nfm-eac", actor_grad="per-task"), SPEC, NoFeatures())
    batch = _buffer(a.features).sample(32)
    f = torch.zeros(32, 0)

    def grads(q_of):  # d(-q)/d(velocity head, split head) for the actor's action
        a.actor.zero_grad(set_to_none=True)
        _, a_pi, _ = a.policy(batch.obs, f, batch.uav, deterministic=True)
        (-q_of(a_pi).mean()).backward()
        return a.actor.mu.weight.grad.clone(), a.actor.split.weight.grad.clone()

    def member(i):
        return lambda a_pi: a.q(batch.obs, a_pi, f, batch.uav, detach=True, members=torch.tensor([i]))[0]

    mu_pt, split_pt = grads(lambda a_pi: a._q_per_task(batch, a_pi, f))
    mu_p, _ = grads(member(0))  # Q_P1 alone
    _, split_s = grads(member(2))  # Q_S1 alone
    mu_joint, split_joint = grads(lambda a_pi: member(0)(a_pi) + member(2)(a_pi))
    torch.testing.assert_close(mu_pt, mu_p)
    torch.testing.assert_close(split_pt, split_s)
    assert not torch.allclose(mu_joint, mu_p) and not torch.allclose(split_joint, split_s)
    stats = a.update(batch)
    assert np.isfinite(stats["loss/actor"])
    with pytest.raises(CosimError):
        preset("sac", actor_grad="per-task")  # one critic group: nothing to route
    with pytest.raises(CosimError):
        preset("nfm-eac", actor_grad="both")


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
