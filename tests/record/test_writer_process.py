"""The writer process: same bytes as writing inline, errors reported, a killed run's data kept, close waits; ticks
handed over together while a flush thread runs."""

from __future__ import annotations

import dataclasses
import os
import signal
import time

import numpy as np
import pytest

import cosim.record.writer as writer_mod
from cosim.record import Recorder, RecorderClosedError
from cosim.record.proc import pack_tick, unpack_tick
from cosim.record.reader import LogReader, iter_ticks, open_log, recover
from cosim.record.writer import RecorderError
from tests.conftest import assert_same_record
from tests.reference.synthetic_run import synthetic_scene, synthetic_ticks

from .helpers import FRAME, heartbeat, record_run, setpoint
from .test_crash import _spawn, _stop


def test_process_and_inline_writers_give_the_same_bytes(tmp_path):
    a, b = tmp_path / "process.mcap", tmp_path / "inline.mcap"
    record_run(a, 30, chunk_size=32 * 1024, writer="process")
    record_run(b, 30, chunk_size=32 * 1024, writer="inline")
    assert a.read_bytes() == b.read_bytes()


def test_pack_tick_round_trips_exactly():
    """What goes to the writer process unpacks to the normalized tick: dtypes, shapes, NaN and inf, no pedestrians,
    no link slots, one action column; the arrays are aligned views of the received bytes."""
    scene = synthetic_scene()
    ticks = [t.normalized() for t in synthetic_ticks(3, scene)]
    ticks += [t.normalized() for t in synthetic_ticks(2, scene, n_pd=0, m=3, n_action=1, t0_s=3.0)]
    ticks += [t.normalized() for t in synthetic_ticks(2, scene, n_pd=5, m=0, t0_s=5.0)]
    ticks[0].sinr_ub_db[0], ticks[0].r[1] = float("nan"), float("-inf")
    for tk in ticks:
        meta, raw = pack_tick(tk)
        back = unpack_tick(meta, memoryview(bytearray(raw)))
        assert_same_record(back, tk)
        assert all(getattr(back, f).flags.aligned for f in ("power_split", "action", "qos", "link_mask"))


def test_normalized_makes_raw_ticks_canonical(tmp_path):
    """``write_tick`` takes ticks of other dtypes and layouts (float32 actions, int32 ids, a 1-D action, lists, empty
    pedestrian arrays, read-only, Fortran-order, big-endian and float16 arrays, a uint8 mask): each is written as its
    normalized form, which has the canonical dtypes (and is its own normalized form), through both writers."""
    scene = synthetic_scene()
    ticks = list(synthetic_ticks(6, scene)) + list(synthetic_ticks(2, scene, n_pd=0, t0_s=6.0))
    ids = np.arange(len(ticks[0].pd_ids), dtype=np.int32)
    ids.flags.writeable = False
    variants = [
        dataclasses.replace(ticks[0], action=np.asarray(ticks[0].action, np.float32), pd_ids=ids),
        dataclasses.replace(ticks[1], action=np.asarray(ticks[1].action)[:, 0].copy(), r=list(ticks[1].r)),
        dataclasses.replace(ticks[2], uav_pos=np.asfortranarray(np.asarray(ticks[2].uav_pos)),
                            uav_mode=[str(m) for m in ticks[2].uav_mode]),
        dataclasses.replace(ticks[3], uav_vel=np.asarray(ticks[3].uav_vel, ">f8"),
                            qos=np.asarray(ticks[3].qos, np.float16),
                            link_mask=np.asarray(ticks[3].link_mask, np.uint8),
                            serving_antenna=np.asarray(ticks[3].serving_antenna, np.float32)),
        ticks[4], ticks[5].normalized(),
        dataclasses.replace(ticks[6], pd_xyz=np.zeros(0), pd_ids=np.zeros(0)), ticks[7],
    ]
    canonical = {"link_mask": np.dtype(bool), "pd_ids": np.dtype(np.int64), "serving_antenna": np.dtype(np.int64),
                 "link_dev": np.dtype(np.int64)}
    for tk in variants:
        n = tk.normalized()
        for f in dataclasses.fields(n):
            v = getattr(n, f.name)
            if isinstance(v, np.ndarray) and f.name != "uav_mode":
                assert v.dtype == canonical.get(f.name, np.float64) and v.flags.c_contiguous, f.name
        assert n.action.ndim == 2 and n.pd_xyz.shape[1:] == (3,) and n.uav_mode.dtype == object
        assert_same_record(n.normalized(), n)
        assert n.normalized() is n  # (a canonical record passes through)
    for writer in ("inline", "process"):
        path = tmp_path / f"{writer}.mcap"
        with Recorder(path, frame=FRAME, static=scene, flush_interval_s=None, writer=writer) as rec:
            for tk in variants:
                rec.write_tick(tk)
        back = list(iter_ticks(path))
        assert len(back) == len(variants)
        for got, tk in zip(back, variants, strict=True):
            assert got.equals(tk.normalized())


def _ticks_and_frames(n_ticks: int = 40) -> tuple[list, list]:
    """Synthetic ticks whose pedestrian count (the tick's shapes) changes and changes back, and 0..6 MAVLink frames
    a tick in both directions."""
    scene = synthetic_scene()
    ticks = []
    for k, tk in enumerate(synthetic_ticks(n_ticks, scene)):
        n_pd = (50, 50, 3, 0, 50, 7)[k % 6]
        raw = dataclasses.replace(tk, pd_xyz=tk.pd_xyz[:n_pd], pd_ids=tk.pd_ids[:n_pd],
                                  action=np.asarray(tk.action, np.float32))
        raw.link_mask = np.asarray(raw.link_mask) & (np.asarray(raw.link_dev) < len(scene.gd_xyz) + n_pd)
        ticks.append(raw)
    frames = [[("to_uav" if j % 2 else "from_uav", j % 4 + 1, (setpoint if j % 3 else heartbeat)(j, k))
               for j in range(k % 7)] for k in range(len(ticks))]
    return ticks, frames


def test_a_ticks_frames_go_with_it(tmp_path):
    """``write_tick(tick, frames)`` (the loop's call) writes the file ``write_tick`` then ``write_mavlink`` of the
    same frames write, inline and through the writer process, with the tick's shapes changing."""
    ticks, frames = _ticks_and_frames()

    def write(path, writer, together):
        with Recorder(path, frame=FRAME, static=synthetic_scene(), flush_interval_s=None, writer=writer) as rec:
            for tk, fr in zip(ticks, frames, strict=True):
                if together:
                    rec.write_tick(tk, fr)
                else:
                    rec.write_tick(tk)
                    for frame in fr:  # (one frame a call)
                        rec.write_mavlink(tk.t_s, [frame])
        return path.read_bytes()

    ref = write(tmp_path / "ref.mcap", "inline", False)
    assert write(tmp_path / "together_inline.mcap", "inline", True) == ref
    assert write(tmp_path / "together_process.mcap", "process", True) == ref
    assert write(tmp_path / "process.mcap", "process", False) == ref
    counts = {t.topic: t.count for t in open_log(tmp_path / "together_process.mcap").topics}
    assert counts["/mavlink/to_uav"] == sum(d == "to_uav" for fr in frames for d, _, _ in fr) > 0


def test_mavlink_frames_are_checked(tmp_path):
    rec = Recorder(tmp_path / "m.mcap", frame=FRAME, static=synthetic_scene(), flush_interval_s=None)
    with pytest.raises(ValueError, match="sideways"):
        rec.write_mavlink(0.0, [("to_uav", 1, b"\xfd"), ("sideways", 1, b"\xfd")])
    with pytest.raises(ValueError, match="outside"):
        rec.write_mavlink(-1.0, [("to_uav", 1, b"\xfd")])
    rec.write_mavlink(0.0, [])
    tk = next(iter(synthetic_ticks(1, synthetic_scene())))
    with pytest.raises(ValueError, match="sideways"):
        rec.write_tick(tk, [("sideways", 1, b"\xfd")])
    rec.write_tick(tk, [("to_uav", 1, b"\xfd")])
    with pytest.raises(ValueError, match="does not increase"):
        rec.write_tick(tk)
    rec.close()
    with pytest.raises(RecorderClosedError):
        rec.write_mavlink(0.0, [("to_uav", 1, b"\xfd")])
    with pytest.raises(RecorderClosedError):
        rec.write_tick(next(iter(synthetic_ticks(1, synthetic_scene()))))
    log = open_log(tmp_path / "m.mcap")
    assert log.ticks == 1 and {t.topic: t.count for t in log.topics}["/mavlink/to_uav"] == 1


def test_a_failure_in_the_writer_is_reported(tmp_path):
    """A mode the writer cannot encode (a lone surrogate is no UTF-8) fails in the writer process: reported with its
    traceback on the next call, the file finished as far as it got."""
    scene = synthetic_scene()
    ticks = list(synthetic_ticks(3, scene))
    rec = Recorder(tmp_path / "e.mcap", frame=FRAME, static=scene, flush_interval_s=None)
    rec.write_tick(ticks[0])
    rec.write_tick(dataclasses.replace(ticks[1], uav_mode=np.array(["\ud800"] * 4, dtype=object)))
    with pytest.raises(RecorderError, match="surrogate"):
        rec.flush()  # waits for the writer, then reports
    with pytest.raises(RecorderError, match="surrogate"):
        rec.write_tick(ticks[2])
    with pytest.raises(RecorderError, match="surrogate"):
        rec.close()
    assert rec.closed
    assert open_log(tmp_path / "e.mcap").ticks == 1  # finished as far as it got
    with pytest.raises(RecorderClosedError):
        rec.write_tick(ticks[2])


def test_a_dead_writer_is_reported(tmp_path):
    scene = synthetic_scene()
    ticks = list(synthetic_ticks(2, scene))
    rec = Recorder(tmp_path / "d.mcap", frame=FRAME, static=scene, flush_interval_s=None)
    rec.write_tick(ticks[0])
    os.kill(rec.writer_pid, signal.SIGKILL)
    with pytest.raises(RecorderError, match="ended unexpectedly"):
        rec.flush()
    with pytest.raises(RecorderError, match="ended unexpectedly"):
        rec.write_tick(ticks[1])
    with pytest.raises(RecorderError):
        rec.close()


def test_a_killed_run_keeps_everything_it_handed_over(tmp_path):
    """No flush interval and SIGKILL: the writer sees its input end and writes out all 40 ticks."""
    out = tmp_path / "handed.mcap"
    proc = _spawn(out, "handed", 0.0)
    try:
        line = proc.stdout.readline().split()
        assert line[0] == "handed", line
        writer = int(line[1])
    finally:
        _stop(proc)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:  # the writer is not our child: wait for it to go
        try:
            os.kill(writer, 0)
        except ProcessLookupError:
            break
        time.sleep(0.05)
    else:
        pytest.fail("the writer process did not end after its run was killed")
    rep = recover(out, tmp_path / "handed.rec.mcap")
    assert rep.exit_code == 3 and rep.ticks == 40
    ticks = list(iter_ticks(tmp_path / "handed.rec.mcap"))
    want = [t.normalized() for t in synthetic_ticks(40, synthetic_scene(), tick_s=0.1)]
    assert len(ticks) == 40 and all(a.equals(b) for a, b in zip(want, ticks, strict=True))
    with LogReader(tmp_path / "handed.rec.mcap") as r:
        frames = list(r.mavlink())
    assert len(frames) == 39  # the frame after the last tick was still held back when the run died


def test_inline_writer_and_bad_writer_name(tmp_path):
    scene = synthetic_scene()
    with Recorder(tmp_path / "i.mcap", frame=FRAME, static=scene, writer="inline", flush_interval_s=None) as rec:
        assert rec.writer == "inline" and rec.writer_pid is None
        for tk in synthetic_ticks(3, scene):
            rec.write_tick(tk)
        assert rec.handoffs == 3  # (no flush thread: each tick at once)
    assert open_log(tmp_path / "i.mcap").ticks == 3
    with pytest.raises(ValueError, match="writer"):
        Recorder(tmp_path / "x.mcap", frame=FRAME, static=scene, writer="thread")


def test_ticks_coming_fast_are_handed_over_together(tmp_path, monkeypatch):
    """With a flush thread, ticks that come within ``HOLD_S`` of the last hand-off wait and go together (at most
    ``MAX_HELD_TICKS`` a message), with the frames and log lines between them in order; flush and close take what
    waits. Without a flush thread every tick goes at once. The file is the inline writer's either way."""
    ticks, frames = _ticks_and_frames(75)

    def write(path, writer, flush_interval_s):
        with Recorder(path, frame=FRAME, static=synthetic_scene(), flush_interval_s=flush_interval_s,
                      writer=writer) as rec:
            for k, (tk, fr) in enumerate(zip(ticks, frames, strict=True)):
                rec.write_tick(tk, fr)
                if k % 4 == 1:
                    rec.write_log(tk.t_s, f"line {k}")
                if k == 69:
                    rec.flush()
            handoffs = rec.handoffs
        return path.read_bytes(), handoffs

    monkeypatch.setattr(writer_mod, "HOLD_S", 60.0)  # every tick after the first comes "fast"
    ref, _ = write(tmp_path / "inline.mcap", "inline", None)
    held, handoffs = write(tmp_path / "held.mcap", "process", 600.0)  # (the flush thread never fires here)
    assert held == ref
    # the first tick goes alone (no hand-off before it), then 32 at a time twice, then the flush takes 5 (and the
    # close the last 5)
    assert writer_mod.MAX_HELD_TICKS == 32 and handoffs == 4
    each, handoffs = write(tmp_path / "each.mcap", "process", None)
    assert each == ref and handoffs == len(ticks) + 1  # every tick, and the flush
    monkeypatch.setattr(writer_mod, "HOLD_S", 0.0)  # a flush thread, but no tick comes fast
    each, handoffs = write(tmp_path / "each2.mcap", "process", 600.0)
    assert each == ref and handoffs == len(ticks) + 1
