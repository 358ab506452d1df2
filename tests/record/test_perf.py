"""The recording cost measurement (``benchmarks/recording_cost.py``) at paper scale (4 UAVs, 50 PDs, 50 GDs, m = 5,
16 MAVLink frames a tick) runs end to end, inline and with the writer process, and reports sane figures. The times
are reported, not asserted: speed targets live in ``benchmarks/`` and the bench's own output."""

from __future__ import annotations

import math

from benchmarks.recording_cost import measure


def _sane(r: dict) -> None:
    assert all(math.isfinite(v) and v >= 0 for v in r.values()), r
    assert 0 < r["tick_us"] <= r["wall_us"]  # (the wall time includes every write)
    assert 0.5 < r["mb_per_1000_ticks"] < 10.0


def test_write_cost_is_measured_at_paper_scale(tmp_path):
    r = measure(n_ticks=200, frames_per_uav=4, folder=str(tmp_path), writer="inline")
    print(f"\nrecording: {r['tick_us']:.0f} us/tick write_tick incl. MAVLink ({r['normalize_us']:.0f} checks, "
          f"{r['encode_us']:.0f} encode); {r['mb_per_1000_ticks']:.2f} MB per 1000 ticks")
    _sane(r)
    assert r["encode_us"] > 0 and r["normalize_us"] > 0


def test_handoff_to_the_writer_process_is_measured(tmp_path):
    r = measure(n_ticks=200, frames_per_uav=4, folder=str(tmp_path), writer="process", pace_us=1000.0)
    print(f"\nwriter process: {r['tick_us']:.0f} us/tick write_tick incl. MAVLink; "
          f"{r['encode_us']:.0f} us encode inline")
    _sane(r)
    assert r["wall_us"] >= 1000.0  # the paced ticks: at least pace_us each
