"""Link budget pieces: noise, SINR, association, power split, IoT SINR, capacity."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cosim.radio.links import (
    associate,
    capacity_bps,
    iot_sinr,
    lin_to_db,
    noise_dbm,
    power_split,
    serving_sinr,
)


def test_noise():
    assert noise_dbm(10e6) == pytest.approx(-103.975, abs=1e-3)
    assert noise_dbm(10e6, 9.0) == pytest.approx(-94.975, abs=1e-3)
    assert noise_dbm(1.0) == pytest.approx(-173.98, abs=0.01)


def test_capacity_vector():
    # 1 MHz at 10 dB: 3.4594 Mbit/s (tolerance 1e-4 Mbit/s)
    assert capacity_bps(10.0, 1e6) / 1e6 == pytest.approx(3.4594, abs=1e-4)
    assert capacity_bps(0.0, 1e6) == 0.0


def test_softmax_split_vector():
    np.testing.assert_allclose(power_split(np.array([0.0, 1.0, 2.0]), 0.9), [0.0810, 0.2203, 0.5987], atol=1e-4)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-30, 30), min_size=1, max_size=8), st.floats(0.01, 5.0), st.integers(0, 255))
def test_split_sums_to_epsilon(logits, eps, bits):
    z = np.array(logits)
    mask = np.array([(bits >> i) & 1 == 1 for i in range(len(z))])
    d = power_split(z, eps, mask)
    assert np.all(d >= 0)
    assert np.all(d[~mask] == 0)
    assert d.sum() == pytest.approx(eps if mask.any() else 0.0, rel=1e-9, abs=1e-12)


def test_serving_sinr_hand_case():
    rx = np.array([[-60.0, -70.0, -80.0]])
    s, sinr = serving_sinr(rx, -90.0)
    expect = 1e-6 / (1e-7 + 1e-8 + 1e-9)
    assert s[0] == 0
    assert sinr[0] == pytest.approx(expect, rel=1e-12)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-130, -40), min_size=1, max_size=10), st.floats(-130, -40), st.floats(-110, -80))
def test_adding_an_interferer_never_raises_sinr(rx, extra, noise):
    _, a = serving_sinr(np.array([rx]), noise)
    _, b = serving_sinr(np.array([rx + [extra]]), noise)
    strongest = max(rx)
    if extra <= strongest:  # stays an interferer
        assert b[0] <= a[0] * (1 + 1e-12)


def test_associate_top_m_strongest_first():
    rx = np.array([[-80.0, -60.0, -90.0, -70.0, -50.0], [-50.0, -60.0, -70.0, -80.0, -90.0]])
    active = np.array([True, True, True, True, False])
    idx, mask = associate(rx, active, 3)
    np.testing.assert_array_equal(idx, [[1, 3, 0], [0, 1, 2]])
    assert mask.all()
    idx, mask = associate(rx, np.array([False, True, False, False, False]), 3)
    np.testing.assert_array_equal(idx, [[1, -1, -1], [1, -1, -1]])
    np.testing.assert_array_equal(mask, [[True, False, False]] * 2)
    idx, mask = associate(rx[:, :2], np.ones(2, bool), 4)  # fewer devices than m
    assert idx.shape == (2, 4) and mask.sum() == 4


def test_associate_ties_and_non_finite_powers():
    """Ties go to the lower index; -inf (absent) and inactive devices never connect; +inf ranks first and NaN
    last, and neither connects (the slot stays -1, False)."""
    rx = np.array([[-80.0, -70.0, -80.0, -np.inf, -60.0, -90.0],
                   [np.inf, -70.0, np.nan, -70.0, -75.0, -50.0]])
    active = np.array([True, True, True, True, True, False])
    idx, mask = associate(rx, active, 4)
    np.testing.assert_array_equal(idx, [[4, 1, 0, 2], [-1, 1, 3, 4]])
    np.testing.assert_array_equal(mask, [[True] * 4, [False, True, True, True]])
    idx, mask = associate(np.zeros((2, 0)), np.zeros(0, bool), 2)  # no devices
    assert idx.shape == (2, 2) and (idx == -1).all() and not mask.any()


def test_iot_sinr_hand_case():
    # 1 UAV, 3 devices; gains -100, -110, -120 dB; UAV 23 dBm split (0.6, 0.4) over devices 0, 1;
    # device 2 (unconnected, 23 dBm) interferes
    g = np.array([[-100.0, -110.0, -120.0]])
    conn = np.array([[0, 1]])
    mask = np.ones((1, 2), bool)
    split = np.array([[0.6, 0.4]])
    sinr, interf = iot_sinr(g, conn, mask, split, np.ones(3, bool), 23.0, 23.0, -100.0)
    p = 10 ** 2.3
    i = p * 1e-12
    assert interf[0] == pytest.approx(i, rel=1e-12)
    np.testing.assert_allclose(sinr[0], [0.6 * p * 1e-10 / (i + 1e-10), 0.4 * p * 1e-11 / (i + 1e-10)], rtol=1e-12)
    # an inactive device does not interfere
    sinr2, interf2 = iot_sinr(g, conn, mask, split, np.array([True, True, False]), 23.0, 23.0, -100.0)
    assert interf2[0] == 0.0 and np.all(sinr2 > sinr)


def test_lin_to_db():
    assert lin_to_db(10.0) == pytest.approx(10.0)
    assert lin_to_db(0.0) == -np.inf


def test_associate_equals_the_stable_argsort():
    """The compiled top-m selection orders like np.argsort(-rx, kind="stable"): ties, -inf, +inf, NaN."""
    from tests.reference.links import associate as associate_numpy

    rng = np.random.default_rng(0)
    for t in range(3000):
        n_uav, n_dev, m = int(rng.integers(1, 6)), int(rng.integers(0, 30)), int(rng.integers(1, 8))
        rx = rng.normal(-80, 10, (n_uav, n_dev))
        if t % 3 == 0:
            rx = np.round(rx / 5) * 5  # ties
        rx[rng.random(rx.shape) < 0.2] = -np.inf
        if t % 5 == 0:
            rx[rng.random(rx.shape) < 0.1] = np.inf
        if t % 7 == 0:
            rx[rng.random(rx.shape) < 0.1] = np.nan
        act = rng.random(n_dev) < 0.8
        (i1, m1), (i2, m2) = associate(rx, act, m), associate_numpy(rx, act, m)
        assert np.array_equal(i1, i2) and np.array_equal(m1, m2)
