"""The recorder's operations and where they are applied: in a writer process (off the co-simulation's tick), or
inline.

The :class:`~cosim.record.writer.Recorder` sends lists of operations, applied in order by an :class:`Applier` to one
:class:`~cosim.record.sink.FileSink`: its :class:`WriterProcess` starts a Python running :func:`main` with three
inherited file descriptors (a pipe of operations, a pipe of answers, the log file, opened by the recorder so that a
bad path fails in the caller); its :class:`InlineWriter` applies them at once in the recorder's process. A message on
a pipe is two little-endian uint32 lengths, a pickle (protocol 5) and raw bytes (its ticks' arrays). Operations:

- ``("init", kwargs)`` first (followed by a flush the recorder waits for): frame origin, static scene,
  metadata, attachments, compression, chunk size, ...
- ``("tick", ns, meta, nbytes)`` (:func:`pack_tick`: its arrays are the next ``nbytes`` of the message's raw
  bytes), ``("mav", ns, t_s, [(topic, sysid, raw), ...])`` (MAVLink frames of one time),
  ``("log", ns, text, level, name)``
- ``("flush", token)``: close the chunk and flush the file; answered ``("ack", token)`` unless token is None
- ``("mirror", on)``: from now on also answer every message written, ``("mirror", [(topic, ns, payload), ...])``
  after each batch (the live Foxglove server runs in the recorder's process)
- ``("close",)``: finish the file (summary, indexes, footer), answer ``("closed",)`` (and exit).

An exception while writing is answered ``("error", traceback)``; the applier then stops writing (it still answers
flushes) and at ``close`` finishes what it has if it can. The writer process, at the end of its input without
``close`` (the recorder's process died, even by SIGKILL), writes out everything it received, closes the chunk and
exits, leaving the file unfinished for ``cosim record recover``. It ignores SIGINT and SIGTERM and runs in its own
session, so a Ctrl-C or a signal to the run's process group reaches only the run, whose handlers finish the file
through ``close``.
"""

from __future__ import annotations

import contextlib
import fcntl
import math
import operator
import os
import pickle
import signal
import struct
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

import cosim
from cosim.record.sink import FileSink
from cosim.record.types import ARRAY_FIELDS, TickRecord, field_shapes
from cosim.world.geo import GeoFrame

_HEAD = struct.Struct("<II")  # pickle length, raw length
#: seconds between looks at the input
POLL_S = 0.01
#: niceness added to the writer process's
NICE = int(os.environ.get("COSIM_RECORD_NICE", "10"))
_PIPE_BYTES = 1 << 20  # the hand-off pipe's capacity (Linux): ~100 paper-scale ticks of slack for the writer


def send(fd: int, obj: Any, buffers: Sequence[bytes] = ()) -> None:
    """One message: the lengths, ``obj`` pickled, then ``buffers`` back to back, in one ``writev`` when the pipe
    takes it all (blocking until it does)."""
    data = pickle.dumps(obj, protocol=5)
    raw = sum(map(len, buffers))
    parts = [_HEAD.pack(len(data), raw), data, *buffers]
    done = os.writev(fd, parts)
    total = _HEAD.size + len(data) + raw
    if done < total:  # a partial write (full pipe, signal): write the rest
        rest = memoryview(b"".join(parts))[done:]
        while rest:
            rest = rest[os.write(fd, rest):]


def _read_exact(fd: int, n: int) -> bytes | None:
    parts = []
    while n > 0:
        chunk = os.read(fd, n)
        if not chunk:
            return None
        parts.append(chunk)
        n -= len(chunk)
    return b"".join(parts)


def receive(fd: int) -> tuple[Any, bytes] | None:
    """The next message from a blocking ``fd`` as (object, raw bytes), or None at end of input (a partial message
    counts as the end)."""
    head = _read_exact(fd, _HEAD.size)
    if head is None:
        return None
    n, raw = _HEAD.unpack(head)
    data = _read_exact(fd, n + raw)
    if data is None:
        return None
    return pickle.loads(data[:n]), data[n:]


#: the order a tick's arrays go in: the 8-byte fields first, then the bool mask (every array stays aligned)
_WIRE = tuple(sorted(ARRAY_FIELDS, key=lambda f: -f[1].itemsize))
_GET_WIRE = operator.attrgetter(*(f[0] for f in _WIRE))


def pack_tick(tk: TickRecord) -> tuple[tuple, bytes]:
    """A normalized tick as (meta, raw): meta = (t_s, step, modes, (n, k, g, m, a)) to pickle, raw = the arrays'
    bytes back to back (a copy: the caller may reuse its arrays)."""
    dims = (len(tk.uav_pos), len(tk.pd_ids), len(tk.gd_xyz), tk.link_dev.shape[1], tk.action.shape[1])
    return (tk.t_s, tk.step, tk.uav_mode.tolist(), dims), b"".join(_GET_WIRE(tk))  # (the arrays' buffers)


def unpack_tick(meta: tuple, raw: bytes | memoryview) -> TickRecord:
    """The tick :func:`pack_tick` packed; its arrays are views of ``raw``."""
    t_s, step, modes, dims = meta
    shapes = dict(zip((f[0] for f in ARRAY_FIELDS), field_shapes(*dims), strict=True))
    arrays = {}
    at = 0
    for name, dtype, _ in _WIRE:
        shape = shapes[name]
        count = math.prod(shape)
        arrays[name] = np.frombuffer(raw, dtype, count, at).reshape(shape)
        at += count * dtype.itemsize
    mode = np.empty(len(modes), dtype=object)
    mode[:] = modes
    return TickRecord(t_s=t_s, step=step, uav_mode=mode, **arrays)


class Applier:
    """Applies the recorder's operations, in order, to one :class:`FileSink` on ``file`` (the writer process's, or the
    inline writer's in the recorder's own process), and answers through ``reply``."""

    def __init__(self, file: BinaryIO, reply: Callable[[tuple], None]):
        self.file: BinaryIO | None = file
        self.reply = reply
        self.sink: FileSink | None = None
        self.failed = False
        self.mirrored: list[tuple[str, int, bytes]] | None = None

    def fail(self) -> None:
        self.failed = True
        self.reply(("error", traceback.format_exc()))

    def apply_batch(self, batch: list[tuple], raw: memoryview) -> bool:
        """Apply one message's operations (``raw``: its ticks' arrays, in order); False once the file is closed."""
        cursor = 0
        for op in batch:
            part = raw
            if op[0] == "tick":
                part, cursor = raw[cursor:cursor + op[3]], cursor + op[3]
            if not self.apply(op, part):
                return False
        if self.mirrored:
            self.reply(("mirror", self.mirrored))
            self.mirrored = []
        return True

    def apply(self, op: tuple, raw: memoryview) -> bool:
        """Apply one operation (``raw``: a tick's arrays); False once the file is closed."""
        kind = op[0]
        if kind == "close":
            self.close()
            return False
        if kind == "flush":
            if not self.failed and self.sink is not None:
                try:
                    self.sink.flush()
                except Exception:  # noqa: BLE001 - reported to the recorder
                    self.fail()
            if op[1] is not None:
                self.reply(("ack", op[1]))
            return True
        if self.failed:
            return True
        try:
            if kind == "tick":
                self.sink.tick(unpack_tick(op[2], raw), op[1])  # type: ignore[union-attr]
            elif kind == "mav":
                self.sink.mavlink(*op[1:])  # type: ignore[union-attr]
            elif kind == "log":
                self.sink.log(*op[1:])  # type: ignore[union-attr]
            elif kind == "init":
                kw = dict(op[1])
                kw["frame"] = GeoFrame(*kw["frame"])
                file, self.file = self.file, None
                self.sink = FileSink(file, **kw)  # type: ignore[arg-type]
            elif kind == "mirror":
                self.mirrored = mirrored = [] if op[1] else None
                self.sink.mirror = (  # type: ignore[union-attr]
                    None if mirrored is None else lambda topic, ns, data: self.mirrored.append((topic, ns, data)))
            else:
                raise ValueError(f"unknown recorder operation {kind!r}")
        except Exception:  # noqa: BLE001 - reported to the recorder
            self.fail()
        return True

    def close(self) -> None:
        try:
            if self.sink is not None:
                try:
                    self.sink.finish()
                except Exception:  # noqa: BLE001 - reported to the recorder
                    if self.failed:  # best effort: a readable file up to the failure
                        self.sink.file.close()
                    else:
                        self.fail()
            elif self.file is not None:
                self.file.close()
        finally:
            self.sink = None
            self.reply(("closed",))


def serve(fd_in: int, applier: Applier) -> None:
    """Apply messages as they come on ``fd_in``; at end of input, keep what was received. The input is polled every
    ``POLL_S`` rather than waited on, so a hand-off never has to wake this process (on a VM, waking an idle CPU
    costs the sender more than the write itself)."""
    os.set_blocking(fd_in, False)
    buf = bytearray()
    eof = False
    while not eof:
        got = False
        while True:
            try:
                chunk = os.read(fd_in, 1 << 20)
            except BlockingIOError:
                break
            if not chunk:
                eof = True
                break
            buf += chunk
            got = True
        at = 0
        while len(buf) - at >= _HEAD.size:
            n, n_raw = _HEAD.unpack_from(buf, at)
            first = at + _HEAD.size
            if len(buf) - first < n + n_raw:
                break
            batch = pickle.loads(bytes(buf[first:first + n]))
            raw = memoryview(buf[first + n:first + n + n_raw])  # (a copy: ``buf`` moves on)
            at = first + n + n_raw
            if not applier.apply_batch(batch, raw):
                return
        del buf[:at]
        if not got and not eof:
            time.sleep(POLL_S)
    if applier.sink is not None:  # the recorder's process is gone: keep what it sent
        applier.sink.abandon()


# --- the recorder's ends ---------------------------------------------------------------------------------------
class RecorderError(RuntimeError):
    """The writer process failed (its traceback is in the message) or ended unexpectedly."""


class _Answers:
    """The recorder's side of the answers of an :class:`~cosim.record.Applier`: acks, errors, mirrored
    payloads, the end of the file."""

    def __init__(self) -> None:
        self.error: str | None = None
        self.mirror: Callable[[str, int, bytes], None] | None = None
        self._acks: dict[int, threading.Event] = {}
        self._closed = threading.Event()

    def answer(self, msg: tuple) -> None:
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


class InlineWriter(_Answers):
    """The operations applied at once in the recorder's own process, to the same sink the writer process drives."""

    pid = None

    def __init__(self, file: BinaryIO, init: dict[str, Any]):
        super().__init__()
        self._applier = Applier(file, self.answer)
        self.sync([("init", init)])

    def send(self, ops: list[tuple], buffers: Sequence[bytes] = ()) -> None:
        self._applier.apply_batch(ops, memoryview(b"".join(buffers)))

    def sync(self, ops: list[tuple], buffers: Sequence[bytes] = ()) -> None:
        self.send([*ops, ("flush", None)], buffers)

    def close(self, ops: list[tuple], buffers: Sequence[bytes] = ()) -> None:
        self.send([*ops, ("close",)], buffers)


class WriterProcess(_Answers):
    """The recorder's end of the writer process (``cosim.record.proc``): operations out, answers in."""

    def __init__(self, file: BinaryIO, init: dict[str, Any]):
        super().__init__()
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
        self.pid = self.proc.pid
        self._out: int | None = w_ops  # closed in close()
        self._in = r_back  # closed by the reader thread
        self._token = 0
        self._reader = threading.Thread(target=self._read, name="cosim-mcap-answers", daemon=True)
        self._reader.start()
        self.sync([("init", init)])  # header, metadata and attachments are on disk when the recorder returns

    def _read(self) -> None:
        try:
            while (got := receive(self._in)) is not None:
                self.answer(got[0])
        finally:
            os.close(self._in)
            if not self._closed.is_set() and self.error is None:
                self.error = f"the MCAP writer process ended unexpectedly (exit code {self.proc.poll()})"
            for ev in list(self._acks.values()):
                ev.set()
            self._closed.set()

    def send(self, ops: list[tuple], buffers: Sequence[bytes] = ()) -> None:
        try:
            if self._out is None:
                raise BrokenPipeError
            send(self._out, ops, buffers)
        except BrokenPipeError:  # the writer is gone
            self._reader.join(timeout=5)
            raise RecorderError(self.error or "the MCAP writer process is gone") from None

    def sync(self, ops: list[tuple], buffers: Sequence[bytes] = ()) -> None:
        """Send ``ops`` (with their ticks' ``buffers``) and a flush, and wait until the writer has done them."""
        self._token += 1
        ev = self._acks[self._token] = threading.Event()
        self.send([*ops, ("flush", self._token)], buffers)
        ev.wait()

    def close(self, ops: list[tuple], buffers: Sequence[bytes] = ()) -> None:
        """Send ``ops`` (with their ticks' ``buffers``) and ``close``, then wait for the writer to finish the file
        and exit."""
        try:
            with contextlib.suppress(RecorderError):
                self.send([*ops, ("close",)], buffers)
        finally:
            if self._out is not None:
                os.close(self._out)
                self._out = None
            self._closed.wait()
            self._reader.join()
            self.proc.wait()


def _yield_to_the_simulation() -> None:
    """Run below the simulation: a lower priority, and (Linux) SCHED_BATCH, so that waking up on new data does
    not preempt the tick on a busy machine. The pipe holds what the writer has not caught up with."""
    with contextlib.suppress(AttributeError, OSError):
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
    with contextlib.suppress(OSError):
        os.nice(NICE)


def main(argv: list[str]) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    _yield_to_the_simulation()
    fd_in, fd_out, fd_file = (int(a) for a in argv[:3])
    out: list[int] = [fd_out]

    def reply(msg: tuple) -> None:
        if out:
            try:
                send(out[0], msg)
            except OSError:  # the recorder's process is gone (broken pipe): keep writing what it sent
                out.clear()

    try:
        serve(fd_in, Applier(open(fd_file, "wb"), reply))  # noqa: SIM115 - the sink closes the file
    finally:
        os.close(fd_out)


if __name__ == "__main__":
    main(sys.argv[1:])
