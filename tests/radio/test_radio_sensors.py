"""Agricultural sensor links: BPSK BER (exact and the paper's bound), PLR, AoI."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cosim.radio.sensors import SensorNetwork, aoi_step, ber_bpsk, erfc, packet_loss, q_function

SINR_DB = np.array([0.0, 5.0, 10.0, 12.0])
BER_EXACT = [7.864960e-2, 5.953867e-3, 3.872108e-6, 9.006e-9]
BER_BOUND = [1.839397e-1, 2.116461e-2, 2.269996e-5]
PLR_1000 = [1.0, 0.99745, 3.865e-3, 9.006e-6]


def test_ber_rows():
    g = 10 ** (SINR_DB / 10)
    np.testing.assert_allclose(ber_bpsk(g), BER_EXACT, rtol=1e-3)  # table printed to 4-7 digits
    np.testing.assert_allclose(ber_bpsk(g[:3], "chernoff"), BER_BOUND, rtol=1e-6)
    ratio = ber_bpsk(g[:3], "chernoff") / ber_bpsk(g[:3])
    assert np.all((ratio > 2.3) & (ratio < 5.9))  # the bound is 2.3-5.9x too high over 0-10 dB


def test_plr_rows_and_stability():
    plr = packet_loss(ber_bpsk(10 ** (SINR_DB / 10)), 1000)
    np.testing.assert_allclose(plr, PLR_1000, rtol=1e-3)
    tiny = 1e-17  # 1 - (1 - BER)^L underflows to 0 in the naive form
    assert 1 - (1 - tiny) ** 1000 == 0.0
    assert packet_loss(tiny, 1000) == pytest.approx(1e-14, rel=1e-9)


def test_erfc_and_q():
    xs = np.array([0.0, 0.3, 1.0, 2.5, 5.0, 10.0])
    np.testing.assert_allclose(erfc(xs), [math.erfc(x) for x in xs], rtol=1e-15)
    assert q_function(0.0) == pytest.approx(0.5)
    assert q_function(1.959963985) == pytest.approx(0.025, rel=1e-8)


def test_aoi_sequence():
    a = 1
    seq = []
    for s in [0, 0, 1, 0, 0, 0, 1, 1]:
        a = int(aoi_step(a, bool(s), aoi_max=100))
        seq.append(a)
    assert seq == [2, 3, 1, 2, 3, 4, 1, 1]
    assert np.mean(seq) == pytest.approx(2.125)
    assert aoi_step(np.array([5, 5]), np.array([False, False]), aoi_max=5).tolist() == [5, 5]
    assert aoi_step(np.array([3, 3]), np.array([False, True]), 9, due=np.array([False, True])).tolist() == [3, 1]


def _net(seed: int, n: int = 30, aoi_max: float = 20.0) -> SensorNetwork:
    rng = np.random.default_rng(seed)
    xyz = np.column_stack([rng.uniform(0, 500, (n, 2)), np.ones(n)])
    return SensorNetwork(xyz, rng.integers(0, 2, n), np.array([1.0, 3.0]), aoi_max, rng, m_per_uav=4)


def test_sensor_network_update_instants_and_reset():
    net = _net(0)
    strong = np.full((1, 30), -60.0)  # every packet gets through
    weak = np.full((1, 30), -200.0)  # none does
    counts = np.zeros(30)
    for _ in range(60):
        out = net.step(1.0, weak, -100.0)
        counts += out["due"]
        assert not out["success"].any()
    # type 0 updates every second, type 1 every 3 s
    np.testing.assert_array_equal(counts, np.where(net.sensor_type == 0, 60, 20))
    assert np.all(net.aoi == 20.0)  # capped at AoI_max
    out = net.step(1.0, strong, -100.0)
    served = out["success"]
    assert served.sum() <= 4  # at most m per UAV and tick
    assert np.all(out["aoi"][served] == 1)
    assert np.all(out["aoi"][out["due"] & ~served] == 20.0)


def test_sensor_network_deterministic():
    g = np.random.default_rng(9).uniform(-130, -90, (2, 30))
    a, b = _net(3), _net(3)
    for _ in range(10):
        oa, ob = a.step(1.0, g, -100.0), b.step(1.0, g, -100.0)
        for k in oa:
            np.testing.assert_array_equal(oa[k], ob[k])
