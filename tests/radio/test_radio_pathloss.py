"""Path loss: TR 38.901 UMa (ns-3 vectors), TR 36.777 aerial (the reference table), guards on the
paper's typos, monotonicity, shadow fading."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cosim.radio.pathloss import (
    NOMINAL_H_BS,
    SCENARIOS,
    ShadowFading,
    aerial_los_db,
    aerial_nlos_db,
    fspl_db,
    p_los,
    pathloss_db,
    shadow_sigma_db,
)

# ns-3 three-gpp-propagation-loss-model-test-suite: UMa, h_BS 25, h_UT 1.5, 5 GHz; tolerance 5e-3 dB
NS3 = [(10, 72.9380, 82.5131), (100, 86.2362, 106.1356), (1000, 109.7252, 144.7641), (5000, 137.6794, 172.0753)]


@pytest.mark.parametrize(("d2", "los", "nlos"), NS3)
def test_38901_uma_ns3(d2, los, nlos):
    d3 = np.hypot(d2, 25.0 - 1.5)
    assert pathloss_db(d2, d3, 25.0, 1.5, 5.0, True, "UMa-AV") == pytest.approx(los, abs=5e-3)
    assert pathloss_db(d2, d3, 25.0, 1.5, 5.0, False, "UMa-AV") == pytest.approx(nlos, abs=5e-3)


# TR 36.777 at 2 GHz: (scenario, h_UT, d2D, d3D, LoS, NLoS, P_LoS, sigma_LoS); tolerances 1e-3 dB, 1e-4
AERIAL = [("UMa-AV", 30, 100, 100.125, 78.033, 92.302, 0.9685, 3.807),
          ("UMa-AV", 30, 1000, 1000.012, 100.021, 127.943, 0.6816, 3.807),
          ("UMa-AV", 60, 500, 501.224, 93.421, 111.556, 0.9069, 3.123),
          ("UMa-AV", 100, 1000, 1002.809, 100.047, 117.001, 0.8533, 2.398),
          ("UMa-AV", 120, 500, 508.945, 93.567, 106.076, 1.0, 2.102),
          ("UMi-AV", 60, 500, 502.494, 94.619, 118.607, 0.4258, 2.744),
          ("RMa-AV", 30, 1000, 1000.012, 102.186, 107.976, 0.9087, 3.659)]


@pytest.mark.parametrize(("sc", "h", "d2", "d3", "los", "nlos", "plos", "sigma"), AERIAL)
def test_36777_table(sc, h, d2, d3, los, nlos, plos, sigma):
    d3_got = np.hypot(d2, h - NOMINAL_H_BS[sc])
    assert d3_got == pytest.approx(d3, abs=1e-3)
    assert pathloss_db(d2, d3_got, NOMINAL_H_BS[sc], h, 2.0, True, sc) == pytest.approx(los, abs=1e-3)
    assert pathloss_db(d2, d3_got, NOMINAL_H_BS[sc], h, 2.0, False, sc) == pytest.approx(nlos, abs=1e-3)
    assert p_los(d2, h, sc) == pytest.approx(plos, abs=1e-4)
    assert shadow_sigma_db(h, True, sc) == pytest.approx(sigma, abs=1e-3)


def test_uma_av_35ghz_and_fspl():
    assert aerial_los_db(500.0, 60.0, 3.5) == pytest.approx(98.259, abs=1e-3)
    assert aerial_nlos_db(500.0, 60.0, 3.5) == pytest.approx(116.382, abs=1e-3)
    assert fspl_db(1.0, 2.0) == pytest.approx(38.462, abs=1e-3)


def test_paper_typo_71_guard():
    """As printed ("46 - 71 log10 H"), h = 60, d = 500 gives -195.6 dB; the standard's 7 log10 h_UT is positive."""
    printed = -17.5 + 20 * np.log10(40 * np.pi * 2.0 / 3) + (46 - 71 * np.log10(60)) * np.log10(500)
    assert printed == pytest.approx(-195.6, abs=0.1)
    assert aerial_nlos_db(500.0, 60.0, 2.0) > 100.0


def test_nlos_clamped_to_los():
    """UMa-AV's NLoS formula drops below LoS at short range (h 30, d 5: 45.89 vs 49.40 dB)."""
    raw = -17.5 + (46 - 7 * np.log10(30)) * np.log10(5) + 20 * np.log10(40 * np.pi * 2 / 3)
    assert raw == pytest.approx(45.89, abs=0.01)
    assert aerial_los_db(5.0, 30.0, 2.0) == pytest.approx(49.40, abs=0.01)
    assert aerial_nlos_db(5.0, 30.0, 2.0) == pytest.approx(49.40, abs=0.01)


def test_ground_fallback_below_aerial_range():
    d2, h = 300.0, 10.0
    d3 = np.hypot(d2, 25 - h)
    uma_ground_nlos = 13.54 + 39.08 * np.log10(d3) + 20 * np.log10(2.0) - 0.6 * (h - 1.5)
    got = pathloss_db(d2, d3, 25.0, h, 2.0, False, "UMa-AV")
    assert got == pytest.approx(max(uma_ground_nlos, pathloss_db(d2, d3, 25.0, h, 2.0, True, "UMa-AV")), abs=1e-9)
    assert p_los(d2, 10.0, "UMa-AV") < p_los(d2, 60.0, "UMa-AV")


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(SCENARIOS), st.booleans(), st.floats(1.5, 300.0), st.floats(1.0, 4000.0), st.floats(1.0, 800.0),
       st.sampled_from([0.9, 2.0, 3.5, 6.0]))
def test_pathloss_increases_with_distance(sc, los, h, d, step, fc):
    h_bs = NOMINAL_H_BS[sc]
    d2a, d2b = d, d + step
    a = pathloss_db(d2a, np.hypot(d2a, h - h_bs), h_bs, h, fc, los, sc)
    b = pathloss_db(d2b, np.hypot(d2b, h - h_bs), h_bs, h, fc, los, sc)
    assert a > 0
    assert b >= a - 1e-9
    assert pathloss_db(d2a, np.hypot(d2a, h - h_bs), h_bs, h, fc, False, sc) >= \
        pathloss_db(d2a, np.hypot(d2a, h - h_bs), h_bs, h, fc, True, sc) - 1e-9


@settings(max_examples=40, deadline=None)
@given(st.sampled_from(SCENARIOS), st.floats(1.5, 300.0), st.floats(0.0, 10000.0))
def test_p_los_is_a_probability(sc, h, d):
    p = float(p_los(d, h, sc))
    assert 0.0 <= p <= 1.0
    if sc == "UMa-AV" and h > 100:
        assert p == 1.0


def test_shadow_fading_seeded_and_correlated():
    a = ShadowFading((2000,), np.random.default_rng(7))
    b = ShadowFading((2000,), np.random.default_rng(7))
    sa = a.step(np.zeros(2000), 6.0)
    np.testing.assert_array_equal(sa, b.step(np.zeros(2000), 6.0))
    assert np.std(sa) == pytest.approx(6.0, rel=0.1)
    # not moving keeps the value; moving d_corr decorrelates to exp(-1)
    np.testing.assert_array_equal(a.step(np.zeros(2000), 6.0), sa)
    s2 = a.step(np.full(2000, 25.0), 6.0)
    assert np.corrcoef(sa, s2)[0, 1] == pytest.approx(np.exp(-1.0), abs=0.08)
    assert np.std(s2) == pytest.approx(6.0, rel=0.1)
