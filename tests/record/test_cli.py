"""``cosim record recover`` and ``cosim replay`` through cosim.record.cli.register."""

from __future__ import annotations

import argparse
import contextlib
import io
import time

import pytest

from cosim.errors import CosimError
from cosim.record import cli

from .helpers import record_run


def run(argv: list[str], **defaults) -> tuple[int, str, str]:
    """Parse and run like cosim.cli.main: CosimError -> one line on stderr, exit 2."""
    parser = argparse.ArgumentParser(prog="cosim")
    sub = parser.add_subparsers(dest="verb")
    parsers = cli.register(sub)
    if defaults:
        parsers["replay"].set_defaults(**defaults)
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            args = parser.parse_args(argv)
            rc = int(args.func(args) or 0)
        except CosimError as exc:
            print(f"cosim: error: {exc}", file=err)
            rc = 2
        except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
            rc = int(exc.code or 0)
    return rc, out.getvalue(), err.getvalue()


@pytest.mark.parametrize("argv", [["record", "--help"], ["record", "recover", "--help"], ["replay", "--help"]])
def test_help(argv):
    rc, out, _ = run(argv)
    assert rc == 0 and "usage: cosim" in out


def test_replay_summary(run60):
    path, _ = run60
    rc, out, err = run(["replay", str(path)])
    assert rc == 0, err
    assert "ticks      60" in out and "duration 59.000 s" in out and "scenario.toml" in out
    assert "/tf" not in out  # topics only with --topics
    rc, out, _ = run(["replay", str(path), "--topics"])
    assert rc == 0 and "/scene/static" in out and "foxglove.FrameTransforms" in out


def test_replay_window(run60):
    path, ticks = run60
    rc, out, _ = run(["replay", str(path), "--start", "10.5", "--end", "20", "--rate", "0"])
    assert rc == 0
    lines = [ln for ln in out.splitlines() if ln.startswith("t ")]
    assert len(lines) == 10 and "step     11" in lines[0] and "step     20" in lines[-1]
    assert "window     10 ticks" in out
    assert "uav_3" in out and "as fast as possible" in out


def test_replay_rate_paces_and_sinks_see_everything(run60):
    path, ticks = run60
    got, got_ticks = [], []
    t0 = time.monotonic()
    rc, out, err = run(["replay", str(path), "--start", "20", "--end", "22"],
                       replay_sinks=[got.append], replay_tick_sinks=[got_ticks.append])
    wall = time.monotonic() - t0
    assert rc == 0, err
    # a sink and no --rate: paced at 1x real time, so the 2 s of simulated time take at least 2 s
    assert "rate 1," in out and wall >= 1.9
    assert [t.step for t in got_ticks] == [20, 21, 22]
    assert all(a.equals(b) for a, b in zip(ticks[20:23], got_ticks, strict=True))
    topics = [m.topic for m in got]
    assert topics[0] == "/scene/static" and topics.count("/tf") == 3 and topics.count("/mavlink/to_uav") == 12
    t0 = time.monotonic()
    rc, out, _ = run(["replay", str(path), "--start", "0", "--end", "5", "--rate", "25"])
    assert rc == 0 and "rate 25," in out and time.monotonic() - t0 >= 0.18  # 5 s at 25x


def test_replay_plot(run60, tmp_path):
    path, _ = run60
    png = tmp_path / "traj.png"
    rc, out, err = run(["replay", str(path), "--plot", str(png)])
    assert rc == 0, err
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    assert f"plot       {png} (60 ticks)" in out


@pytest.mark.parametrize("argv,msg", [
    (["replay", "/nonexistent.mcap"], "no such file"),
    (["replay", "{log}", "--start", "5", "--end", "1"], "before --start"),
    (["replay", "{log}", "--start", "100", "--plot", "{tmp}/x.png"], "no ticks"),
    (["replay", "{bad}"], "recover"),
    (["record", "recover", "/nonexistent.mcap"], "no such file"),
    (["record", "recover", "{junk}"], "not an MCAP"),
])
def test_user_errors_exit_2_with_one_line(run60, tmp_path, argv, msg):
    path, _ = run60
    bad = tmp_path / "cut.mcap"
    bad.write_bytes(path.read_bytes()[:5000])
    junk = tmp_path / "junk.mcap"
    junk.write_text("hello")
    argv = [a.format(log=path, bad=bad, junk=junk, tmp=tmp_path) for a in argv]
    rc, out, err = run(argv)
    assert rc == 2 and msg in err and err.count("\n") == 1


@pytest.mark.parametrize("opt", [["--rate", "-1"], ["--rate", "fast"], ["--start", "nan"], ["--end", "-3"]])
def test_bad_option_values(run60, opt):
    path, _ = run60
    rc, _, err = run(["replay", str(path), *opt])
    assert rc == 2 and "error" in err


def test_recover_cli(tmp_path):
    src = tmp_path / "run.mcap"
    record_run(src, 6)
    rc, out, err = run(["record", "recover", str(src)])
    assert rc == 0, err
    assert (tmp_path / "run.recovered.mcap").exists() and "nothing lost" in out
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(src.read_bytes()[:-300])  # summary and footer gone
    rc, out, _ = run(["record", "recover", str(cut), "-o", str(tmp_path / "fixed.mcap")])
    assert rc == 3 and "truncated" in out and "6 ticks" in out
    rc, out, _ = run(["replay", str(tmp_path / "fixed.mcap")])
    assert rc == 0 and "ticks      6" in out
