"""Networks: masked softmax, the critic ensemble against separate critics, the actor's log-prob, Polyak."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from cosim.fmeac.nets import Actor, CriticEnsemble, masked_softmax, mlp, polyak_update


def test_masked_softmax_sums_to_epsilon_over_connected_slots():
    torch.manual_seed(0)
    logits = torch.randn(6, 5)
    mask = torch.tensor([[1, 1, 1, 1, 1], [1, 0, 1, 0, 0], [0, 0, 0, 0, 0], [0, 0, 0, 0, 1],
                         [1, 1, 0, 0, 0], [0, 1, 1, 1, 0]], dtype=torch.float32)
    eps = 0.8
    s = masked_softmax(logits, mask, total=eps)
    assert torch.allclose(s.sum(1), torch.tensor([eps, eps, 0.0, eps, eps, eps]), atol=1e-6)
    assert torch.all(s[mask == 0] == 0)
    # the connected entries are the plain softmax over those entries
    row = logits[1, [0, 2]]
    assert torch.allclose(s[1, [0, 2]], eps * torch.softmax(row, 0), atol=1e-6)
    assert torch.isfinite(s).all()


def test_masked_softmax_matches_the_env_split():
    from cosim.envs.urban.actions import power_split

    rng = np.random.default_rng(1)
    a = rng.uniform(-1, 1, (8, 5))
    mask = rng.random((8, 5)) < 0.6
    ours = masked_softmax(torch.tensor(3.0 * a), torch.tensor(mask, dtype=torch.float32), total=0.5).numpy()
    env = power_split(a, mask, logit_scale=3.0, epsilon=0.5)
    np.testing.assert_allclose(ours, env, atol=1e-6)


def test_critic_ensemble_equals_four_separate_critics():
    torch.manual_seed(0)
    ens = CriticEnsemble(4, 13, (32, 16))
    x = torch.randn(7, 13)
    q = ens(x)
    assert q.shape == (4, 7)
    for i in range(4):
        qi = ens.member(i)(x).squeeze(-1)
        torch.testing.assert_close(q[i], qi, rtol=1e-5, atol=1e-5)
    # a subset of members gives those rows; members differ (independent init)
    sub = ens(x, members=torch.tensor([0, 2]))
    torch.testing.assert_close(sub, q[[0, 2]])
    assert not torch.allclose(q[0], q[1])


def test_critic_ensemble_gradients_match_separate_critics_and_detach_blocks_them():
    torch.manual_seed(1)
    ens = CriticEnsemble(2, 5, (8,))
    x = torch.randn(4, 5)
    ens(x).sum().backward()
    g_ens = ens.first.weight.grad[1].clone()
    seq = ens.member(1)
    seq(x).sum().backward()
    torch.testing.assert_close(g_ens, seq[0].weight.grad.T)
    ens.zero_grad()
    x2 = torch.randn(4, 5, requires_grad=True)
    ens(x2, detach=True).sum().backward()
    assert ens.first.weight.grad is None or torch.all(ens.first.weight.grad == 0)
    assert x2.grad is not None and x2.grad.abs().sum() > 0  # the input (the action) still gets gradients


def test_actor_shapes_split_head_and_log_prob():
    torch.manual_seed(0)
    act = Actor(10, 3, 5, (32, 32), stochastic=True, logit_scale=3.0)
    x = torch.randn(64, 10)
    mask = (torch.rand(64, 5) < 0.7).float()
    a_env, a_c, logp = act(x, mask)
    assert a_env.shape == a_c.shape == (64, 8) and logp.shape == (64,)
    assert torch.all(a_env.abs() <= 1)
    torch.testing.assert_close(a_env[:, :3], a_c[:, :3])
    torch.testing.assert_close(a_c[:, 3:], masked_softmax(3.0 * a_env[:, 3:], mask))
    # the log-prob equals the tanh-transformed Gaussian's (torch.distributions)
    g = torch.Generator().manual_seed(5)
    a_env, _, logp = act(x, mask, generator=g)
    h = act.trunk(x)
    mu, std = act.mu(h), act.log_std(h).clamp(-20, 2).exp()
    dist = torch.distributions.TransformedDistribution(torch.distributions.Normal(mu, std),
                                                       [torch.distributions.TanhTransform(cache_size=1)])
    y = a_env[:, :3].clamp(-1 + 1e-6, 1 - 1e-6)
    ref = dist.log_prob(y).sum(-1)
    torch.testing.assert_close(logp, ref, rtol=1e-3, atol=2e-3)
    det, _, _ = act(x, mask, deterministic=True)
    torch.testing.assert_close(det[:, :3], torch.tanh(mu))


def test_actor_action_scale_for_pendulum_like_bounds():
    act = Actor(3, 1, 0, (16,), action_scale=torch.tensor([2.0]))
    a, a_c, logp = act(torch.randn(100, 3))
    assert 1.0 < a.abs().max() <= 2.0
    assert torch.equal(a, a_c)
    # the scale enters the log-prob: log pi shifts by -log 2 per dimension
    act1 = Actor(3, 1, 0, (16,))
    act1.load_state_dict({k: v for k, v in act.state_dict().items() if k not in ("action_scale", "action_bias")},
                         strict=False)
    g1, g2 = torch.Generator().manual_seed(0), torch.Generator().manual_seed(0)
    x = torch.randn(10, 3)
    _, _, lp2 = act(x, generator=g1)
    _, _, lp1 = act1(x, generator=g2)
    torch.testing.assert_close(lp2, lp1 - math.log(2.0))


def test_polyak_update_math():
    a = [torch.tensor([1.0, 2.0]), torch.tensor([[4.0]])]
    t = [torch.tensor([0.0, 0.0]), torch.tensor([[2.0]])]
    polyak_update(a, t, 0.25)
    torch.testing.assert_close(t[0], torch.tensor([0.25, 0.5]))
    torch.testing.assert_close(t[1], torch.tensor([[2.5]]))
    polyak_update(a, t, 1.0)
    torch.testing.assert_close(t[0], a[0])
    with pytest.raises(ValueError):
        polyak_update(a, t[:1], 0.5)


def test_mlp_layout():
    m = mlp(4, (8, 8), 2)
    assert m(torch.zeros(3, 4)).shape == (3, 2)
    assert sum(isinstance(x, torch.nn.Linear) for x in m) == 3
