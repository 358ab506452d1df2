"""DSM line of sight: the reference's wall cases, agreement of the fast methods with the 0.25 m
reference ray-march on random cities (at most 1 % of links may differ), and invariants."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cosim.radio.los import SlopeMap
from cosim.world.dsm import DSM
from tests.reference.los import SegmentMarcher, los_reference, slope_los
from tests.reference.synthetic_city import manhattan_dsm, open_points, rooftop_sites

MAX_MISMATCH = 0.01  # the budget: at most 1 % of links disagree with the reference


@pytest.fixture(scope="module")
def wall() -> DSM:
    s = np.zeros((800, 800), np.float32)
    s[:, 400:402] = 20.0  # a 20 m wall at x in [400, 402)
    return DSM(s, np.zeros_like(s), 0.0, 0.0, 1.0)


WALL_CASES = [((100, 400, 1.5), (700, 400, 100), True), ((100, 400, 1.5), (700, 400, 30), False),
              ((390, 400, 1.5), (700, 400, 60), False), ((100, 400, 1.5), (390, 400, 10), True),
              ((401, 400, 25), (700, 400, 60), True)]


@pytest.mark.parametrize(("a", "b", "los"), WALL_CASES)
def test_wall_cases(wall, a, b, los):
    a, b = np.array([a], float), np.array([b], float)
    assert los_reference(wall, a, b)[0] == los
    m = SegmentMarcher(wall)
    assert m.los(a, b)[0] == los
    assert m.los(b, a)[0] == los
    _, w = m.los_witness(a, b)
    assert m.los(a, b, w)[0] == los
    assert SlopeMap(wall, a).los(b)[0][0, 0] == los


def test_wall_endpoint_on_the_wall_is_skipped(wall):
    """An antenna standing in a wall cell below its top still sees over: its own cell is not tested."""
    a, b = np.array([[401.5, 300.5, 15.0]]), np.array([[700.0, 300.0, 100.0]])
    assert not los_reference(wall, a - [1.0, 0, 0], b)[0]  # one cell back, the next wall cell blocks
    assert not SegmentMarcher(wall).los(a - [1.0, 0, 0], b)[0]
    assert los_reference(wall, a, b)[0]
    assert SegmentMarcher(wall).los(a, b)[0]
    assert SlopeMap(wall, a).los(b)[0][0, 0]


@pytest.fixture(scope="module")
def city() -> DSM:
    return manhattan_dsm(np.random.default_rng(11), size_m=300.0)


def _uavs(rng: np.random.Generator, n: int, lo: float = -20.0, hi: float = 320.0) -> np.ndarray:
    return np.column_stack([rng.uniform(lo, hi, (n, 2)), rng.uniform(30.0, 120.0, n)])


def test_marcher_agrees_with_reference(city):
    rng = np.random.default_rng(1)
    n = 1500
    dev = open_points(rng, city, n, 1.5)
    uav = _uavs(rng, n)  # some UAVs off the grid: exercises clipping
    ref = los_reference(city, dev, uav)
    m = SegmentMarcher(city)
    fast, wit = m.los_witness(dev, uav)
    assert 0.02 < ref.mean() < 0.98  # both kinds present
    assert np.mean(fast != ref) <= MAX_MISMATCH
    assert np.all(np.isnan(wit) == fast)
    # the witness only saves time: with it, the same answer, also after a small move
    assert np.array_equal(m.los(dev, uav, wit), fast)
    dev2 = dev + np.column_stack([rng.normal(0, 1, (n, 2)), np.zeros(n)])
    uav2 = uav + np.column_stack([rng.normal(0, 8, (n, 2)), np.zeros(n)])
    assert np.array_equal(m.los(dev2, uav2, wit), m.los(dev2, uav2))


def test_marcher_general_segments(city):
    """Any segments: both ends high or low, descending, off the grid, short, vertical."""
    rng = np.random.default_rng(2)
    n = 1500
    a = np.column_stack([rng.uniform(-50, 350, (n, 2)), rng.uniform(0, 60, n)])
    b = np.column_stack([a[:, :2] + rng.normal(0, 80, (n, 2)), rng.uniform(0, 60, n)])
    b[:20, :2] = a[:20, :2]  # vertical
    b[20:40, :2] = a[20:40, :2] + rng.uniform(-0.8, 0.8, (20, 2))  # very short
    ref = los_reference(city, a, b)
    fast = SegmentMarcher(city).los(a, b)
    assert np.mean(fast != ref) <= MAX_MISMATCH
    assert np.all(fast[:20])


def test_slope_maps_agree_with_reference(city):
    rng = np.random.default_rng(3)
    ends = np.concatenate([open_points(rng, city, 4, 1.0), rooftop_sites(rng, city, 3, margin_m=20.0)])
    sm = SlopeMap(city, ends)
    uav = _uavs(rng, 400, 0.0, 300.0)
    fast, inside = sm.los(uav)
    assert inside.all()
    a = np.repeat(ends[None], len(uav), axis=0).reshape(-1, 3)
    b = np.repeat(uav[:, None], len(ends), axis=1).reshape(-1, 3)
    ref = los_reference(city, a, b).reshape(len(uav), len(ends))
    assert 0.02 < ref.mean() < 0.98
    assert np.mean(fast != ref) <= MAX_MISMATCH
    assert np.mean(SlopeMap(city, ends, assign="max").los(uav)[0] != ref) <= MAX_MISMATCH
    # a sub-region map gives the same answers inside it and says which points are off it
    sub = SlopeMap(city, ends, region_m=(50.0, 60.0, 250.0, 240.0))
    got, ins = sub.los(uav)
    assert np.array_equal(ins, (uav[:, 0] >= 50) & (uav[:, 0] < 250) & (uav[:, 1] >= 60) & (uav[:, 1] < 240))
    assert np.mean(got[ins] != ref[ins]) <= MAX_MISMATCH


def test_map_lookup_monotone_in_height(city):
    """LoS from a fixed ground point is monotone in the far end's height."""
    rng = np.random.default_rng(4)
    e = open_points(rng, city, 1, 1.0)
    sm = SlopeMap(city, e)
    xy = rng.uniform(0, 300, (500, 2))
    zs = np.linspace(20, 150, 14)
    vis = np.stack([sm.los(np.column_stack([xy, np.full(500, z)]))[0][:, 0] for z in zs], axis=1)
    assert np.all(np.diff(vis.astype(int), axis=1) >= 0)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-30, 330), min_size=4, max_size=4), st.floats(0.5, 50), st.floats(0.5, 130))
def test_marcher_symmetric(city, xy, za, zb):
    """a -> b and b -> a agree (ends above the open ground, so no exact ties with the surface)."""
    a = np.array([[xy[0], xy[1], za]])
    b = np.array([[xy[2], xy[3], zb]])
    m = SegmentMarcher(city)
    assert m.los(a, b)[0] == m.los(b, a)[0]


def test_slope_map_save_load(city, tmp_path, wall):
    rng = np.random.default_rng(5)
    ends = open_points(rng, city, 2, 1.0)
    sm = SlopeMap(city, ends, region_m=(10.0, 20.0, 200.0, 290.0))
    sm.save(tmp_path / "maps.npz")
    back = SlopeMap.load(tmp_path / "maps.npz", city)
    uav = _uavs(rng, 100, 0.0, 300.0)
    for x, y in zip(sm.los(uav), back.los(uav), strict=True):
        np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError, match="another DSM"):
        SlopeMap.load(tmp_path / "maps.npz", wall)


def test_slope_map_kernel_equals_numpy(city):
    """The compiled lookup gives the numpy form's answers (with and without given distances)."""
    rng = np.random.default_rng(6)
    ends = np.concatenate([open_points(rng, city, 4, 1.0), rooftop_sites(rng, city, 3, margin_m=20.0)])
    for region in (None, (50.0, 60.0, 250.0, 240.0)):
        sm = SlopeMap(city, ends, region_m=region)
        uav = _uavs(rng, 3000)
        uav[:20, 0] = 50.0  # on the block's edges
        uav[20:40, 1] = 240.0
        ref, ref_in = slope_los(sm, uav)
        got, got_in = sm.los(uav)
        assert np.array_equal(got, ref) and np.array_equal(got_in, ref_in)
        d = np.hypot(uav[:, None, 0] - ends[None, :, 0], uav[:, None, 1] - ends[None, :, 1])
        assert np.array_equal(sm.los(uav, d)[0], ref)
