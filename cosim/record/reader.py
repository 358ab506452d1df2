"""Reading cosim MCAP logs: summary, ticks, MAVLink frames, paced replay, and recovery of unfinished files."""

from __future__ import annotations

import base64
import itertools
import os
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import orjson
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import Writer

from cosim.errors import DataError
from cosim.record import encode as fx
from cosim.record import types as rt
from cosim.record.sink import COMPRESSION
from cosim.record.types import MavlinkFrame, StaticScene, TickRecord
from cosim.world.geo import GeoFrame

_HINT = "the file is truncated or was never finished (killed recorder?): run `cosim record recover FILE`"
_TICK_PARTS = (rt.UAV_STATE, rt.RADIO_LINKS, rt.RL_STEP, rt.PD_POINTS)


def _ns_bound(t_s: float | None) -> int | None:
    return None if t_s is None else max(round(float(t_s) * 1e9), 0)


@dataclass(frozen=True)
class TopicInfo:
    topic: str
    schema: str  # schema name, e.g. "foxglove.SceneUpdate" or "cosim.UavState"
    schema_encoding: str  # "protobuf" or "jsonschema"
    message_encoding: str  # "protobuf" or "json"
    count: int


@dataclass(frozen=True)
class LogSummary:
    """What ``cosim replay FILE`` prints: span, counts per topic, metadata and attachments."""

    path: str
    size_bytes: int
    library: str
    start_s: float
    end_s: float
    messages: int
    ticks: int
    chunks: int
    compression: str
    topics: list[TopicInfo]
    metadata: dict[str, dict[str, str]]
    attachments: list[tuple[str, str, int]]  # (name, media type, bytes)

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s

    def lines(self, topics: bool = True) -> list[str]:
        """Human-readable summary lines."""
        out = [
            f"file       {self.path}  ({self.size_bytes / 1e6:.2f} MB, {self.compression}, {self.chunks} chunks, "
            f"{self.library})",
            f"time       {self.start_s:.3f} .. {self.end_s:.3f} s  (duration {self.duration_s:.3f} s)",
            f"ticks      {self.ticks}",
            f"messages   {self.messages} on {len(self.topics)} topics",
        ]
        for name, rec in self.metadata.items():
            out.append(f"metadata   {name}: " + ", ".join(f"{k}={v}" for k, v in sorted(rec.items())))
        for name, media, size in self.attachments:
            out.append(f"attachment {name} ({media}, {size} B)")
        if topics:
            w = max((len(t.topic) for t in self.topics), default=5)
            for t in self.topics:
                out.append(f"  {t.topic:<{w}}  {t.count:>8}  {t.schema} ({t.message_encoding})")
        return out


@dataclass(frozen=True)
class LogMessage:
    """One recorded message; :meth:`decode` gives a dict (JSON) or a protobuf message (Foxglove types)."""

    topic: str
    log_time_ns: int
    sequence: int
    schema: str
    encoding: str
    data: bytes

    @property
    def t_s(self) -> float:
        return self.log_time_ns / 1e9

    def decode(self) -> Any:
        if self.encoding == "json":
            return orjson.loads(self.data)
        cls = fx.PROTOBUF_TYPES.get(self.schema)
        if self.encoding == "protobuf" and cls is not None:
            return cls.FromString(self.data)
        raise ValueError(f"{self.topic}: no decoder for {self.encoding} / {self.schema}")


def _arr(v: Any, dtype: Any, cols: int | None = None) -> np.ndarray:
    a = np.array(v, dtype=dtype)
    if cols is not None and a.ndim != 2:
        a = a.reshape(-1, cols) if cols else a.reshape(len(v), 0)
    return a


def _floats(d: dict, key: str, cols: int | None = None) -> np.ndarray:
    a = _arr(d[key], np.float64, cols)
    return fx.restore_nonfinite(a, d.get("nonfinite", {}).get(key))


def tick_from_parts(parts: dict[str, bytes], gd_xyz: np.ndarray) -> TickRecord:
    """Rebuild a TickRecord from the payloads of one tick's topics and the GD positions in force."""
    st = orjson.loads(parts[rt.UAV_STATE])
    ln = orjson.loads(parts[rt.RADIO_LINKS])
    rl = orjson.loads(parts[rt.RL_STEP])
    pd_xyz, pd_ids = fx.decode_point_cloud(parts[rt.PD_POINTS])
    n = len(st["mode"])
    m = len(ln["link_dev"][0]) if n and ln["link_dev"] else 0
    a = len(rl["action"][0]) if n and rl["action"] else 0
    return TickRecord(
        t_s=float(st["t_s"]), step=int(st["step"]),
        uav_pos=_floats(st, "pos_m", 3), uav_vel=_floats(st, "vel_mps", 3),
        uav_battery_frac=_floats(st, "battery_frac"), uav_energy_j=_floats(st, "energy_j"),
        uav_mode=np.array(st["mode"], dtype=object),
        pd_xyz=pd_xyz, pd_ids=pd_ids, gd_xyz=gd_xyz,
        serving_antenna=_arr(ln["serving_antenna"], np.int64), sinr_ub_db=_floats(ln, "sinr_ub_db"),
        link_dev=_arr(ln["link_dev"], np.int64, m), link_mask=_arr(ln["link_mask"], bool, m),
        link_capacity_bps=_floats(ln, "link_capacity_bps", m), power_split=_floats(ln, "power_split", m),
        action=_floats(rl, "action", a), r=_floats(rl, "r"), r_hat=_floats(rl, "r_hat"), qos=_floats(rl, "qos"),
    )


class TickAssembler:
    """Turns a log-time-ordered message stream into TickRecords: feed every message to :meth:`push`,
    which returns a tick once its last part arrived (the GD cloud in force is carried over)."""

    TOPICS = (*_TICK_PARTS, rt.GD_POINTS)

    def __init__(self) -> None:
        self.gd_xyz = np.zeros((0, 3))
        self._ns = -1
        self._parts: dict[str, bytes] = {}
        self.skipped = 0  # ticks with missing parts (a recovered file's torn tail)

    def push(self, msg: LogMessage) -> TickRecord | None:
        if msg.topic == rt.GD_POINTS:
            self.gd_xyz = fx.decode_point_cloud(msg.data)[0]
            return None
        if msg.topic not in _TICK_PARTS:
            return None
        if msg.log_time_ns != self._ns:
            self.skipped += bool(self._parts)
            self._parts = {}
            self._ns = msg.log_time_ns
        self._parts[msg.topic] = msg.data
        if len(self._parts) < len(_TICK_PARTS):
            return None
        parts, self._parts = self._parts, {}
        return tick_from_parts(parts, self.gd_xyz)


class LogReader:
    """An open, finished cosim MCAP log (indexed reads). Raises DataError for a truncated file."""

    def __init__(self, path: str | os.PathLike[str]):
        self.path = Path(path)
        try:
            self._f: BinaryIO = open(self.path, "rb")  # noqa: SIM115 (closed in close())
        except OSError as exc:
            raise DataError(f"cannot open log: {exc.strerror}", file=self.path) from None
        try:
            self._reader = make_reader(self._f)
            self._summary = self._reader.get_summary()
            self._header = self._reader.get_header()
        except Exception as exc:  # a torn or foreign file fails in many ways (McapError, struct.error, ...)
            self._f.close()
            raise DataError(f"not a readable MCAP log ({type(exc).__name__}: {exc}); {_HINT}",
                            file=self.path) from None
        if self._summary is None or self._summary.statistics is None:
            self._f.close()
            raise DataError(f"MCAP log has no summary; {_HINT}", file=self.path)
        self._schemas = self._summary.schemas
        self._channels = self._summary.channels
        self._topic_of = {cid: ch.topic for cid, ch in self._channels.items()}
        self._schema_of = {cid: self._schemas[ch.schema_id].name if ch.schema_id in self._schemas else ""
                           for cid, ch in self._channels.items()}
        self._enc_of = {cid: ch.message_encoding for cid, ch in self._channels.items()}

    # --- summary ---------------------------------------------------------------------------------
    def metadata(self) -> dict[str, dict[str, str]]:
        return {m.name: dict(m.metadata) for m in self._reader.iter_metadata()}

    def attachments(self) -> list[tuple[str, str, bytes]]:
        return [(a.name, a.media_type, a.data) for a in self._reader.iter_attachments()]

    def attachment(self, name: str) -> bytes | None:
        for a in self._reader.iter_attachments():
            if a.name == name:
                return a.data
        return None

    def frame(self) -> GeoFrame:
        """The scenario frame stored in the ``cosim.recording`` metadata."""
        meta = self.metadata().get(rt.RECORDING_METADATA)
        if not meta:
            raise DataError(f"no {rt.RECORDING_METADATA} metadata: not a cosim log", file=self.path)
        return GeoFrame(float(meta["frame_lat0"]), float(meta["frame_lon0"]), float(meta["frame_alt0_m"]))

    def static(self) -> StaticScene:
        data = self.attachment(rt.STATIC_ATTACHMENT)
        if data is None:
            raise DataError(f"no {rt.STATIC_ATTACHMENT} attachment: not a cosim log", file=self.path)
        return StaticScene.from_json(orjson.loads(data))

    def summary(self) -> LogSummary:
        st = self._summary.statistics
        counts = st.channel_message_counts
        topics = []
        for cid, ch in sorted(self._channels.items(), key=lambda kv: kv[1].topic):
            sc = self._schemas.get(ch.schema_id)
            topics.append(TopicInfo(ch.topic, sc.name if sc else "", sc.encoding if sc else "",
                                    ch.message_encoding, int(counts.get(cid, 0))))
        ticks = sum(t.count for t in topics if t.topic == rt.UAV_STATE)
        comps = sorted({ci.compression or "none" for ci in self._summary.chunk_indexes})
        atts = [(a.name, a.media_type, a.data_size) for a in self._summary.attachment_indexes]
        return LogSummary(
            path=str(self.path), size_bytes=self.path.stat().st_size, library=self._header.library,
            start_s=st.message_start_time / 1e9 if st.message_count else 0.0,
            end_s=st.message_end_time / 1e9 if st.message_count else 0.0,
            messages=int(st.message_count), ticks=ticks, chunks=int(st.chunk_count),
            compression="/".join(comps) or "none", topics=topics, metadata=self.metadata(), attachments=atts)

    # --- messages ----------------------------------------------------------------------------------
    def messages(self, topics: Iterable[str] | None = None, start_s: float | None = None,
                 end_s: float | None = None, *, reverse: bool = False) -> Iterator[LogMessage]:
        """Messages in log-time order with ``start_s <= t <= end_s`` (either bound optional)."""
        it = self._reader.iter_messages(topics=list(topics) if topics is not None else None,
                                        starting_at=_ns_bound(start_s), ending_at=_ns_bound(end_s),
                                        log_time_order=True, reverse=reverse)
        for _schema, ch, msg in it:
            yield LogMessage(ch.topic, msg.log_time, msg.sequence, self._schema_of[ch.id], ch.message_encoding,
                             msg.data)

    def latest(self, topic: str, at_s: float) -> LogMessage | None:
        """The last message on ``topic`` at or before ``at_s`` (latched state for a replay start)."""
        return next(self.messages([topic], None, at_s, reverse=True), None)

    def ticks(self, start_s: float | None = None, end_s: float | None = None) -> Iterator[TickRecord]:
        """TickRecords with ``start_s <= t_s <= end_s``, in order; an incomplete (torn) tick is skipped."""
        asm = TickAssembler()
        if start_s is not None:
            prev = self.latest(rt.GD_POINTS, start_s)
            if prev is not None:
                asm.push(prev)
        for msg in self.messages(TickAssembler.TOPICS, start_s, end_s):
            tick = asm.push(msg)
            if tick is not None:
                yield tick

    def mavlink(self, start_s: float | None = None, end_s: float | None = None,
                directions: Iterable[str] = ("to_uav", "from_uav")) -> Iterator[MavlinkFrame]:
        """Raw MAVLink frames in log-time order."""
        topic_dir = {rt.MAVLINK_TOPICS[d]: d for d in directions}
        for msg in self.messages(topic_dir, start_s, end_s):
            d = orjson.loads(msg.data)
            yield MavlinkFrame(float(d["t_s"]), topic_dir[msg.topic], int(d["sysid"]), int(d["msgid"]),
                               base64.b64decode(d["data"]))

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> LogReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_log(path: str | os.PathLike[str]) -> LogSummary:
    """Summary of a finished log (DataError, with a hint to recover, for a truncated one)."""
    with LogReader(path) as r:
        return r.summary()


def iter_ticks(path: str | os.PathLike[str], start_s: float | None = None,
               end_s: float | None = None) -> Iterator[TickRecord]:
    """TickRecords of a finished log, ``start_s <= t_s <= end_s``."""
    with LogReader(path) as r:
        yield from r.ticks(start_s, end_s)


# --- paced replay -------------------------------------------------------------------------------------

@dataclass
class ReplayStats:
    messages: int = 0
    ticks: int = 0
    first_s: float | None = None
    last_s: float | None = None
    wall_s: float = 0.0
    max_lag_s: float = 0.0
    lag_sum_s: float = 0.0
    per_topic: dict[str, int] = field(default_factory=dict)

    @property
    def mean_lag_s(self) -> float:
        n = self.messages + self.ticks
        return self.lag_sum_s / n if n else 0.0


class Replayer:
    """Plays a log back in simulated-time order, paced at ``rate`` x real time (0 = as fast as possible).

    ``messages()`` yields :class:`LogMessage` (all topics or ``topics``), ``ticks()`` yields
    :class:`TickRecord`; either may be consumed by a sink (MAVLink re-emission, verification).
    ``stats`` holds counts and the pacing lag (how late each item was handed over).
    """

    def __init__(self, path: str | os.PathLike[str], *, topics: Iterable[str] | None = None,
                 start_s: float | None = None, end_s: float | None = None, rate: float = 1.0,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep):
        if not rate >= 0:
            raise ValueError(f"rate: expected a number >= 0, got {rate!r}")
        self.path = Path(path)
        self.topics = None if topics is None else list(topics)
        self.start_s, self.end_s, self.rate = start_s, end_s, float(rate)
        self._clock, self._sleep = clock, sleep
        self.stats = ReplayStats()

    def _pace(self, t_s: float) -> None:
        st = self.stats
        if st.first_s is None:
            st.first_s = t_s
            self._wall0 = self._clock()
        st.last_s = t_s
        if self.rate > 0:
            target = self._wall0 + (t_s - st.first_s) / self.rate
            now = self._clock()
            if now < target:
                self._sleep(target - now)
                now = self._clock()
            lag = max(now - target, 0.0)
            st.max_lag_s = max(st.max_lag_s, lag)
            st.lag_sum_s += lag
        st.wall_s = self._clock() - self._wall0

    def messages(self) -> Iterator[LogMessage]:
        """Messages in the window; with a start time, the latched topics' (static scene, GDs) last
        messages before it come first, so a sink starts from the full state."""
        with LogReader(self.path) as r:
            first: list[LogMessage] = []
            if self.start_s is not None:
                for topic in rt.PERIODIC_TOPICS:
                    if self.topics is None or topic in self.topics:
                        prev = r.latest(topic, self.start_s)
                        if prev is not None and prev.log_time_ns < round(self.start_s * 1e9):
                            first.append(prev)
            for msg in itertools.chain(first, r.messages(self.topics, self.start_s, self.end_s)):
                self._pace(max(msg.t_s, self.start_s or 0.0))
                self.stats.messages += 1
                self.stats.per_topic[msg.topic] = self.stats.per_topic.get(msg.topic, 0) + 1
                yield msg

    def ticks(self) -> Iterator[TickRecord]:
        with LogReader(self.path) as r:
            for tick in r.ticks(self.start_s, self.end_s):
                self._pace(tick.t_s)
                self.stats.ticks += 1
                yield tick


# --- recovery ---------------------------------------------------------------------------------------------

@dataclass
class RecoverReport:
    """Outcome of :func:`recover`: ``complete`` when the input had its footer (nothing lost)."""

    source: str
    out: str
    complete: bool
    messages: int = 0
    chunks_ok: int = 0
    schemas: int = 0
    channels: int = 0
    attachments: int = 0
    metadata: int = 0
    ticks: int = 0
    first_s: float | None = None
    last_s: float | None = None
    error: str | None = None

    @property
    def exit_code(self) -> int:
        """0 nothing lost, 3 the tail was lost (as the mcap CLI's ``recover``)."""
        return 0 if self.complete else 3

    def line(self) -> str:
        span = "" if self.first_s is None else f", {self.first_s:.3f}..{self.last_s:.3f} s"
        what = "complete input, nothing lost" if self.complete else f"input truncated ({self.error})"
        return (f"recovered {self.messages} messages ({self.ticks} ticks{span}), {self.attachments} attachments, "
                f"{self.metadata} metadata into {self.out}: {what}")


def recover(path: str | os.PathLike[str], out: str | os.PathLike[str], *, compression: str = "zstd",
            chunk_size: int = 1 << 20) -> RecoverReport:
    """Copy every record that can be read from a (possibly truncated) MCAP file into a finished one.

    Reads sequentially up to the first unreadable record (a torn chunk or partial record at the end);
    messages keep their channel, times and sequence. Raises DataError if ``path`` is not MCAP at all.
    """
    src, dst = Path(path), Path(out)
    if src.resolve() == dst.resolve():
        raise DataError("the output must differ from the input", file=src)
    try:
        fin = open(src, "rb")  # noqa: SIM115
    except OSError as exc:
        raise DataError(f"cannot open: {exc.strerror}", file=src) from None
    rep = RecoverReport(str(src), str(dst), complete=False)
    with fin:
        head = fin.read(8)
        if head != b"\x89MCAP0\r\n":
            raise DataError("not an MCAP file (bad magic)", file=src)
        fin.seek(0)
        with open(dst, "wb") as fout:
            w = Writer(fout, chunk_size=chunk_size, compression=COMPRESSION[compression])
            schema_map: dict[int, int] = {0: 0}
            chan_map: dict[int, int] = {}
            started = False
            in_data = True
            tick_topic = None
            try:
                for rec in StreamReader(fin, validate_crcs=True).records:
                    if isinstance(rec, Header):
                        w.start(profile=rec.profile, library=rec.library)
                        started = True
                    elif not in_data:
                        if isinstance(rec, Footer):
                            rep.complete = True
                    elif isinstance(rec, Schema) and rec.id not in schema_map:
                        schema_map[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                        rep.schemas += 1
                    elif isinstance(rec, Channel) and rec.id not in chan_map:
                        chan_map[rec.id] = w.register_channel(rec.topic, rec.message_encoding,
                                                              schema_map.get(rec.schema_id, 0), dict(rec.metadata))
                        rep.channels += 1
                        if rec.topic == rt.UAV_STATE:
                            tick_topic = rec.id
                    elif isinstance(rec, Message):
                        if rec.channel_id not in chan_map:
                            continue
                        w.add_message(chan_map[rec.channel_id], rec.log_time, rec.data, rec.publish_time,
                                      rec.sequence)
                        rep.messages += 1
                        rep.ticks += rec.channel_id == tick_topic
                        t = rec.log_time / 1e9
                        rep.first_s = t if rep.first_s is None else min(rep.first_s, t)
                        rep.last_s = t if rep.last_s is None else max(rep.last_s, t)
                    elif isinstance(rec, Attachment):
                        w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
                        rep.attachments += 1
                    elif isinstance(rec, Metadata):
                        w.add_metadata(rec.name, dict(rec.metadata))
                        rep.metadata += 1
                    elif isinstance(rec, DataEnd):
                        in_data = False
            except Exception as exc:  # a torn tail raises whatever the cut produces
                rep.error = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
                rep.complete = False
            if started:
                w.finish()
    if not started:
        dst.unlink(missing_ok=True)
        raise DataError(f"no readable MCAP header ({rep.error}): nothing to recover", file=src)
    return rep
