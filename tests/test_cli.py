"""The command line as a user meets it: help, version, a valid scenario, and user errors (exit 2, one line)."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest

from cosim import __version__
from cosim.cli import main
from tests.conftest import SCENARIO_TOML, write_tiny_scenario


def _cosim(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cosim", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=120)


def test_version_and_help():
    r = _cosim("--version")
    assert r.returncode == 0 and r.stdout.strip() == f"cosim {__version__}"
    r = _cosim("--help")
    assert r.returncode == 0 and "run" in r.stdout and "scenario" in r.stdout


def _verbs(capsys, prefix: tuple[str, ...] = ()):
    """Every verb below ``prefix``, read from the help a user sees: sub-verbs are the 4-space indented entries
    under a subcommand's metavar (VERB, ACTION, KIND). Each help exits 0 and names its verb in the usage."""
    with pytest.raises(SystemExit) as info:
        main([*prefix, "--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: " + " ".join(("cosim", *prefix)))
    for name in re.findall(r"^    ([a-z][\w-]*)(?:  |$)", out, flags=re.M):
        yield (*prefix, name)
        yield from _verbs(capsys, (*prefix, name))


def test_every_verb_has_help(capsys):
    verbs = list(_verbs(capsys))
    assert ("run",) in verbs and ("scenario", "check") in verbs and ("scenario", "build", "bundled") in verbs
    assert ("record", "recover") in verbs and ("train-features",) in verbs


def test_scenario_check_summarises(tiny_scenario):
    r = _cosim("scenario", "check", str(tiny_scenario))
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert "area       200 m x 200 m" in out
    assert "sites      3 sites, 9 sectors" in out
    assert "buildings 10.0% of cells" in out  # 40*40 + 60*40 = 4000 of 40000 cells
    assert "GDs        10" in out and "UAVs       2" in out


def test_user_error_is_one_line_exit_2(tmp_path):
    path = write_tiny_scenario(tmp_path / "s", SCENARIO_TOML.replace("lon = 13.4", 'lon = "east"'))
    r = _cosim("scenario", "check", str(path))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr
    assert lines[0] == f"cosim: error: {path}: origin.lon: expected a number, got the string 'east'"


def test_unknown_scenario_name_exit_2(tmp_path):
    r = _cosim("run", "--scenario", "no-such-map", cwd=tmp_path)
    assert r.returncode == 2 and "no scenario named 'no-such-map'" in r.stderr


def test_uav_inside_building_is_a_user_error(tmp_path):
    toml = SCENARIO_TOML.replace("[10.0, 190.0, 60.0]", "[150.0, 150.0, 31.0]")  # roof at 35 m
    path = write_tiny_scenario(tmp_path / "s", toml)
    r = _cosim("scenario", "check", str(path))
    assert r.returncode == 2 and "uavs.destination_m[1]" in r.stderr and "inside the DSM surface" in r.stderr


def test_run_on_a_scenario(tiny_scenario, tmp_path):
    out = tmp_path / "run.mcap"
    r = _cosim("run", "--scenario", str(tiny_scenario), "--seed", "5", "--no-mavlink-udp", "--out", str(out),
               "--policy", "direct")
    assert r.returncode == 0, r.stderr
    assert "cosim run: tiny, seed 5, policy direct, 2 UAVs; MAVLink in-process only" in r.stdout
    rows = [ln for ln in r.stdout.splitlines() if ln.startswith("uav_")]
    assert len(rows) == 2 and "total:" in r.stdout
    assert out.is_file() and f"recorded {out}" in r.stdout


@pytest.mark.parametrize("args, words", [
    (["--ticks", "0"], "--ticks: expected a number of ticks >= 1"),
    (["--realtime", "-1"], "--realtime: expected a factor >= 0"),
    (["--policy", "nope.pt"], "nope.pt: --policy: policy checkpoint not found"),
    (["--mavlink", "gcs=tcp:1.2.3.4"], "mavlink"),
])
def test_run_user_errors(tiny_scenario, tmp_path, args, words):
    r = _cosim("run", "--scenario", str(tiny_scenario), "--out", str(tmp_path / "x.mcap"), *args)
    assert r.returncode == 2, r.stdout + r.stderr
    assert words in r.stderr and "Traceback" not in r.stderr
