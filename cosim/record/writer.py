"""The MCAP recorder: one file per run, chunked and compressed, flushed on a wall-clock interval.

Crash safety: a background thread closes the current chunk and flushes the file every
``flush_interval_s`` of wall time (only when something was written), so a killed process loses at
most that interval; :func:`install_signal_handlers` makes SIGTERM/SIGINT finish the file (summary and
footer) before the process exits; ``cosim record recover`` salvages a file that was never finished.
"""

from __future__ import annotations

import atexit
import os
import signal
import struct
import threading
import weakref
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import BinaryIO

import numpy as np
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import CompressionType, Writer

from cosim import __version__
from cosim.errors import CosimError
from cosim.record import encode as fx
from cosim.record import schemas as js_schemas
from cosim.record import types as rt
from cosim.record.types import StaticScene, TickRecord
from cosim.world.geo import GeoFrame

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
_LOG_LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}

#: the MCAP Header's library string (no timestamps, so files of equal input are comparable)
LIBRARY = f"cosim {__version__}"


def _ns(t_s: float) -> int:
    ns = round(float(t_s) * 1e9)
    if not 0 <= ns < 2**63:
        raise ValueError(f"time {t_s!r} s is outside 0..2**63 ns")
    return ns


class _Writer(Writer):
    """mcap's ``Writer`` with a leaner ``add_message``: the same Message record, chunk index and statistics, byte
    for byte, in one ``struct.pack`` instead of a record object and five writes. It reaches into the Writer's
    private state; where that is not as expected (another mcap version), it falls back to the stock method."""

    _MESSAGE = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log time, publish time

    def __init__(self, *args: object, **kwargs: object):
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self._stats = getattr(self, "_Writer__statistics", None)
        self._chunk = getattr(self, "_Writer__chunk_builder", None)
        self._limit = getattr(self, "_Writer__chunk_size", None)
        rw = getattr(self._chunk, "record_writer", None)
        self._fast = (self._stats is not None and self._limit is not None
                      and hasattr(self, "_Writer__maybe_finalize_chunk")
                      and all(hasattr(self._chunk, a) for a in ("message_indices", "num_messages",
                                                                 "message_start_time", "message_end_time"))
                      and hasattr(rw, "_buffer")
                      and all(hasattr(self._stats, a) for a in ("channel_message_counts", "message_count",
                                                                 "message_start_time", "message_end_time")))

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        if not self._fast:
            super().add_message(channel_id, log_time, data, publish_time, sequence)
            return
        st, cb = self._stats, self._chunk
        st.message_start_time = log_time if st.message_count == 0 else min(log_time, st.message_start_time)
        st.message_end_time = max(log_time, st.message_end_time)
        st.channel_message_counts[channel_id] += 1
        st.message_count += 1
        cb.message_start_time = log_time if cb.num_messages == 0 else min(cb.message_start_time, log_time)
        cb.message_end_time = max(cb.message_end_time, log_time)
        index = cb.message_indices.get(channel_id)
        if index is None:
            index = cb.message_indices[channel_id] = MessageIndex(channel_id=channel_id, records=[])
        buf = cb.record_writer._buffer  # replaced whenever a chunk closes
        index.records.append((log_time, buf.tell()))
        cb.num_messages += 1
        buf.write(self._MESSAGE.pack(Opcode.MESSAGE, 22 + len(data), channel_id, sequence, log_time, publish_time))
        buf.write(data)
        if buf.tell() > self._limit:
            self._Writer__maybe_finalize_chunk()


class RecorderClosedError(RuntimeError):
    """A write after :meth:`Recorder.close`."""


class Recorder:
    """Writes a cosim run to an MCAP file (see docs/RECORDING.md for topics and schemas).

    Use as a context manager, or call :meth:`close`. Thread-safe: ``write_mavlink`` may be called
    from a telemetry thread while the loop calls ``write_tick``.
    """

    def __init__(self, path: str | os.PathLike[str], *, frame: GeoFrame, static: StaticScene,
                 metadata: Mapping[str, Mapping[str, str]] | None = None,
                 attachments: Iterable[tuple[str, str, bytes]] = (), flush_interval_s: float | None = 1.0,
                 compression: str = "zstd", chunk_size: int = 1 << 20, static_period_s: float = 10.0,
                 fsync: bool = False, mirror: Callable[[str, int, bytes], None] | None = None):
        if compression not in _COMPRESSION:
            raise ValueError(f"compression: expected one of {sorted(_COMPRESSION)}, got {compression!r}")
        self.path = Path(path)
        self.frame = frame
        self.static = static.normalized()
        self.static_period_s = float(static_period_s)
        self.flush_interval_s = flush_interval_s
        self._fsync = fsync
        self._lock = threading.Lock()
        self._main = threading.main_thread().ident
        self._busy = 0
        self._pending_signal: int | None = None
        self._closed = False
        self._dirty = False
        self._ticks = 0
        self._last_ns = -1
        self._next_static_ns = -1
        self._last_gd: np.ndarray | None = None
        self._seq: dict[int, int] = {}
        self._encoder = fx.TickEncoder(frame, self.static)
        self._static_msg: fx.Restamper | None = None  # /scene/static, serialized once, restamped per republish

        try:
            self._file: BinaryIO = open(self.path, "wb")  # noqa: SIM115 (closed in close())
        except OSError as exc:
            raise CosimError(f"cannot create the log: {exc.strerror}", file=self.path) from None
        self._writer = _Writer(self._file, chunk_size=chunk_size, compression=_COMPRESSION[compression])
        self._writer.start(profile="", library=LIBRARY)
        self._specs: dict[str, tuple[str, str, str, bytes]] = {}
        self._channels = self._register_channels()
        self.mirror = mirror  # gets (topic, log_time_ns, payload) of every message, e.g. a live Foxglove server
        rec_meta = {"format": rt.FORMAT, "frame_lat0": repr(frame.lat0), "frame_lon0": repr(frame.lon0),
                    "frame_alt0_m": repr(frame.alt0_m), "world_frame": fx.WORLD,
                    "static_period_s": repr(self.static_period_s)}
        self._writer.add_metadata(rt.RECORDING_METADATA, rec_meta)
        for name, rec in (metadata or {}).items():
            self._writer.add_metadata(str(name), {str(k): str(v) for k, v in rec.items()})
        self._writer.add_attachment(create_time=0, log_time=0, name=rt.STATIC_ATTACHMENT,
                                    media_type="application/json", data=fx.json_bytes(self.static.to_json()))
        for name, media_type, data in attachments:
            self._writer.add_attachment(create_time=0, log_time=0, name=str(name), media_type=str(media_type),
                                        data=bytes(data))
        self._file.flush()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if flush_interval_s:
            self._thread = threading.Thread(target=self._flush_loop, name="cosim-mcap-flush", daemon=True)
            self._thread.start()
        self._atexit = _close_at_exit(self)
        atexit.register(self._atexit)

    # --- setup ---------------------------------------------------------------------------------
    def _register_channels(self) -> dict[str, int]:
        w = self._writer
        proto_ids: dict[str, int] = {}

        schemas: dict[int, tuple[str, str, bytes]] = {}

        def proto(name: str) -> int:
            if name not in proto_ids:
                data = fx.file_descriptor_set(fx.PROTOBUF_TYPES[name])
                proto_ids[name] = w.register_schema(name, "protobuf", data)
                schemas[proto_ids[name]] = (name, "protobuf", data)
            return proto_ids[name]

        def js(schema: dict) -> int:
            data = js_schemas.schema_bytes(schema)
            sid = w.register_schema(schema["title"], "jsonschema", data)
            schemas[sid] = (schema["title"], "jsonschema", data)
            return sid

        mav = js(js_schemas.MAVLINK_FRAME)
        spec = [
            (rt.SCENE_STATIC, "protobuf", proto("foxglove.SceneUpdate")),
            (rt.GD_POINTS, "protobuf", proto("foxglove.PointCloud")),
            (rt.TF, "protobuf", proto("foxglove.FrameTransforms")),
            (rt.UAV_GPS, "protobuf", proto("foxglove.LocationFixes")),
            (rt.SCENE_UAVS, "protobuf", proto("foxglove.SceneUpdate")),
            (rt.SCENE_LINKS, "protobuf", proto("foxglove.SceneUpdate")),
            (rt.PD_POINTS, "protobuf", proto("foxglove.PointCloud")),
            (rt.UAV_STATE, "json", js(js_schemas.UAV_STATE)),
            (rt.RADIO_LINKS, "json", js(js_schemas.RADIO_LINKS)),
            (rt.RL_STEP, "json", js(js_schemas.RL_STEP)),
            (rt.LOG, "protobuf", proto("foxglove.Log")),
            (rt.MAVLINK_TO_UAV, "json", mav),
            (rt.MAVLINK_FROM_UAV, "json", mav),
        ]
        for topic, enc, sid in spec:
            self._specs[topic] = (enc, *schemas[sid])
        return {topic: w.register_channel(topic, enc, sid) for topic, enc, sid in spec}

    def channel_specs(self) -> dict[str, tuple[str, str, str, bytes]]:
        """topic -> (message encoding, schema name, schema encoding, schema data), as registered in the file."""
        return dict(self._specs)

    # --- writing -------------------------------------------------------------------------------
    def _add(self, topic: str, ns: int, data: bytes, sequence: int | None = None) -> None:
        cid = self._channels[topic]
        if sequence is None:
            sequence = self._seq.get(cid, 0)
            self._seq[cid] = sequence + 1
        self._writer.add_message(cid, ns, data, ns, sequence)
        if self.mirror is not None:
            self.mirror(topic, ns, data)

    def _enter(self) -> bool:
        main = threading.get_ident() == self._main
        if main:
            self._busy += 1
        return main

    def _leave(self, main: bool) -> None:
        if main:
            self._busy -= 1
            if self._busy == 0 and self._pending_signal is not None:
                signum, self._pending_signal = self._pending_signal, None
                _finish_and_raise(self, signum)

    def write_tick(self, tick: TickRecord) -> None:
        """Record one tick (times must strictly increase). Raises ValueError on bad shapes."""
        tk = tick.normalized()
        ns = _ns(tk.t_s)
        main = self._enter()
        try:
            with self._lock:
                if self._closed:
                    raise RecorderClosedError(f"{self.path}: recorder is closed")
                k = tk.serving_antenna
                if k.size and (k.min() < -1 or k.max() >= len(self._encoder.antenna_xyz)):
                    raise ValueError(f"serving_antenna: expected -1 or an antenna index below "
                                     f"{len(self._encoder.antenna_xyz)} (site-major), got {k.tolist()}")
                if ns <= self._last_ns:
                    raise ValueError(f"tick time {tk.t_s!r} s does not increase (last {self._last_ns / 1e9!r} s)")
                payloads = self._encoder.encode(tk, ns)
                due = ns >= self._next_static_ns
                if due:
                    if self._static_msg is None:
                        self._static_msg = fx.Restamper(fx.static_scene_update(ns, self.static))
                    self._add(rt.SCENE_STATIC, ns, self._static_msg.bytes(ns))
                    self._next_static_ns = ns + _ns(self.static_period_s) if self.static_period_s > 0 else 2**63
                if due or self._last_gd is None or not np.array_equal(self._last_gd, tk.gd_xyz):
                    self._add(rt.GD_POINTS, ns, fx.point_cloud(ns, tk.gd_xyz, np.arange(len(tk.gd_xyz))))
                    self._last_gd = tk.gd_xyz.copy()  # the caller may reuse its array
                for topic, data in payloads:
                    self._add(topic, ns, data, sequence=self._ticks)
                self._ticks += 1
                self._last_ns = ns
                self._dirty = True
        finally:
            self._leave(main)

    def write_mavlink(self, t_s: float, direction: str, sysid: int, raw: bytes) -> None:
        """Record one raw MAVLink frame; ``direction`` is ``"to_uav"`` or ``"from_uav"``."""
        topic = rt.MAVLINK_TOPICS.get(direction)
        if topic is None:
            raise ValueError(f"direction: expected one of {sorted(rt.MAVLINK_TOPICS)}, got {direction!r}")
        ns = _ns(t_s)
        data = fx.mavlink_json(ns, float(t_s), int(sysid), bytes(raw))
        main = self._enter()
        try:
            with self._lock:
                if self._closed:
                    raise RecorderClosedError(f"{self.path}: recorder is closed")
                self._add(topic, ns, data)
                self._dirty = True
        finally:
            self._leave(main)

    def write_log(self, t_s: float, text: str, level: str = "info", name: str = "cosim") -> None:
        """Record a line on ``/log`` (foxglove.Log); ``level`` is debug/info/warning/error/fatal."""
        if level not in _LOG_LEVELS:
            raise ValueError(f"level: expected one of {sorted(_LOG_LEVELS)}, got {level!r}")
        ns = _ns(t_s)
        data = fx.log_message(ns, str(text), _LOG_LEVELS[level], str(name))
        main = self._enter()
        try:
            with self._lock:
                if self._closed:
                    raise RecorderClosedError(f"{self.path}: recorder is closed")
                self._add(rt.LOG, ns, data)
                self._dirty = True
        finally:
            self._leave(main)

    @property
    def ticks(self) -> int:
        """Ticks written so far."""
        return self._ticks

    @property
    def closed(self) -> bool:
        return self._closed

    def flush(self) -> None:
        """Close the current chunk and flush the file to the OS now (fsync too if asked)."""
        with self._lock:
            self._flush_locked()

    def _flush_locked(self) -> None:
        if self._closed:
            return
        self._writer.flush()
        if self._fsync:
            os.fsync(self._file.fileno())
        self._dirty = False

    def _flush_loop(self) -> None:
        interval = float(self.flush_interval_s or 1.0)
        while not self._stop.wait(interval):
            with self._lock:
                if self._dirty:
                    self._flush_locked()

    def close(self) -> None:
        """Finish the file (summary, indexes, footer) and close it; safe to call twice."""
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
                    self._writer.finish()
                    self._file.flush()
                    if self._fsync:
                        os.fsync(self._file.fileno())
                finally:
                    self._file.close()
                    atexit.unregister(self._atexit)
        finally:
            self._leave(main)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Recorder({str(self.path)!r}, ticks={self._ticks}, closed={self._closed})"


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
