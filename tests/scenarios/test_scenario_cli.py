"""``cosim scenario build ...`` on the command line."""

from __future__ import annotations

from pathlib import Path

import pytest

from cosim.cli import main
from cosim.config import load_scenario


@pytest.mark.parametrize("kind", ["city", "osm", "net", "bundled"])
def test_build_help(kind: str, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["scenario", "build", kind, "--help"])
    assert exc.value.code == 0
    assert "usage: cosim scenario build" in capsys.readouterr().out


def test_build_city_from_the_command_line(tmp_path: Path, capsys):
    out = tmp_path / "mine"
    rc = main(["scenario", "build", "city", "--out", str(out), "--seed", "4", "--size", "300", "--layout",
               "perturbed", "--block", "90", "--pd", "2,6", "--gds", "12", "--trips", "30", "--sites", "2",
               "--heights", "uniform:5:30"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "ok         built" in text and "PDs held in [2, 6]" in text
    sc = load_scenario(out / "scenario.toml")
    assert sc.name == "mine" and (sc.sumo.pd_min, sc.sumo.pd_max) == (2, 6) and sc.area.size_m == (300.0, 300.0)
    assert main(["scenario", "check", str(out)]) == 0


@pytest.mark.parametrize(("argv", "message"), [
    (["city", "--out", "{tmp}/x", "--pd", "9,3"], "pd_min <= pd_max"),
    (["city", "--out", "{tmp}/x", "--density", "3"], "density"),
    (["osm", "{tmp}/none.osm", "--out", "{tmp}/x"], "none.osm: OSM file not found"),
    (["net", "{tmp}/none.net.xml", "--out", "{tmp}/x"], "none.net.xml: SUMO network not found"),
    (["bundled", "--only", "city-42"], "no bundled map 'city-42'"),
])
def test_build_user_errors_are_one_line_exit_2(tmp_path: Path, capsys, argv: list[str], message: str):
    rc = main(["scenario", "build", *[a.replace("{tmp}", str(tmp_path)) for a in argv]])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and message in err and len(err.splitlines()) == 1 and err.startswith("cosim: error:")
