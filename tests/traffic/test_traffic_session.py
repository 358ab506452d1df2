"""The libsumo pedestrian session: positions, slots, seeds, restarts, demand range, guard, errors."""

from __future__ import annotations

import hashlib
import multiprocessing as mp
from pathlib import Path

import libsumo
import numpy as np
import pytest

from cosim.config import load_scenario
from cosim.errors import CosimError, DataError, SimulationError
from cosim.traffic import PedestrianSession, active_libsumo_session
from cosim.traffic.netfile import net_location
from cosim.world.geo import GeoFrame, SumoFrame


def _trace(sess: PedestrianSession, ticks: int) -> str:
    h = hashlib.sha256()
    for _ in range(ticks):
        st = sess.step()
        h.update(st.xyz.tobytes())
        h.update(st.mask.tobytes())
        h.update("|".join(p or "" for p in st.ids).encode())
    return h.hexdigest()


def test_positions_equal_sumo_getters_and_slots_are_stable(small_city: Path):
    sc = load_scenario(small_city)
    frame = SumoFrame(net_location(sc.sumo.net), GeoFrame(sc.origin.lat, sc.origin.lon), sc.sumo.offset_m)
    with PedestrianSession.from_scenario(sc, seed=4) as s:
        st = s.start()
        assert st.tick == 0 and st.xyz.shape == (15, 3) and st.mask.shape == (15,) and len(st.ids) == 15
        assert st.fresh[st.mask].all()
        slot_of = {p: k for k, p in enumerate(st.ids) if p is not None}
        seen_fresh = 0
        for _ in range(400):
            st = s.step()
            ids = libsumo.person.getIDList()
            assert st.n_active == len(ids) == st.n
            assert set(st.active_ids()) == set(ids)
            assert np.array_equal(st.mask, np.array([p is not None for p in st.ids]))
            for k, pid in enumerate(st.ids):
                if pid is None:
                    assert not st.xyz[k].any()
                    continue
                x, y, z = libsumo.person.getPosition3D(pid)
                lx, ly = frame.to_local(x, y)
                assert np.allclose(st.xyz[k], (lx, ly, z + 1.5), atol=1e-9)
                if pid in slot_of:
                    assert slot_of[pid] == k and not st.fresh[k]  # a person keeps its slot
                else:
                    assert st.fresh[k]
                    seen_fresh += 1
                    slot_of[pid] = k
            for pid in [p for p in slot_of if p not in ids]:
                del slot_of[pid]
        assert seen_fresh >= 3  # persons came and went
        assert st.xyz[st.mask, 0].min() > 0 and st.xyz[st.mask, 0].max() < 400


def test_same_seed_same_traces_other_seed_differs(small_city: Path):
    sc = load_scenario(small_city)
    with PedestrianSession.from_scenario(sc, seed=5) as s:
        s.start()
        a = _trace(s, 150)
        s.reset(7)
        b = _trace(s, 150)
        s.reset(5)  # restart with the first seed: identical again
        a2 = _trace(s, 150)
    assert a == a2 and a != b
    with PedestrianSession.from_scenario(sc, seed=5) as s2:  # a new session, same process
        s2.start()
        assert _trace(s2, 150) == a


def test_restart_resets_time_and_population(small_city: Path):
    sc = load_scenario(small_city)
    with PedestrianSession.from_scenario(sc) as s:
        s.start(1)
        for seed in range(8):
            for _ in range(20):
                st = s.step()
            assert st.t_s == pytest.approx(21.0)
            st = s.reset(seed)
            assert st.tick == 0 and st.t_s == pytest.approx(1.0) and st.seed == seed
            assert 5 <= st.n <= 15 and st.fresh[st.mask].all()


@pytest.mark.parametrize(("lo", "hi"), [(5, 15), (12, 12), (0, 3)])
def test_count_stays_in_range_over_a_long_run(small_city: Path, lo: int, hi: int):
    sc = load_scenario(small_city)
    with PedestrianSession.from_scenario(sc, seed=2, pd_min=lo, pd_max=hi) as s:
        s.start()
        counts, seen = [], set()
        for _ in range(4000):
            st = s.step()
            counts.append(st.n)
            seen.update(st.active_ids())
    counts = np.array(counts)
    assert counts.min() >= lo and counts.max() <= hi
    if lo < hi:
        assert len(np.unique(counts)) > 2  # the count moves within the range
        assert len(seen) > hi  # persons leave and new ones come (not the same ones for ever)


def test_second_concurrent_session_is_a_clear_error(grid_net: Path):
    a = PedestrianSession(grid_net, pd_max=5)
    b = PedestrianSession(grid_net, pd_max=5)
    a.start()
    with pytest.raises(SimulationError, match="one simulation per process"):
        b.start()
    assert active_libsumo_session() is a
    a.step()  # the first one is untouched
    a.close()
    b.start()  # after close the process is free again
    b.step()
    b.close()
    libsumo.start(["sumo", "-n", str(grid_net), "--no-step-log", "true"])  # started outside cosim
    with pytest.raises(SimulationError, match="outside cosim"):
        a.start()
    libsumo.close()


def test_routes_demand_and_overflow(grid_net: Path, tmp_path: Path):
    rou = tmp_path / "p.rou.xml"
    rou.write_text("<routes>\n" + "".join(
        f'<person id="r{i}" depart="0" departPos="{5 + 10 * i}"><walk from="A0A1" to="D4E4"/></person>\n'
        for i in range(8))
        + "</routes>\n")
    with PedestrianSession(grid_net, routes=[rou], demand="routes", max_persons=5) as s:
        s.start()
        st = s.step()
        assert st.n_active == 8 and st.n == 5 and st.n_overflow == 3
        assert set(st.active_ids()) <= {f"r{i}" for i in range(8)}


def _worker(args: tuple[str, int]) -> str:
    net, seed = args
    with PedestrianSession(net, seed=seed, pd_min=3, pd_max=8) as s:
        s.start()
        return _trace(s, 60)


def test_parallel_sessions_in_processes(grid_net: Path):
    with mp.get_context("spawn").Pool(2) as pool:
        got = pool.map(_worker, [(str(grid_net), 1), (str(grid_net), 2)])
    with PedestrianSession(grid_net, seed=1, pd_min=3, pd_max=8) as s:
        s.start()
        assert _trace(s, 60) == got[0]
    assert got[0] != got[1]


def test_traci_backend_matches_libsumo(grid_net: Path):
    with PedestrianSession(grid_net, seed=3, pd_min=4, pd_max=8) as s:
        s.start()
        ref = [s.step().xyz.copy() for _ in range(40)]
    with PedestrianSession(grid_net, seed=3, pd_min=4, pd_max=8, backend="traci") as t, \
            PedestrianSession(grid_net, seed=3, pd_min=4, pd_max=8, backend="traci") as t2:
        t.start()
        t2.start()  # TraCI allows several per process
        got = [t.step().xyz.copy() for _ in range(40)]
        t2.step()
    assert all(np.allclose(a, b) for a, b in zip(ref, got, strict=True))


def test_ground_callable_and_georeferenced_frame(grid_net: Path):
    with PedestrianSession(grid_net, seed=1, pd_min=3, pd_max=3, ground_m=lambda x, y: 0.01 * x) as s:
        st = s.start()
        st = s.step()
        m = st.mask
        assert np.allclose(st.xyz[m, 2], 0.01 * st.xyz[m, 0] + 1.5)


# ---- errors -------------------------------------------------------------------------------------

def test_missing_and_corrupt_network(tmp_path: Path):
    with pytest.raises(DataError, match="nope.net.xml.*not found"):
        PedestrianSession(tmp_path / "nope.net.xml")
    bad = tmp_path / "bad.net.xml"
    bad.write_text("<net><edge id='a'>")  # libsumo segfaults on this: we must refuse it first
    with pytest.raises(DataError, match="bad.net.xml.*not well-formed"):
        PedestrianSession(bad)


def test_network_sumo_rejects_names_the_file_and_closes(tmp_path: Path, grid_net: Path):
    bad = tmp_path / "sem.net.xml"
    bad.write_text('<net version="1.20"><location netOffset="0,0" convBoundary="0,0,10,10" origBoundary="0,0,1,1" '
                   'projParameter="!"/><edge id="a" from="x" to="y"><lane id="a_0" index="0" speed="1" '
                   'length="10" shape="0,0 10,0"/></edge></net>')
    s = PedestrianSession(bad, pd_max=2)
    with pytest.raises(SimulationError, match=r"sem\.net\.xml: SUMO start failed: Unknown from-node 'x'"):
        s.start()
    assert active_libsumo_session() is None and not libsumo.simulation.isLoaded()
    with PedestrianSession(grid_net, pd_max=2) as ok:  # the process is usable again
        ok.start()


def test_no_walkable_edges(tmp_path: Path):
    from tests.traffic.conftest import netgenerate

    net = netgenerate(tmp_path / "cars.net.xml", "--grid", "--grid.number", "3", "--default.disallow",
                      "pedestrian")
    with pytest.raises(DataError, match="cars.net.xml: the network has no walkable edge"):
        PedestrianSession(net)


def test_route_file_errors(tmp_path: Path, grid_net: Path):
    with pytest.raises(DataError, match="gone.rou.xml.*not found"):
        PedestrianSession(grid_net, routes=[tmp_path / "gone.rou.xml"])
    trunc = tmp_path / "trunc.rou.xml"
    trunc.write_text('<routes><person id="p" depart="0"><walk from="A0A1" to="B1B0"/></person><person ')
    with pytest.raises(DataError, match="trunc.rou.xml.*not well-formed"):
        PedestrianSession(grid_net, routes=[trunc])
    unknown = tmp_path / "unknown.rou.xml"
    unknown.write_text('<routes><person id="p" depart="5"><walk from="A0A1" to="nowhere"/></person></routes>')
    with pytest.raises(DataError, match="unknown.rou.xml: person: no person walk"):
        PedestrianSession(grid_net, routes=[unknown])  # as a trip pool: no usable walk
    s = PedestrianSession(grid_net, routes=[unknown], demand="routes")
    with pytest.raises(SimulationError, match=r"unknown\.rou\.xml: .*'nowhere'"):
        s.start()
    assert not libsumo.simulation.isLoaded()


def test_step_before_start_and_bad_arguments(grid_net: Path):
    s = PedestrianSession(grid_net)
    with pytest.raises(SimulationError, match="not started"):
        s.step()
    for kw in ({"demand": "x"}, {"backend": "x"}, {"step_s": 0}, {"pd_min": 5, "pd_max": 2},
               {"pd_max": 10, "max_persons": 5}):
        with pytest.raises(ValueError):
            PedestrianSession(grid_net, **kw)
    assert issubclass(SimulationError, CosimError)
