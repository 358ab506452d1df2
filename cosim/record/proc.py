"""The recorder's writer process: encodes, compresses and writes an MCAP file off the co-simulation's tick.

The :class:`~cosim.record.writer.Recorder` (``writer="process"``) starts a Python running :func:`main` with
three inherited file descriptors: a pipe it reads operations from, a pipe it answers on, and the log file
(opened by the recorder, so that a bad path fails in the caller). A message on either pipe is two
little-endian uint32 lengths, a pickle and raw bytes (a tick's arrays). The recorder sends lists of
operations, applied in order to one
:class:`~cosim.record.sink.FileSink`, so the file holds exactly what the recorder would have written itself:

- ``("init", kwargs)`` first (followed by a flush the recorder waits for): frame origin, static scene,
  metadata, attachments, compression, chunk size, ...
- ``("tick", ns, meta, nbytes)`` (:func:`pack_tick`: its arrays are the next ``nbytes`` of the message's raw
  bytes, so a message may carry several ticks in order), ``("mav", ns, t_s, [(topic, sysid, raw), ...])``
  (MAVLink frames of one time), ``("log", ns, text, level, name)``
- ``("flush", token)``: close the chunk and flush the file; answered ``("ack", token)`` unless token is None
- ``("mirror", on)``: from now on also send every message back, ``("mirror", [(topic, ns, payload), ...])``
  after each batch (the live Foxglove server runs in the recorder's process)
- ``("close",)``: finish the file (summary, indexes, footer), answer ``("closed",)`` and exit.

An exception while writing is answered ``("error", traceback)``; the process then stops writing (and
still answers flushes), and at ``close`` finishes what it has if it can. End of input without ``close``
(the recorder's process died, even by SIGKILL) makes it write out everything it received, close the
chunk and exit, leaving the file unfinished for ``cosim record recover``. It ignores SIGINT and SIGTERM
and runs in its own session, so a Ctrl-C or a signal to the run's process group reaches only the run,
whose handlers finish the file through ``close``.
"""

from __future__ import annotations

import contextlib
import math
import operator
import os
import pickle
import signal
import struct
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from typing import Any, BinaryIO

import numpy as np

from cosim.record.sink import FileSink
from cosim.record.types import ARRAY_FIELDS, TickRecord, field_shapes
from cosim.world.geo import GeoFrame

_HEAD = struct.Struct("<II")  # pickle length, raw length
#: seconds between looks at the input
POLL_S = 0.01
#: niceness added to the writer process's
NICE = int(os.environ.get("COSIM_RECORD_NICE", "10"))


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
