"""The per-tick RadioModel: the integrated one-site case end to end, LoS against the reference on a
random city, masks, split, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.radio.model import RadioModel
from cosim.radio.params import RadioParams
from cosim.world.dsm import DSM
from tests.reference.los import los_reference
from tests.reference.synthetic_city import manhattan_dsm, open_points, rooftop_sites


def flat_dsm() -> DSM:
    s = np.zeros((250, 250), np.float32)
    return DSM(s, s.copy(), -100.0, -100.0, 2.0)


def test_integrated_one_site_end_to_end():
    # the reference's case; sectors 30/150/270 deg from x = compass 60/300/180
    site = np.array([[0.0, 0.0, 25.0]] * 3)
    m = RadioModel(flat_dsm(), site, [60.0, 300.0, 180.0], np.array([[50.0, 50.0, 1.0]]), 0)
    t = m.step(np.array([[200.0, 100.0, 60.0]]))
    assert t.bs_los.all()
    assert t.bs_pathloss_db[0, 0] == pytest.approx(85.825, abs=1e-3)
    assert t.bs_gain_dbi[0, 0] == pytest.approx(18.6975, abs=1e-3)
    assert t.bs_rx_dbm[0, 0] == pytest.approx(-21.127, abs=1e-3)
    assert t.serving[0] == 0
    assert t.sinr_ub_db[0] == pytest.approx(44.634, abs=1e-3)
    m12 = RadioModel(flat_dsm(), site, [60.0, 300.0, 180.0], np.zeros((0, 3)), 0, downtilt_deg=12.0)
    assert m12.step(np.array([[200.0, 100.0, 60.0]])).sinr_ub_db[0] == pytest.approx(31.425, abs=1e-3)
    me = RadioModel(flat_dsm(), site, [60.0, 300.0, 180.0], np.zeros((0, 3)), 0, RadioParams(etilt_deg=102.0))
    assert me.step(np.array([[200.0, 100.0, 60.0]])).sinr_ub_db[0] == pytest.approx(44.616, abs=1e-3)


@pytest.fixture(scope="module")
def city_model():
    rng = np.random.default_rng(21)
    dsm = manhattan_dsm(rng, size_m=300.0)
    sites = rooftop_sites(rng, dsm, 3, margin_m=30.0)
    ant = np.repeat(sites, 3, axis=0)
    az = np.tile([0.0, 120.0, 240.0], 3)
    gd = open_points(rng, dsm, 10, 1.0)
    maps = RadioModel(dsm, ant, az, gd, 20).slopes
    return dsm, ant, az, gd, maps


def _make(city_model, **kw):
    dsm, ant, az, gd, maps = city_model
    return RadioModel(dsm, ant, az, gd, 20, rng=np.random.default_rng(5), slope_map=maps, **kw)


def _motion(dsm, steps, seed=0):
    rng = np.random.default_rng(seed)
    uav = np.column_stack([rng.uniform(20, 280, (4, 2)), rng.uniform(35, 110, 4)])
    pd = open_points(rng, dsm, 20, 1.5)
    for _ in range(steps):
        uav = uav + np.column_stack([rng.normal(0, 8, (4, 2)), rng.normal(0, 1, 4)])
        uav[:, :2] = np.clip(uav[:, :2], 1, 299)
        pd = pd + np.column_stack([rng.normal(0, 1, (20, 2)), np.zeros(20)])
        pd[:, :2] = np.clip(pd[:, :2], 0, 299.9)
        yield uav.copy(), pd.copy()


def test_model_los_matches_reference(city_model):
    dsm = city_model[0]
    m = _make(city_model)
    bad = total = 0
    for uav, pd in _motion(dsm, 6):
        bs_los, dev_los = m.los(uav, pd, np.ones(20, bool))
        dev = np.concatenate([m.gd_xyz_m, pd])
        ends = np.concatenate([m.antennas.xyz_m, dev])
        a = np.repeat(ends[None], 4, axis=0).reshape(-1, 3)
        b = np.repeat(uav[:, None], len(ends), axis=1).reshape(-1, 3)
        ref = los_reference(dsm, a, b).reshape(4, -1)
        got = np.concatenate([bs_los, dev_los], axis=1)
        bad += int((got != ref).sum())
        total += ref.size
    assert bad / total <= 0.01


def test_model_tick_invariants(city_model):
    dsm = city_model[0]
    m = _make(city_model)
    p = m.params
    mask = np.ones(20, bool)
    mask[::3] = False
    for uav, pd in _motion(dsm, 4, seed=1):
        t = m.step(uav, pd, mask)
        n_dev = m.n_gd + 20
        assert t.bs_rx_dbm.shape == (4, 9) and t.dev_rx_dbm.shape == (4, n_dev)
        assert t.connected.shape == (4, p.m_devices)
        absent = m.n_gd + np.nonzero(~mask)[0]
        assert not np.isin(t.connected, absent).any()
        assert np.all(np.isneginf(t.dev_rx_dbm[:, absent]))
        assert not t.dev_los[:, absent].any()
        # strongest first, and nobody unconnected is stronger than the weakest connected
        rx_conn = np.take_along_axis(t.dev_rx_dbm, np.maximum(t.connected, 0), axis=1)
        assert np.all(np.diff(rx_conn, axis=1) <= 1e-12)
        for i in range(4):
            others = np.setdiff1d(np.nonzero(t.dev_active)[0], t.connected[i])
            assert t.dev_rx_dbm[i, others].max() <= rx_conn[i, -1] + 1e-12
        assert np.all(t.split.sum(axis=1) <= p.power_budget + 1e-12)
        assert np.all((t.qos >= 0) & (t.qos <= 1)) and np.all(t.capacity_bps >= 0)
        assert np.all(t.serving == np.argmax(t.bs_rx_dbm, axis=1))
        assert np.all(np.isfinite(t.sinr_ub_db))


def test_with_split(city_model):
    dsm = city_model[0]
    m = _make(city_model)
    uav, pd = next(_motion(dsm, 1, seed=2))
    t = m.step(uav, pd)
    k = m.params.m_devices
    skewed = np.zeros((4, k))
    skewed[:, 0] = 1.0
    t2 = m.with_split(t, skewed)
    np.testing.assert_array_equal(t2.connected, t.connected)
    np.testing.assert_array_equal(t2.sinr_ub_db, t.sinr_ub_db)
    assert np.all(t2.link_sinr_db[:, 0] > t.link_sinr_db[:, 0])  # all power on the first link
    assert np.all(np.isneginf(t2.link_sinr_db[:, 1:]) | (t2.capacity_bps[:, 1:] == 0))
    np.testing.assert_allclose(t2.link_sinr_db[:, 0] - t.link_sinr_db[:, 0], 10 * np.log10(1.0 / t.split[:, 0]))
    # energy bookkeeping: all of Pw_ut used in both cases (plus a negligible received power)
    np.testing.assert_allclose(m.comm_power_w(t2), 10**2.3 * 1e-3, rtol=1e-4)
    np.testing.assert_allclose(m.comm_power_w(t), 10**2.3 * 1e-3 * t.connected_mask.any(axis=1), rtol=1e-4)
    t3 = m.step(uav, pd, split=skewed, advance_services=False)
    np.testing.assert_allclose(t3.capacity_bps, t2.capacity_bps)


def test_deterministic_and_shadowing(city_model):
    dsm = city_model[0]
    runs = []
    for params in (RadioParams(), RadioParams(), RadioParams(shadowing=True), RadioParams(shadowing=True)):
        m = _make(city_model, params=params)
        runs.append([m.step(u, p) for u, p in _motion(dsm, 3, seed=3)])
    for a, b in zip(runs[0], runs[1], strict=True):
        np.testing.assert_array_equal(a.capacity_bps, b.capacity_bps)
        np.testing.assert_array_equal(a.service, b.service)
    for a, b in zip(runs[2], runs[3], strict=True):
        np.testing.assert_array_equal(a.bs_pathloss_db, b.bs_pathloss_db)
    assert not np.allclose(runs[0][0].bs_pathloss_db, runs[2][0].bs_pathloss_db)


def test_slope_map_reuse_is_checked(city_model):
    dsm, ant, az, gd, maps = city_model
    with pytest.raises(ValueError, match="slope_map"):
        RadioModel(dsm, ant, az, gd[:-1], 20, slope_map=maps)


def test_uav_off_the_map_region(city_model):
    dsm, ant, az, gd, maps = city_model
    full = RadioModel(dsm, ant, az, gd, 0, slope_map=maps)
    part = RadioModel(dsm, ant, az, gd, 0, region_m=(100.0, 100.0, 200.0, 200.0))
    rng = np.random.default_rng(7)
    uav = np.column_stack([rng.uniform(0, 300, (30, 2)), rng.uniform(30, 120, 30)])
    a = full.los(uav, np.zeros((0, 3)), np.zeros(0, bool))
    b = part.los(uav, np.zeros((0, 3)), np.zeros(0, bool))
    assert np.mean(a[0] != b[0]) <= 0.01 and np.mean(a[1] != b[1]) <= 0.01
