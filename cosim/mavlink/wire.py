"""MAVLink 2 framing without pymavlink's per-message overhead, for the frames sent every tick.

``pack_v2`` gives exactly the bytes pymavlink's ``MAVLink_message.pack`` gives for an unsigned MAVLink 2
frame (trailing zero bytes of the payload cut, CRC-16/MCRF4XX with the message's CRC_EXTRA);
``setpoint_velocity_payload`` and ``tunnel_payload`` are the payloads of the policy's per-tick
SET_POSITION_TARGET_LOCAL_NED and TUNNEL. ``FastDecoder`` decodes unsigned MAVLink 2 frames of a few
message types into the same pymavlink message objects ``MAVLink.decode`` builds, after the same
length and CRC checks; anything else (or anything odd) is left to pymavlink.
"""

from __future__ import annotations

import operator
import struct
from typing import Any, NamedTuple

from pymavlink.dialects.v20 import common as mavlink2

_HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sysid, compid, msgid (low 16, high 8)
_CRC = struct.Struct("<H")
_MCRF4XX = getattr(mavlink2, "mcrf4xx", None)  # fastcrc's C implementation, when pymavlink found it

SETPOINT = mavlink2.MAVLink_set_position_target_local_ned_message
TUNNEL = mavlink2.MAVLink_tunnel_message
_SETPOINT_PAYLOAD = SETPOINT.unpacker  # wire order: time_boot_ms, x y z, vx vy vz, afx afy afz, yaw, yaw_rate, ...
_TUNNEL_HEAD = struct.Struct("<HBBB")  # payload_type, target_system, target_component, payload_length
TUNNEL_PAYLOAD_MAX = 128


def crc16(buf: bytes, crc_extra: int) -> int:
    """MAVLink's checksum (CRC-16/MCRF4XX) over ``buf`` (the frame from its length byte) and CRC_EXTRA."""
    data = buf + bytes((crc_extra,))
    if _MCRF4XX is not None:
        return int(_MCRF4XX(data, 0xFFFF))
    return int(mavlink2.x25crc(data).crc)


def pack_v2(msgid: int, crc_extra: int, payload: bytes, seq: int, sysid: int, compid: int) -> bytes:
    """An unsigned MAVLink 2 frame, byte for byte as pymavlink packs it."""
    body = payload.rstrip(b"\0") or payload[:1]  # MAVLink 2 drops trailing zeros (at least one byte stays)
    head = _HEADER.pack(mavlink2.PROTOCOL_MARKER_V2, len(body), 0, 0, seq & 0xFF, sysid, compid, msgid & 0xFFFF,
                        msgid >> 16)
    frame = head + body
    return frame + _CRC.pack(crc16(frame[1:], crc_extra))


def setpoint_velocity_payload(time_boot_ms: int, target_system: int, target_component: int, frame: int,
                              type_mask: int, vn: float, ve: float, vd: float) -> bytes:
    """SET_POSITION_TARGET_LOCAL_NED's payload with only a velocity (position, acceleration, yaw zero)."""
    return _SETPOINT_PAYLOAD.pack(time_boot_ms, 0.0, 0.0, 0.0, vn, ve, vd, 0.0, 0.0, 0.0, 0.0, 0.0, type_mask,
                                  target_system, target_component, frame)


def tunnel_payload(target_system: int, target_component: int, payload_type: int, data: bytes) -> bytes:
    """TUNNEL's payload carrying ``data`` (at most 128 bytes; the rest of the array is zeros)."""
    if len(data) > TUNNEL_PAYLOAD_MAX:
        raise ValueError(f"TUNNEL carries at most {TUNNEL_PAYLOAD_MAX} bytes, got {len(data)}")
    return _TUNNEL_HEAD.pack(payload_type, target_system, target_component, len(data)) + data


class _Plan:
    """How pymavlink's decode turns one message type's payload tuple into constructor arguments."""

    def __init__(self, msgtype: Any):
        self.msgtype = msgtype
        self.crc_extra = int(msgtype.crc_extra)
        self.unpacker: struct.Struct = msgtype.unpacker
        self.size = self.unpacker.size
        lengths = list(msgtype.lengths)
        orders = list(msgtype.orders)
        self.flat = sum(lengths) == len(lengths)
        self._pick = operator.itemgetter(*orders) if len(orders) > 1 else (lambda t: (t[orders[0]],))
        # per constructor argument: (first tuple index, array length), as pymavlink slices them
        self._slices = [(sum(lengths[:o]), lengths[o]) for o in orders]
        self._strings = any(c in self.unpacker.format for c in "sc")  # char fields: NULs cut

    def args(self, t: tuple) -> list[Any]:
        if self.flat:
            out = list(self._pick(t))
        else:
            out = []
            for tip, n in self._slices:
                field = t[tip]
                out.append(field if n == 1 or isinstance(field, bytes) else list(t[tip:tip + n]))
        if self._strings:
            out = [x.rstrip(b"\0") if isinstance(x, bytes) else x for x in out]
        return out


class FastDecoder:
    """Decodes unsigned MAVLink 2 frames of ``msg_ids`` as ``MAVLink.decode`` does (same checks, same message
    object); returns None for anything it does not handle, so the caller falls back to pymavlink."""

    def __init__(self, msg_ids: tuple[int, ...] = (SETPOINT.id, TUNNEL.id)):
        self._plans = {i: _Plan(mavlink2.mavlink_map[i]) for i in msg_ids}

    def decode(self, data: bytes) -> Any | None:
        n = len(data)
        if n < 12 or data[0] != mavlink2.PROTOCOL_MARKER_V2 or data[2] != 0:  # MAVLink 2, no flags (unsigned)
            return None
        _, mlen, incompat, compat, seq, sysid, compid, lo, hi = _HEADER.unpack_from(data)
        msgid = lo | (hi << 16)
        plan = self._plans.get(msgid)
        if plan is None or mlen != n - 12:
            return None
        (crc,) = _CRC.unpack_from(data, n - 2)
        if crc != crc16(data[1:n - 2], plan.crc_extra):
            return None  # pymavlink reports it (bad CRC)
        payload = data[10:n - 2]
        if len(payload) < plan.size:
            payload = payload + bytes(plan.size - len(payload))
        m = plan.msgtype(*plan.args(plan.unpacker.unpack_from(payload)))
        buf = bytearray(data)
        m._signed = False
        m._msgbuf = buf
        m._payload = buf[6:n - 2]  # sic: pymavlink's decode keeps this slice
        m._crc = crc
        m._header = mavlink2.MAVLink_header(msgid, incompat, compat, mlen, seq, sysid, compid)
        return m


class SetpointFields(NamedTuple):
    """SET_POSITION_TARGET_LOCAL_NED's fields in wire order, as pymavlink decodes them (attribute names too)."""

    time_boot_ms: int
    x: float
    y: float
    z: float
    vx: float
    vy: float
    vz: float
    afx: float
    afy: float
    afz: float
    yaw: float
    yaw_rate: float
    type_mask: int
    target_system: int
    target_component: int
    coordinate_frame: int


class TunnelFields(NamedTuple):
    """TUNNEL's fields; ``payload`` is the whole 128-byte array as bytes (pymavlink: a list of 128 ints)."""

    payload_type: int
    target_system: int
    target_component: int
    payload_length: int
    payload: bytes


class LeanFrame(NamedTuple):
    """One frame ``decode_lean`` accepted: its sender, message name and fields."""

    sysid: int
    compid: int
    name: str  # "SET_POSITION_TARGET_LOCAL_NED" or "TUNNEL"
    fields: SetpointFields | TunnelFields


_SETPOINT_ID, _SETPOINT_CRC, _SETPOINT_SIZE = SETPOINT.id, int(SETPOINT.crc_extra), _SETPOINT_PAYLOAD.size
_TUNNEL_ID, _TUNNEL_CRC = TUNNEL.id, int(TUNNEL.crc_extra)
_TUNNEL_SIZE = _TUNNEL_HEAD.size + TUNNEL_PAYLOAD_MAX
_SETPOINT_NAME, _TUNNEL_NAME = SETPOINT.msgname, TUNNEL.msgname
_make_setpoint = SetpointFields._make
_unpack_setpoint = _SETPOINT_PAYLOAD.unpack_from
_unpack_tunnel_head = _TUNNEL_HEAD.unpack_from


def decode_lean(data: bytes) -> LeanFrame | None:
    """An unsigned MAVLink 2 SET_POSITION_TARGET_LOCAL_NED or TUNNEL frame that is all of ``data``, after the
    checks ``FastDecoder`` makes (no incompat flags, length, CRC), as plain fields; None for anything else, which
    the caller hands to the full parser (it counts the bad ones)."""
    n = len(data)
    if n < 12 or data[0] != mavlink2.PROTOCOL_MARKER_V2 or data[2] != 0 or data[1] != n - 12:
        return None
    msgid = data[7] | (data[8] << 8) | (data[9] << 16)
    if msgid == _SETPOINT_ID:
        crc_extra, size = _SETPOINT_CRC, _SETPOINT_SIZE
    elif msgid == _TUNNEL_ID:
        crc_extra, size = _TUNNEL_CRC, _TUNNEL_SIZE
    else:
        return None
    if data[n - 2] | (data[n - 1] << 8) != crc16(data[1:n - 2], crc_extra):
        return None
    payload = data[10:n - 2]
    if len(payload) < size:  # MAVLink 2 cut the trailing zeros
        payload += bytes(size - len(payload))
    if msgid == _SETPOINT_ID:
        return LeanFrame(data[5], data[6], _SETPOINT_NAME, _make_setpoint(_unpack_setpoint(payload)))
    ptype, target_system, target_component, plen = _unpack_tunnel_head(payload)
    array = payload[_TUNNEL_HEAD.size:_TUNNEL_SIZE]  # pymavlink too reads only the message's own size
    return LeanFrame(data[5], data[6], _TUNNEL_NAME, TunnelFields(ptype, target_system, target_component, plen, array))
