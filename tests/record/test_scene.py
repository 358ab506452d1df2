"""DSM -> building boxes for the static scene."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.record.scene import boxes_from_dsm
from cosim.world.dsm import DSM


def _dsm(surface: np.ndarray, res: float = 1.0, ground: float = 0.0) -> DSM:
    return DSM(surface.astype(np.float32), np.full(surface.shape, ground, np.float32), 100.0, -50.0, res)


def _covered(boxes: np.ndarray, dsm: DSM) -> np.ndarray:
    xs, ys = dsm.cell_centres()
    gx, gy = np.meshgrid(xs, ys)
    inside = np.zeros(gx.shape, bool)
    for x0, y0, _z0, x1, y1, _z1 in boxes:
        inside |= (gx >= x0) & (gx <= x1) & (gy >= y0) & (gy <= y1)
    return inside


def test_two_blocks_are_boxed_tightly():
    s = np.zeros((60, 80))
    s[5:15, 10:30] = 20.0  # rows = y (south-up)
    s[40:50, 50:55] = 35.0
    s = s + 2.0
    dsm = DSM(s.astype(np.float32), np.full(s.shape, 2.0, np.float32), 100.0, -50.0, 1.0)
    boxes = boxes_from_dsm(dsm, max_boxes=50, tile_m=40.0)  # one 40 m tile per block
    assert boxes.shape == (2, 6)
    assert boxes[0].tolist() == [110.0, -45.0, 2.0, 130.0, -35.0, 22.0]
    assert boxes[1].tolist() == [150.0, -10.0, 2.0, 155.0, 0.0, 37.0]
    assert len(boxes_from_dsm(dsm, max_boxes=50, tile_m=4.0)) == 3 * 6 + 3 * 2  # 4-cell tiles the blocks touch
    assert len(boxes_from_dsm(dsm, max_boxes=1, tile_m=4.0)) == 1  # doubled until one tile holds both


def test_bounded_count_covers_every_building_cell():
    rng = np.random.default_rng(3)
    s = np.zeros((300, 400))
    for _ in range(120):
        y, x = rng.integers(0, 290), rng.integers(0, 390)
        s[y:y + rng.integers(3, 10), x:x + rng.integers(3, 10)] = rng.uniform(5, 60)
    dsm = _dsm(s, res=2.0)
    for cap in (500, 60, 7):
        boxes = boxes_from_dsm(dsm, max_boxes=cap)
        assert 0 < len(boxes) <= cap
        if cap >= 60:  # not truncated: every building cell inside a box, boxes reach its height
            assert _covered(boxes, dsm)[dsm.building_mask].all()
            assert boxes[:, 5].max() == pytest.approx(float(s.max()))
        assert (boxes[:, 3] > boxes[:, 0]).all() and (boxes[:, 4] > boxes[:, 1]).all()
        assert (boxes[:, 5] >= boxes[:, 2] + 2.5).all()


def test_no_buildings_no_boxes_and_bad_cap():
    dsm = _dsm(np.ones((20, 20)))
    assert boxes_from_dsm(dsm).shape == (0, 6)
    with pytest.raises(ValueError):
        boxes_from_dsm(dsm, max_boxes=0)
