"""The urban reward r term by term and r_hat, on hand-computed cases (docs/ENVIRONMENT.md, "Rewards"), and the
per-term breakdown the env returns in ``infos[agent]["reward_terms"]``."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cosim.envs.urban import REWARD_TERMS, RewardWeights, StepEvents, UrbanConfig, UrbanEnv
from cosim.envs.urban.events import step_events
from cosim.envs.urban.reward import (
    collision_risk,
    energy_kj,
    height,
    progress,
    qos_change,
    reward_terms,
    secondary_reward,
    separation,
    sinr_change,
    total,
    weighted_terms,
)
from tests.conftest import write_tiny_scenario


def test_default_weights_are_the_documented_ones():
    """docs/ENVIRONMENT.md's table: alpha1..alpha7, the time and the terminal terms."""
    w = RewardWeights()
    assert (w.progress, w.height, w.sinr, w.energy, w.qos, w.risk, w.separation) == (1.0, 0.2, 0.05, 0.5, 1.0,
                                                                                     -2.0, 0.2)
    assert (w.time, w.arrival, w.crash, w.battery, w.out_of_box) == (-0.1, 100.0, -100.0, -100.0, -100.0)
    assert set(REWARD_TERMS) == {f.name for f in dataclasses.fields(RewardWeights)}
    cfg = UrbanConfig()
    assert (cfg.uav_collision_m, cfg.safe_separation_m, cfg.building_clearance_m, cfg.sinr_clip_db) == (5, 30, 10, 40)


def test_progress_height_sinr_energy_qos_terms():
    # alpha1: d_D(k) - d_D(k+1), metres closer to the destination
    np.testing.assert_array_equal(progress(np.array([100.0, 50.0, 10.0]), np.array([90.0, 55.0, 10.0])),
                                  [10.0, -5.0, 0.0])
    # alpha2: h_d(k) - h_d(k+1), metres closer to the destination's altitude
    np.testing.assert_array_equal(height(np.array([20.0, 0.0, 5.0]), np.array([15.0, 3.0, 5.0])),
                                  [5.0, -3.0, 0.0])
    # alpha3: SINR(k+1) - SINR(k), dB
    np.testing.assert_array_equal(sinr_change(np.array([10.0, -40.0, 40.0]), np.array([12.5, -30.0, 40.0])),
                                  [2.5, 10.0, 0.0])
    # alpha4: -(EC(k+1) - EC(k)) in kJ: 150 J used -> -0.15
    np.testing.assert_allclose(energy_kj(np.array([150.0, 0.0, 2500.0])), [-0.15, 0.0, -2.5], rtol=1e-15)
    # alpha5: Q_S(k+1) - Q_S(k)
    np.testing.assert_array_equal(qos_change(np.array([1.0, 0.5]), np.array([1.5, 0.25])), [0.5, -0.25])


def test_collision_risk_ramps():
    """P = max(UAV proximity: 1 at 5 m, 0 at 30 m; building proximity: 1 at the surface, 0 at 10 m above)."""
    d_u = np.array([5.0, 17.5, 30.0, np.inf, 2.0, 40.0, 40.0, 40.0, 23.75])
    z = np.full(9, 50.0)
    surface = np.array([-np.inf, -np.inf, -np.inf, -np.inf, -np.inf, 45.0, 50.0, 35.0, 42.0])
    p = collision_risk(d_u, z, surface, 5.0, 30.0, 10.0)
    np.testing.assert_allclose(p, [1.0, 0.5, 0.0, 0.0, 1.0, 0.5, 1.0, 0.0, 0.25], rtol=1e-15)


def test_separation_saturates_at_d_safe():
    """alpha7: min(d_u, 30)(k+1) - min(d_u, 30)(k); beyond 30 m (or no other UAV: inf) nothing changes."""
    got = separation(np.array([10.0, 25.0, 40.0, np.inf, 12.0]), np.array([12.0, 35.0, 50.0, 20.0, np.inf]), 30.0)
    np.testing.assert_array_equal(got, [2.0, 5.0, 0.0, -10.0, 18.0])


def test_secondary_reward_is_the_sum_of_link_utilities():
    np.testing.assert_array_equal(secondary_reward(np.array([[0.5, 0.25, 0.0], [0.0, 0.0, 0.0]])), [0.75, 0.0])


def test_step_events_hand_cases():
    """Box x, y 0..200, z 10..120; d_end 10 m; collision under 5 m."""
    pos = np.array([[100, 100, 50], [100, 100, 30], [-1, 100, 50], [100, 100, 50], [100, 100, 50], [100, 100, 50],
                    [-1, 100, 5]], float)
    alive = np.array([True] * 6 + [False])
    surface = np.array([20, 30, 20, 20, 20, 20, 90], float)
    d_D = np.array([50, 5, 50, 50, 10, 50, 5], float)
    d_u = np.array([40, 40, 40, 4.9, 40, 40, 1], float)
    depleted = np.array([False, False, False, False, True, True, True])
    ev = step_events(pos, alive, surface, d_D, d_u, depleted, np.array([0, 0, 10.0]), np.array([200, 200, 120.0]),
                     10.0, 5.0)
    assert ev.crash_building.tolist() == [False, True, False, False, False, False, False]  # z <= surface
    assert ev.out_of_box.tolist() == [False, False, True, False, False, False, False]
    assert ev.crash_uav.tolist() == [False, False, False, True, False, False, False]
    assert ev.arrived.tolist() == [False, False, False, False, True, False, False]  # UAV 1 is within d_end, crashed
    assert ev.battery.tolist() == [False, False, False, False, False, True, False]  # UAV 4 arrived
    assert ev.done.tolist() == [False, True, True, True, True, True, False]
    assert [ev.outcome(i) for i in range(7)] == ["", "crash_building", "out_of_box", "crash_uav", "arrived",
                                                  "battery", ""]


def _events(**on: list[bool]) -> StepEvents:
    n = len(next(iter(on.values())))
    f = {k: np.array(on.get(k, [False] * n)) for k in ("crash_building", "out_of_box", "crash_uav", "arrived",
                                                          "battery")}
    return StepEvents(**f)


def test_reward_terms_weigh_each_term_by_name():
    w = RewardWeights(progress=2.0, height=0.5, sinr=0.1, energy=4.0, qos=3.0, risk=-1.0, separation=0.25, time=-1.0,
                      arrival=10.0, crash=-20.0, battery=-30.0, out_of_box=-40.0)
    cfg = UrbanConfig(reward=w)  # d_col 5 m, d_safe 30 m, building clearance 10 m
    prev = {"d_D": np.array([100.0, 20.0]), "h_d": np.array([10.0, 0.0]), "sinr": np.array([5.0, 40.0]),
            "qos": np.array([1.0, 0.5]), "d_u": np.array([50.0, 10.0])}
    cur = {"d_D": np.array([90.0, 8.0]), "h_d": np.array([6.0, 1.0]), "sinr": np.array([7.0, 30.0]),
           "qos": np.array([1.25, 0.0]), "d_u": np.array([60.0, 17.5])}
    ev = _events(arrived=[False, True], out_of_box=[False, True])
    terms = reward_terms(cfg, prev, cur, np.array([200.0, 1000.0]), np.array([100.0, 50.0]), np.array([0.0, 45.0]),
                         np.array([True, True]), ev)
    assert tuple(terms) == REWARD_TERMS
    expect = {  # UAV 0, UAV 1
        "progress": [2 * 10, 2 * 12], "height": [0.5 * 4, 0.5 * -1], "sinr": [0.1 * 2, 0.1 * -10],
        "energy": [4 * -0.2, 4 * -1.0], "qos": [3 * 0.25, 3 * -0.5],
        "risk": [0.0, -1 * 0.5],  # UAV 1: 17.5 m from a UAV (0.5) and 5 m above the surface (0.5)
        "separation": [0.0, 0.25 * 7.5],  # UAV 0 is beyond d_safe at both steps
        "time": [-1.0, -1.0], "arrival": [0.0, 10.0], "crash": [0.0, 0.0], "battery": [0.0, 0.0],
        "out_of_box": [0.0, -40.0],
    }
    for name, v in expect.items():
        np.testing.assert_allclose(terms[name], v, rtol=1e-12, atol=0, err_msg=name)
    r = total(terms)
    np.testing.assert_allclose(r, [21.15, -12.625], rtol=1e-12)
    assert r.tolist() == [sum(float(t[i]) for t in terms.values()) for i in range(2)]  # the same float
    rows = weighted_terms(cfg, prev, cur, np.array([200.0, 1000.0]), np.array([100.0, 50.0]), np.array([0.0, 45.0]),
                          np.array([True, True]), ev)
    assert rows.shape == (len(REWARD_TERMS), 2) and total(rows).tolist() == r.tolist()
    # a weight set to 0 removes its term only
    zero = reward_terms(UrbanConfig(reward=dataclasses.replace(w, separation=0.0)), prev, cur,
                        np.array([200.0, 1000.0]), np.array([100.0, 50.0]), np.array([0.0, 45.0]),
                        np.array([True, True]), ev)
    assert zero["separation"].tolist() == [0.0, 0.0]
    assert all(zero[k].tolist() == terms[k].tolist() for k in REWARD_TERMS if k != "separation")


def test_total_adds_the_terms_one_after_the_other():
    """r is the same float as Python's sum of one UAV's terms, for any number of UAVs (a pairwise sum, as
    np.add.reduce does over the terms of a single UAV, differs on such values)."""
    rng = np.random.default_rng(3)
    for n in (1, 2, 4):
        for _ in range(50):
            rows = rng.standard_normal((len(REWARD_TERMS), n)) * 10.0 ** rng.integers(-8, 8, (len(REWARD_TERMS), n))
            want = [sum(float(v) for v in rows[:, i]) for i in range(n)]
            assert total(rows).tolist() == want
            assert total(dict(zip(REWARD_TERMS, rows, strict=True))).tolist() == want


def test_leaving_the_box_counts_only_without_a_crash():
    cfg = UrbanConfig()
    q = {k: np.zeros(3) for k in ("d_D", "h_d", "sinr", "qos")} | {"d_u": np.full(3, np.inf)}
    ev = _events(crash_building=[True, False, False], crash_uav=[False, True, False], out_of_box=[True, True, True],
                 battery=[True, False, False])
    t = reward_terms(cfg, q, q, np.zeros(3), np.full(3, 50.0), np.full(3, -np.inf), np.ones(3, bool), ev)
    assert t["crash"].tolist() == [-100.0, -100.0, 0.0]
    assert t["out_of_box"].tolist() == [0.0, 0.0, -100.0]
    assert t["battery"].tolist() == [-100.0, 0.0, 0.0]  # an empty battery adds to a crash
    assert t["risk"].tolist() == [0.0, 0.0, 0.0] and t["time"].tolist() == [-0.1] * 3  # no UAV, open sky: P = 0


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return write_tiny_scenario(tmp_path_factory.mktemp("reward") / "tiny")


@pytest.mark.parametrize("keep_finished", [False, True])
def test_step_breakdown_sums_to_the_reward(tiny, keep_finished):
    """Per step and agent: ``reward_terms`` holds every term, weighted; their sum is the reward (the same float);
    the terms agree with the step's measures in ``infos`` (distance, QoS, energy)."""
    env = UrbanEnv(str(tiny), config=UrbanConfig(keep_finished=keep_finished))
    w = env.config.reward
    try:
        env.reset(seed=11)
        rng = np.random.default_rng(0)
        last: dict = {}
        seen_finished = seen_terminal = 0
        for _ in range(120):
            if not env.agents:
                env.reset(seed=int(rng.integers(1 << 20)))
                last = {}
            flying = {a: bool(env.alive[env.agent_index[a]]) for a in env.agents}
            acts = {a: rng.uniform(-1, 1, env.action_space(a).shape).astype(np.float32) for a in env.agents}
            _, rew, _, _, infos = env.step(acts)
            for a, info in infos.items():
                t = info["reward_terms"]
                assert tuple(t) == REWARD_TERMS
                assert sum(t.values()) == rew[a]
                if not flying[a]:  # a finished UAV kept in agents (keep_finished): nothing
                    assert all(v == 0 for v in t.values()) and rew[a] == 0
                    seen_finished += 1
                    continue
                assert t["time"] == w.time
                seen_terminal += "outcome" in info and info["outcome"] != "timeout"
                if a in last:
                    p = last[a]
                    assert t["progress"] == pytest.approx(w.progress * (p["distance_m"] - info["distance_m"]),
                                                          abs=1e-9)
                    assert t["qos"] == pytest.approx(w.qos * (info["qos"] - p["qos"]), abs=1e-12)
                    assert t["energy"] == pytest.approx(-w.energy * (info["energy_j"] - p["energy_j"]) / 1000,
                                                        rel=1e-9)
            last = {a: i for a, i in infos.items() if "outcome" not in i}
        assert seen_terminal > 0 and (seen_finished > 0) == keep_finished
    finally:
        env.close()
