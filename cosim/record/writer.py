"""The MCAP recorder: one file per run, chunked and compressed, flushed on a wall-clock interval.

By default (``writer="process"``) the file is encoded, compressed and written by a writer process
(``cosim.record.proc``): the recorder checks each tick, hands it over as bytes and returns, so the co-simulation's
tick pays only for the checks and the hand-off. ``writer="inline"`` calls the same encoder in the caller (same
bytes). See docs/RECORDING.md, "Writer process".

Crash safety: every ``flush_interval_s`` of wall time (only when something was written) the current chunk
is closed and the file flushed, so a killed process loses at most that interval; with the writer process,
a killed run's writer still writes out everything it was handed. :func:`install_signal_handlers` makes
SIGTERM/SIGINT finish the file (summary and footer) before the process exits; ``cosim record recover``
salvages a file that was never finished.
"""

from __future__ import annotations

import atexit
import math
import os
import signal
import threading
import warnings
import weakref
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from time import monotonic
from typing import BinaryIO

from cosim.errors import CosimError
from cosim.record import proc
from cosim.record import types as rt
from cosim.record.sink import COMPRESSION, LIBRARY, LOG_LEVELS, channel_specs, ns_of
from cosim.record.types import StaticScene, TickRecord
from cosim.world.geo import GeoFrame

RecorderError = proc.RecorderError

__all__ = ["LIBRARY", "Recorder", "RecorderClosedError", "RecorderError", "install_signal_handlers"]

WRITERS = ("process", "inline")
_MAX_HELD_FRAMES = 512  # MAVLink frames / log lines held back for the next hand-off before they go alone
#: with a flush thread, ticks coming within HOLD_S of the last hand-off wait and go together (one pipe write for
#: several ticks), at most MAX_HELD_TICKS of them; the writer process looks at its input every ``proc.POLL_S``
HOLD_S = proc.POLL_S
MAX_HELD_TICKS = 32
#: a MAVLink frame as the recorder takes it: (direction "to_uav" | "from_uav", sysid, the frame's bytes)
MavlinkFrames = Iterable[tuple[str, int, bytes]]


class RecorderClosedError(RuntimeError):
    """A write after :meth:`Recorder.close`."""


class _SignalDeferral:
    """The recorder's critical sections (``with``): a signal that ``install_signal_handlers`` catches in the main
    thread while it is inside one is acted on when the outermost one ends, so a file is never finished mid-write."""

    def __init__(self, act: Callable[[int], None]):
        self._main = threading.main_thread().ident
        self._act = act
        self.depth = 0
        self.pending: int | None = None

    def __enter__(self) -> None:
        if threading.get_ident() == self._main:
            self.depth += 1

    def __exit__(self, *exc: object) -> None:
        if threading.get_ident() == self._main:
            self.depth -= 1
            if self.depth == 0 and self.pending is not None:
                signum, self.pending = self.pending, None
                self._act(signum)

    def defer(self, signum: int) -> bool:
        """Called by a signal handler (main thread): True if ``signum`` waits for the end of a critical section."""
        if self.depth:
            self.pending = signum
            return True
        return False


class Recorder:
    """Writes a cosim run to an MCAP file (see docs/RECORDING.md for topics and schemas).

    Use as a context manager, or call :meth:`close`. Thread-safe: ``write_mavlink`` may be called
    from a telemetry thread while the loop calls ``write_tick``. ``writer="process"`` (default) leaves
    encoding and writing to a writer process; ``writer="inline"`` does it in the calling thread.
    """

    def __init__(self, path: str | os.PathLike[str], *, frame: GeoFrame, static: StaticScene,
                 metadata: Mapping[str, Mapping[str, str]] | None = None,
                 attachments: Iterable[tuple[str, str, bytes]] = (), flush_interval_s: float | None = 1.0,
                 compression: str = "zstd", chunk_size: int = 1 << 20, static_period_s: float = 10.0,
                 fsync: bool = False, mirror: Callable[[str, int, bytes], None] | None = None,
                 writer: str = "process"):
        if compression not in COMPRESSION:
            raise ValueError(f"compression: expected one of {sorted(COMPRESSION)}, got {compression!r}")
        if writer not in WRITERS:
            raise ValueError(f"writer: expected one of {list(WRITERS)}, got {writer!r}")
        self.path = Path(path)
        self.frame = frame
        self.static = static.normalized()
        self.static_period_s = float(static_period_s)
        self.flush_interval_s = flush_interval_s
        self._lock = threading.Lock()
        self._critical = _SignalDeferral(lambda signum: _finish_and_raise(self, signum))
        self._closed = False
        self._dirty = False
        self._ticks = 0
        self._handoffs = 0
        self._last_ns = -1
        self._n_antennas = len(self.static.antenna_xyz())
        self._specs = channel_specs()
        self._pending: list[tuple] = []  # process writer: operations not handed over yet
        self._bufs: list[bytes] = []  # the bytes of the ticks among them, in order
        self._held_frames = 0  # MAVLink frames and log lines among them
        self._hold = bool(flush_interval_s)  # ticks may wait for the next hand-off while a flush thread runs
        self._last_handoff = -math.inf  # time.monotonic() of the last hand-off
        self._mirror: Callable[[str, int, bytes], None] | None = None
        init = {"frame": (frame.lat0, frame.lon0, frame.alt0_m), "static": self.static,
                "metadata": {str(k): {str(a): str(b) for a, b in v.items()} for k, v in (metadata or {}).items()},
                "attachments": [(str(n), str(t), bytes(d)) for n, t, d in attachments], "compression": compression,
                "chunk_size": int(chunk_size), "static_period_s": self.static_period_s, "fsync": bool(fsync)}
        try:
            file: BinaryIO = open(self.path, "wb")  # noqa: SIM115 (closed by the sink or the writer process)
        except OSError as exc:
            raise CosimError(f"cannot create the log: {exc.strerror}", file=self.path) from None
        self._writer: proc.WriterProcess | proc.InlineWriter
        if writer == "process":
            try:
                self._writer = proc.WriterProcess(file, init)
            except OSError as exc:  # no subprocess here (a sandbox, resource limits): write inline
                warnings.warn(f"cannot start the MCAP writer process ({exc}); writing inline", RuntimeWarning,
                              stacklevel=2)
                writer = "inline"
                file = open(self.path, "wb")  # noqa: SIM115
        if writer == "inline":
            self._writer = proc.InlineWriter(file, init)
        self.writer = writer
        if mirror is not None:
            self.mirror = mirror  # gets (topic, log_time_ns, payload) of every message, e.g. a live Foxglove server
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if flush_interval_s:
            self._thread = threading.Thread(target=self._flush_loop, name="cosim-mcap-flush", daemon=True)
            self._thread.start()
        self._atexit = _close_at_exit(self)
        atexit.register(self._atexit)

    # --- setup ---------------------------------------------------------------------------------
    def channel_specs(self) -> dict[str, tuple[str, str, str, bytes]]:
        """topic -> (message encoding, schema name, schema encoding, schema data), as registered in the file."""
        return dict(self._specs)

    @property
    def mirror(self) -> Callable[[str, int, bytes], None] | None:
        """Called with (topic, log time ns, payload) of every message written from now on (with the writer
        process: from a thread of this process, after the writer has written it)."""
        return self._mirror

    @mirror.setter
    def mirror(self, fn: Callable[[str, int, bytes], None] | None) -> None:
        with self._critical, self._lock:
            self._mirror = self._writer.mirror = fn
            if not self._closed:
                self._pending.append(("mirror", fn is not None))
                self._handoff()

    @property
    def writer_pid(self) -> int | None:
        """The writer process's id (None when writing inline)."""
        return self._writer.pid

    # --- writing -------------------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._closed:
            raise RecorderClosedError(f"{self.path}: recorder is closed")
        if self._writer.error is not None:
            raise RecorderError(f"{self.path}: the MCAP writer failed:\n{self._writer.error}")

    def _take(self) -> tuple[list[tuple], list[bytes]]:
        """The pending operations and their ticks' bytes, taken (lock held)."""
        out = self._pending, self._bufs
        self._pending, self._bufs, self._held_frames = [], [], 0
        return out

    def _handoff(self) -> None:
        """Send the pending operations to the writer process (lock held)."""
        self._writer.send(*self._take())
        self._handoffs += 1
        self._last_handoff = monotonic()

    def write_tick(self, tick: TickRecord, frames: MavlinkFrames = ()) -> None:
        """Record one tick (times must strictly increase) and the MAVLink ``frames`` (as :meth:`write_mavlink`)
        that go with it, written after it at its time. Raises ValueError on bad shapes, indices or frames."""
        tk = tick.normalized()
        serving = tk.serving_antenna.tolist()  # (one per UAV: a few)
        if serving and (min(serving) < -1 or max(serving) >= self._n_antennas):  # (-1: none)
            raise ValueError(f"serving_antenna: expected -1 or an antenna index below {self._n_antennas} "
                             f"(site-major), got {serving}")
        ns = ns_of(tk.t_s)
        mav = _mavlink_op(ns, tk.t_s, frames)
        with self._critical, self._lock:
            self._check_open()
            if ns <= self._last_ns:
                raise ValueError(f"tick time {tk.t_s!r} s does not increase (last {self._last_ns / 1e9!r} s)")
            meta, raw = proc.pack_tick(tk)
            self._pending.append(("tick", ns, meta, len(raw)))
            self._bufs.append(raw)
            if mav[3]:
                self._pending.append(mav)
                self._held_frames += len(mav[3])
            if not self._hold or len(self._bufs) >= MAX_HELD_TICKS or monotonic() - self._last_handoff >= HOLD_S:
                self._handoff()
            self._ticks += 1
            self._last_ns = ns
            self._dirty = True

    def write_mavlink(self, t_s: float, frames: MavlinkFrames) -> None:
        """Record raw MAVLink frames at ``t_s``, in order: each (direction, sysid, raw), ``direction`` ``"to_uav"``
        (commands, setpoints) or ``"from_uav"`` (telemetry). No ordering against ticks; any thread."""
        op = _mavlink_op(ns_of(t_s), float(t_s), frames)
        if op[3]:
            self._write_event(op, len(op[3]))

    def write_log(self, t_s: float, text: str, level: str = "info", name: str = "cosim") -> None:
        """Record a line on ``/log`` (foxglove.Log); ``level`` is debug/info/warning/error/fatal."""
        if level not in LOG_LEVELS:
            raise ValueError(f"level: expected one of {sorted(LOG_LEVELS)}, got {level!r}")
        self._write_event(("log", ns_of(t_s), str(text), LOG_LEVELS[level], str(name)), 1)

    def _write_event(self, op: tuple, count: int) -> None:
        """Write a ``"mav"`` or ``"log"`` operation of ``count`` records, or hold it for the next hand-off."""
        with self._critical, self._lock:
            self._check_open()
            self._pending.append(op)  # goes with the next tick (or flush)
            self._held_frames += count
            if self._held_frames >= _MAX_HELD_FRAMES:
                self._handoff()
            self._dirty = True

    @property
    def ticks(self) -> int:
        """Ticks written so far."""
        return self._ticks

    @property
    def handoffs(self) -> int:
        """Hand-offs to the writer so far (each takes the operations waiting, ticks included, in one message)."""
        return self._handoffs

    @property
    def closed(self) -> bool:
        return self._closed

    def flush(self) -> None:
        """Close the current chunk and flush the file to the OS now (fsync too if asked); with the writer
        process, wait until it has written everything handed to it."""
        with self._critical:
            with self._lock:
                if self._closed:
                    return
                self._check_open()
                self._writer.sync(*self._take())
                self._handoffs += 1
                self._dirty = False
            self._check_open()

    def _flush_loop(self) -> None:
        interval = float(self.flush_interval_s or 1.0)
        while not self._stop.wait(interval):
            with self._lock:
                if not self._dirty or self._closed:
                    continue
                self._dirty = False
                self._pending.append(("flush", None))
                try:
                    self._handoff()
                except RecorderError:  # the writer is gone: the next write reports it
                    return

    def close(self) -> None:
        """Finish the file (summary, indexes, footer) and close it, waiting for the writer process; safe to
        call twice. Raises :class:`RecorderError` if the writer process failed."""
        with self._critical:
            self._stop.set()
            if self._thread is not None and self._thread is not threading.current_thread():
                self._thread.join()
            with self._lock:
                if self._closed:
                    return
                self._closed = True
                try:
                    self._writer.close(*self._take())
                finally:
                    atexit.unregister(self._atexit)
                if self._writer.error is not None:
                    raise RecorderError(f"{self.path}: the MCAP writer failed:\n{self._writer.error}")

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Recorder({str(self.path)!r}, ticks={self._ticks}, closed={self._closed}, writer={self.writer!r})"


def _mavlink_op(ns: int, t_s: float, frames: MavlinkFrames) -> tuple:
    """``("mav", ns, t_s, [(topic, sysid, raw), ...])`` of ``frames`` given as (direction, sysid, raw), checked."""
    topics = rt.MAVLINK_TOPICS
    try:
        batch = [(topics[d], int(s), r if r.__class__ is bytes else bytes(r)) for d, s, r in frames]
    except KeyError as exc:
        raise ValueError(f"direction: expected one of {sorted(topics)}, got {exc.args[0]!r}") from None
    return ("mav", ns, t_s, batch)


def _close_at_exit(rec: Recorder) -> Callable[[], None]:
    ref = weakref.ref(rec)

    def close() -> None:
        r = ref()
        if r is not None:
            r.close()

    return close


def _finish_and_raise(rec: Recorder, signum: int) -> None:
    rec.close()
    if signum == signal.SIGINT:
        raise KeyboardInterrupt
    raise SystemExit(128 + signum)


def install_signal_handlers(recorder: Recorder, signals: Sequence[int] = (signal.SIGTERM, signal.SIGINT)
                            ) -> Callable[[], None]:
    """Make ``signals`` finish ``recorder``'s file, then raise ``KeyboardInterrupt`` (SIGINT) or
    ``SystemExit(128 + signum)`` (others) in the main thread. A signal that arrives during a write is
    handled when that write returns, so the file is never finished mid-message. Call from the main
    thread; returns a function that restores the previous handlers."""
    previous = {s: signal.getsignal(s) for s in signals}

    def handler(signum: int, _frame: object) -> None:
        if not recorder._critical.defer(signum):
            _finish_and_raise(recorder, signum)

    for s in signals:
        signal.signal(s, handler)

    def restore() -> None:
        for s, h in previous.items():
            signal.signal(s, h)

    return restore
