"""Subprocess for the crash tests: writes paper-scale ticks and reports each one on stdout.

usage: child_writer.py OUT.mcap MODE FLUSH_S
  MODE stream: write ticks forever (a tick every ~2 ms), print "tick STEP MONOTONIC" after each
  MODE stall:  write 40 ticks, print "stalled", then sleep (the recorder is never closed)
  MODE signal: like stream, with install_signal_handlers (SIGTERM/SIGINT finish the file)
  MODE handed: like stall, without a flush interval (FLUSH_S 0); prints "handed WRITER_PID" (nothing
               is flushed: only the writer process seeing its input end writes the ticks out)
"""

from __future__ import annotations

import sys
import time

from cosim.record import Recorder, install_signal_handlers
from cosim.world.geo import GeoFrame
from tests.reference.synthetic_run import synthetic_scene, synthetic_ticks


def main() -> None:
    out, mode, flush_s = sys.argv[1], sys.argv[2], float(sys.argv[3])
    scene = synthetic_scene()
    rec = Recorder(out, frame=GeoFrame(52.5, 13.4), static=scene, flush_interval_s=flush_s or None)
    if mode == "signal":
        install_signal_handlers(rec)
    n = 40 if mode in ("stall", "handed") else 10**7
    for tick in synthetic_ticks(n, scene, tick_s=0.1):
        rec.write_tick(tick)
        rec.write_mavlink(tick.t_s, [("from_uav", 1, bytes([0xFD, 0, 0, 0, 0, 1, 1, 0, 0, 0, 0, 0]))])
        if mode not in ("stall", "handed"):
            print(f"tick {tick.step} {time.monotonic():.6f}", flush=True)
            time.sleep(0.002)
    if mode == "handed":
        rec.write_log(4.0, "the last words")  # held back for the next hand-off: lost with the process
        print(f"handed {rec.writer_pid}", flush=True)
    else:
        print("stalled", flush=True)
    time.sleep(600)


if __name__ == "__main__":
    main()
