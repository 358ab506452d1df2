"""The writer process: same bytes as writing inline, errors reported, a killed run's data kept, close waits."""

from __future__ import annotations

import dataclasses
import os
import signal
import time

import numpy as np
import pytest

from cosim.record import Recorder, RecorderClosedError
from cosim.record.gather import GatherPacker
from cosim.record.reader import LogReader, iter_ticks, open_log, recover
from cosim.record.sink import TickPacker, pack_tick, pack_trusted_tick, unpack_tick
from cosim.record.synthetic import synthetic_scene, synthetic_ticks
from cosim.record.types import MAVLINK_TOPICS
from cosim.record.writer import RecorderError

from .helpers import FRAME, record_run
from .test_crash import _spawn, _stop


def test_process_and_inline_writers_give_the_same_bytes(tmp_path):
    a, b = tmp_path / "process.mcap", tmp_path / "inline.mcap"
    record_run(a, 30, chunk_size=32 * 1024, writer="process")
    record_run(b, 30, chunk_size=32 * 1024, writer="inline")
    assert a.read_bytes() == b.read_bytes()


def test_pack_tick_round_trips_exactly():
    scene = synthetic_scene()
    for tk in synthetic_ticks(5, scene, n_pd=0):  # no pedestrians: empty arrays
        n = tk.normalized()
        meta, bufs = pack_tick(n)
        assert unpack_tick(meta, b"".join(bytes(b) for b in bufs)).equals(n)
    n = next(iter(synthetic_ticks(1, scene))).normalized()
    n.sinr_ub_db[0], n.r[1] = float("nan"), float("-inf")
    meta, bufs = pack_tick(n)
    raw = b"".join(bytes(b) for b in bufs)
    assert len(raw) % 8 == 0
    back = unpack_tick(meta, raw)
    assert back.equals(n) and back.link_mask.dtype == bool and back.uav_mode.tolist() == n.uav_mode.tolist()


def _check_packed(packed: tuple, tk) -> None:
    """``pack_trusted_tick``'s output unpacks to ``tk.canonical()`` (values, dtypes, shapes); where every array
    has its canonical dtype, it is what ``pack_tick(tk.canonical())`` packs, byte for byte."""
    import numpy as np

    t_s, meta, bufs, raw_len = packed
    canon = tk.canonical()
    ref_meta, ref_bufs = pack_tick(canon)
    raw = b"".join(bytes(b) for b in bufs)
    assert t_s == tk.t_s and raw_len == len(raw) and len(raw) % 8 == 0
    back = unpack_tick(meta, raw)
    assert back.equals(canon)
    for name in type(tk).__dataclass_fields__:
        a, b = getattr(back, name), getattr(canon, name)
        if isinstance(b, np.ndarray):
            assert a.dtype == b.dtype and a.shape == b.shape, name
    if [d for d, _ in meta[3]] == [d for d, _ in ref_meta[3]]:
        assert meta == ref_meta and raw == b"".join(bytes(b) for b in ref_bufs)
    else:
        assert [s for _, s in meta[3]] == [s for _, s in ref_meta[3]] and meta[:3] == ref_meta[:3]


def test_trusted_packing_is_canonical_then_pack():
    """``pack_trusted_tick`` (the loop's ticks) packs what unpacks to ``tk.canonical()``, from raw dtypes:
    float32 actions, int32 ids, a 1-D action, Python lists, empty pedestrian arrays, read-only arrays, and what
    it converts itself (lists, Fortran order, big-endian); canonical ticks byte for byte as pack_tick."""
    import dataclasses

    import numpy as np

    scene = synthetic_scene()
    ticks = list(synthetic_ticks(3, scene)) + list(synthetic_ticks(2, scene, n_pd=0))
    ids = np.arange(len(ticks[0].pd_ids), dtype=np.int32)
    ids.flags.writeable = False
    variants = [
        dataclasses.replace(ticks[0], action=np.asarray(ticks[0].action, np.float32), pd_ids=ids),
        dataclasses.replace(ticks[1], action=np.asarray(ticks[1].action)[:, 0].copy(), r=list(ticks[1].r)),
        dataclasses.replace(ticks[2], uav_pos=np.asfortranarray(np.asarray(ticks[2].uav_pos)),
                            uav_mode=np.array([str(m) for m in ticks[2].uav_mode])),
        dataclasses.replace(ticks[3], pd_xyz=np.zeros(0), pd_ids=np.zeros(0)),
        dataclasses.replace(ticks[0], uav_vel=np.asarray(ticks[0].uav_vel, ">f8"),
                            qos=np.asarray(ticks[0].qos, np.float16),
                            link_mask=np.asarray(ticks[0].link_mask, np.uint8),
                            serving_antenna=np.asarray(ticks[0].serving_antenna, np.float32)),
        ticks[4],
        ticks[0].normalized(),
    ]
    for tk in variants:
        _check_packed(pack_trusted_tick(tk), tk)
    # a stream through one packer: each variant repeated (the cached plan, converting the same fields), then the
    # next one (a new plan); the layout object is kept while it holds
    packer = TickPacker()
    for tk in [v for v in variants for _ in range(3)] + variants[::-1]:
        _check_packed(packer.pack(tk), tk)
    a, b = variants[0], dataclasses.replace(variants[0], t_s=variants[0].t_s + 1)
    assert packer.pack(a)[1][3] is packer.pack(b)[1][3]


def test_the_loops_fast_paths_write_the_same_file(tmp_path):
    """``write_tick(trusted=True)`` and ``write_mavlink_frames`` (the loop's calls) give the file that
    ``write_tick`` and one ``write_mavlink`` per frame give, inline and through the writer process, with the
    pedestrian count (the tick layout) changing and changing back."""
    import dataclasses

    import numpy as np

    from .helpers import heartbeat, setpoint

    scene = synthetic_scene()
    ticks = []
    for k, tk in enumerate(synthetic_ticks(40, scene)):
        n_pd = (50, 50, 3, 0, 50)[k % 5]
        raw = dataclasses.replace(tk, pd_xyz=tk.pd_xyz[:n_pd], pd_ids=tk.pd_ids[:n_pd],
                                  action=np.asarray(tk.action, np.float32))
        raw.link_mask = np.asarray(raw.link_mask) & (np.asarray(raw.link_dev) < len(scene.gd_xyz))
        ticks.append(raw)
    frames = [[("to_uav" if j % 2 else "from_uav", j % 4 + 1, (setpoint if j % 3 else heartbeat)(j, k))
               for j in range(k % 7)] for k in range(len(ticks))]

    def write(path, writer, fast):
        with Recorder(path, frame=FRAME, static=scene, flush_interval_s=None, writer=writer) as rec:
            for tk, fr in zip(ticks, frames, strict=True):
                rec.write_tick(tk, trusted=fast)
                if fast:
                    rec.write_mavlink_frames(tk.t_s, fr)
                else:
                    for direction, sysid, data in fr:
                        rec.write_mavlink(tk.t_s, direction, sysid, data)
        return path.read_bytes()

    ref = write(tmp_path / "ref.mcap", "inline", False)
    assert write(tmp_path / "fast_inline.mcap", "inline", True) == ref
    assert write(tmp_path / "fast_process.mcap", "process", True) == ref
    assert write(tmp_path / "process.mcap", "process", False) == ref


def test_mavlink_frames_are_checked(tmp_path):
    rec = Recorder(tmp_path / "m.mcap", frame=FRAME, static=synthetic_scene(), flush_interval_s=None)
    with pytest.raises(ValueError, match="sideways"):
        rec.write_mavlink_frames(0.0, [("to_uav", 1, b"\xfd"), ("sideways", 1, b"\xfd")])
    with pytest.raises(ValueError, match="outside"):
        rec.write_mavlink_frames(-1.0, [("to_uav", 1, b"\xfd")])
    rec.write_mavlink_frames(0.0, [])
    tk = next(iter(synthetic_ticks(1, synthetic_scene())))
    rec.write_tick(tk, trusted=True)
    with pytest.raises(ValueError, match="does not increase"):
        rec.write_tick(tk, trusted=True)
    rec.close()
    with pytest.raises(RecorderClosedError):
        rec.write_mavlink_frames(0.0, [("to_uav", 1, b"\xfd")])
    with pytest.raises(RecorderClosedError):
        rec.write_tick(next(iter(synthetic_ticks(1, synthetic_scene()))), trusted=True)
    assert open_log(tmp_path / "m.mcap").ticks == 1


def test_a_failure_in_the_writer_is_reported(tmp_path):
    scene = synthetic_scene()
    ticks = list(synthetic_ticks(3, scene))
    rec = Recorder(tmp_path / "e.mcap", frame=FRAME, static=scene, flush_interval_s=None)
    rec.write_tick(ticks[0])
    with rec._lock:
        rec._proc.send([("no-such-operation",)])  # the writer raises on it
    with pytest.raises(RecorderError, match="no-such-operation"):
        rec.flush()  # waits for the writer, then reports
    with pytest.raises(RecorderError, match="no-such-operation"):
        rec.write_tick(ticks[1])
    with pytest.raises(RecorderError, match="no-such-operation"):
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
    os.kill(rec._proc.proc.pid, signal.SIGKILL)
    rec._proc.proc.wait(timeout=10)
    rec._proc._reader.join(timeout=10)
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
        assert rec.writer == "inline" and rec._proc is None
        for tk in synthetic_ticks(3, scene):
            rec.write_tick(tk)
    assert open_log(tmp_path / "i.mcap").ticks == 3
    with pytest.raises(ValueError, match="writer"):
        Recorder(tmp_path / "x.mcap", frame=FRAME, static=scene, writer="thread")


def test_mavlink_datagrams_write_the_frames_file(tmp_path):
    """``write_mavlink_datagrams`` (the policy's frames of a tick as one datagram) and ``write_packed_tick`` with them
    (the loop's call) write the file ``write_tick`` and ``write_mavlink_frames`` of the same ticks and frames write,
    inline and through the writer process; bad datagrams are refused with what was expected."""
    import itertools
    import random

    from .helpers import heartbeat, setpoint

    scene = synthetic_scene()
    ticks = list(synthetic_ticks(30, scene))
    rng = random.Random(4)
    frames = [[("to_uav" if rng.random() < 0.7 else "from_uav", rng.randrange(1, 5),
                (setpoint if j % 3 else heartbeat)(j, k)) for j in range(rng.randrange(0, 9))]
              for k in range(len(ticks))]

    def grouped(fr):  # consecutive frames of one direction as one datagram, sometimes split further
        out = []
        for d, sysid, raw in fr:
            if out and out[-1][0] == d and rng.random() < 0.8:
                out[-1][1].append(sysid)
                out[-1][2].append(raw)
            else:
                out.append((d, [sysid], [raw]))
        return [(d, s, b"".join(r), list(itertools.accumulate(len(x) for x in r))) for d, s, r in out]

    # (the loop's packed path: the link devices of unused slots are -1, as GatherPacker gathers them)
    ticks = [dataclasses.replace(tk, link_dev=np.where(tk.link_mask, tk.link_dev, -1)) for tk in ticks]
    gather = GatherPacker()

    def packed(tk):
        return _packed(gather, tk)

    def write(path, writer, datagrams):
        with Recorder(path, frame=FRAME, static=scene, flush_interval_s=None, writer=writer) as rec:
            for tk, fr in zip(ticks, frames, strict=True):
                if datagrams == "packed":  # the loop's call: the tick and its frames in one hand-off
                    rec.write_packed_tick(*packed(tk), [(MAVLINK_TOPICS[d], tuple(s), b, tuple(e))
                                                        for d, s, b, e in grouped(fr)])
                    continue
                rec.write_tick(tk, trusted=True)
                if datagrams:
                    rec.write_mavlink_datagrams(tk.t_s, grouped(fr))
                else:
                    rec.write_mavlink_frames(tk.t_s, fr)
        return path.read_bytes()

    ref = write(tmp_path / "ref.mcap", "inline", False)
    assert write(tmp_path / "d_inline.mcap", "inline", True) == ref
    assert write(tmp_path / "d_process.mcap", "process", True) == ref
    assert write(tmp_path / "p_inline.mcap", "inline", "packed") == ref
    assert write(tmp_path / "p_process.mcap", "process", "packed") == ref
    counts = {t.topic: t.count for t in open_log(tmp_path / "d_process.mcap").topics}
    assert counts["/mavlink/to_uav"] == sum(d == "to_uav" for fr in frames for d, _, _ in fr) > 0

    rec = Recorder(tmp_path / "bad.mcap", frame=FRAME, static=scene, flush_interval_s=None)
    frame = setpoint(0, 0)
    for bad, what in (((("sideways", [1], frame, [len(frame)]),), "sideways"),
                      ((("to_uav", [1, 2], frame, [len(frame)]),), "one sysid per frame"),
                      ((("to_uav", [1], frame, [len(frame) - 1]),), "increasing frame ends"),
                      ((("to_uav", [1, 2], frame, [5, 5]),), "increasing frame ends"),
                      ((("to_uav", [], b"", []),), "one sysid per frame")):
        with pytest.raises(ValueError, match=what):
            rec.write_mavlink_datagrams(0.0, bad)
    rec.close()
    assert {t.topic: t.count for t in open_log(tmp_path / "bad.mcap").topics}.get("/mavlink/to_uav", 0) == 0


def _packed(gather: GatherPacker, tk) -> tuple:
    """``tk`` as the loop hands it to ``write_packed_tick`` (its link devices of unused slots -1)."""
    k, g = len(tk.pd_ids), len(tk.gd_xyz)
    layout, buf = gather.pack(tk.uav_pos, tk.uav_vel, tk.uav_battery_frac, tk.uav_energy_j, tk.pd_xyz,
                              np.arange(k), tk.pd_ids, tk.gd_xyz, tk.serving_antenna, tk.sinr_ub_db, tk.link_dev,
                              tk.link_mask, np.append(np.arange(g + k), -1), tk.link_capacity_bps,
                              tk.power_split, np.reshape(tk.action, (len(tk.uav_pos), -1)), tk.r, tk.r_hat, tk.qos)
    return tk.t_s, tk.step, tk.uav_mode.tolist(), layout, buf


def test_packed_ticks_coming_fast_are_handed_over_together(tmp_path, monkeypatch):
    """``write_packed_tick``s that come within ``HOLD_S`` of the last hand-off wait and go together (at most
    ``_MAX_HELD_TICKS`` to a pipe message), with what was written between them in order; flush and close take what
    is held. The file is the one the inline writer writes, with the tick layout changing inside a message."""
    import cosim.record.writer as writer_mod

    from .helpers import heartbeat

    scene = synthetic_scene()
    ticks = []
    for k, tk in enumerate(synthetic_ticks(75, scene)):
        n_pd = (50, 50, 3, 0, 50, 7)[k % 6]
        ticks.append(dataclasses.replace(tk, pd_xyz=tk.pd_xyz[:n_pd], pd_ids=tk.pd_ids[:n_pd],
                                         link_dev=np.where(tk.link_mask, tk.link_dev, -1)))
    for tk in ticks:
        tk.link_mask = np.asarray(tk.link_mask) & (np.asarray(tk.link_dev) < len(scene.gd_xyz) + len(tk.pd_ids))
        tk.link_dev = np.where(tk.link_mask, tk.link_dev, -1)
    gather = GatherPacker()

    def write(path, writer, sends=None):
        with Recorder(path, frame=FRAME, static=scene, flush_interval_s=None, writer=writer) as rec:
            if sends is not None:
                real = rec._proc.send
                rec._proc.send = lambda ops, *a: (sends.append([op[0] for op in ops]), real(ops, *a))[1]
            for k, tk in enumerate(ticks):
                rec.write_packed_tick(*_packed(gather, tk))
                if k % 4 == 1:
                    rec.write_mavlink(tk.t_s, "from_uav", 1, heartbeat(k, k))
                if k == 69:
                    rec.flush()
                    if sends is not None:
                        assert sends[-1][-1] == "flush"
                        flushed.append(sends[-1].count("tick"))
        return path.read_bytes()

    monkeypatch.setattr(writer_mod, "HOLD_S", 60.0)  # every tick after the first comes "fast"
    sends: list[list[str]] = []
    flushed: list[int] = []
    ref = write(tmp_path / "inline.mcap", "inline")
    assert write(tmp_path / "held.mcap", "process", sends) == ref
    per_message = [ops.count("tick") for ops in sends if "tick" in ops]
    # the first tick goes alone (no hand-off before it), then 32 at a time, then the flush's 5 and close's 5
    assert per_message == [1, writer_mod._MAX_HELD_TICKS, writer_mod._MAX_HELD_TICKS, 5, 5], per_message
    assert sum(ops.count("mav") for ops in sends) == sum(k % 4 == 1 for k in range(len(ticks)))
    assert sends[-1][-1] == "close"
    monkeypatch.setattr(writer_mod, "HOLD_S", 0.0)  # each tick at once
    sends.clear()
    assert write(tmp_path / "each.mcap", "process", sends) == ref
    assert [ops.count("tick") for ops in sends if "tick" in ops] == [1] * len(ticks)
    assert flushed == [5, 0]  # held: the flush took the ticks since the last hand-off; each at once: none left
