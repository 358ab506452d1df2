"""Same inputs, same payloads: no wall clock inside messages, metadata or attachments."""

from __future__ import annotations

import time

from mcap.reader import make_reader

from cosim.record.reader import LogReader

from .helpers import record_run


def _content(path):
    with open(path, "rb") as f:
        r = make_reader(f)
        msgs = [(c.topic, m.log_time, m.publish_time, m.sequence, m.data)
                for _s, c, m in r.iter_messages(log_time_order=False)]
        schemas = sorted((s.name, s.encoding, s.data) for s in r.get_summary().schemas.values())
    with LogReader(path) as lr:
        return msgs, schemas, lr.metadata(), lr.attachments()


def test_two_recordings_have_identical_payloads(tmp_path):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    record_run(a, 25, flush_interval_s=0.05)  # wall-clock flushes: chunking differs run to run
    time.sleep(0.05)
    record_run(b, 25, flush_interval_s=0.05)
    ca, cb = _content(a), _content(b)
    assert ca[0] == cb[0]  # every message: topic, times, sequence, bytes
    assert ca[1:] == cb[1:]  # schemas, metadata, attachments


def test_without_wall_clock_flushes_files_are_byte_identical(tmp_path):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    record_run(a, 25, chunk_size=32 * 1024)
    record_run(b, 25, chunk_size=32 * 1024)
    assert a.read_bytes() == b.read_bytes()


def test_different_data_gives_different_payloads(tmp_path):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    record_run(a, 5, seed=1)
    record_run(b, 5, seed=2)
    ma, mb = _content(a)[0], _content(b)[0]
    assert [m[:4] for m in ma] == [m[:4] for m in mb]
    assert [m[4] for m in ma] != [m[4] for m in mb]
