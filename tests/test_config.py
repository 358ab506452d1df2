"""Scenario loading: a valid file, and malformed ones whose errors name the file and the key."""

from __future__ import annotations

import re

import pytest

from cosim.config import load_scenario, resolve_scenario
from cosim.errors import ScenarioError
from tests.conftest import SCENARIO_TOML, write_tiny_scenario


def test_valid_scenario_loads_with_defaults(tiny_scenario):
    sc = load_scenario(tiny_scenario)
    assert sc.name == "tiny" and sc.seed == 3
    assert sc.area.bounds == (0.0, 0.0, 200.0, 200.0)
    assert sc.dsm.file.name == "dsm.npy" and sc.dsm.file.is_absolute()
    assert sc.uavs.start_m[1] == (190.0, 10.0, 40.0)
    assert sc.radio.m_devices == 5 and sc.radio.pathloss == "UMa-AV"  # defaults
    assert sc.episode.t_end_s == 100.0 and sc.episode.tick_s == 1.0
    assert sc.base_stations.sector_azimuths_deg == (30.0, 150.0, 270.0)
    assert load_scenario(tiny_scenario.parent) == sc  # the folder works too


def _edit(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


BAD = [
    # (description, edit(text) -> text, expected key in the message, expected words)
    ("broken TOML", lambda t: t + "\n[radio\n", None, "invalid TOML"),
    ("missing name", lambda t: _edit(t, 'name = "tiny"\n', ""), "name", "missing required key"),
    ("bad name", lambda t: _edit(t, 'name = "tiny"', 'name = "a b"'), "name", "expected letters"),
    ("unknown top key", lambda t: t.replace("seed = 3", "seed = 3\ncolour = 1"), "colour", "unknown key"),
    ("unknown key in table", lambda t: _edit(t, "lon = 13.4", "lon = 13.4\nlng = 1"), "origin.lng", "unknown key"),
    ("wrong type", lambda t: t + '\n[radio]\ncarrier_ghz = "2"\n', "radio.carrier_ghz", "expected a number"),
    ("bool for number", lambda t: t + "\n[radio]\nbandwidth_mhz = true\n", "radio.bandwidth_mhz",
     "expected a number, got the boolean true"),
    ("out of range", lambda t: t + "\n[radio]\npower_budget = 2.0\n", "radio.power_budget", "<= 1"),
    ("bad pathloss", lambda t: t + '\n[radio]\npathloss = "UMa"\n', "radio.pathloss", "expected one of UMa-AV"),
    ("int expected", lambda t: t + "\n[radio]\nm_devices = 2.5\n", "radio.m_devices", "expected an integer"),
    ("missing dsm file", lambda t: _edit(t, 'file = "dsm.npy"', 'file = "nope.npy"'), "dsm.file", "file not found"),
    ("dsm suffix", lambda t: _edit(t, 'file = "dsm.npy"', 'file = "cells.csv"'), "dsm.file", "expected a file ending"),
    ("bad crs", lambda t: _edit(t, 'crs = "local"', 'crs = "utm"'), "dsm.crs", "expected \"local\""),
    ("missing table", lambda t: _edit(t, "[origin]\nlat = 52.5\nlon = 13.4\n", ""), "origin", "missing required table"),
    ("area inverted", lambda t: _edit(t, "x_max_m = 200.0", "x_max_m = -5.0"), "area.x_max_m", "> area.x_min_m"),
    ("start outside", lambda t: _edit(t, "[190.0, 10.0, 40.0]", "[290.0, 10.0, 40.0]"), "uavs.start_m[1]",
     "outside the area"),
    ("start count", lambda t: _edit(t, "count = 2", "count = 3"), "uavs.start_m", "expected a list of 3"),
    ("start below altitude", lambda t: _edit(t, "[10.0, 10.0, 40.0]", "[10.0, 10.0, 5.0]"), "uavs.start_m[0]",
     "outside the altitude bounds"),
    ("start not a point", lambda t: _edit(t, "[10.0, 10.0, 40.0]", "[10.0, 40.0]"), "uavs.start_m[0]",
     "expected [x, y, z]"),
    ("pd range", lambda t: _edit(t, "pd_max = 20", "pd_min = 30\npd_max = 20"), "sumo.pd_max", "pd_max >= pd_min"),
    ("missing routes file", lambda t: _edit(t, "pd_max = 20", 'pd_max = 20\nroutes = ["x.rou.xml"]'),
     "sumo.routes[0]", "file not found"),
    ("rule and points", lambda t: _edit(t, "count = 2\n", 'count = 2\nrule = "random"\n'), "uavs.rule",
     "either rule or start_m"),
    ("gd count and file", lambda t: _edit(t, "count = 10", 'count = 10\nfile = "cells.csv"'),
     "ground_devices.count", "either count or file"),
    ("azimuth count", lambda t: _edit(t, 'file = "cells.csv"', 'file = "cells.csv"\nsector_azimuths_deg = [0, 90]'),
     "base_stations.sector_azimuths_deg", "expected 3 azimuths"),
    ("table is a value",
     lambda t: _edit(_edit(t, "[episode]\nt_end_s = 100.0", ""), "seed = 3", "seed = 3\nepisode = 5"),
     "episode",
     "expected a table"),
    ("deadline shorter than tick", lambda t: _edit(t, "t_end_s = 100.0", "t_end_s = 0.5"), "episode.t_end_s",
     "t_end_s >= tick_s"),
    ("bad demand", lambda t: _edit(t, "pd_max = 20", 'pd_max = 20\ndemand = "flows"'), "sumo.demand",
     "expected one of hold, routes"),
    ("list item type", lambda t: _edit(t, 'file = "cells.csv"', 'file = "cells.csv"\nmcc = [262, "x"]'),
     "base_stations.mcc[1]", "expected int"),
]


@pytest.mark.parametrize("desc, edit, key, words", BAD, ids=[b[0] for b in BAD])
def test_malformed_scenarios(tmp_path, desc, edit, key, words):
    path = write_tiny_scenario(tmp_path / "s", edit(SCENARIO_TOML))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    msg = str(info.value)
    assert msg.startswith(str(path)), msg
    if key is not None:
        assert f": {key}: " in msg, msg
    assert re.search(re.escape(words), msg), msg


def test_missing_scenario_file(tmp_path):
    with pytest.raises(ScenarioError, match="scenario file not found"):
        load_scenario(tmp_path / "none.toml")


def test_resolve_by_name_and_unknown_name(tmp_path, monkeypatch):
    write_tiny_scenario(tmp_path / "lib" / "tiny")
    monkeypatch.setenv("COSIM_SCENARIOS", str(tmp_path / "lib"))
    assert resolve_scenario("tiny") == tmp_path / "lib" / "tiny" / "scenario.toml"
    with pytest.raises(ScenarioError, match=r"--scenario: no scenario named 'nowhere'"):
        resolve_scenario("nowhere")
