"""The recorder's writer process: encodes, compresses and writes an MCAP file off the co-simulation's tick.

The :class:`~cosim.record.writer.Recorder` (``writer="process"``) starts a Python running :func:`main` with
three inherited file descriptors: a pipe it reads operations from, a pipe it answers on, and the log file
(opened by the recorder, so that a bad path fails in the caller). A message on either pipe is two
little-endian uint32 lengths, a pickle and raw bytes (a tick's arrays). The recorder sends lists of
operations, applied in order to one
:class:`~cosim.record.sink.FileSink`, so the file holds exactly what the recorder would have written itself:

- ``("init", kwargs)`` first (followed by a flush the recorder waits for): frame origin, static scene,
  metadata, attachments, compression, chunk size, ...
- ``("tick", ns, meta, nbytes)`` (``sink.pack_tick``: its arrays are the next ``nbytes`` of the message's raw
  bytes, so a message may carry several ticks in order; without ``nbytes``, the rest of them; the meta's layout is
  None when it is the previous tick's),
  ``("mav", ns, t_s, topic, sysid, raw)``, ``("mavs", ns, t_s, [(topic, sysid, raw), ...])`` (frames of one time),
  ``("mavd", ns, t_s, [(topic, (sysid, ...), data, (end, ...)), ...])`` (datagrams of frames of one time),
  ``("log", ns, text, level, name)``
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
import os
import pickle
import signal
import struct
import sys
import time
import traceback
from collections.abc import Sequence
from typing import Any, BinaryIO

import numpy as np

from cosim.record.sink import FileSink, unpack_tick
from cosim.world.geo import GeoFrame

_HEAD = struct.Struct("<II")  # pickle length, raw length
#: seconds between looks at the input
POLL_S = 0.01
#: niceness added to the writer process's
NICE = int(os.environ.get("COSIM_RECORD_NICE", "10"))


def send(fd: int, obj: Any, buffers: Sequence[Any] = (), raw_len: int | None = None) -> None:
    """One message: the lengths, ``obj`` pickled, then ``buffers`` (bytes-like, C-contiguous) as they are, in one
    ``writev`` when the pipe takes it all (blocking until it does). ``raw_len``: the buffers' total length, if
    the caller knows it."""
    data = pickle.dumps(obj, protocol=5)
    raw = (raw_len if raw_len is not None
           else sum(b.nbytes if isinstance(b, np.ndarray | memoryview) else len(b) for b in buffers))
    parts = [_HEAD.pack(len(data), raw), data, *buffers]  # writev takes the arrays' buffers as they are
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


class _Server:
    def __init__(self, out: int, file: BinaryIO):
        self.out: int | None = out
        self.file: BinaryIO | None = file
        self.sink: FileSink | None = None
        self.failed = False
        self.mirrored: list[tuple[str, int, bytes]] | None = None
        self.layout: tuple | None = None  # the last tick's (a tick whose meta has None instead has this one)

    def reply(self, msg: tuple) -> None:
        if self.out is None:
            return
        try:
            send(self.out, msg)
        except OSError:  # the recorder's process is gone (broken pipe): keep writing what it sent
            self.out = None

    def fail(self) -> None:
        self.failed = True
        self.reply(("error", traceback.format_exc()))

    def apply(self, op: tuple, raw: bytes | memoryview) -> bool:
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
        if kind == "tick":
            meta = op[2]
            if meta[3] is None:  # the layout of the tick before
                meta = (*meta[:3], self.layout)
            else:
                self.layout = meta[3]
        if self.failed:
            return True
        try:
            if kind == "tick":
                self.sink.tick(unpack_tick(meta, raw), op[1])  # type: ignore[union-attr]
            elif kind == "mavs":
                self.sink.mavlink_frames(*op[1:])  # type: ignore[union-attr]
            elif kind == "mavd":
                self.sink.mavlink_datagrams(*op[1:])  # type: ignore[union-attr]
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
                    None if mirrored is None else lambda topic, ns, data: mirrored.append((topic, ns, data)))
            else:
                raise ValueError(f"unknown recorder operation {kind!r}")
        except Exception:  # noqa: BLE001 - reported to the recorder
            self.fail()
        return True

    def close(self) -> None:
        try:
            if self.sink is not None:
                if self.failed:  # best effort: a readable file up to the failure
                    try:
                        self.sink.finish()
                    except Exception:  # noqa: BLE001
                        self.sink.file.close()
                else:
                    try:
                        self.sink.finish()
                    except Exception:  # noqa: BLE001 - reported to the recorder
                        self.fail()
            elif self.file is not None:
                self.file.close()
        finally:
            self.sink = None
            self.reply(("closed",))

    def run(self, fd_in: int) -> None:
        """Apply batches as they come; at end of input, keep what was received. The input is polled every
        ``POLL_S`` rather than waited on, so a hand-off never has to wake this process (on a VM, waking an
        idle CPU costs the sender more than the write itself)."""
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
                raw = memoryview(buf[first + n:first + n + n_raw])  # (of a bytearray: writable views for the ticks)
                at = first + n + n_raw
                cursor = 0  # the next tick's arrays in ``raw``
                for op in batch:
                    part = raw
                    if op[0] == "tick":
                        end = cursor + op[3] if len(op) > 3 else n_raw
                        part, cursor = raw[cursor:end], end
                    if not self.apply(op, part):
                        return
                if self.mirrored:
                    self.reply(("mirror", self.mirrored))
                    self.mirrored.clear()
            del buf[:at]
            if not got and not eof:
                time.sleep(POLL_S)
        if self.sink is not None:  # the recorder's process is gone: keep what it sent
            self.sink.abandon()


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
    try:
        _Server(fd_out, open(fd_file, "wb")).run(fd_in)  # noqa: SIM115 - the sink closes the file
    finally:
        os.close(fd_out)


if __name__ == "__main__":
    main(sys.argv[1:])
