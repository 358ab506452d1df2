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


def test_compiled_utility_equals_numpy():
    """utility (compiled arithmetic, numpy exponentials) gives utility_numpy's numbers bit for bit."""
    from cosim.radio.qos import utility_numpy

    rng = np.random.default_rng(0)
    for t in range(600):
        shape = [(4, 4), (7,), (2, 3, 5), ()][t % 4]
        cap = rng.choice([0, 1e5, 1e6, 2e6, 5e6, 2e7, 1e8]) * rng.random(shape) * 3
        if t % 5 == 0 and np.ndim(cap):
            cap.flat[0] = -5.0
        if t % 9 == 0 and np.ndim(cap):
            cap.flat[-1] = np.nan
        svc = rng.integers(0, len(DEFAULT_SERVICES), shape)
        assert np.array_equal(utility(cap, svc), utility_numpy(cap, svc), equal_nan=True)
