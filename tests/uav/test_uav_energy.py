"""UAV energy: Zeng's rotary-wing model against the reference vectors, the paper's printed model and
where it breaks, the battery meter, kinematics."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cosim.uav.energy import (
    UAV_TYPES,
    EnergyMeter,
    PaperParams,
    RotorParams,
    flight_power_w,
    max_endurance_speed,
    max_range_speed,
    paper_power_w,
    uav_type,
    zeng_power_w,
)
from cosim.uav.kinematics import clip_velocity, integrate

ZENG = {0: 168.484, 5: 143.595, 10: 126.017, 12: 127.792, 15: 138.535, 18: 158.960, 20: 178.289, 30: 356.280}


def test_zeng_parameters():
    p = RotorParams()
    assert p.p0_w == pytest.approx(79.856, abs=1e-3)
    assert p.pi_w == pytest.approx(88.628, abs=1e-3)
    assert p.v0 == pytest.approx(4.029, abs=1e-3)
    assert p.hover_w == pytest.approx(168.484, abs=1e-3)
    assert p.p0_w / p.hover_w == pytest.approx(0.47, abs=0.01)  # the paper has no profile power at all


@pytest.mark.parametrize(("v", "w"), sorted(ZENG.items()))
def test_zeng_power_table(v, w):
    assert zeng_power_w(float(v)) == pytest.approx(w, abs=1e-3)


def test_optimal_speeds():
    v_me, v_mr = max_endurance_speed(), max_range_speed()
    assert v_me == pytest.approx(10.212, abs=1e-3)
    assert zeng_power_w(v_me) == pytest.approx(125.991, abs=1e-3)
    assert v_mr == pytest.approx(18.294, abs=1e-3)
    assert zeng_power_w(v_mr) / v_mr == pytest.approx(8.828, abs=1e-3)


def test_zeng_induced_asymptote():
    """Zeng's induced term tends to P_i v0 / V: 17.837 W exact vs 17.852 W from the asymptote at 20 m/s."""
    p = RotorParams()
    parasite = 0.5 * p.d0 * p.rho * p.solidity * p.area_m2 * 20.0**3
    induced = zeng_power_w(20.0) - p.p0_w * (1 + 3 * 400 / p.u_tip**2) - parasite
    assert induced == pytest.approx(17.837, abs=1e-3)
    assert p.pi_w * p.v0 / 20.0 == pytest.approx(17.852, abs=1e-3)


def test_climb_adds_weight_times_vz():
    t = uav_type("quad-2kg")
    base = flight_power_w(np.array([6.0, 8.0, 0.0]), t)
    assert base == pytest.approx(zeng_power_w(10.0), abs=1e-9)
    assert flight_power_w(np.array([6.0, 8.0, 2.0]), t) - base == pytest.approx(20.0 * 2.0, abs=1e-9)
    assert flight_power_w(np.array([6.0, 8.0, -2.0]), t) == pytest.approx(base, abs=1e-9)


# the paper's model, unit-corrected (m = 2 kg, 4 rotors of R = 0.12 m, eta = 0.7, C_d 1, A_surf 0.05 m^2)
PAPER = PaperParams(mass_kg=2.0)


def test_paper_model_breakdown():
    hover = paper_power_w(np.zeros(3), PAPER)
    assert hover == pytest.approx(186.0, abs=1.0)
    # pure vertical flight: the induced term vanishes, 40 W against 186 W hover
    assert paper_power_w(np.array([0.0, 0.0, 2.0]), PAPER) == pytest.approx(40.0, abs=1.0)
    # c2 / |v| is only valid well above v0: at 5 m/s it gives 266 W, above hover
    assert paper_power_w(np.array([5.0, 0.0, 0.0]), PAPER) == pytest.approx(266.0, abs=1.0)
    # and it jumps at v_th
    below = paper_power_w(np.array([PAPER.v_th * 0.999, 0.0, 0.0]), PAPER)
    above = paper_power_w(np.array([PAPER.v_th * 1.001, 0.0, 0.0]), PAPER)
    assert abs(above - below) > 100.0
    # Zeng's model is continuous there
    assert abs(zeng_power_w(0.999) - zeng_power_w(1.001)) < 0.1


def test_paper_model_as_printed():
    """As printed: m g^1.5 instead of (m g)^1.5, a drag force c1 |v|^2 for a power, c2 = m^2 / ..."""
    printed = paper_power_w(np.zeros(3), PAPER, printed=True)
    assert printed == pytest.approx(2.0 * 9.80665**1.5 / (np.sqrt(2 * 1.225 * PAPER.a_uav_m2) * 0.7), rel=1e-12)
    assert printed < 0.7 * paper_power_w(np.zeros(3), PAPER)
    # the climb term m g |v| charges level flight as if climbing: 10 m/s level costs 196 W of "climb"
    level = paper_power_w(np.array([10.0, 0.0, 0.0]), PAPER, printed=True)
    assert level > 2.0 * 9.80665 * 10.0


def test_types():
    assert "quad-2kg" in UAV_TYPES
    t = uav_type("quad-2kg")
    assert t.mass_kg == pytest.approx(2.039, abs=1e-3)
    assert t.battery_j / zeng_power_w(0.0) / 60 == pytest.approx(35.6, abs=0.1)  # 100 Wh hovers ~35.6 min
    with pytest.raises(ValueError, match="quad-2kg"):
        uav_type("nope")
    with pytest.raises(ValueError):
        flight_power_w(np.zeros(3), t, "bogus")


def test_meter_bookkeeping():
    t = uav_type("quad-2kg")
    m = EnergyMeter(2, t)
    v = np.array([[10.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    e = m.step(v, 2.0, comm_power_w=np.array([0.2, 0.0]))
    np.testing.assert_allclose(e, [2 * (zeng_power_w(10.0) + 10.0 + 0.2), 2 * (zeng_power_w(0.0) + 10.0)])
    np.testing.assert_allclose(m.ec_j, m.ec_cmp + m.ec_comm + m.ec_fly)
    np.testing.assert_allclose(m.battery_j, t.battery_j - m.ec_j)
    m.step(v, 5.0, active=np.array([False, True]))
    assert m.ec_j[0] == pytest.approx(e[0])
    m.recharge(np.array([True, False]))
    assert m.ec_j[0] == 0.0 and m.soc[0] == 1.0 and m.ec_j[1] > 0
    with pytest.raises(ValueError):
        m.step(v, -1.0)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(-25, 25), st.floats(-25, 25), st.floats(-6, 6), st.floats(0, 5), st.floats(0, 2)),
                min_size=1, max_size=20), st.sampled_from(["zeng", "paper"]))
def test_energy_non_decreasing(steps, model):
    m = EnergyMeter(1, uav_type("quad-2kg"), model)
    prev = 0.0
    for vx, vy, vz, dt, comm in steps:
        m.step(np.array([[vx, vy, vz]]), dt, comm)
        assert m.ec_j[0] >= prev
        prev = m.ec_j[0]
    assert m.battery_j[0] == pytest.approx(m.type.battery_j - prev)


def test_kinematics():
    v = clip_velocity(np.array([[30.0, 40.0, 9.0], [3.0, 4.0, -1.0]]), 20.0, 5.0)
    np.testing.assert_allclose(v, [[12.0, 16.0, 5.0], [3.0, 4.0, -1.0]])
    p, clipped = integrate(np.array([[0.0, 0.0, 50.0], [100.0, 100.0, 50.0]]), v, 1.0, (0, 0, 105, 105), (30, 52))
    np.testing.assert_allclose(p, [[12.0, 16.0, 52.0], [103.0, 104.0, 49.0]])
    np.testing.assert_array_equal(clipped, [True, False])
