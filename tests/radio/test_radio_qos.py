"""QoS utilities and the seeded service-type process."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cosim.radio.qos import DEFAULT_SERVICES, ServiceProcess, utility


@settings(max_examples=60, deadline=None)
@given(st.floats(0, 1e9), st.floats(0, 1e8), st.integers(0, len(DEFAULT_SERVICES) - 1))
def test_utility_monotone_and_bounded(c, dc, s):
    u1, u2 = utility(c, s), utility(c + dc, s)
    w = DEFAULT_SERVICES[s].weight
    assert 0.0 <= u1 <= u2 + 1e-12 <= w + 1e-12


def test_utility_half_at_reference_rate():
    for i, s in enumerate(DEFAULT_SERVICES):
        assert utility(s.rate_bps, i) == pytest.approx(0.5 * s.weight, abs=2e-3)  # logistic: 0.4988 at slope 6
        assert utility(0.0, i) == pytest.approx(0.0, abs=1e-12)
    # inelastic: little value well below the rate, elastic: concave from the start
    video = [s.name for s in DEFAULT_SERVICES].index("video")
    tele = [s.name for s in DEFAULT_SERVICES].index("telemetry")
    assert utility(0.25 * DEFAULT_SERVICES[video].rate_bps, video) < 0.05
    assert utility(0.25 * DEFAULT_SERVICES[tele].rate_bps, tele) > 0.15


def test_service_process_seeded_and_stationary():
    a = ServiceProcess(5000, np.random.default_rng(1))
    b = ServiceProcess(5000, np.random.default_rng(1))
    for _ in range(20):
        np.testing.assert_array_equal(a.step(), b.step())
    freq = np.bincount(a.types, minlength=len(a.probs)) / 5000
    np.testing.assert_allclose(freq, a.probs, atol=0.03)
    frozen = ServiceProcess(50, np.random.default_rng(2), p_switch=0.0)
    t0 = frozen.types.copy()
    frozen.step()
    np.testing.assert_array_equal(frozen.types, t0)
    with pytest.raises(ValueError):
        ServiceProcess(3, np.random.default_rng(0), probs=(0.5, 0.5))


def test_utility_formulas_on_arrays():
    """Elastic w (1 - 2^(-C/r)), inelastic w (sigma(a (C/r - 1)) - sigma(-a)) / (1 - sigma(-a)), per link; negative
    capacities count as 0, NaN stays NaN."""
    rng = np.random.default_rng(0)
    cap = rng.uniform(0, 3e7, (4, 5))
    cap[0, 0], cap[0, 1] = -5.0, np.nan
    svc = rng.integers(0, len(DEFAULT_SERVICES), (4, 5))
    want = np.empty(cap.shape)
    for i, c in np.ndenumerate(cap):
        s = DEFAULT_SERVICES[svc[i]]
        x = max(c, 0.0) / s.rate_bps if c == c else c
        if s.elastic:
            want[i] = s.weight * (1.0 - 2.0 ** -x)
        else:
            sig = 1.0 / (1.0 + np.exp(-s.steepness * (x - 1.0)))
            s0 = 1.0 / (1.0 + np.exp(s.steepness))
            want[i] = s.weight * (sig - s0) / (1.0 - s0)
    got = utility(cap, svc)
    assert got.shape == cap.shape and got[0, 0] == 0.0 and np.isnan(got[0, 1])
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
