"""The MCAP recorder: one file per run, chunked and compressed, flushed on a wall-clock interval.

By default (``writer="process"``) the file is encoded, compressed and written by a writer process
(``cosim.record.proc``): the recorder checks each tick, hands it over as one small message and returns, so
the co-simulation's tick pays only for the checks and the hand-off. ``writer="inline"`` does the same work
in the caller (same bytes). See docs/RECORDING.md, "Writer process".

Crash safety: every ``flush_interval_s`` of wall time (only when something was written) the current chunk
is closed and the file flushed, so a killed process loses at most that interval; with the writer process,
a killed run's writer still writes out everything it was handed. :func:`install_signal_handlers` makes
SIGTERM/SIGINT finish the file (summary and footer) before the process exits; ``cosim record recover``
salvages a file that was never finished.
"""

from __future__ import annotations

import atexit
import contextlib
import fcntl
import math
import operator
import os
import signal
import subprocess
import sys
import threading
import warnings
import weakref
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from threading import get_ident
from time import monotonic as _monotonic
from typing import TYPE_CHECKING, Any, BinaryIO

import cosim
from cosim.errors import CosimError
from cosim.record import proc
from cosim.record import types as rt
from cosim.record.sink import (
    COMPRESSION,
    LIBRARY,
    LOG_LEVELS,
    FileSink,
    TickPacker,
    channel_specs,
    ns_of,
    unpack_tick,
)
from cosim.record.types import StaticScene, TickRecord
from cosim.world.geo import GeoFrame

if TYPE_CHECKING:
    import numpy as np

__all__ = ["LIBRARY", "Recorder", "RecorderClosedError", "RecorderError", "install_signal_handlers"]

WRITERS = ("process", "inline")
_PIPE_BYTES = 1 << 20  # the hand-off pipe's capacity (Linux): ~100 paper-scale ticks of slack for the writer
_lt = operator.lt
_MAX_PENDING = 512  # MAVLink frames / log lines held back for the next tick's hand-off before they go alone
#: ``write_packed_tick``: ticks coming faster than this (s) after the last hand-off are held and handed over together
#: (one pipe write for several ticks), at most ``_MAX_HELD_TICKS`` of them; the writer process looks at its input
#: every ``proc.POLL_S`` anyway
HOLD_S = proc.POLL_S
_MAX_HELD_TICKS = 32


class RecorderClosedError(RuntimeError):
    """A write after :meth:`Recorder.close`."""


class RecorderError(RuntimeError):
    """The writer process failed (its traceback is in the message) or ended unexpectedly."""


class _WriterProcess:
    """The recorder's end of the writer process (``cosim.record.proc``): operations out, answers in."""

    def __init__(self, file: BinaryIO, init: dict[str, Any]):
        r_ops, w_ops = os.pipe()
        r_back, w_back = os.pipe()
        with contextlib.suppress(AttributeError, OSError):  # a larger pipe absorbs the writer's hiccups
            fcntl.fcntl(w_ops, fcntl.F_SETPIPE_SZ, _PIPE_BYTES)  # type: ignore[attr-defined]
        root = str(Path(cosim.__file__).resolve().parents[1])  # the child imports the same cosim
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([root, *filter(None, [os.environ.get("PYTHONPATH")])])}
        fd_file = file.fileno()
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-c", "import sys; from cosim.record.proc import main; main(sys.argv[1:])",
                 str(r_ops), str(w_back), str(fd_file)],
                pass_fds=(r_ops, w_back, fd_file), stdin=subprocess.DEVNULL, env=env, start_new_session=True)
        except BaseException:
            for fd in (r_ops, w_ops, r_back, w_back):
                os.close(fd)
            raise
        finally:
            file.close()  # the writer has its own descriptor
        os.close(r_ops)
        os.close(w_back)
        self._out: int | None = w_ops  # closed in close()
        self._in = r_back  # closed by the reader thread
        self.error: str | None = None
        self.mirror: Callable[[str, int, bytes], None] | None = None
        self._acks: dict[int, threading.Event] = {}
        self._token = 0
        self._closed = threading.Event()
        self._reader = threading.Thread(target=self._read, name="cosim-mcap-answers", daemon=True)
        self._reader.start()
        self.sync([("init", init)])  # header, metadata and attachments are on disk when the recorder returns

    def _read(self) -> None:
        try:
            while (got := proc.receive(self._in)) is not None:
                msg = got[0]
                kind = msg[0]
                if kind == "mirror":
                    fn = self.mirror
                    if fn is not None:
                        for topic, ns, data in msg[1]:
                            try:
                                fn(topic, ns, data)
                            except Exception as exc:  # noqa: BLE001 - reported on the next write
                                self.error = self.error or f"the live mirror failed: {exc!r}"
                elif kind == "ack":
                    ev = self._acks.pop(msg[1], None)
                    if ev is not None:
                        ev.set()
                elif kind == "error":
                    self.error = self.error or msg[1]
                elif kind == "closed":
                    self._closed.set()
        finally:
            os.close(self._in)
            if not self._closed.is_set() and self.error is None:
                code = self.proc.poll()
                self.error = f"the MCAP writer process ended unexpectedly (exit code {code})"
            for ev in list(self._acks.values()):
                ev.set()
            self._closed.set()

    def send(self, ops: list[tuple], buffers: Sequence[Any] = (), raw_len: int | None = None) -> None:
        try:
            if self._out is None:
                raise BrokenPipeError
            proc.send(self._out, ops, buffers, raw_len)
        except BrokenPipeError:  # the writer is gone
            self._reader.join(timeout=5)
            raise RecorderError(self.error or "the MCAP writer process is gone") from None

    def sync(self, ops: list[tuple], buffers: Sequence[Any] = (), raw_len: int | None = None) -> None:
        """Send ``ops`` (with their ticks' ``buffers``) and a flush, and wait until the writer has done them."""
        self._token += 1
        ev = self._acks[self._token] = threading.Event()
        self.send([*ops, ("flush", self._token)], buffers, raw_len)
        ev.wait()

    def close(self, ops: list[tuple], buffers: Sequence[Any] = (), raw_len: int | None = None) -> None:
        """Send ``ops`` (with their ticks' ``buffers``) and ``close``, then wait for the writer to finish the file
        and exit."""
        try:
            with contextlib.suppress(RecorderError):
                self.send([*ops, ("close",)], buffers, raw_len)
        finally:
            if self._out is not None:
                os.close(self._out)
                self._out = None
            self._closed.wait()
            self._reader.join()
            self.proc.wait()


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
        self._main = threading.main_thread().ident
        self._busy = 0
        self._pending_signal: int | None = None
        self._closed = False
        self._dirty = False
        self._ticks = 0
        self._last_ns = -1
        self._n_antennas = len(self.static.antenna_xyz())
        self._specs = channel_specs()
        self._pending: list[tuple] = []  # process writer: operations not handed over yet
        self._held = 0  # MAVLink frames and log lines among them
        self._bufs: list[Any] = []  # the buffers of the ticks among them, in order
        self._raw = 0  # their length in bytes
        self._last_handoff = -math.inf  # time.monotonic() of the last hand-off
        self._packer = TickPacker()
        self._sent_layout: tuple | None = None  # the tick layout the writer process has (it keeps the last)
        self._mirror: Callable[[str, int, bytes], None] | None = None
        kwargs = {"static": self.static, "metadata": {str(k): {str(a): str(b) for a, b in v.items()}
                                                      for k, v in (metadata or {}).items()},
                  "attachments": [(str(n), str(t), bytes(d)) for n, t, d in attachments], "compression": compression,
                  "chunk_size": int(chunk_size), "static_period_s": self.static_period_s, "fsync": bool(fsync)}
        try:
            file: BinaryIO = open(self.path, "wb")  # noqa: SIM115 (closed by the sink or the writer process)
        except OSError as exc:
            raise CosimError(f"cannot create the log: {exc.strerror}", file=self.path) from None
        self._sink: FileSink | None = None
        self._proc: _WriterProcess | None = None
        if writer == "process":
            try:
                self._proc = _WriterProcess(file, {**kwargs, "frame": (frame.lat0, frame.lon0, frame.alt0_m)})
            except OSError as exc:  # no subprocess here (a sandbox, resource limits): write inline
                warnings.warn(f"cannot start the MCAP writer process ({exc}); writing inline", RuntimeWarning,
                              stacklevel=2)
                writer = "inline"
                file = open(self.path, "wb")  # noqa: SIM115
        if writer == "inline":
            self._sink = FileSink(file, frame=frame, **kwargs)  # type: ignore[arg-type]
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
        with self._lock:
            self._mirror = fn
            if self._sink is not None:
                self._sink.mirror = fn
            elif self._proc is not None and not self._closed:
                self._proc.mirror = fn
                self._pending.append(("mirror", fn is not None))
                self._handoff()

    # --- writing -------------------------------------------------------------------------------
    def _enter(self) -> bool:
        main = threading.get_ident() == self._main
        if main:
            self._busy += 1
        return main

    def _leave(self, main: bool) -> None:
        if main:
            self._busy -= 1
            if self._busy == 0 and self._pending_signal is not None:
                self._deliver_signal()

    def _deliver_signal(self) -> None:
        """Handle the signal that arrived during a write (``install_signal_handlers``)."""
        signum, self._pending_signal = self._pending_signal, None
        _finish_and_raise(self, signum)  # type: ignore[arg-type]

    def _check_open(self) -> None:
        if self._closed:
            raise RecorderClosedError(f"{self.path}: recorder is closed")
        if self._proc is not None and self._proc.error is not None:
            raise RecorderError(f"{self.path}: the MCAP writer failed:\n{self._proc.error}")

    def _take(self) -> tuple[list[tuple], list[Any], int]:
        """The pending operations, their ticks' buffers and those buffers' length, taken (lock held)."""
        out = self._pending, self._bufs, self._raw
        self._pending, self._held, self._bufs, self._raw = [], 0, [], 0
        return out

    def _handoff(self) -> None:
        """Send the pending operations to the writer process (lock held)."""
        self._proc.send(*self._take())  # type: ignore[union-attr]
        self._last_handoff = _monotonic()

    def write_tick(self, tick: TickRecord, *, trusted: bool = False) -> None:
        """Record one tick (times must strictly increase). Raises ValueError on bad shapes.

        ``trusted``: the caller guarantees shapes, row counts and indices: only the dtypes are made canonical
        (``TickRecord.canonical``) and the time order checked; the file is the same."""
        if trusted and self._sink is None:  # to the writer process: canonical dtypes and packing in one pass
            tk = None
            t_s, meta, buffers, raw_len = self._packer.pack(tick)
        else:
            tk = tick.canonical() if trusted else tick.normalized()
            t_s, meta, buffers, raw_len = tk.t_s, None, None, 0
        self._put_tick(t_s, tk, meta, buffers, raw_len, check=not trusted)

    def write_packed_tick(self, t_s: float, step: int, modes: list[str], layout: tuple, buf: np.ndarray,
                          datagrams: list[tuple[str, tuple[int, ...], bytes, tuple[int, ...]]] | None = None) -> None:
        """Record one tick given packed: ``layout`` and ``buf`` as :class:`cosim.record.gather.GatherPacker` packs
        them, ``modes`` a list of str (the co-simulation loop's path: no record object, no per-field plan). The same
        time-order check as :meth:`write_tick` and the same file as for the unpacked record. The recorder keeps
        ``buf`` (and ``datagrams``) until it hands them over, up to ``HOLD_S`` later: do not write into them.

        ``datagrams``: the tick's MAVLink frames, recorded at its time in the same hand-off, as
        :meth:`write_mavlink_datagrams` takes them but with the topic (``types.MAVLINK_TOPICS``) in place of the
        direction and, being the loop's own frame log, not checked again."""
        t_s = float(t_s)
        meta = (t_s, int(step), modes, layout)
        tk = unpack_tick(meta, buf) if self._sink is not None else None
        self._put_tick(t_s, tk, meta, (buf,), buf.nbytes, check=False, datagrams=datagrams or None, hold=True)

    def _put_tick(self, t_s: float, tk: TickRecord | None, meta: tuple | None, buffers: Any, raw_len: int,
                  check: bool, datagrams: list | None = None, hold: bool = False) -> None:
        """``write_tick``'s common part: a canonical record ``tk`` (inline, or to pack), or one already packed
        (meta, buffers) for the writer process; ``check``: the serving antennas against the scene; ``datagrams``:
        a ``"mavd"`` operation's frames at the tick's time, written after it; ``hold``: the buffers are the
        recorder's to keep (nobody writes into them), so the tick may wait for the next hand-off (``HOLD_S``)."""
        ns = round(t_s * 1e9)
        if not 0 <= ns < 2**63:
            ns_of(t_s)  # raises
        # (``_enter`` / ``_leave`` written out: this runs every tick)
        main = get_ident() == self._main
        if main:
            self._busy += 1
        try:
            with self._lock:
                if self._closed or (self._proc is not None and self._proc.error is not None):
                    self._check_open()
                if check:
                    k = tk.serving_antenna
                    if k.size and (k.min() < -1 or k.max() >= self._n_antennas):
                        raise ValueError(f"serving_antenna: expected -1 or an antenna index below "
                                         f"{self._n_antennas} (site-major), got {k.tolist()}")
                if ns <= self._last_ns:
                    raise ValueError(f"tick time {t_s!r} s does not increase (last {self._last_ns / 1e9!r} s)")
                if self._sink is not None:
                    self._sink.tick(tk, ns)
                    if datagrams is not None:
                        self._sink.mavlink_datagrams(ns, t_s, datagrams)
                else:
                    if meta is None:  # a checked (untrusted) tick
                        _, meta, buffers, raw_len = self._packer.pack(tk)
                    layout = meta[3]
                    if layout is self._sent_layout:  # the writer process keeps the last layout it was sent
                        meta = (*meta[:3], None)
                    ops = self._pending
                    ops.append(("tick", ns, meta, raw_len))
                    if datagrams is not None:  # (after the tick, as when held for the next hand-off)
                        ops.append(("mavd", ns, t_s, datagrams))
                    self._bufs.extend(buffers)
                    self._raw += raw_len
                    self._sent_layout = layout
                    if (not hold or len(self._bufs) >= _MAX_HELD_TICKS  # (a held tick has one buffer)
                            or _monotonic() - self._last_handoff >= HOLD_S):
                        self._handoff()
                self._ticks += 1
                self._last_ns = ns
                self._dirty = True
        finally:
            if main:
                self._busy -= 1
                if self._busy == 0 and self._pending_signal is not None:
                    self._deliver_signal()

    def _write_event(self, op: tuple) -> None:
        main = self._enter()
        try:
            with self._lock:
                self._check_open()
                if self._sink is not None:
                    getattr(self._sink, "mavlink" if op[0] == "mav" else "log")(*op[1:])
                else:
                    self._pending.append(op)  # goes with the next tick (or flush)
                    self._held += 1
                    if self._held >= _MAX_PENDING:
                        self._handoff()
                self._dirty = True
        finally:
            self._leave(main)

    def write_mavlink(self, t_s: float, direction: str, sysid: int, raw: bytes) -> None:
        """Record one raw MAVLink frame; ``direction`` is ``"to_uav"`` or ``"from_uav"``."""
        topic = rt.MAVLINK_TOPICS.get(direction)
        if topic is None:
            raise ValueError(f"direction: expected one of {sorted(rt.MAVLINK_TOPICS)}, got {direction!r}")
        self._write_event(("mav", ns_of(t_s), float(t_s), topic, int(sysid), bytes(raw)))

    def write_mavlink_frames(self, t_s: float, frames: Iterable[tuple[str, int, bytes]]) -> None:
        """Record raw MAVLink frames ``(direction, sysid, raw)`` at ``t_s``, in order: the same records as one
        :meth:`write_mavlink` each, with the recorder's checks and lock taken once and the frames handed over as
        one operation (the loop's frames of a tick)."""
        ns, t = ns_of(t_s), float(t_s)
        topics = rt.MAVLINK_TOPICS
        try:
            batch = [(topics[direction], int(sysid), bytes(raw)) for direction, sysid, raw in frames]
        except KeyError as exc:
            raise ValueError(f"direction: expected one of {sorted(topics)}, got {exc.args[0]!r}") from None
        if batch:
            self._hold_frames(("mavs", ns, t, batch), len(batch))

    def write_mavlink_datagrams(self, t_s: float,
                                datagrams: Iterable[tuple[str, Sequence[int], bytes, Sequence[int]]]) -> None:
        """Record MAVLink frames that travelled together at ``t_s``: per datagram (direction, the sysid of each
        frame, the frames back to back, each frame's end offset), in order. The same records as
        :meth:`write_mavlink_frames` of the frames, split where they are written (the policy's frames of a tick go
        as one datagram)."""
        ns, t = ns_of(t_s), float(t_s)
        topics = rt.MAVLINK_TOPICS
        batch = []
        held = 0
        for direction, sysids, data, ends in datagrams:
            topic = topics.get(direction)
            if topic is None:
                raise ValueError(f"direction: expected one of {sorted(topics)}, got {direction!r}")
            sysids, ends = tuple(map(int, sysids)), tuple(map(int, ends))
            if data.__class__ is not bytes:
                data = bytes(data)
            if (len(sysids) != len(ends) or not ends or ends[-1] != len(data)
                    or not all(map(_lt, (0, *ends[:-1]), ends))):
                raise ValueError(f"a datagram of {len(data)} bytes: expected one sysid per frame and increasing frame "
                                 f"ends up to its length, got sysids {list(sysids)} and ends {list(ends)}")
            batch.append((topic, sysids, data, ends))
            held += len(ends)
        if batch:
            self._hold_frames(("mavd", ns, t, batch), held)

    def _hold_frames(self, op: tuple, frames: int) -> None:
        """Write a ``"mavs"`` / ``"mavd"`` operation of ``frames`` frames (inline), or hold it for the next hand-off."""
        main = get_ident() == self._main  # (``_enter`` / ``_leave`` written out: this runs every tick)
        if main:
            self._busy += 1
        try:
            with self._lock:
                if self._closed or (self._proc is not None and self._proc.error is not None):
                    self._check_open()
                if self._sink is not None:
                    (self._sink.mavlink_frames if op[0] == "mavs" else self._sink.mavlink_datagrams)(*op[1:])
                else:
                    self._pending.append(op)  # they go with the next tick (or flush)
                    self._held += frames
                    if self._held >= _MAX_PENDING:
                        self._handoff()
                self._dirty = True
        finally:
            if main:
                self._busy -= 1
                if self._busy == 0 and self._pending_signal is not None:
                    self._deliver_signal()

    def write_log(self, t_s: float, text: str, level: str = "info", name: str = "cosim") -> None:
        """Record a line on ``/log`` (foxglove.Log); ``level`` is debug/info/warning/error/fatal."""
        if level not in LOG_LEVELS:
            raise ValueError(f"level: expected one of {sorted(LOG_LEVELS)}, got {level!r}")
        self._write_event(("log", ns_of(t_s), str(text), LOG_LEVELS[level], str(name)))

    @property
    def ticks(self) -> int:
        """Ticks written so far."""
        return self._ticks

    @property
    def closed(self) -> bool:
        return self._closed

    def flush(self) -> None:
        """Close the current chunk and flush the file to the OS now (fsync too if asked); with the writer
        process, wait until it has written everything handed to it."""
        main = self._enter()
        try:
            with self._lock:
                if self._closed:
                    return
                self._check_open()
                if self._sink is not None:
                    self._sink.flush()
                else:
                    self._proc.sync(*self._take())  # type: ignore[union-attr]
                self._dirty = False
            self._check_open()
        finally:
            self._leave(main)

    def _flush_loop(self) -> None:
        interval = float(self.flush_interval_s or 1.0)
        while not self._stop.wait(interval):
            with self._lock:
                if not self._dirty or self._closed:
                    continue
                self._dirty = False
                try:
                    if self._sink is not None:
                        self._sink.flush()
                    else:
                        self._pending.append(("flush", None))
                        self._handoff()
                except Exception:  # noqa: BLE001 - the next write reports it (the writer's error, or the sink's)
                    if self._sink is not None:
                        raise
                    return

    def close(self) -> None:
        """Finish the file (summary, indexes, footer) and close it, waiting for the writer process; safe to
        call twice. Raises :class:`RecorderError` if the writer process failed."""
        main = self._enter()
        try:
            self._stop.set()
            if self._thread is not None and self._thread is not threading.current_thread():
                self._thread.join()
            with self._lock:
                if self._closed:
                    return
                self._closed = True
                try:
                    if self._sink is not None:
                        self._sink.finish()
                    else:
                        self._proc.close(*self._take())  # type: ignore[union-attr]
                finally:
                    atexit.unregister(self._atexit)
                if self._proc is not None and self._proc.error is not None:
                    raise RecorderError(f"{self.path}: the MCAP writer failed:\n{self._proc.error}")
        finally:
            self._leave(main)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Recorder({str(self.path)!r}, ticks={self._ticks}, closed={self._closed}, writer={self.writer!r})"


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
        if recorder._busy:
            recorder._pending_signal = signum
            return
        _finish_and_raise(recorder, signum)

    for s in signals:
        signal.signal(s, handler)

    def restore() -> None:
        for s, h in previous.items():
            signal.signal(s, h)

    return restore
