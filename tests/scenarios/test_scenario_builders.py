"""Scenario builders: procedural city, OSM extracts, SUMO networks, the bundled maps, bad inputs."""

from __future__ import annotations

import csv
import gzip
import hashlib
from pathlib import Path

import numpy as np
import pytest

from cosim.config import load_scenario
from cosim.errors import DataError
from cosim.scenarios.bundled import BUNDLED, MANIFEST, check_bundled, read_manifest, sumo_version
from cosim.scenarios.city import CityParams, build_city
from cosim.scenarios.osm import build_from_net, build_osm, building_height, parse_length_m
from cosim.scenarios.scenario_files import ScenarioParams, subset_cells
from cosim.traffic import PedestrianSession
from cosim.traffic.netfile import pedestrian_network
from cosim.traffic.sumo_tools import sumo_home
from cosim.world.geo import GeoFrame
from cosim.world.world import load_world, place_ground_devices
from tests.conftest import REPO, shared_file

OSM_EXTRACTS = ("sydney_uts_ultimo_block.osm", "osmnx_West-Oakland.osm", "sydney_ultimo_wentworthpark.osm")
SMALL = ScenarioParams(seed=1, pd_min=4, pd_max=10, gd_count=10, trips=40)


def _digest(folder: Path) -> dict[str, str]:
    return {f.name: hashlib.sha256(f.read_bytes()).hexdigest() for f in sorted(folder.iterdir())}


def _runs_with_persons(toml: Path, ticks: int = 30) -> int:
    sc = load_scenario(toml)
    world = load_world(sc)
    place_ground_devices(world, np.random.default_rng(0))
    with PedestrianSession.from_scenario(sc) as s:
        s.start()
        n = [s.step().n for _ in range(ticks)]
    assert min(n) >= sc.sumo.pd_min and max(n) <= sc.sumo.pd_max
    return max(n)


# ---- procedural city ----------------------------------------------------------------------------

def test_city_is_byte_deterministic_and_seeded(tmp_path: Path):
    p = CityParams(seed=5, size_m=300.0, block_m=(90.0, 90.0), trips=30, gd_count=10, sites=2)
    build_city(tmp_path / "a", p, name="x")
    build_city(tmp_path / "b", p, name="x")
    build_city(tmp_path / "c", CityParams(**{**p.__dict__, "seed": 6}), name="x")
    assert _digest(tmp_path / "a") == _digest(tmp_path / "b")
    da, dc = _digest(tmp_path / "a"), _digest(tmp_path / "c")
    assert da["dsm.tif"] != dc["dsm.tif"] and da["gds.csv"] != dc["gds.csv"]
    assert b"generated on" not in gzip.decompress((tmp_path / "a" / "city.net.xml.gz").read_bytes())


def test_city_contents(small_city: Path):
    sc = load_scenario(small_city)
    world = load_world(sc)
    dsm = world.dsm
    ped = pedestrian_network(sc.sumo.net, geometry=True)
    assert ped.n_crossings > 0 and not ped.unreachable_edges
    # no building on any lane (roads and sidewalks), using the scenario's offset
    ox, oy = sc.sumo.offset_m
    for shape in ped.geometry.shapes:
        pts = np.vstack([np.linspace(a, b, 8) for a, b in zip(shape[:-1], shape[1:], strict=True)])
        assert np.all(dsm.surface_at(pts[:, 0] + ox, pts[:, 1] + oy, outside=0.0) == 0.0)
    assert 0.2 < dsm.building_mask.mean() < 0.8
    # sites on rooftops, three LTE sectors each, cell = eNB * 256 + sector
    assert world.sites.n_sites >= 2 and np.all(world.sites.site_xyz_m[:, 2] > 12.0 + 2.9)
    with open(sc.base_stations.file, encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["radio", "mcc", "net", "area", "cell", "unit", "lon", "lat", "range", "samples",
                             "changeable", "created", "updated", "averageSignal"]
    cells = np.array([int(r["cell"]) for r in rows])
    assert len(rows) == 3 * world.sites.n_sites and set(cells % 256) == {0, 1, 2}
    assert {r["radio"] for r in rows} == {"LTE"} and {r["mcc"] for r in rows} == {"901"}
    # GDs on open ground, UAV tasks in the area and above the surface
    gds = place_ground_devices(world, np.random.default_rng(0))
    assert len(gds) == 20 and not dsm.building_mask[dsm.cell_index(gds[:, 0], gds[:, 1])[:2]].any()
    for pts in (np.array(sc.uavs.start_m), np.array(sc.uavs.destination_m)):
        assert np.all(pts[:, 2] > dsm.surface_at(pts[:, 0], pts[:, 1]))
    trip = np.hypot(*(np.array(sc.uavs.start_m) - np.array(sc.uavs.destination_m))[:, :2].T)
    assert trip.min() >= 0.5 * np.hypot(400, 400) - 1
    assert _runs_with_persons(small_city) >= 5


@pytest.mark.parametrize("layout", ["perturbed", "superblock", "spider"])
def test_city_layouts_are_walkable(tmp_path: Path, layout: str):
    p = CityParams(seed=2, layout=layout, size_m=500.0, block_m=(100.0, 100.0), trips=30, gd_count=10,
                   sites=2, spider_circles=3, pd_min=3, pd_max=6)
    r = build_city(tmp_path / layout, p)
    assert not pedestrian_network(tmp_path / layout / "city.net.xml.gz").unreachable_edges
    assert _runs_with_persons(r.scenario) >= 3


def test_city_bad_parameters(tmp_path: Path):
    for kw in ({"layout": "maze"}, {"density": 2.0}, {"pd_min": 9, "pd_max": 2}, {"lot_m": (1.0, 2.0)},
               {"site_layout": "ring"}):
        with pytest.raises(ValueError):
            build_city(tmp_path / "x", CityParams(**kw))


# ---- bundled maps -------------------------------------------------------------------------------

def test_bundled_files_match_manifest_and_vary():
    man = read_manifest(REPO)
    assert sorted(man["maps"]) == sorted(BUNDLED) == [f"city-{i}" for i in range(10)]
    for rel, sha in ((r, s) for m in man["maps"].values() for r, s in m.items()):
        assert hashlib.sha256((REPO / rel).read_bytes()).hexdigest() == sha, rel
    params = list(BUNDLED.values())
    assert len({(p.layout, p.block_m, p.spider_arms) for p in params}) >= 6
    assert all(20 <= p.gd_count <= 50 for p in params) and len({p.gd_count for p in params}) >= 6
    assert all(0 <= p.pd_min <= p.pd_max <= 50 for p in params) and len({(p.pd_min, p.pd_max) for p in params}) >= 6
    assert len({(p.density, p.heights) for p in params}) == 10 and len({p.site_layout for p in params}) == 2
    size = sum((REPO / r).stat().st_size for m in man["maps"].values() for r in m)
    assert size < 1.5e6  # small on disk
    assert (REPO / "sumo_scenarios" / MANIFEST).is_file()


def test_bundled_maps_reproduce_from_their_seeds():
    if read_manifest(REPO).get("sumo") != sumo_version():
        pytest.skip(f"bundled maps were built with another SUMO version than {sumo_version()}")
    assert check_bundled(REPO, ["city-0", "city-4"]) == []


def test_default_map_runs():
    assert _runs_with_persons(REPO / "sumo_scenarios" / "city-0" / "scenario.toml", ticks=10) >= 0


# ---- OpenStreetMap ------------------------------------------------------------------------------

def test_osm_height_tags():
    assert parse_length_m("12.5 m") == 12.5 and parse_length_m("40'") == pytest.approx(12.192)
    assert parse_length_m("12;15") == 12 and parse_length_m("tall") is None and parse_length_m("0") is None
    assert building_height({"height": "20"}, 9) == (20, "height")
    assert building_height({"building:levels": "4", "roof:levels": "1"}, 9) == (15, "levels")
    assert building_height({}, 9) == (9, "default")


@pytest.mark.realdata
@pytest.mark.parametrize("name", OSM_EXTRACTS)
def test_osm_builder_on_real_extracts(tmp_path: Path, name: str):
    osm = shared_file(f"osm/{name}")
    r = build_osm(tmp_path / "s", osm, SMALL)
    ped = pedestrian_network(tmp_path / "s" / "osm.net.xml.gz")
    assert ped.edges and not ped.unreachable_edges  # every walkable edge is reachable
    sc = load_scenario(r.scenario)
    assert load_world(sc).dsm.building_mask.any()  # buildings from the same file
    assert _runs_with_persons(r.scenario) >= 4


@pytest.mark.realdata
def test_osm_gz_and_real_cells(tmp_path: Path):
    osm = shared_file("osm/sydney_uts_ultimo_block.osm")
    gz = tmp_path / "block.osm.gz"
    gz.write_bytes(gzip.compress(osm.read_bytes()))
    r = build_osm(tmp_path / "g", gz, SMALL)
    assert load_scenario(r.scenario).sumo.net.is_file()
    # cells from the real OpenCellID export, Berlin-Mitte box
    ocid = shared_file("opencellid/OCID-diff-cell-export-2022-09-10.csv")
    n = subset_cells(ocid, tmp_path / "mitte.csv", GeoFrame(52.50, 13.37), (0.0, 0.0, 3400.0, 3300.0))
    assert n > 100
    with pytest.raises(DataError, match="no cell lies within"):
        subset_cells(ocid, tmp_path / "sea.csv", GeoFrame(-50.0, -140.0), (0.0, 0.0, 800.0, 800.0))


def test_sumo_berlin_network(tmp_path: Path):
    berlin = sumo_home() / "tools" / "game" / "DRT" / "osm.net.xml"
    if not berlin.is_file():
        pytest.skip("this SUMO wheel ships no tools/game/DRT/osm.net.xml")
    r = build_from_net(tmp_path / "b", berlin, ScenarioParams(seed=2, res_m=4.0, pd_min=5, pd_max=20,
                                                             gd_count=10, trips=60))
    sc = load_scenario(r.scenario)
    assert sc.sumo.net.name == "osm.net.xml.gz" and sc.area.size_m[0] > 1000
    assert _runs_with_persons(r.scenario) >= 5


def test_net_builder_on_unreferenced_net(tmp_path: Path, grid_net: Path):
    with pytest.raises(DataError, match="no geo-reference"):
        build_from_net(tmp_path / "n", grid_net, SMALL)
    r = build_from_net(tmp_path / "n", grid_net, SMALL, origin=(48.1, 11.5))
    sc = load_scenario(r.scenario)
    assert sc.area.bounds[:2] == (0.0, 0.0)
    assert _runs_with_persons(r.scenario) >= 4


# ---- bad inputs ---------------------------------------------------------------------------------

def test_bad_osm_inputs(tmp_path: Path):
    with pytest.raises(DataError, match="missing.osm: OSM file not found"):
        build_osm(tmp_path / "x", tmp_path / "missing.osm", SMALL)
    corrupt = tmp_path / "corrupt.osm"
    corrupt.write_text('<osm><bounds minlat="1" minlon="1" maxlat="1.01" maxlon="1.01"/><node id="1" ')
    with pytest.raises(DataError, match="corrupt.osm: OSM file is not well-formed"):
        build_osm(tmp_path / "x", corrupt, SMALL)
    nodes = "".join(f'<node id="{i}" lat="{1 + i * 1e-4}" lon="1.0"/>' for i in range(1, 5))
    empty = tmp_path / "nowalk.osm"  # a building but no way to walk on
    empty.write_text(f'<osm version="0.6"><bounds minlat="1" minlon="0.999" maxlat="1.001" maxlon="1.001"/>{nodes}'
                     '<way id="9"><nd ref="1"/><nd ref="2"/><nd ref="3"/><nd ref="1"/><tag k="building" v="yes"/>'
                     '</way></osm>')
    with pytest.raises(DataError, match="nowalk.osm: netconvert failed|nowalk.osm: no walkable edge"):
        build_osm(tmp_path / "x", empty, SMALL)
    motorway = tmp_path / "motorway.osm"
    motorway.write_text(f'<osm version="0.6"><bounds minlat="1" minlon="0.999" maxlat="1.001" maxlon="1.001"/>'
                        f'{nodes}<way id="9"><nd ref="1"/><nd ref="2"/><nd ref="3"/><nd ref="4"/>'
                        '<tag k="highway" v="motorway"/></way></osm>')
    with pytest.raises(DataError, match="motorway.osm: .*(no walkable edge|netconvert)"):
        build_osm(tmp_path / "y", motorway, SMALL)


def test_bad_net_inputs(tmp_path: Path):
    from tests.traffic.conftest import netgenerate

    with pytest.raises(DataError, match="gone.net.xml: SUMO network not found"):
        build_from_net(tmp_path / "x", tmp_path / "gone.net.xml", SMALL, origin=(1.0, 1.0))
    bad = tmp_path / "bad.net.xml"
    bad.write_text("<net><location")
    with pytest.raises(DataError, match="bad.net.xml: SUMO network is not well-formed"):
        build_from_net(tmp_path / "x", bad, SMALL, origin=(1.0, 1.0))
    cars = netgenerate(tmp_path / "cars.net.xml", "--grid", "--grid.number", "3", "--default.disallow",
                       "pedestrian")
    with pytest.raises(DataError, match="cars.net.xml: no walkable edge"):
        build_from_net(tmp_path / "x", cars, SMALL, origin=(1.0, 1.0))


def test_netconvert_failure_is_a_clear_error(tmp_path: Path):
    """A well-formed extract that netconvert rejects: a DataError naming the file, the exit code and SUMO's reason."""
    bad = tmp_path / "badlat.osm"
    bad.write_text('<?xml version="1.0"?><osm version="0.6"><bounds minlat="0" minlon="0" maxlat="0.01" '
                   'maxlon="0.01"/><node id="1" lat="abc" lon="0.001"/><node id="2" lat="0.002" lon="0.002"/>'
                   '<way id="3"><nd ref="1"/><nd ref="2"/><tag k="highway" v="residential"/></way></osm>')
    with pytest.raises(DataError, match=r"badlat\.osm: netconvert failed \(exit 1\): .*Invalid Number Format"):
        build_osm(tmp_path / "x", bad, SMALL, origin=(0.0, 0.0))
