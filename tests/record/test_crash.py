"""Crash safety: SIGKILL leaves a recoverable file, SIGTERM/SIGINT finish it, recover salvages any cut."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from cosim.errors import DataError
from cosim.record import Recorder, install_signal_handlers
from cosim.record import types as rt
from cosim.record.reader import LogReader, iter_ticks, open_log, recover
from tests.reference.synthetic_run import synthetic_scene, synthetic_ticks

from .helpers import FRAME, record_run

CHILD = Path(__file__).with_name("child_writer.py")
REPO = Path(__file__).resolve().parents[2]


def _spawn(out: Path, mode: str, flush_s: float) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.Popen([sys.executable, str(CHILD), str(out), mode, str(flush_s)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)


def _read_ticks(proc: subprocess.Popen, *, until: int = 10**9, for_s: float = 1e9,
                timeout_s: float = 60.0) -> list[tuple[int, float]]:
    """Ticks reported by the child, until ``until`` ticks or ``for_s`` seconds after the first."""
    seen: list[tuple[int, float]] = []
    t_end = time.monotonic() + timeout_s
    for line in proc.stdout:
        if line.startswith("tick "):
            _, step, mono = line.split()
            seen.append((int(step), float(mono)))
            if len(seen) >= until or seen[-1][1] - seen[0][1] >= for_s:
                break
        assert time.monotonic() < t_end, "child too slow"
    return seen


def _stop(proc: subprocess.Popen) -> list[int]:
    """SIGKILL the child; return the ticks it reported that were still unread in the pipe."""
    proc.kill()
    rest, _ = proc.communicate(timeout=10)
    return [int(line.split()[1]) for line in rest.splitlines() if line.startswith("tick ")]


def _counts(path: Path) -> dict[str, int]:
    with open(path, "rb") as f:
        s = make_reader(f).get_summary()
    return {s.channels[c].topic: n for c, n in s.statistics.channel_message_counts.items()}


def test_sigkill_while_streaming_loses_at_most_the_flush_interval(tmp_path):
    out = tmp_path / "killed.mcap"
    flush_s = 0.2
    proc = _spawn(out, "stream", flush_s)
    seen = _read_ticks(proc, for_s=2.5)
    killed_at = time.monotonic()
    unread = _stop(proc)
    last_reported = max([seen[-1][0], *unread])  # the child runs ahead of our reading of its pipe
    assert proc.returncode == -signal.SIGKILL
    with pytest.raises(DataError, match="recover"):
        open_log(out)
    rec = tmp_path / "killed.rec.mcap"
    rep = recover(out, rec)
    assert not rep.complete and rep.exit_code == 3 and rep.error
    # every tick reported more than (interval + 1 s scheduling slack) before the kill is in the file
    must = max((s for s, mono in seen if mono < killed_at - flush_s - 1.0), default=-1)
    ticks = list(iter_ticks(rec))
    assert len(ticks) >= must + 1 >= 1
    assert [t.step for t in ticks] == list(range(len(ticks)))  # a prefix, no holes
    assert len(ticks) <= last_reported + 2  # nothing invented (step last_reported + 1 may be written, unprinted)
    counts = _counts(rec)
    for topic in rt.TICK_TOPICS:  # chunks close between ticks: no torn tick
        assert counts[topic] == len(ticks), topic
    with LogReader(rec) as r:
        assert r.static().bs_xyz.shape == (6, 3)  # attachment and metadata survive
        assert r.frame().lat0 == 52.5


def test_sigkill_after_a_stall_loses_nothing(tmp_path):
    """The flush thread writes the last ticks out even when no further write comes."""
    out = tmp_path / "stalled.mcap"
    proc = _spawn(out, "stall", 0.1)
    try:
        assert proc.stdout.readline().strip() == "stalled"
        time.sleep(0.6)
    finally:
        _stop(proc)
    rep = recover(out, tmp_path / "stalled.rec.mcap")
    assert rep.ticks == 40 and rep.exit_code == 3
    ticks = list(iter_ticks(tmp_path / "stalled.rec.mcap"))
    want = [t.normalized() for t in synthetic_ticks(40, synthetic_scene(), tick_s=0.1)]
    assert len(ticks) == 40 and all(a.equals(b) for a, b in zip(want, ticks, strict=True))


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_sigterm_and_sigint_finish_the_file(tmp_path, sig):
    out = tmp_path / "term.mcap"
    proc = _spawn(out, "signal", 5.0)
    seen = _read_ticks(proc, until=50)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=20)
    assert proc.returncode == (128 + sig if sig == signal.SIGTERM else -signal.SIGINT), err  # uncaught ^C
    if sig == signal.SIGINT:
        assert "KeyboardInterrupt" in err
    s = open_log(out)  # finished: summary and footer present, no recovery needed
    assert seen[-1][0] + 1 <= s.ticks <= seen[-1][0] + 2
    counts = _counts(out)
    assert all(counts[t] == s.ticks for t in rt.TICK_TOPICS)


def test_signal_during_writes_is_deferred_to_a_tick_boundary(tmp_path):
    """SIGALRM fires while the loop is (mostly) inside write_tick: the file ends on a whole tick."""
    scene = synthetic_scene()
    # enough ticks that the loop outlasts the alarm however fast the writes are (400 ticks take ~20 ms now)
    ticks = [t.normalized() for t in synthetic_ticks(3000, scene)]
    for trial in range(3):
        out = tmp_path / f"alarm{trial}.mcap"
        rec = Recorder(out, frame=FRAME, static=scene, flush_interval_s=None)
        restore = install_signal_handlers(rec, signals=(signal.SIGALRM,))
        try:
            # one tick before the alarm, and the timer set inside the raises block: a loaded machine can
            # deschedule the test for longer than the alarm (it then fires before the loop, or at setitimer)
            rec.write_tick(ticks[0])
            with pytest.raises(SystemExit) as ei:
                signal.setitimer(signal.ITIMER_REAL, 0.01 + 0.007 * trial)
                for t in ticks[1:]:
                    rec.write_tick(t)
                pytest.fail("the alarm did not fire")
            assert ei.value.code == 128 + signal.SIGALRM
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            restore()
        assert rec.closed
        n = open_log(out).ticks
        assert 0 < n < len(ticks)
        assert all(c == n for t, c in _counts(out).items() if t in rt.TICK_TOPICS)
        assert all(a.equals(b) for a, b in zip(ticks, iter_ticks(out), strict=False))
    assert signal.getsignal(signal.SIGALRM) == signal.SIG_DFL


def test_recover_every_cut_of_a_small_file(tmp_path):
    """Cut a finished file at many offsets: recover never fails, and yields a prefix of the ticks."""
    src = tmp_path / "small.mcap"
    ticks = record_run(src, 12, chunk_size=4096)  # many small chunks
    data = src.read_bytes()
    full = list(iter_ticks(src))
    assert len(full) == 12
    got = []
    cuts = sorted(set(np.linspace(40, len(data) - 1, 60).astype(int).tolist()))  # after the Header record
    for cut in cuts:
        part = tmp_path / "cut.mcap"
        part.write_bytes(data[:cut])
        rep = recover(part, tmp_path / "cut.rec.mcap")
        assert rep.exit_code == 3
        back = list(iter_ticks(tmp_path / "cut.rec.mcap"))
        assert all(a.equals(b) for a, b in zip(ticks, back, strict=False))  # prefix, exact
        assert len(back) <= rep.ticks
        got.append(len(back))
    assert got == sorted(got) and got[-1] >= 10  # more file, more ticks; the tail loses little


def test_recover_a_complete_file_is_lossless(tmp_path):
    src = tmp_path / "ok.mcap"
    record_run(src, 8)
    rep = recover(src, tmp_path / "ok.rec.mcap")
    assert rep.complete and rep.exit_code == 0 and rep.error is None
    assert rep.messages == open_log(src).messages == open_log(tmp_path / "ok.rec.mcap").messages

    def msgs(p):
        with open(p, "rb") as f:
            return [(c.topic, m.log_time, m.publish_time, m.sequence, m.data)
                    for _s, c, m in make_reader(f).iter_messages(log_time_order=False)]

    assert msgs(src) == msgs(tmp_path / "ok.rec.mcap")
    with LogReader(tmp_path / "ok.rec.mcap") as r, LogReader(src) as q:
        assert r.metadata() == q.metadata() and r.attachments() == q.attachments()


def test_recover_rejects_non_mcap(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(DataError, match="not an MCAP"):
        recover(bad, tmp_path / "out.mcap")
    head_only = tmp_path / "head.mcap"
    head_only.write_bytes(b"\x89MCAP0\r\n\x01")
    with pytest.raises(DataError, match="nothing to recover"):
        recover(head_only, tmp_path / "out.mcap")
    assert not (tmp_path / "out.mcap").exists()
    with pytest.raises(DataError, match="differ"):
        recover(bad, bad)
    with pytest.raises(DataError):
        open_log(bad)
