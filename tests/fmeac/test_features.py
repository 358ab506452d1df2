"""Feature models: GCN normalisation by hand (and against torch_geometric when installed), the fused GNN
against the dense formula, PAN permutation and padding invariance, fixed features, the buffer's snapshots."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cosim.errors import CosimError
from cosim.fmeac.buffer import EntityCaps, ReplayBuffer
from cosim.fmeac.features import (
    EntityBatch,
    FeatureConfig,
    FixedFeatures,
    GNNFeatures,
    PANFeatures,
    PointArrayEncoder,
    describe,
    entity_batch,
    load_pan,
    make_feature_model,
    normalized_adjacency,
    rebuild,
    save_pan,
)


def _ent(rng: np.random.Generator, n_bs=5, n_gd=7, n_pd=9, u=3) -> dict:
    return {"uav": {"xyz": rng.uniform(0, 400, (u, 3)), "alive": np.ones(u, bool)},
            "bs": {"xyz": rng.uniform(0, 400, (n_bs, 3))},
            "gd": {"xyz": rng.uniform(0, 400, (n_gd, 3)), "service": rng.integers(0, 4, n_gd)},
            "pd": {"xyz": rng.uniform(0, 400, (n_pd, 3)), "mask": rng.random(n_pd) < 0.6,
                   "service": rng.integers(0, 4, n_pd)},
            "area": {"bounds": np.array([0, 0, 400, 400.0]), "altitude": np.array([30, 120.0])}}


def test_gcn_normalisation_matches_a_hand_computation():
    # path graph 0 - 1 - 2 (radius 1.5 on a line at unit spacing), node 3 masked out
    xyz = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [1.2, 0, 0]]])
    mask = torch.tensor([[True, True, True, False]])
    A = normalized_adjacency(xyz, mask, 1.5)[0]
    # A + I = [[1,1,0],[1,1,1],[0,1,1]], degrees 2, 3, 2
    d = np.array([2.0, 3.0, 2.0])
    ref = np.array([[1, 1, 0], [1, 1, 1], [0, 1, 1]]) / np.sqrt(np.outer(d, d))
    np.testing.assert_allclose(A[:3, :3].numpy(), ref, rtol=1e-6)
    assert torch.all(A[3] == 0) and torch.all(A[:, 3] == 0)


def test_fused_gnn_equals_the_dense_formula_on_valid_nodes():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    ent = entity_batch([_ent(rng), _ent(rng, n_pd=4)])
    m = GNNFeatures(dim=8, hidden=16, radius_m=150.0)
    H, xyz, mask = m.graph(ent)
    A = normalized_adjacency(xyz, mask, m.radius_m)
    h = H
    for conv in m.convs:
        h = torch.relu(conv(A @ h))
    fused, _ = m.node_embeddings(ent)
    torch.testing.assert_close(fused * mask[..., None], h * mask[..., None], rtol=1e-5, atol=1e-5)
    out = m(ent, torch.tensor([0, 0, 1]), torch.tensor([0, 2, 1]))
    assert out.shape == (3, 8)


def test_gcn_layer_matches_torch_geometric_gcnconv():
    pyg = pytest.importorskip("torch_geometric.nn")
    torch.manual_seed(0)
    xyz = torch.rand(1, 12, 3) * 10
    mask = torch.ones(1, 12, dtype=torch.bool)
    A = normalized_adjacency(xyz, mask, 4.0)[0]
    x = torch.randn(12, 5)
    conv = pyg.GCNConv(5, 7)
    src, dst = torch.nonzero((torch.cdist(xyz[0], xyz[0]) < 4.0) & ~torch.eye(12, dtype=torch.bool), as_tuple=True)
    ref = conv(x, torch.stack([src, dst]))
    ours = A @ (x @ conv.lin.weight.T) + conv.bias
    torch.testing.assert_close(ours, ref, rtol=1e-4, atol=1e-5)


def test_pan_is_permutation_and_padding_invariant():
    torch.manual_seed(0)
    rng = np.random.default_rng(3)
    e = _ent(rng)
    fm = PANFeatures(PointArrayEncoder(latent=8), beta=2.0)
    f0 = fm.for_entities(e)
    assert f0.shape == (3, 8)
    perm = rng.permutation(len(e["pd"]["xyz"]))
    e2 = {**e, "pd": {k: v[perm] for k, v in e["pd"].items()}}
    gperm = rng.permutation(len(e["gd"]["xyz"]))
    e2["gd"] = {k: v[gperm] for k, v in e["gd"].items()}
    torch.testing.assert_close(fm.for_entities(e2), f0, rtol=1e-5, atol=1e-5)
    # extra masked PD slots with garbage positions change nothing
    e3 = {**e, "pd": {"xyz": np.concatenate([e["pd"]["xyz"], rng.uniform(-1e3, 1e3, (6, 3))]),
                      "mask": np.concatenate([e["pd"]["mask"], np.zeros(6, bool)]),
                      "service": np.concatenate([e["pd"]["service"], rng.integers(0, 4, 6)])}}
    torch.testing.assert_close(fm.for_entities(e3), f0, rtol=1e-5, atol=1e-5)
    # but unmasking a PD does change the features, and beta scales them
    e4 = {**e, "pd": {**e["pd"], "mask": np.ones_like(e["pd"]["mask"])}}
    assert not torch.allclose(fm.for_entities(e4), f0)
    fm.beta = 1.0
    torch.testing.assert_close(fm.for_entities(e), f0 / 2)


def test_pan_weights_round_trip_and_are_frozen(tmp_path):
    torch.manual_seed(0)
    enc = PointArrayEncoder(hidden=16, latent=4)
    sha = save_pan(tmp_path / "pan.pt", enc, 0.5, {"note": "test"})
    fm = load_pan(tmp_path / "pan.pt")
    assert fm.weights_hash == sha and fm.beta == 0.5 and fm.dim == 4
    assert not any(p.requires_grad for p in fm.parameters())
    fm.train()
    assert not fm.training  # stays in eval mode
    e = _ent(np.random.default_rng(0))
    torch.testing.assert_close(fm.for_entities(e), 0.5 * PANFeatures(enc, 1.0).for_entities(e))
    again = rebuild(describe(fm))
    again.load_state_dict(fm.state_dict())
    torch.testing.assert_close(again.for_entities(e), fm.for_entities(e))
    with pytest.raises(CosimError, match="not found"):
        load_pan(tmp_path / "missing.pt")
    (tmp_path / "bad.pt").write_bytes(b"not a torch file")
    with pytest.raises(CosimError):
        load_pan(tmp_path / "bad.pt")


def test_fixed_and_no_features():
    fm = make_feature_model(FeatureConfig("fixed", matrix=[[1.0, 2.0], [3.0, 4.0]]))
    assert isinstance(fm, FixedFeatures) and fm.dim == 2 and not fm.trainable
    out = fm.for_entities(_ent(np.random.default_rng(0), u=2))
    torch.testing.assert_close(out, torch.tensor([[1.0, 2.0], [3.0, 4.0]]))
    with pytest.raises(CosimError):
        fm.for_entities(_ent(np.random.default_rng(0), u=3))
    none = make_feature_model(FeatureConfig("none"))
    assert none.dim == 0 and none.for_entities(_ent(np.random.default_rng(0))).shape == (3, 0)
    with pytest.raises(CosimError):
        make_feature_model(FeatureConfig("bogus"))


def test_buffer_snapshots_rebuild_the_same_entities_and_features():
    rng = np.random.default_rng(0)
    buf = ReplayBuffer(50, 4, 2, 0, EntityCaps(n_uav=3, max_bs=8, max_gd=8, max_pd=12), seed=0)
    ents = [_ent(rng), _ent(rng), _ent(rng)]
    for e in ents[1:]:  # BSs and GDs are fixed per map (the buffer keeps them in a per-map table)
        e["bs"] = ents[0]["bs"]
        e["gd"] = {"xyz": ents[0]["gd"]["xyz"], "service": e["gd"]["service"]}
    ids = [buf.add_snapshot("m", e) for e in ents]
    for i in ids:
        buf.add(np.zeros((3, 4)), np.zeros((3, 2)), np.zeros(3), np.zeros(3), np.zeros((3, 4)), np.zeros(3),
                np.arange(3), snap=i, next_snap=i)
    m = GNNFeatures(dim=4, hidden=8)
    stored = buf.entities(np.array(ids))
    direct = entity_batch(ents)
    snap, uav = torch.tensor([0, 1, 2, 2]), torch.tensor([0, 1, 2, 0])
    torch.testing.assert_close(m(stored, snap, uav), m(direct, snap, uav), rtol=1e-5, atol=1e-5)
    pan = PANFeatures(PointArrayEncoder(latent=4))
    torch.testing.assert_close(pan(stored, snap, uav), pan(direct, snap, uav), rtol=1e-5, atol=1e-5)
    assert not hasattr(buf, "adjacency") and all("adj" not in k for k in vars(buf))
    with pytest.raises(CosimError, match="caps"):
        buf.add_snapshot("big", _ent(rng, n_bs=20))


def test_entity_batch_pads_and_masks():
    rng = np.random.default_rng(0)
    b = entity_batch([_ent(rng, n_pd=3), _ent(rng, n_pd=10)])
    assert isinstance(b, EntityBatch)
    assert b.dev_xyz.shape == (2, 17, 3)
    assert not b.dev_mask[0, 10:].any()
    assert b.dev_is_pd[0, 7:10].all() and not b.dev_is_pd[0, :7].any()
