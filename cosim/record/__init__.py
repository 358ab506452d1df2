"""MCAP recording and replay of co-simulation runs (Foxglove-compatible); see docs/RECORDING.md."""

from cosim.record.types import MavlinkFrame, StaticScene, TickRecord
from cosim.record.writer import Recorder, RecorderClosedError, install_signal_handlers

__all__ = ["MavlinkFrame", "Recorder", "RecorderClosedError", "StaticScene", "TickRecord", "install_signal_handlers"]
