"""MCAP recording and replay of co-simulation runs (Foxglove-compatible); see docs/RECORDING.md."""

from cosim.record.reader import (
    LogMessage,
    LogReader,
    LogSummary,
    RecoverReport,
    Replayer,
    TickAssembler,
    iter_ticks,
    open_log,
    recover,
)
from cosim.record.scene import boxes_from_dsm, static_scene_from_world
from cosim.record.types import MavlinkFrame, StaticScene, TickRecord
from cosim.record.writer import Recorder, RecorderClosedError, install_signal_handlers

__all__ = ["LogMessage", "LogReader", "LogSummary", "MavlinkFrame", "Recorder", "RecorderClosedError", "RecoverReport",
           "Replayer", "StaticScene", "TickAssembler", "TickRecord", "boxes_from_dsm", "install_signal_handlers",
           "iter_ticks", "open_log", "recover", "static_scene_from_world"]
