"""Recording cost at paper scale: ``python benchmarks/recording_cost.py [--ticks N] [--uavs N] ...``.

Prints the wall time per tick of ``Recorder.write_tick`` with the tick's MAVLink frames, its parts (the checks,
``TickRecord.normalized``; the encoding, ``TickEncoder.encode``) and the file size per 1,000 ticks, for each
compression, with the writer inline; then the caller's cost with the writer process (the hand-off), with the ticks
paced as a co-simulation's (``--pace-us`` of other work between ticks), and the whole run's wall time including
``close``. Synthetic ticks (``tests/reference/synthetic_run.py``).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from cosim.record.encode import TickEncoder  # noqa: E402
from cosim.record.writer import Recorder  # noqa: E402
from cosim.world.geo import GeoFrame  # noqa: E402
from tests.reference.synthetic_run import synthetic_scene, synthetic_ticks  # noqa: E402

FRAME = GeoFrame(52.52, 13.405, 34.0)
FRAME_BYTES = bytes([0xFD, 28, 0, 0, 0, 1, 1, 33, 0, 0]) + bytes(30)  # GLOBAL_POSITION_INT-sized


def measure(n_ticks: int = 1000, n_uav: int = 4, n_pd: int = 50, n_gd: int = 50, m: int = 5,
            frames_per_uav: int = 4, compression: str = "zstd", flush_interval_s: float | None = 1.0,
            folder: str | None = None, writer: str = "inline", pace_us: float = 0.0) -> dict[str, float]:
    """Record a synthetic run; returns µs per tick (``tick_us``: ``write_tick`` with the tick's frames; ``encode_us``:
    the encoding alone; ``normalize_us``: the checks alone; ``wall_us``: everything, ``close`` included) and the size.

    ``pace_us``: busy time between ticks (the rest of a co-simulation tick), left out of the figures except
    ``wall_us``."""
    scene = synthetic_scene(n_uav=n_uav, n_gd=n_gd, n_building=300)
    ticks = list(synthetic_ticks(n_ticks, scene, n_pd=n_pd, m=m))
    frames = [("from_uav", i + 1, FRAME_BYTES) for i in range(n_uav) for _ in range(frames_per_uav)]
    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        path = Path(tmp) / "bench.mcap"
        w0 = time.perf_counter()
        with Recorder(path, frame=FRAME, static=scene, compression=compression,
                      flush_interval_s=flush_interval_s, writer=writer) as rec:
            t_tick = 0.0
            for tk in ticks:
                a = time.perf_counter()
                rec.write_tick(tk, frames)
                b = time.perf_counter()
                t_tick += b - a
                while time.perf_counter() - b < pace_us * 1e-6:
                    pass
        wall = time.perf_counter() - w0
        size = os.path.getsize(path)
    norm = [t.normalized() for t in ticks]
    enc = TickEncoder(FRAME, scene.normalized())
    a = time.perf_counter()
    for i, tk in enumerate(norm):
        enc.encode(tk, i * 10**9)
    t_enc = time.perf_counter() - a
    a = time.perf_counter()
    for tk in ticks:
        tk.normalized()
    t_norm = time.perf_counter() - a
    return {"tick_us": t_tick / n_ticks * 1e6, "encode_us": t_enc / n_ticks * 1e6,
            "normalize_us": t_norm / n_ticks * 1e6, "mb_per_1000_ticks": size / n_ticks * 1000 / 1e6,
            "wall_us": wall / n_ticks * 1e6}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ticks", type=int, default=1000)
    p.add_argument("--uavs", type=int, default=4)
    p.add_argument("--pds", type=int, default=50)
    p.add_argument("--gds", type=int, default=50)
    p.add_argument("--m", type=int, default=5)
    p.add_argument("--frames", type=int, default=4, help="MAVLink frames per UAV per tick")
    p.add_argument("--pace-us", type=float, default=1000.0, help="other work per tick with the writer process")
    a = p.parse_args()
    print(f"{a.ticks} ticks, {a.uavs} UAVs, {a.pds} PDs, {a.gds} GDs, m = {a.m}, {a.frames} MAVLink frames/UAV/tick")
    for comp in ("zstd", "lz4", "none"):
        r = measure(a.ticks, a.uavs, a.pds, a.gds, a.m, a.frames, comp)
        print(f"{comp:5s} {r['tick_us']:7.0f} us/tick write_tick with MAVLink ({r['normalize_us']:.0f} checks, "
              f"{r['encode_us']:.0f} encode); {r['mb_per_1000_ticks']:.2f} MB per 1000 ticks")
    r = measure(a.ticks, a.uavs, a.pds, a.gds, a.m, a.frames, "zstd", writer="process", pace_us=a.pace_us)
    print(f"zstd, writer process, {a.pace_us:.0f} us of other work per tick: {r['tick_us']:.0f} us/tick write_tick "
          f"with MAVLink; {r['wall_us']:.0f} us/tick wall in all")


if __name__ == "__main__":
    main()
