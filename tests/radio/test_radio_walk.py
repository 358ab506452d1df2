"""The compiled per-link walk (CellWalker) against the numpy SegmentMarcher and the 0.25 m reference."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.radio.walk import CellWalker
from cosim.world.dsm import DSM
from tests.reference.los import SegmentMarcher, los_reference
from tests.reference.synthetic_city import manhattan_dsm, open_points


@pytest.fixture(scope="module")
def city() -> DSM:
    return manhattan_dsm(np.random.default_rng(11), size_m=300.0)


@pytest.fixture(scope="module")
def blocks() -> DSM:
    """Integer-height boxes on a 2 m grid with an offset origin: exact touches are representable."""
    rng = np.random.default_rng(7)
    s = np.zeros((120, 150), np.float32)
    for _ in range(40):
        y, x = rng.integers(0, 110), rng.integers(0, 140)
        s[y:y + rng.integers(2, 12), x:x + rng.integers(2, 12)] = rng.integers(4, 20)
    return DSM(s, np.zeros_like(s), -40.0, 10.0, 2.0)


def _ties(marcher: SegmentMarcher, a: np.ndarray, b: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """Links whose answer flips when the whole segment moves by +-eps in height (exact touches)."""
    up, down = np.array([0.0, 0.0, eps]), np.array([0.0, 0.0, -eps])
    return marcher.los(a + up, b + up) & ~marcher.los(a + down, b + down)


def _check(dsm: DSM, a: np.ndarray, b: np.ndarray, max_ties: float = 0.0) -> np.ndarray:
    """CellWalker == SegmentMarcher (both directions, with and without witnesses) except, up to the
    fraction ``max_ties``, at exact touches that float rounding decides either way; returns the LoS."""
    walker, marcher = CellWalker(dsm), SegmentMarcher(dsm)
    los, wit = walker.los_witness(a, b)
    assert np.array_equal(np.isnan(wit), los)
    for x, y, got in ((a, b, los), (b, a, walker.los(b, a))):
        diff = np.flatnonzero(got != marcher.los(x, y))
        assert len(diff) <= max_ties * len(x)
        # the batched marcher's rounding depends on the batch (clipping): re-test those links one by one
        alone = np.array([marcher.los(x[i:i + 1], y[i:i + 1])[0] for i in diff], bool)
        diff = diff[got[diff] != alone]
        assert np.all(_ties(marcher, x[diff], y[diff]))
    # a witness never changes the answer, also after a move (the walk tests each column one way)
    assert np.array_equal(walker.los(a, b, wit), los)
    assert np.array_equal(walker.los(a, b, marcher.los_witness(a, b)[1]), los)
    rng = np.random.default_rng(0)
    a2 = a + np.column_stack([rng.normal(0, 2, (len(a), 2)), np.zeros(len(a))])
    assert np.array_equal(walker.los(a2, b, wit), walker.los(a2, b))
    if max_ties == 0.0:
        assert np.array_equal(walker.los(a2, b), marcher.los(a2, b))
    return los


def test_random_segments(city):
    """Ends high or low, ascending and descending, many off the grid, short and vertical."""
    rng = np.random.default_rng(2)
    n = 20_000
    a = np.column_stack([rng.uniform(-60, 360, (n, 2)), rng.uniform(0, 60, n)])
    b = np.column_stack([a[:, :2] + rng.normal(0, 80, (n, 2)), rng.uniform(0, 60, n)])
    b[:200, :2] = a[:200, :2]  # vertical
    b[200:400, :2] = a[200:400, :2] + rng.uniform(-0.8, 0.8, (200, 2))  # within one or two cells
    b[400:600, 1] = a[400:600, 1]  # along x
    b[600:800, 0] = a[600:800, 0]  # along y
    los = _check(city, a, b)
    assert 0.1 < los.mean() < 0.9
    assert np.all(los[:200])
    assert np.mean(los[:3000] != los_reference(city, a[:3000], b[:3000])) <= 0.01


def test_uav_device_links(city):
    rng = np.random.default_rng(1)
    n = 5000
    dev = open_points(rng, city, n, 1.5)
    uav = np.column_stack([rng.uniform(-20, 320, (n, 2)), rng.uniform(30, 120, n)])
    los = _check(city, dev, uav)
    assert 0.02 < los.mean() < 0.98


def test_endpoint_cells_and_exact_touches(blocks):
    """Ends inside buildings (their own cells are not tested), on cell corners and edges, and lines
    exactly at a roof height (a touch blocks: surface >= line)."""
    rng = np.random.default_rng(3)
    n = 20_000
    s = blocks.surface_m
    ny, nx = s.shape
    x0, y0, r = blocks.x0_m, blocks.y0_m, blocks.res_m
    # cell corners, cell centres and random points, some off the grid
    kind = rng.integers(0, 3, (n, 4))
    g = rng.integers(-3, max(nx, ny) + 3, (n, 4)).astype(float)
    g += np.where(kind == 0, 0.0, np.where(kind == 1, 0.5, rng.uniform(0, 1, (n, 4))))
    ix = np.clip(g[:, 0].astype(int), 0, nx - 1)
    iy = np.clip(g[:, 1].astype(int), 0, ny - 1)
    roof = s[iy, ix].astype(float)
    za = np.where(rng.random(n) < 0.5, roof, rng.integers(0, 25, n).astype(float))  # on a roof, or integer
    zb = np.where(rng.random(n) < 0.3, za, rng.integers(0, 25, n).astype(float))  # horizontal at a roof height
    a = np.column_stack([x0 + g[:, 0] * r, y0 + g[:, 1] * r, za])
    b = np.column_stack([x0 + g[:, 2] * r, y0 + g[:, 3] * r, zb])
    b[:500, :2] = a[:500, :2]
    los = _check(blocks, a, b, max_ties=0.01)
    assert 0.1 < los.mean() < 0.9


def test_wall_touch():
    s = np.zeros((50, 50), np.float32)
    s[:, 25] = 20.0
    wall = DSM(s, np.zeros_like(s), 0.0, 0.0, 1.0)
    a = np.array([[5.5, 10.5, 20.0], [5.5, 10.5, 20.0], [25.5, 10.5, 1.0], [5.5, 10.5, 19.0], [5.5, 10.5, 0.0]])
    b = np.array([[45.5, 10.5, 20.0], [45.5, 30.5, 20.000001], [45.5, 10.5, 100.0], [45.5, 10.5, 21.0],
                  [5.5, 10.5, 100.0]])
    assert _check(wall, a, b).tolist() == [False, True, True, False, True]


def test_los_pairs(city):
    """The pair form used by RadioModel: the same answers and witnesses as the per-segment form."""
    rng = np.random.default_rng(4)
    dev = open_points(rng, city, 60, 1.5)
    uav = np.column_stack([rng.uniform(-20, 320, (5, 2)), rng.uniform(30, 120, 5)])
    cols = np.flatnonzero(rng.random(60) < 0.7)
    walker = CellWalker(city)
    wit = np.full((5, 60), np.nan)
    los = np.zeros((5, 3 + 60), bool)
    walker.los_pairs(dev, cols, uav, wit, los, 3)
    a = np.broadcast_to(dev[cols][None], (5, len(cols), 3)).reshape(-1, 3)
    b = np.broadcast_to(uav[:, None], (5, len(cols), 3)).reshape(-1, 3)
    ref, ref_w = walker.los_witness(a, b)
    assert np.array_equal(los[:, 3 + cols].ravel(), ref)
    assert np.array_equal(wit[:, cols].ravel(), ref_w, equal_nan=True)
    assert not los[:, :3].any() and not np.delete(los[:, 3:], cols, axis=1).any()
    assert np.array_equal(los[:, 3 + cols].ravel(), SegmentMarcher(city).los(a, b))
    walker.los_pairs(dev, cols, uav + [1.0, 0.0, 0.0], wit, los, 3)  # with witnesses
    b2 = b + [1.0, 0.0, 0.0]
    assert np.array_equal(los[:, 3 + cols].ravel(), SegmentMarcher(city).los(a, b2))


@pytest.mark.parametrize("tile", [1, 3, 8, 32])
def test_tile_skipping_is_exact(city, tile):
    """Skipping column strips over low tiles never changes an answer (any tile size)."""
    rng = np.random.default_rng(5)
    n = 4000
    a = np.column_stack([rng.uniform(-30, 330, (n, 2)), rng.uniform(0, 50, n)])
    b = np.column_stack([rng.uniform(-30, 330, (n, 2)), rng.uniform(0, 120, n)])
    b[:300, 2] = a[:300, 2]  # level lines
    los = CellWalker(city, tile=tile).los(a, b)
    assert np.array_equal(los, CellWalker(city, tile=1).los(a, b))
    assert np.array_equal(los, SegmentMarcher(city).los(a, b))
