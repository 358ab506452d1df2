"""Training on the tiny scenario: a smoke run, checkpoint/resume equality, the Policy interface, the CLI."""

from __future__ import annotations

import argparse
import csv
import json

import numpy as np
import pytest
import torch

from cosim.errors import CosimError
from cosim.fmeac import cli as fcli
from cosim.fmeac.checkpoint import load_checkpoint
from cosim.fmeac.policy import Policy, export_policy
from cosim.fmeac.train import TrainConfig, Trainer, episode_seed
from tests.conftest import write_tiny_scenario

SMALL = {"learning_starts": 60, "batch_size": 32, "hidden": [32, 32], "buffer_size": 5000}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return write_tiny_scenario(tmp_path_factory.mktemp("fmeac") / "tiny")


def _cfg(tiny, out, algo="gnn-eac", steps=200, **kw):
    ov = dict(SMALL)
    if algo.startswith("gnn"):
        ov["features"] = {"kind": "gnn", "dim": 4, "hidden": 8}
    kw = {"progress": False, "tensorboard": False, "plot": False, **kw}
    return TrainConfig(algo=algo, maps=str(tiny), steps=steps, seed=1, out=str(out), checkpoint_every=60,
                       algo_overrides=ov, **kw)


def test_smoke_training_logs_checkpoints_and_policy(tiny, tmp_path):
    res = Trainer(_cfg(tiny, tmp_path / "run", steps=300, plot=True)).run()
    assert res["steps"] == 300 and res["episodes"] >= 2
    out = tmp_path / "run"
    rows = list(csv.DictReader((out / "episodes.csv").open()))
    assert len(rows) == res["episodes"] and int(rows[-1]["step"]) == 300
    assert all(r["reward"] not in ("", None) for r in rows)
    up = list(csv.DictReader((out / "updates.csv").open()))
    assert up and {"loss/qp1", "loss/qp2", "loss/qs1", "loss/qs2", "alpha", "loss/actor"} <= set(up[0])
    assert (out / "reward_curve.png").stat().st_size > 1000
    ck = load_checkpoint(out / "checkpoint.pt")
    assert ck["counters"]["step"] == 300 and ck["meta"]["seed"] == 1 and ck["env_config"]["feature_dim"] == 4
    pol = Policy.load(out / "final.pt")
    from cosim.fmeac.train import make_env

    env = make_env(str(tiny), pol.feature_dim)
    try:
        obs, _ = env.reset(seed=0)
        o = np.stack([obs[a] for a in env.possible_agents])
        a1 = pol.act(o, env.entities())
        a2 = pol.act(o, env.entities())
        assert a1.shape == (2, 3 + env.m) and np.all(np.abs(a1) <= 1)
        np.testing.assert_array_equal(a1, a2)  # deterministic
        assert pol.features(env.entities()).shape == (2, 4)
        # the small shipped form acts identically
        size = export_policy(out / "final.pt", tmp_path / "small.pt", {"note": "test"})
        small = Policy.load(tmp_path / "small.pt")
        np.testing.assert_array_equal(small.act(o, env.entities()), a1)
        assert size < (out / "final.pt").stat().st_size and small.meta["note"] == "test"
        with pytest.raises(CosimError):
            pol.act(o[:, :5], env.entities())
    finally:
        env.close()


def _final_weights(path):
    return load_checkpoint(path)["state"]["model"]


def test_resume_after_a_kill_equals_the_uninterrupted_run(tiny, tmp_path, monkeypatch):
    full = Trainer(_cfg(tiny, tmp_path / "full", algo="nfm-eac", steps=240, log_every=10)).run()
    # the same run, killed right after its first checkpoint, then resumed
    calls = {"n": 0}
    orig = Trainer.save

    def save_then_die(self, final=False):
        orig(self, final)
        calls["n"] += 1
        if calls["n"] == 1:
            raise KeyboardInterrupt

    monkeypatch.setattr(Trainer, "save", save_then_die)
    with pytest.raises(KeyboardInterrupt):
        Trainer(_cfg(tiny, tmp_path / "killed", algo="nfm-eac", steps=240, log_every=10)).run()
    monkeypatch.setattr(Trainer, "save", orig)
    ck = load_checkpoint(tmp_path / "killed" / "checkpoint.pt")
    assert 60 <= ck["counters"]["step"] < 240
    with pytest.raises(CosimError, match="already holds a run"):
        Trainer(_cfg(tiny, tmp_path / "killed", algo="nfm-eac", steps=240))
    res = Trainer(_cfg(tiny, tmp_path / "killed", algo="nfm-eac", steps=240, log_every=10), resume=True).run()
    assert res["steps"] == full["steps"] and res["episodes"] == full["episodes"]
    a, b = _final_weights(tmp_path / "full" / "final.pt"), _final_weights(tmp_path / "killed" / "final.pt")
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)
    rows_a = list(csv.DictReader((tmp_path / "full" / "episodes.csv").open()))
    rows_b = list(csv.DictReader((tmp_path / "killed" / "episodes.csv").open()))
    assert [r["reward"] for r in rows_a] == [r["reward"] for r in rows_b]
    ups_a = (tmp_path / "full" / "updates.csv").read_text()
    assert len(ups_a.splitlines()) > 5 and ups_a == (tmp_path / "killed" / "updates.csv").read_text()
    with pytest.raises(CosimError, match="seed"):
        bad = _cfg(tiny, tmp_path / "killed", algo="nfm-eac", steps=300)
        bad.seed = 9
        Trainer(bad, resume=True)
    with pytest.raises(CosimError, match="destination_obs"):  # a run keeps its observation encoding
        Trainer(_cfg(tiny, tmp_path / "killed", algo="nfm-eac", steps=300, env={"destination_obs": "absolute"}),
                resume=True)


def test_same_seed_gives_the_same_first_losses(tiny, tmp_path):
    def first(out):
        Trainer(_cfg(tiny, out, algo="gnn-eac", steps=80, log_every=1)).run()
        with (out / "updates.csv").open() as f:
            return next(csv.DictReader(f))

    assert first(tmp_path / "a") == first(tmp_path / "b")
    assert episode_seed(1, 0) == episode_seed(1, 0) != episode_seed(1, 1)


def _parser():
    p = argparse.ArgumentParser(prog="cosim")
    subs = p.add_subparsers(dest="verb", required=True)
    got = fcli.register(subs)
    assert set(got) == {"train", "eval", "train-features"}
    return p


def test_cli_train_eval_smoke(tiny, tmp_path, capsys):
    p = _parser()
    out = tmp_path / "cli"
    args = p.parse_args(["train", "--algo", "sac", "--maps", str(tiny), "--steps", "120", "--seed", "2", "--out",
                         str(out), "--learning-starts", "50", "--no-progress", "--no-tensorboard",
                         "--set", "batch_size=16", "--set", "hidden=[16,16]"])
    assert args.func(args) == 0
    assert "trained sac seed 2: 120 steps" in capsys.readouterr().out
    ev = tmp_path / "ev"
    args = p.parse_args(["eval", "--policy", str(out / "final.pt"), "--maps", str(tiny), "--out", str(ev)])
    assert args.func(args) == 0
    text = capsys.readouterr().out
    assert "mean over 1 episodes" in text
    data = json.loads((ev / "eval.json").read_text())
    assert data["summary"]["episodes"] == 1 and data["episodes"][0]["steps"] > 0
    assert (ev / "trajectories.png").stat().st_size > 5000
    # a user-supplied fixed feature matrix through the CLI (the F_env slot is user-definable)
    fx = tmp_path / "fixed"
    args = p.parse_args(["train", "--algo", "nfm-eac", "--maps", str(tiny), "--steps", "70", "--out", str(fx),
                         "--learning-starts", "40", "--no-progress", "--no-tensorboard", "--set", "batch_size=16",
                         "--set", 'features={"kind": "fixed", "matrix": [[1, 0, 0], [0, 1, 0]]}'])
    assert args.func(args) == 0
    pol = Policy.load(fx / "final.pt")
    assert pol.feature_model.kind == "fixed" and pol.feature_dim == 3
    np.testing.assert_array_equal(pol.features(None), [[1, 0, 0], [0, 1, 0]])
    # user errors: one line, exit 2
    from cosim.cli import main as cosim_main

    assert cosim_main(["eval", "--policy", str(tmp_path / "nope.pt"), "--maps", str(tiny)]) == 2
    assert "checkpoint not found" in capsys.readouterr().err
    assert cosim_main(["train", "--algo", "sac", "--maps", str(tiny), "--steps", "0"]) == 2
    for verb in ("train", "eval", "train-features"):
        with pytest.raises(SystemExit) as e:
            p.parse_args([verb, "--help"])
        assert e.value.code == 0


def test_urban_training_discounts_with_gamma_095_unless_told():
    """The urban task's default discount (docs/COLLAPSE.md); ``--set gamma=...`` still wins; the core keeps 0.99."""
    from cosim.fmeac.eac import EACConfig, preset
    from cosim.fmeac.train import URBAN_GAMMA

    assert URBAN_GAMMA == 0.95
    assert TrainConfig(algo="sac").algo_config().gamma == 0.95
    assert TrainConfig(algo="pan-eac", algo_overrides={"gamma": 0.99}).algo_config().gamma == 0.99
    assert EACConfig().gamma == 0.99 and preset("sac").gamma == 0.99
