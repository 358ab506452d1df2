"""``GatherPacker``: a tick packed from the simulation's arrays equals the record built field by field, packed by
``TickPacker`` and unpacked (the writer process's view), and it refuses what does not fit."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.record import TickRecord
from cosim.record.gather import GatherPacker
from cosim.record.sink import TickPacker, unpack_tick
from tests.conftest import assert_same_record


def _inputs(rng, n=4, m=5, n_pd=7, g=3, a=8, dtypes=(np.float64, np.int64)):
    f, i = dtypes
    mask = rng.random(n_pd) < 0.6
    slots = np.nonzero(mask)[0].astype(np.int64)
    n_dev = g + n_pd
    dev_map = np.concatenate([np.arange(g), np.full(n_pd + 1, -1)]).astype(np.int64)
    dev_map[g + slots] = g + np.arange(len(slots))
    cm = rng.random((n, m)) < 0.5
    return dict(pos=rng.normal(size=(n, 3)).astype(f), vel=rng.normal(size=(n, 3)).astype(f),
                soc=rng.random(n).astype(f), ec=rng.random(n).astype(f) * 1e4, pd_all=rng.normal(size=(n_pd, 3)),
                slots=slots, ids=rng.integers(0, 2**32, len(slots)), gd=rng.normal(size=(g, 3)),
                serving=rng.integers(-1, 9, n).astype(i), sinr=rng.normal(size=n) * 10,
                connected=rng.integers(0, n_dev, (n, m)).astype(i), cm=cm, dev_map=dev_map,
                cap=rng.random((n, m)) * 1e6, split=rng.random((n, m)),
                action=rng.normal(size=(n, a)).astype(np.float32),
                r=rng.normal(size=n), r_hat=rng.random(n), qos=rng.random(n))


def _reference(x, modes):
    return TickRecord(t_s=2.0, step=2, uav_pos=x["pos"], uav_vel=x["vel"], uav_battery_frac=x["soc"],
                      uav_energy_j=x["ec"], uav_mode=np.array(modes, dtype=object), pd_xyz=x["pd_all"][x["slots"]],
                      pd_ids=x["ids"], gd_xyz=x["gd"], serving_antenna=x["serving"], sinr_ub_db=x["sinr"],
                      link_dev=x["dev_map"][np.where(x["cm"], x["connected"], -1)], link_mask=x["cm"],
                      link_capacity_bps=x["cap"], power_split=x["split"], action=x["action"], r=x["r"],
                      r_hat=x["r_hat"], qos=x["qos"])


@pytest.mark.parametrize("case", [dict(), dict(n_pd=0), dict(g=0, m=1, a=3), dict(n=1, m=30, n_pd=50),
                                  dict(dtypes=(np.float32, np.int32))])
def test_gathered_tick_unpacks_as_the_record_packed_by_tick_packer(case):
    rng = np.random.default_rng(len(repr(case)))
    gp, tp = GatherPacker(), TickPacker()
    for _ in range(5):
        x = _inputs(rng, **case)
        modes = ["OFFBOARD"] * len(x["pos"])
        layout, buf = gp.pack(**x)
        assert not buf.flags.writeable and buf.nbytes % 8 == 0
        got = unpack_tick((2.0, 2, modes, layout), buf)
        ref = _reference(x, modes)
        _, meta, bufs, _ = tp.pack(ref)
        want = unpack_tick(meta, b"".join(bytes(memoryview(b)) for b in bufs))
        assert want.equals(ref.canonical())
        assert_same_record(got, want)
        assert layout is gp.pack(**x)[0]  # one layout object per shape: the writer process keeps the last one


def test_gather_refuses_shapes_and_indices_that_do_not_fit():
    rng = np.random.default_rng(1)
    gp = GatherPacker()
    for change, msg in [(dict(vel=np.zeros((3, 3))), "uav arrays"), (dict(soc=np.zeros(5)), "uav arrays"),
                        (dict(cap=np.zeros((4, 4))), "links"), (dict(slots=np.array([0, 99])), "pedestrians"),
                        (dict(connected=np.full((4, 5), 10**6)), "device map"), (dict(action=np.zeros((3, 8))),
                                                                                 "action"),
                        (dict(ids=np.zeros(99, np.int64)), "pd ids")]:
        x = _inputs(rng)
        x["cm"][:] = True
        x.update(change)
        if "slots" in change:
            x["ids"] = np.zeros(len(x["slots"]), np.int64)
        with pytest.raises(ValueError, match=msg):
            gp.pack(**x)
