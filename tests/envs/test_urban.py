"""The urban MDP: PettingZoo API, determinism, physics sanity, action validation, an SB3 agent on it."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence

from cosim.envs.urban import ActionError, UrbanConfig, UrbanEnv, parallel_env
from cosim.uav.energy import flight_power_w
from tests.conftest import write_tiny_scenario


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return write_tiny_scenario(tmp_path_factory.mktemp("urban") / "tiny")


@pytest.fixture()
def env(tiny):
    e = UrbanEnv(str(tiny))
    yield e
    e.close()


def test_pettingzoo_parallel_api(env):
    from pettingzoo.test import parallel_api_test

    parallel_api_test(env, num_cycles=60)


def test_spaces_are_cached_and_well_formed(env):
    a = env.possible_agents[0]
    assert env.observation_space(a) is env.observation_space(a) is env.observation_space(env.possible_agents[1])
    act = env.action_space(a)
    assert act.dtype == np.float32 and np.all(act.low == -1) and np.all(act.high == 1)
    assert act.shape == (3 + env.m,)
    obs, _ = env.reset(seed=1)
    for agent, o in obs.items():
        assert env.observation_space(agent).contains(o)
    assert env.obs_layout["devices"].stop - env.obs_layout["devices"].start == 5 * env.m
    assert env.render_mode is None


def test_default_factory_uses_city_0():
    e = parallel_env()
    try:
        assert e.current.scenario.name == "city-0" and len(e.possible_agents) == 4
    finally:
        e.close()


def _rollout(env, seed, steps=40):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(123)
    out = [obs]
    for _ in range(steps):
        if not env.agents:
            break
        acts = {a: rng.uniform(-0.3, 0.3, env.action_space(a).shape).astype(np.float32) for a in env.agents}
        out.append(env.step(acts))
    return out


def test_seeded_reset_and_actions_reproduce(env):
    a = _rollout(env, 7)
    b = _rollout(env, 7)
    assert data_equivalence(a, b)
    c = _rollout(env, 8)
    assert not data_equivalence(a, c)  # another seed, other pedestrians / service types


def _towards(env, i):
    """The action that flies UAV i straight at its destination (capped by the limits)."""
    vxy, vz = env.velocity_limits()
    d = env.dest[i] - env.pos[i]
    a = np.zeros(3 + env.m, np.float32)
    a[:3] = np.clip(d / np.array([vxy, vxy, vz]), -1, 1)
    return a


def test_straight_flight_arrives_with_bonus_and_energy(env):
    env.reset(seed=3)
    p0 = env.pos.copy()
    hold = np.zeros(3 + env.m, np.float32)
    vels, rewards, info = [], [], {}
    for _ in range(200):
        acts = {"uav_0": _towards(env, 0), "uav_1": hold}
        acts = {k: v for k, v in acts.items() if k in env.agents}
        before = env.pos[0].copy()
        obs, r, term, trunc, info = env.step(acts)
        vels.append(env.pos[0] - before)
        rewards.append(r["uav_0"])
        if term.get("uav_0"):
            break
    assert info["uav_0"]["outcome"] == "arrived"
    assert "uav_0" not in env.agents and "uav_1" in env.agents
    assert rewards[-1] > env.config.reward.arrival - 20  # the arrival bonus dominates the last step
    assert np.linalg.norm(env.pos[0] - env.dest[0]) <= env.current.scenario.episode.d_end_m
    # the battery dropped by exactly the energy model's amount: flight + computation + communication
    v = np.array(vels)  # dt = 1 s
    fly = flight_power_w(v, env.current.uav).sum()
    assert env.energy.ec_fly[0] == pytest.approx(fly, rel=1e-12)
    assert env.energy.ec_cmp[0] == pytest.approx(env.current.uav.compute_power_w * len(v))
    assert info["uav_0"]["battery_frac"] == pytest.approx(1 - env.energy.ec_j[0] / env.current.uav.battery_j)
    assert env.metrics.success[0] and env.metrics.completion_time_s[0] == len(v)
    assert np.linalg.norm(p0[0, :2] - env.dest[0, :2]) / 20.0 <= len(v)  # no faster than v_max
    # the step's energy and state of charge, kept for the loop, are the meter's
    assert env.uav_ec_j.tolist() == env.energy.ec_j.tolist() and env.uav_soc.tolist() == env.energy.soc.tolist()
    assert env.uav_soc[0] < 1.0
    env.reset(seed=3)
    assert env.uav_soc.tolist() == [1.0] * env.n_uav and not env.uav_ec_j.any()


def test_flying_into_a_building_crashes(env):
    env.reset(seed=4)
    # UAV 1 starts at (190, 10, 40); the 35 m block covers x 130..170, y 120..180: fly there and descend
    target = np.array([150.0, 150.0, 30.0])
    for _ in range(100):
        vxy, vz = env.velocity_limits()
        a = np.zeros(3 + env.m, np.float32)
        a[:3] = np.clip((target - env.pos[1]) / np.array([vxy, vxy, vz]), -1, 1)
        acts = {k: v for k, v in {"uav_0": np.zeros_like(a), "uav_1": a}.items() if k in env.agents}
        _, r, term, _, info = env.step(acts)
        if term.get("uav_1"):
            break
    assert info["uav_1"]["outcome"] == "crash_building"
    assert r["uav_1"] < env.config.reward.crash + 50
    assert env.metrics.collisions[1] == 1


def test_out_of_range_actions_are_clipped_and_nan_rejected(env):
    env.reset(seed=5)
    big = np.full(3 + env.m, 5.0, np.float32)
    env.step({"uav_0": big, "uav_1": np.zeros_like(big)})
    p_big = env.pos.copy()
    env.reset(seed=5)
    env.step({"uav_0": np.ones_like(big), "uav_1": np.zeros_like(big)})
    np.testing.assert_array_equal(env.pos, p_big)
    with pytest.raises(ActionError, match="uav_0 contains NaN"):
        env.step({"uav_0": np.full_like(big, np.nan)})
    with pytest.raises(ActionError, match="expected shape"):
        env.step({"uav_0": np.zeros(2)})
    with pytest.raises(ActionError, match="unknown agent 'uav_9'"):
        env.step({"uav_9": big})


def test_power_split_sums_to_epsilon_over_connected(env):
    env.reset(seed=6)
    a = np.zeros(3 + env.m, np.float32)
    a[3:] = np.linspace(-1, 1, env.m)
    env.step({"uav_0": a, "uav_1": a})
    cm = env.radio_tick.connected_mask
    s = env.split
    assert np.all(s[~cm] == 0)
    np.testing.assert_allclose(s.sum(axis=1)[cm.any(axis=1)], env.current.params.power_budget)


def test_secondary_reward_and_entities(env):
    obs, _ = env.reset(seed=2)
    _, r, _, _, info = env.step({a: np.zeros(3 + env.m, np.float32) for a in env.agents})
    for a in info:
        assert info[a]["reward_secondary"] == pytest.approx(info[a]["qos"]) and info[a]["qos"] >= 0
    ent = env.entities()
    assert ent["uav"]["xyz"].shape == (2, 3) and ent["bs"]["xyz"].shape == (9, 3)
    assert ent["gd"]["xyz"].shape == (10, 3) and ent["pd"]["mask"].shape == (20,)


def test_destination_observation_encodings(tiny):
    from cosim.envs.urban import urban_config_from_dict
    from cosim.envs.urban.observe import destination_direction
    from cosim.errors import CosimError

    e = UrbanEnv(str(tiny))
    try:
        obs, _ = e.reset(seed=0)
        sc = e.current.scenario
        x0, y0, x1, y1 = sc.area.bounds
        size, d_end = max(x1 - x0, y1 - y0), sc.episode.d_end_m
        L = e.obs_layout
        for a, o in obs.items():
            i = e.agent_index[a]
            rel = e.dest[i] - e.pos[i]
            d = np.linalg.norm(rel)
            np.testing.assert_allclose(o[L["destination"]], rel / max(d, d_end), rtol=1e-6)
            assert o[L["distance"]][0] == pytest.approx(np.log1p(d / d_end) / np.log1p(size / d_end), rel=1e-6)
    finally:
        e.close()
    # at the destination: a zero vector and distance 0; d_end out: |u| = 1; 5 m out: |u| = 0.5
    rel = np.array([[0.0, 0.0, 0.0], [-d_end, 0.0, 0.0], [0.0, 0.0, 5.0]])
    u, dist = destination_direction(rel, np.linalg.norm(rel, axis=1), d_end, size)
    np.testing.assert_array_equal(u, [[0, 0, 0], [-1, 0, 0], [0, 0, 5.0 / d_end]])
    assert dist[0] == 0 and dist[1] == pytest.approx(np.log(2) / np.log1p(size / d_end))
    a = UrbanEnv(str(tiny), config=UrbanConfig(destination_obs="absolute"))
    try:
        obs, _ = a.reset(seed=0)
        c = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
        half = np.array([(x1 - x0) / 2, (y1 - y0) / 2, sc.uavs.altitude_max_m])
        np.testing.assert_allclose(obs["uav_0"][a.obs_layout["destination"]], (a.dest[0] - c) / half, rtol=1e-6)
    finally:
        a.close()
    # a checkpoint's env config from before the field had the absolute encoding
    assert urban_config_from_dict({"logit_scale": 3.0}).destination_obs == "absolute"
    assert urban_config_from_dict({"destination_obs": "direction"}).destination_obs == "direction"
    with pytest.raises(CosimError, match="destination_obs"):
        UrbanConfig(destination_obs="polar")


def test_public_accessors(env):
    env.reset(seed=0)
    assert dict(env.agent_index) == {a: i for i, a in enumerate(env.possible_agents)}
    with pytest.raises(TypeError):
        env.agent_index["uav_9"] = 9  # read-only
    t = env.current.uav
    assert env.velocity_limits() == (t.v_max_h, t.v_max_z)
    assert env.map_world() is env.current.world
    assert env.pedestrians.xyz.shape == (env.current.scenario.sumo.pd_max, 3)


def test_features_slot_is_filled(tiny):
    e = UrbanEnv(str(tiny), config=UrbanConfig(feature_dim=4))
    try:
        e.reset(seed=0)
        e.set_features(np.arange(8, dtype=np.float32).reshape(2, 4))
        obs, *_ = e.step({a: np.zeros(3 + e.m, np.float32) for a in e.agents})
        np.testing.assert_array_equal(obs["uav_1"][e.obs_layout["features"]], [4, 5, 6, 7])
    finally:
        e.close()


def test_sb3_sac_through_supersuit(tiny):
    """The ecosystem can use the env: SB3 SAC through SuperSuit's PettingZoo -> VecEnv wrappers."""
    ss = pytest.importorskip("supersuit")
    sb3 = pytest.importorskip("stable_baselines3")
    import torch

    torch.set_num_threads(1)
    # SuperSuit's vector envs need a fixed agent set: keep finished UAVs as zero-observation agents
    # (its own black_death_v3 ends an episode only when every agent is terminated AND truncated)
    env = UrbanEnv(str(tiny), config=UrbanConfig(keep_finished=True))
    venv = ss.pettingzoo_env_to_vec_env_v1(env)
    venv = ss.concat_vec_envs_v1(venv, 1, num_cpus=0, base_class="stable_baselines3")
    model = sb3.SAC("MlpPolicy", venv, learning_starts=50, batch_size=32, buffer_size=2000, verbose=0,
                    policy_kwargs={"net_arch": [32, 32]})
    model.learn(total_timesteps=300)
    assert model.num_timesteps >= 300
    assert model.replay_buffer.size() > 0 and np.isfinite(model.replay_buffer.rewards[:10]).all()
    venv.close()


def test_max_surface_along_equals_the_numpy_form():
    """The compiled sweep under a move gives the numpy form's numbers (samples off the grid ignored)."""
    from cosim.envs.urban.events import max_surface_along
    from tests.reference.synthetic_city import manhattan_dsm

    dsm = manhattan_dsm(np.random.default_rng(1), size_m=300.0)

    def reference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        k = max(1, int(np.ceil(np.hypot(b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]).max() / dsm.res_m)))
        p = a[:, None, :] + (b - a)[:, None, :] * np.linspace(0.0, 1.0, k + 1)[None, :, None]
        return b[:, 2] + np.fmax.reduce(dsm.surface_at(p[..., 0], p[..., 1]) - p[..., 2], axis=1, initial=-np.inf)

    rng = np.random.default_rng(0)
    for i in range(400):
        n = int(rng.integers(1, 6))
        a = np.column_stack([rng.uniform(-30, 330, (n, 2)), rng.uniform(0, 60, n)])
        b = a + rng.normal(0, [0.3, 5.0, 30.0][i % 3], a.shape)
        if i % 7 == 0:
            b = a.copy()
        if i % 11 == 0:  # wholly off the grid: -inf
            a[:, 0], b[:, 0] = -50.0, -40.0
        np.testing.assert_array_equal(max_surface_along(dsm, a, b), reference(a, b))


def test_apply_clips_setpoints_and_masks_the_split(env):
    """``apply`` (the MAVLink path): the velocity clipped to the limits (horizontal speed scaled, v_z clipped),
    the split used as given on the connected slots (NaN -> 0), 0 elsewhere; a non-finite velocity is refused."""
    env.reset(seed=5)
    vxy, vz = env.velocity_limits()
    mask = env.radio_tick.connected_mask.copy()
    assert mask.any()  # (all slots connected here: the mask itself is checked in test_clip_setpoints_hand_cases)
    split = np.full((env.n_uav, env.m), 0.1)
    split[0, 0] = np.nan
    p0 = env.pos.copy()
    env.apply(np.array([[3 * vxy, 4 * vxy, 2 * vz], [0.5, -0.25, -3 * vz]]), split)
    np.testing.assert_allclose(env.vel, [[0.6 * vxy, 0.8 * vxy, vz], [0.5, -0.25, -vz]], rtol=1e-15)
    np.testing.assert_allclose(env.pos - p0, env.vel * env.current.scenario.episode.tick_s, rtol=1e-12)
    expect = np.where(mask, 0.1, 0.0)
    expect[0, 0] = 0.0
    np.testing.assert_array_equal(env.split, expect)
    for bad in (np.nan, np.inf):
        with pytest.raises(ActionError, match="finite"):
            env.apply(np.array([[bad, 0, 0], [0, 0, 0]]), split)


def test_clip_setpoints_hand_cases():
    from cosim.envs.urban.actions import clip_setpoints

    vel = np.array([[30.0, 40.0, -9.0], [1.0, 2.0, 3.0], [7.0, 7.0, 7.0]])
    split = np.array([[np.inf, 0.2], [-np.inf, np.nan], [0.3, 0.4]])
    alive = np.array([True, True, False])
    mask = np.array([[True, False], [True, True], [True, True]])
    v, s = clip_setpoints(vel, split, alive, mask, 10.0, 5.0)
    np.testing.assert_allclose(v, [[6.0, 8.0, -5.0], [1.0, 2.0, 3.0], [0.0, 0.0, 0.0]], rtol=1e-15)
    big = np.finfo(np.float64).max
    np.testing.assert_array_equal(s, [[big, 0.0], [-big, 0.0], [0.3, 0.4]])
    with pytest.raises(ActionError):
        clip_setpoints(np.array([[np.nan, 0.0, 0.0]]), np.zeros((1, 2)), alive[:1], mask[:1], 10.0, 5.0)


def test_power_split_hand_cases():
    """delta = epsilon softmax(logit_scale a) over the connected slots; no connected slot: all 0."""
    from cosim.envs.urban.actions import power_split

    a = np.array([[0.0, 0.0, 1.0], [0.5, 0.0, 0.0], [1.0, 1.0, 1.0]])
    mask = np.array([[True, True, False], [True, True, True], [False, False, False]])
    s = power_split(a, mask, 2.0, 0.6)
    e = np.exp(1.0)  # logit_scale 2 * 0.5
    np.testing.assert_allclose(s, [[0.3, 0.3, 0.0], [0.6 * e / (e + 2), 0.6 / (e + 2), 0.6 / (e + 2)],
                                   [0.0, 0.0, 0.0]], rtol=1e-15)
