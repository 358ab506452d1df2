"""BS antenna: TR 38.901 element pattern, normalised UPA, tilt, against the reference test vectors
(../shared/reference/radio-and-energy.md section 2). The pattern in angle form (tests/reference/antenna.py) is
checked on the standard's values; the product's compiled ``gain_and_distance`` on the integrated vectors and
against the angle form on random geometry."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cosim.radio.antenna import PanelSpec, SectorAntennas
from cosim.radio.links import noise_dbm
from cosim.radio.pathloss import pathloss_db
from tests.reference.antenna import (
    array_gain_db,
    element_gain_dbi,
    gain_dbi,
    global_to_local,
    local_angles,
    upa_array_factor,
)

# (theta, phi) -> dBi, tolerance 1e-4 dB
ELEMENT = [((90, 0), 8.0), ((90, 32.5), 5.0), ((90, 65), -4.0), ((90, 90), -15.0059), ((90, 120), -22.0),
           ((90, 150), -22.0), ((90, 180), -22.0), ((100, 0), 7.7160), ((102, 0), 7.5910), ((120, 30), 2.8876),
           ((150, 60), -12.4497), ((180, 0), -15.0059)]


@pytest.mark.parametrize(("angles", "gain"), ELEMENT)
def test_element_gain_table(angles, gain):
    assert element_gain_dbi(*angles) == pytest.approx(gain, abs=1e-4)


def test_element_phi_wraps():
    assert element_gain_dbi(90, 360 + 32.5) == pytest.approx(5.0, abs=1e-9)
    assert element_gain_dbi(90, -32.5) == pytest.approx(5.0, abs=1e-9)


def test_paper_printed_element_is_unbounded():
    """The paper drops the square and the |.|: at (60, -32.5) its form gives +19.54 dBi; ours stays <= 8."""
    def paper(theta, phi):
        a_v = -min(12 * (theta - 90) / 65, 30)
        a_h = -min(12 * phi / 65, 30)
        return 8 + a_v + a_h

    assert paper(60, -32.5) == pytest.approx(19.54, abs=0.01)
    assert element_gain_dbi(60, -32.5) < 8.0


def test_upa_array_factor_vectors():
    # 8x8 at lambda/2, normalised: 64 at boresight, 9.2398 one step off, 0.44597 at (80, 20); tolerance 1e-4 rel
    af = upa_array_factor(np.array([90, 90, 100, 80.0]), np.array([0, 10, 0, 20.0]))
    np.testing.assert_allclose(af, [64.0, 9.2398, 9.2398, 0.44597], rtol=1e-4)
    assert 10 * np.log10(af[0]) == pytest.approx(18.062, abs=1e-3)
    assert 10 * np.log10(af[1]) == pytest.approx(9.657, abs=1e-3)
    assert 10 * np.log10(af[3]) == pytest.approx(-3.507, abs=1e-3)


@pytest.mark.parametrize("phi", [14.4775, 30.0])
def test_upa_nulls(phi):
    assert upa_array_factor(90.0, phi) < 1e-6
    assert upa_array_factor(90.0, phi + 2.0) > 1e-3


def test_paper_unnormalised_form_double_counts():
    """The paper's |sum|^2 is 64x ours: 591.35 at its (10, 0) = our 9.2398 at (90, 10)."""
    m = np.arange(8)
    th = np.radians(10.0)
    psi = np.pi * (m[:, None] * np.sin(th) * np.cos(0.0) + m[None, :] * np.sin(th) * np.sin(0.0))
    paper = abs(np.exp(1j * psi).sum()) ** 2
    assert paper == pytest.approx(591.35, rel=1e-4)
    assert paper / 64 == pytest.approx(upa_array_factor(90.0, 10.0), rel=1e-6)


def test_boresight_total_gain_and_ns3_panels():
    assert PanelSpec().max_gain_dbi == pytest.approx(26.0618, abs=1e-4)
    ant = SectorAntennas(np.zeros((1, 3)), [90.0])  # boresight east
    g, d = ant.gain_and_distance(np.array([[100.0, 0.0, 0.0]]))
    assert g[0, 0] == pytest.approx(26.0618, abs=1e-4) and d[0, 0] == pytest.approx(100.0)
    # ns-3 test-uniform-planar-array.cc: 18.0 dB for 10x1 and 28.0 dB for 10x10 (element 8 dBi included)
    assert 8 + array_gain_db(90, 0, 10, 1) == pytest.approx(18.0, abs=1e-9)
    assert 8 + array_gain_db(90, 0, 10, 10) == pytest.approx(28.0, abs=1e-9)


def test_compass_boresight():
    ant = SectorAntennas(np.zeros((4, 3)), [0.0, 90.0, 180.0, 270.0])
    pts = np.array([[0, 100, 0], [100, 0, 0], [0, -100, 0], [-100, 0, 0.0]])  # N, E, S, W
    g, _ = ant.gain_and_distance(pts)
    assert np.all(np.argmax(g, axis=1) == np.arange(4))


@settings(max_examples=60, deadline=None)
@given(st.floats(0, 180), st.floats(-360, 360), st.floats(-180, 180), st.floats(-30, 60))
def test_rotation_matches_38901_formula(theta, phi, bearing, tilt):
    """The rotation-matrix frame equals eq. 7.1-7/7.1-8 (away from the local poles, where phi' is moot)."""
    ant = SectorAntennas(np.zeros((1, 3)), [90.0 - bearing], tilt)
    th, ph = np.radians(theta), np.radians(phi)
    p = np.array([[np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)]]) * 50.0
    t1, p1, _ = local_angles(ant, p)
    t2, p2 = global_to_local(theta, phi, bearing, tilt)
    assert t1[0, 0] == pytest.approx(float(t2), abs=1e-6)
    if 1e-3 < t2 < 180 - 1e-3:
        assert np.cos(np.radians(p1[0, 0] - p2)) == pytest.approx(1.0, abs=1e-9)


@settings(max_examples=80, deadline=None)
@given(st.floats(-500, 500), st.floats(-500, 500), st.floats(-100, 200), st.floats(0, 360), st.floats(-20, 45),
       st.sampled_from([None, 95.0, 102.0, 110.0]), st.integers(1, 10), st.integers(1, 10))
def test_gain_never_exceeds_maximum(x, y, z, az, tilt, etilt, rows, cols):
    spec = PanelSpec(rows, cols, etilt_deg=etilt)
    ant = SectorAntennas(np.zeros((1, 3)), [az], tilt, spec)
    g = ant.gain_and_distance(np.array([[x, y, z]]))[0][0, 0]
    assert g <= spec.max_gain_dbi + 1e-9
    assert np.isfinite(g)


# integrated one-site case: site (0, 0, 25), 8x8 panels, 46 dBm, UAV at (200, 100, 60), 10 MHz, NF 9.
# The reference gives the sectors as 30/150/270 deg counter-clockwise from x; in compass degrees
# (clockwise from north) that is 60/300/180.
SITE = np.array([[0.0, 0.0, 25.0]] * 3)
COMPASS = [60.0, 300.0, 180.0]
UAV = np.array([[200.0, 100.0, 60.0]])


@pytest.mark.parametrize(("tilt", "etilt", "gain", "sinr"), [
    (0.0, None, 18.6975, 44.634), (12.0, None, 11.1787, 31.425), (0.0, 102.0, 12.1961, 44.616)])
def test_integrated_one_site(tilt, etilt, gain, sinr):
    ant = SectorAntennas(SITE, COMPASS, tilt, PanelSpec(etilt_deg=etilt))
    theta, phi, d3 = local_angles(SectorAntennas(SITE, COMPASS), UAV)
    assert d3[0, 0] == pytest.approx(226.329, abs=1e-3)
    assert theta[0, 0] == pytest.approx(81.104, abs=1e-3)
    assert phi[0, 0] + 30.0 == pytest.approx(26.565, abs=1e-3)  # azimuth from x, seen from sector 30 deg
    pl = pathloss_db(np.hypot(200, 100), d3, 25.0, 60.0, 2.0, True, "UMa-AV")
    assert pl[0, 0] == pytest.approx(85.825, abs=1e-3)
    n = noise_dbm(10e6, 9.0)
    assert n == pytest.approx(-94.975, abs=1e-3)
    g, d = ant.gain_and_distance(UAV)
    g, d = g[0], d[0]
    assert d[0] == pytest.approx(226.329, abs=1e-3)
    np.testing.assert_allclose(g, gain_dbi(ant, UAV)[0], atol=1e-9)
    rx = 46.0 + g - pl[0]
    assert g[0] == pytest.approx(gain, abs=1e-3)
    assert np.argmax(rx) == 0
    lin = 10 ** (rx / 10)
    got = 10 * np.log10(lin[0] / (lin[1:].sum() + 10 ** (n / 10)))
    assert got == pytest.approx(sinr, abs=1e-3)
    if tilt == 0 and etilt is None:
        assert rx[0] == pytest.approx(-21.127, abs=1e-3)


def test_gain_and_distance_equals_the_angle_form():
    """The compiled gain_and_distance (direction cosines) gives the angle form's gain to rounding and the 3-D
    distance; a point at an antenna or straight above it gets a finite gain."""
    rng = np.random.default_rng(8)
    for t in range(300):
        n_ant, n_pt = int(rng.integers(1, 40)), int(rng.integers(1, 9))
        panel = PanelSpec(int(rng.integers(1, 9)), int(rng.integers(1, 9)), etilt_deg=None if t % 2 else 100.0)
        ant = SectorAntennas(rng.uniform(0, 800, (n_ant, 3)), rng.uniform(0, 360, n_ant),
                             rng.uniform(-10, 10, n_ant) if t % 3 else 0.0, panel)
        p = rng.uniform(-100, 900, (n_pt, 3))
        if t % 10 == 0:
            p[0] = ant.xyz_m[0]
        if t % 7 == 0:
            p[-1, :2] = ant.xyz_m[-1, :2]
        g, d = ant.gain_and_distance(p)
        assert np.all(np.isfinite(g)) and np.all(g <= panel.max_gain_dbi + 1e-9)
        np.testing.assert_allclose(d, np.linalg.norm(p[:, None, :] - ant.xyz_m[None], axis=-1), rtol=1e-12,
                                   atol=1e-9)
        far = d > 1e-6
        np.testing.assert_allclose(g[far], gain_dbi(ant, p)[far], atol=1e-9)
