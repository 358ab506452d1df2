"""The part of the recorder that writes the file: MCAP records, channels, per-tick encoding.

A :class:`FileSink` owns the open file and mcap's writer. The :class:`~cosim.record.writer.Recorder` drives one
either in its own process (``writer="inline"``) or through the writer process (``cosim.record.proc``, the
default), which feeds it the same calls in the same order, so both give the same bytes. The sink checks
nothing the recorder has checked already (shapes, time order, antenna indices).

``pack_tick`` / ``unpack_tick`` carry a normalized :class:`TickRecord` to the writer process: a small pickle
(time, step, modes, the arrays' dtypes and shapes) followed by the arrays' own bytes.
"""

from __future__ import annotations

import itertools
import math
import operator
import os
import struct
from collections.abc import Callable, Iterable, Mapping
from dataclasses import fields
from typing import Any, BinaryIO

import numpy as np
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import CompressionType, Writer

from cosim import __version__
from cosim.record import encode as fx
from cosim.record import schemas as js_schemas
from cosim.record import types as rt
from cosim.record.types import StaticScene, TickRecord
from cosim.world.geo import GeoFrame

COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
LOG_LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}

#: the MCAP Header's library string (no timestamps, so files of equal input are comparable)
LIBRARY = f"cosim {__version__}"

#: (topic, message encoding, schema key), in the order the channels are registered; a schema key is a protobuf
#: type name or the title of one of cosim's JSON Schemas
_CHANNELS = (
    (rt.SCENE_STATIC, "protobuf", "foxglove.SceneUpdate"),
    (rt.GD_POINTS, "protobuf", "foxglove.PointCloud"),
    (rt.TF, "protobuf", "foxglove.FrameTransforms"),
    (rt.UAV_GPS, "protobuf", "foxglove.LocationFixes"),
    (rt.SCENE_UAVS, "protobuf", "foxglove.SceneUpdate"),
    (rt.SCENE_LINKS, "protobuf", "foxglove.SceneUpdate"),
    (rt.PD_POINTS, "protobuf", "foxglove.PointCloud"),
    (rt.UAV_STATE, "json", js_schemas.UAV_STATE["title"]),
    (rt.RADIO_LINKS, "json", js_schemas.RADIO_LINKS["title"]),
    (rt.RL_STEP, "json", js_schemas.RL_STEP["title"]),
    (rt.LOG, "protobuf", "foxglove.Log"),
    (rt.MAVLINK_TO_UAV, "json", js_schemas.MAVLINK_FRAME["title"]),
    (rt.MAVLINK_FROM_UAV, "json", js_schemas.MAVLINK_FRAME["title"]),
)
_JSON_SCHEMAS = {s["title"]: s for s in (js_schemas.MAVLINK_FRAME, js_schemas.UAV_STATE, js_schemas.RADIO_LINKS,
                                         js_schemas.RL_STEP)}


def schema_plan() -> list[tuple[str, str, bytes]]:
    """The schemas as (name, encoding, data), in registration order (ids 1, 2, ...): the MAVLink frame's first,
    then the others in the order their channels first use them."""
    order = [js_schemas.MAVLINK_FRAME["title"]]
    for _topic, _enc, key in _CHANNELS:
        if key not in order:
            order.append(key)
    out = []
    for key in order:
        if key in _JSON_SCHEMAS:
            out.append((key, "jsonschema", js_schemas.schema_bytes(_JSON_SCHEMAS[key])))
        else:
            out.append((key, "protobuf", fx.file_descriptor_set(fx.PROTOBUF_TYPES[key])))
    return out


def channel_specs() -> dict[str, tuple[str, str, str, bytes]]:
    """topic -> (message encoding, schema name, schema encoding, schema data), as registered in every file."""
    schemas = {name: (name, enc, data) for name, enc, data in schema_plan()}
    return {topic: (enc, *schemas[key]) for topic, enc, key in _CHANNELS}


def ns_of(t_s: float) -> int:
    """Simulated seconds -> MCAP log time (ns); raises ValueError outside 0..2**63 ns."""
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
            index = cb.message_indices[channel_id] = _MessageIndex(channel_id=channel_id, records=[])
        buf = cb.record_writer._buffer  # replaced whenever a chunk closes
        index.records.append((log_time, buf.tell()))
        cb.num_messages += 1
        buf.write(self._MESSAGE.pack(Opcode.MESSAGE, 22 + len(data), channel_id, sequence, log_time, publish_time))
        buf.write(data)
        if buf.tell() > self._limit:
            self._Writer__maybe_finalize_chunk()

    def add_messages(self, log_time: int, messages: list[tuple[int, bytes, int]]) -> None:
        """``add_message(channel_id, log_time, data, log_time, sequence)`` for each (channel_id, data, sequence), in
        order: the same bytes, with the statistics updated once and the records written in one go, unless the
        chunk would close within them (then one by one, so that it closes where it would)."""
        if not messages:
            return
        cb = self._chunk
        buf = cb.record_writer._buffer if self._fast else None
        if buf is None or buf.tell() + sum(31 + len(m[1]) for m in messages) > self._limit:
            for cid, data, seq in messages:
                self.add_message(cid, log_time, data, log_time, seq)
            return
        st = self._stats
        k = len(messages)
        st.message_start_time = log_time if st.message_count == 0 else min(log_time, st.message_start_time)
        st.message_end_time = max(log_time, st.message_end_time)
        st.message_count += k
        cb.message_start_time = log_time if cb.num_messages == 0 else min(cb.message_start_time, log_time)
        cb.message_end_time = max(cb.message_end_time, log_time)
        cb.num_messages += k
        counts, indices, pack, op = st.channel_message_counts, cb.message_indices, self._MESSAGE.pack, Opcode.MESSAGE
        at = buf.tell()
        out = []
        for cid, data, seq in messages:
            counts[cid] += 1
            index = indices.get(cid)
            if index is None:
                index = indices[cid] = _MessageIndex(channel_id=cid, records=[])
            index.records.append((log_time, at))
            out.append(pack(op, 22 + len(data), cid, seq, log_time, log_time))
            out.append(data)
            at += 31 + len(data)
        buf.write(b"".join(out))


class _MessageIndex(MessageIndex):
    """mcap's ``MessageIndex``, written in one ``struct.pack`` (the same record)."""

    def write(self, stream: Any) -> None:
        k = len(self.records)
        stream.write(struct.pack(f"<BQHI{2 * k}Q", Opcode.MESSAGE_INDEX, 6 + 16 * k, self.channel_id, 16 * k,
                                 *itertools.chain.from_iterable(self.records)))


class FileSink:
    """Writes the records of one cosim MCAP file into ``file`` (opened for binary writing; closed by
    :meth:`finish` or :meth:`abandon`): header, metadata and attachments at once (then flushed), then
    per-tick messages, MAVLink frames and log lines as they come."""

    def __init__(self, file: BinaryIO, *, frame: GeoFrame, static: StaticScene,
                 metadata: Mapping[str, Mapping[str, str]] | None = None,
                 attachments: Iterable[tuple[str, str, bytes]] = (), compression: str = "zstd",
                 chunk_size: int = 1 << 20, static_period_s: float = 10.0, fsync: bool = False):
        self.file = file
        self.static = static
        self.static_period_s = float(static_period_s)
        self._fsync = fsync
        self.mirror: Callable[[str, int, bytes], None] | None = None
        self._next_static_ns = -1
        self._last_gd: np.ndarray | None = None
        self._last_gd_bytes = b""
        self._last_gd_nan = False
        self._seq: dict[int, int] = {}
        self._ticks = 0
        self._encoder = fx.TickEncoder(frame, static)
        self._static_msg: fx.Restamper | None = None  # /scene/static, serialized once, restamped per republish
        w = self._writer = _Writer(file, chunk_size=chunk_size, compression=COMPRESSION[compression])
        w.start(profile="", library=LIBRARY)
        schema_ids = {name: w.register_schema(name, enc, data) for name, enc, data in schema_plan()}
        self._channels = {topic: w.register_channel(topic, enc, schema_ids[key]) for topic, enc, key in _CHANNELS}
        rec_meta = {"format": rt.FORMAT, "frame_lat0": repr(frame.lat0), "frame_lon0": repr(frame.lon0),
                    "frame_alt0_m": repr(frame.alt0_m), "world_frame": fx.WORLD,
                    "static_period_s": repr(self.static_period_s)}
        w.add_metadata(rt.RECORDING_METADATA, rec_meta)
        for name, rec in (metadata or {}).items():
            w.add_metadata(str(name), {str(k): str(v) for k, v in rec.items()})
        w.add_attachment(create_time=0, log_time=0, name=rt.STATIC_ATTACHMENT, media_type="application/json",
                         data=fx.json_bytes(static.to_json()))
        for name, media_type, data in attachments:
            w.add_attachment(create_time=0, log_time=0, name=str(name), media_type=str(media_type), data=bytes(data))
        file.flush()

    def _add(self, topic: str, ns: int, data: bytes, sequence: int | None = None) -> None:
        self._add_all(ns, [(topic, data, sequence)])

    def _add_all(self, ns: int, messages: list[tuple[str, bytes, int | None]]) -> None:
        """``_add(topic, ns, data, sequence)`` for each (topic, data, sequence), in one ``add_messages``."""
        channels, seqs = self._channels, self._seq
        batch = []
        for topic, data, seq in messages:
            cid = channels[topic]
            if seq is None:
                seq = seqs.get(cid, 0)
                seqs[cid] = seq + 1
            batch.append((cid, data, seq))
        self._writer.add_messages(ns, batch)
        if self.mirror is not None:
            for topic, data, _ in messages:
                self.mirror(topic, ns, data)

    def tick(self, tk: TickRecord, ns: int) -> None:
        """One normalized, checked tick at log time ``ns``: /scene/static and the GDs when due, then the tick
        topics (sequence = ticks written before)."""
        payloads = self._encoder.encode(tk, ns)
        out: list[tuple[str, bytes, int | None]] = []
        due = ns >= self._next_static_ns
        if due:
            if self._static_msg is None:
                self._static_msg = fx.Restamper(fx.static_scene_update(ns, self.static))
            out.append((rt.SCENE_STATIC, self._static_msg.bytes(ns), None))
            self._next_static_ns = ns + ns_of(self.static_period_s) if self.static_period_s > 0 else 2**63
        gd = tk.gd_xyz
        if due or not self._same_gd(gd):
            out.append((rt.GD_POINTS, fx.point_cloud(ns, gd, np.arange(len(gd))), None))
            self._last_gd = gd.copy()  # the caller may reuse its array
            self._last_gd_bytes = gd.tobytes()
            self._last_gd_nan = bool(np.isnan(gd).any())
        seq = self._ticks
        out += [(topic, data, seq) for topic, data in payloads]
        self._add_all(ns, out)
        self._ticks += 1

    def _same_gd(self, gd: np.ndarray) -> bool:
        """``np.array_equal(last GDs, gd)``, by their bytes when those are equal (most ticks)."""
        last = self._last_gd
        if last is None:
            return False
        if gd.shape == last.shape and gd.dtype == last.dtype and gd.tobytes() == self._last_gd_bytes:
            return not self._last_gd_nan  # equal bits: equal values, unless a NaN
        return bool(np.array_equal(last, gd))

    def mavlink(self, ns: int, t_s: float, topic: str, sysid: int, raw: bytes) -> None:
        self._add(topic, ns, fx.mavlink_json(ns, t_s, sysid, raw))

    def mavlink_datagrams(self, ns: int, t_s: float,
                          datagrams: list[tuple[str, tuple[int, ...], bytes, tuple[int, ...]]]) -> None:
        """:meth:`mavlink_frames` of the frames of each (topic, sysid per frame, bytes, frame end offsets)."""
        self.mavlink_frames(ns, t_s, split_datagrams(datagrams))

    def mavlink_frames(self, ns: int, t_s: float, frames: list[tuple[str, int, bytes]]) -> None:
        """``mavlink(ns, t_s, topic, sysid, raw)`` for each (topic, sysid, raw), in order."""
        self._add_all(ns, [(topic, data, None) for (topic, _, _), data in
                           zip(frames, fx.mavlink_jsons(ns, t_s, frames), strict=True)])

    def log(self, ns: int, text: str, level: int, name: str) -> None:
        self._add(rt.LOG, ns, fx.log_message(ns, text, level, name))

    def flush(self) -> None:
        """Close the current chunk and hand the file to the OS (fsync too if asked)."""
        self._writer.flush()
        if self._fsync:
            os.fsync(self.file.fileno())

    def finish(self) -> None:
        """Summary, indexes, footer; then close the file."""
        try:
            self._writer.finish()
            self.file.flush()
            if self._fsync:
                os.fsync(self.file.fileno())
        finally:
            self.file.close()

    def abandon(self) -> None:
        """Write out what was received (the current chunk closed) and close the file unfinished, as a crash
        leaves it: ``cosim record recover`` makes a finished copy."""
        try:
            self.flush()
        finally:
            self.file.close()


def split_datagrams(datagrams: list[tuple[str, tuple[int, ...], bytes, tuple[int, ...]]]
                    ) -> list[tuple[str, int, bytes]]:
    """(topic, sysid, raw) per frame of datagrams given as (topic, sysid per frame, bytes, frame end offsets)."""
    out = []
    for topic, sysids, data, ends in datagrams:
        start = 0
        for sysid, end in zip(sysids, ends, strict=True):
            out.append((topic, sysid, data[start:end]))
            start = end
    return out


# --- carrying ticks to the writer process -------------------------------------------------------------
_ARRAY_FIELDS = tuple(f.name for f in fields(TickRecord) if f.name not in ("t_s", "step", "uav_mode"))
_PAD = tuple(bytes(k) for k in range(8))


def pack_tick(tk: TickRecord) -> tuple[tuple, list[Any]]:
    """A normalized tick as (meta, buffers): meta = (t_s, step, modes, [(dtype, shape)]) to pickle, and the arrays
    themselves, each padded to 8 bytes, to send as they are (no copy) after it (``pack_trusted_tick``'s, which
    converts nothing in a normalized tick)."""
    _, meta, bufs, _ = pack_trusted_tick(tk)
    return meta, bufs


#: per array field: its name, canonical dtype (``TickRecord.canonical``) and that dtype's ``str``, whether it holds
#: points (k, 3), whether it may be empty (the pedestrian fields)
_CANON = tuple((name, dt, dt.str, name in ("pd_xyz", "gd_xyz"), name in ("pd_xyz", "gd_xyz", "pd_ids"))
               for name in _ARRAY_FIELDS
               for dt in (np.dtype(np.int64) if name in ("pd_ids", "serving_antenna", "link_dev") else
                          np.dtype(bool) if name == "link_mask" else np.dtype(np.float64),))


_GET_ARRAYS = operator.attrgetter(*_ARRAY_FIELDS)


def _sendable(a: Any, dtype: np.dtype, name: str, points: bool, may_be_empty: bool) -> np.ndarray:
    """One field as it goes to the writer process: C-contiguous and in ``TickRecord.canonical``'s shape, of its
    canonical dtype, or as it is if it is an ndarray of another bool, integer or float dtype in native byte order
    (``unpack_tick`` converts it: the values ``canonical`` gives, without the conversion in the caller)."""
    if a.__class__ is not np.ndarray or not a.flags.c_contiguous or (
            a.dtype != dtype and (a.dtype.kind not in "biuf" or not a.dtype.isnative)):
        a = np.ascontiguousarray(a, dtype=dtype)
    if may_be_empty and a.size == 0:  # canonical's empty shapes: (0, 3) and (0,)
        a = np.ascontiguousarray(np.reshape(a, (-1, 3) if points else -1), dtype=dtype)
    elif name == "action" and a.ndim == 1:
        a = a.reshape(-1, 1)
    return a


def _modes(tk: TickRecord) -> list[str]:
    m = tk.uav_mode
    modes = m.tolist() if m.__class__ is np.ndarray and m.ndim == 1 else np.asarray(m).reshape(-1).tolist()
    return modes if set(map(type, modes)) <= {str} else [str(x) for x in modes]


class TickPacker:
    """``pack_trusted_tick`` for a stream of ticks: while the arrays' classes, dtypes, shapes and contiguity are
    those of the previous tick (almost every tick), the layout, the padding and which fields need converting
    are taken from it instead of being worked out field by field (the same meta and bytes)."""

    def __init__(self) -> None:
        #: (signature, layout, fields to convert, positions of the buffers in arrays + pads, total length)
        self._last: tuple[list, tuple, tuple[int, ...], tuple[int, ...], int] | None = None

    def pack(self, tk: TickRecord) -> tuple[float, tuple, list[Any], int]:
        """``tk`` packed for ``unpack_tick``, which gives back ``tk.canonical()``: (t_s, meta, buffers, their
        total length in bytes); meta = (t_s, step, modes, layout), the layout the same object as long as it does
        not change. For a tick of canonical dtypes, what ``pack_tick(tk.canonical())`` packs; an array of another
        numeric dtype goes as it is (``unpack_tick`` converts it)."""
        arrays = _GET_ARRAYS(tk)
        try:
            # (shape and strides equal to a tick's that was C-contiguous say this one is: no flags object per array)
            sig = [(a.__class__, a.dtype, a.shape, a.strides) for a in arrays]
        except AttributeError:  # a list or a scalar: no signature to compare
            sig = None
        last = self._last  # (one read: another thread may replace it)
        if sig is not None and last is not None and sig == last[0]:
            _, layout, convert, gather, total = last
            if convert:
                arrays = list(arrays)
                for k in convert:
                    arrays[k] = _sendable(arrays[k], *_CANON_ARGS[k])
            every = (*arrays, *_PAD)
            bufs = [every[k] for k in gather]
        else:
            layout, convert, gather, total, bufs = self._plan(arrays)
            if sig is not None:
                self._last = (sig, layout, convert, gather, total)
        t_s = float(tk.t_s)
        return t_s, (t_s, int(tk.step), _modes(tk), layout), bufs, total

    @staticmethod
    def _plan(arrays: tuple) -> tuple[tuple, tuple[int, ...], tuple[int, ...], int, list[Any]]:
        layout = []
        convert = []
        gather = []
        bufs: list[Any] = []
        total = 0
        n = len(arrays)
        for k, (a, args) in enumerate(zip(arrays, _CANON_ARGS, strict=True)):
            c = _sendable(a, *args)
            if c is not a:
                convert.append(k)
            nbytes = c.nbytes
            layout.append((c.dtype.str, c.shape))
            if nbytes:
                bufs.append(c)
                gather.append(k)
                pad = -nbytes % 8
                if pad:
                    bufs.append(_PAD[pad])
                    gather.append(n + pad)
                total += nbytes + pad
        return tuple(layout), tuple(convert), tuple(gather), total, bufs


_PACKER = TickPacker()
#: per array field, ``_sendable``'s arguments after the array
_CANON_ARGS = tuple((dtype, name, points, may_be_empty) for name, dtype, _, points, may_be_empty in _CANON)


def pack_trusted_tick(tk: TickRecord) -> tuple[float, tuple, list[Any], int]:
    """``tk`` packed for ``unpack_tick``, which gives back ``tk.canonical()``, in one pass without the
    intermediate record: (t_s, meta, buffers, their total length in bytes) (:meth:`TickPacker.pack`)."""
    return _PACKER.pack(tk)


#: layout -> [(field, dtype, shape, offset, canonical dtype or None)] (``unpack_tick``'s; a run has a few layouts,
#: one per pedestrian count)
_PLANS: dict[tuple, list[tuple[str, np.dtype, tuple, int, np.dtype | None]]] = {}


def _plan(layout: tuple) -> list[tuple[str, np.dtype, tuple, int, np.dtype | None]]:
    plan = []
    at = 0
    for (name, canon, *_), (dtype, shape) in zip(_CANON, layout, strict=True):
        dt = np.dtype(dtype)
        plan.append((name, dt, tuple(shape), at, None if dt == canon else canon))
        at += -(-math.prod(shape) * dt.itemsize // 8) * 8
    if len(_PLANS) >= 256:
        _PLANS.clear()
    _PLANS[layout] = plan
    return plan


def unpack_tick(meta: tuple, raw: bytes) -> TickRecord:
    """The tick :func:`pack_tick` (or ``pack_trusted_tick``) packed, from its meta and the concatenated buffers: the
    arrays are read-only views of ``raw``, or their canonical conversion where they were sent in another dtype."""
    t_s, step, modes, layout = meta
    if layout.__class__ is not tuple:
        layout = tuple(layout)
    plan = _PLANS.get(layout) or _plan(layout)
    nd = np.ndarray
    arrays = {name: nd(shape, dt, raw, at) if canon is None else nd(shape, dt, raw, at).astype(canon)
              for name, dt, shape, at, canon in plan}
    return TickRecord(t_s=t_s, step=step, uav_mode=np.array(modes, dtype=object).reshape(-1), **arrays)


__all__ = ["COMPRESSION", "FileSink", "LIBRARY", "LOG_LEVELS", "channel_specs", "ns_of", "pack_tick",
           "pack_trusted_tick", "schema_plan", "TickPacker", "unpack_tick"]
