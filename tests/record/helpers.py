"""Helpers for the recorder tests: a paper-scale synthetic run written to MCAP."""

from __future__ import annotations

from pathlib import Path

from cosim.record import Recorder, StaticScene, TickRecord
from cosim.world.geo import GeoFrame
from tests.reference.synthetic_run import synthetic_scene, synthetic_ticks

FRAME = GeoFrame(52.52, 13.405, 34.0)
META = {"scenario": {"name": "synthetic", "seed": "7"}, "versions": {"cosim": "0.1.0", "mcap": "1.6.0"},
        "policy": {"checkpoint_sha256": "ab" * 32}}
SCENARIO_TEXT = b'name = "synthetic"\nseed = 7\n'


def heartbeat(sysid: int, seq: int) -> bytes:
    """A MAVLink 2 HEARTBEAT-shaped frame (id 0): header, 9-byte payload, 2-byte CRC."""
    return bytes([0xFD, 9, 0, 0, seq % 256, sysid, 1, 0, 0, 0]) + bytes(9) + b"\x12\x34"


def setpoint(sysid: int, seq: int) -> bytes:
    """A MAVLink 2 frame with msgid 84 (SET_POSITION_TARGET_LOCAL_NED)."""
    return bytes([0xFD, 53, 0, 0, seq % 256, 255, 190, 84, 0, 0]) + bytes(53) + b"\xab\xcd"


def record_run(path: Path, n_ticks: int, *, scene: StaticScene | None = None, seed: int = 1,
               mavlink: bool = True, **kw) -> list[TickRecord]:
    """Write ``n_ticks`` paper-scale ticks (4 UAVs, 50 PDs, 50 GDs, m = 5) and per-tick MAVLink frames."""
    scene = scene or synthetic_scene()
    ticks = [t.normalized() for t in synthetic_ticks(n_ticks, scene, seed=seed)]
    kw.setdefault("flush_interval_s", None)
    with Recorder(path, frame=FRAME, static=scene, metadata=META,
                  attachments=[("scenario.toml", "application/toml", SCENARIO_TEXT)], **kw) as rec:
        for tk in ticks:
            rec.write_tick(tk)
            if mavlink:
                rec.write_mavlink(tk.t_s, [frame for i in range(len(tk.uav_pos))
                                           for frame in (("to_uav", i + 1, setpoint(i + 1, tk.step)),
                                                         ("from_uav", i + 1, heartbeat(i + 1, tk.step)))])
        rec.write_log(ticks[-1].t_s, "episode done", "info")
    return ticks
