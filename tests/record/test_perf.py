"""Recording cost at paper scale (4 UAVs, 50 PDs, 50 GDs, m = 5, 16 MAVLink frames a tick)."""

from __future__ import annotations

from cosim.record.bench import measure

# The target is well under 1 ms a tick; the bound leaves room for a loaded 2-core CI machine.
BOUND_US = 2000.0


def test_write_cost_per_tick_at_paper_scale(tmp_path):
    r = measure(n_ticks=200, frames_per_uav=4, folder=str(tmp_path), writer="inline")
    print(f"\nrecording: {r['total_us']:.0f} us/tick incl. MAVLink ({r['tick_us']:.0f} write_tick, "
          f"{r['encode_us']:.0f} encode); {r['mb_per_1000_ticks']:.2f} MB per 1000 ticks")
    assert r["total_us"] < BOUND_US
    assert r["encode_us"] < r["tick_us"] < r["total_us"]
    assert 0.5 < r["mb_per_1000_ticks"] < 10.0


def test_handoff_to_the_writer_process_is_cheaper_than_writing(tmp_path):
    r = measure(n_ticks=200, frames_per_uav=4, folder=str(tmp_path), writer="process", pace_us=1000.0)
    print(f"\nwriter process: {r['total_us']:.0f} us/tick incl. MAVLink ({r['tick_us']:.0f} write_tick); "
          f"{r['encode_us']:.0f} us encode inline")
    assert r["tick_us"] < r["total_us"] < BOUND_US / 2
    assert 0.5 < r["mb_per_1000_ticks"] < 10.0
