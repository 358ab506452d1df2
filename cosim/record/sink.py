"""The part of the recorder that writes the file: MCAP records (mcap's ``Writer``), channels, per-tick encoding.

A :class:`FileSink` owns the open file and the writer. The :class:`~cosim.record.writer.Recorder` drives one either
in its own process (``writer="inline"``) or through the writer process (``cosim.record.proc``, the default), which
feeds it the same calls in the same order, so both give the same bytes. The sink checks nothing the recorder has
checked already (shapes, time order, antenna indices).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Mapping
from typing import BinaryIO

import numpy as np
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
        self._static_msg = None  # /scene/static, built at the first tick, restamped per republish
        self._last_gd: np.ndarray | None = None
        self._seq: dict[int, int] = {}
        self._ticks = 0
        self._encoder = fx.TickEncoder(frame, static)
        w = self._writer = Writer(file, chunk_size=chunk_size, compression=COMPRESSION[compression])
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

    def _add(self, ns: int, messages: list[tuple[str, bytes, int | None]]) -> None:
        """Write each (topic, payload, sequence or None: the channel's count) at log time ``ns``, in order."""
        for topic, data, seq in messages:
            cid = self._channels[topic]
            if seq is None:
                seq = self._seq.get(cid, 0)
                self._seq[cid] = seq + 1
            self._writer.add_message(cid, ns, data, ns, seq)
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
                self._static_msg = fx.static_scene_update(ns, self.static)
            out.append((rt.SCENE_STATIC, fx.restamp(self._static_msg, ns).SerializeToString(), None))
            self._next_static_ns = ns + ns_of(self.static_period_s) if self.static_period_s > 0 else 2**63
        gd = tk.gd_xyz
        if due or self._last_gd is None or not np.array_equal(self._last_gd, gd):
            out.append((rt.GD_POINTS, fx.point_cloud(ns, gd, np.arange(len(gd))), None))
            self._last_gd = gd.copy()  # the caller may reuse its array
        out += [(topic, data, self._ticks) for topic, data in payloads]
        self._add(ns, out)
        self._ticks += 1

    def mavlink(self, ns: int, t_s: float, frames: list[tuple[str, int, bytes]]) -> None:
        """MAVLink frames (topic, sysid, raw) at one time, in order."""
        self._add(ns, [(topic, fx.mavlink_json(ns, t_s, sysid, raw), None) for topic, sysid, raw in frames])

    def log(self, ns: int, text: str, level: int, name: str) -> None:
        self._add(ns, [(rt.LOG, fx.log_message(ns, text, level, name), None)])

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


__all__ = ["COMPRESSION", "FileSink", "LIBRARY", "LOG_LEVELS", "channel_specs", "ns_of", "schema_plan"]
