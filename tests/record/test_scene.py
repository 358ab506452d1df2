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


def test_static_scene_of_the_tiny_world(tiny_scenario, tmp_path):
    """A real (tiny) world: its two blocks, three sites, GDs and tasks, recorded and read back."""
    from cosim.config import load_scenario
    from cosim.record import Recorder
    from cosim.record.reader import LogReader
    from cosim.record.scene import static_scene_from_world
    from cosim.world.world import load_world, place_ground_devices, uav_tasks
    from tests.reference.synthetic_run import synthetic_ticks

    world = load_world(load_scenario(tiny_scenario))
    rng = np.random.default_rng(world.scenario.seed)
    gds = place_ground_devices(world, rng)
    start, dest = uav_tasks(world, rng)
    scene = static_scene_from_world(world, gds, start, dest)
    assert len(scene.bs_xyz) == world.sites.n_sites and len(scene.gd_xyz) == 10
    # the conftest DSM has blocks at x 20..60, y 20..60 (20 m) and x 130..170, y 120..180 (35 m)
    assert _covered(scene.building_boxes, world.dsm)[world.dsm.building_mask].all()
    assert sorted(set(scene.building_boxes[:, 5].round(1).tolist())) == [20.0, 35.0]
    path = tmp_path / "tiny.mcap"
    with Recorder(path, frame=world.frame, static=scene, flush_interval_s=None) as rec:
        for t in synthetic_ticks(3, scene, n_pd=5, m=2):
            rec.write_tick(t)
    with LogReader(path) as r:
        back = r.static()
        assert np.array_equal(back.building_boxes, scene.building_boxes)
        assert r.frame().lat0 == world.frame.lat0
        assert r.summary().ticks == 3
