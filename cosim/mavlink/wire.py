"""MAVLink 2 framing without pymavlink's per-message overhead, for the frames sent every tick.

``pack_v2`` gives exactly the bytes pymavlink's ``MAVLink_message.pack`` gives for an unsigned MAVLink 2
frame (trailing zero bytes of the payload cut, CRC-16/MCRF4XX with the message's CRC_EXTRA);
``setpoint_velocity_payload`` and ``tunnel_payload`` are the payloads of the policy's per-tick
SET_POSITION_TARGET_LOCAL_NED and TUNNEL. ``FastDecoder`` decodes unsigned MAVLink 2 frames of a few
message types into the same pymavlink message objects ``MAVLink.decode`` builds, after the same
length and CRC checks; anything else (or anything odd) is left to pymavlink.
"""

from __future__ import annotations

import math
import operator
import struct
from typing import Any, NamedTuple

import numba
import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from cosim.mavlink import px4

_HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sysid, compid, msgid (low 16, high 8)
_CRC = struct.Struct("<H")
_MCRF4XX = getattr(mavlink2, "mcrf4xx", None)  # fastcrc's C implementation, when pymavlink found it

SETPOINT = mavlink2.MAVLink_set_position_target_local_ned_message
TUNNEL = mavlink2.MAVLink_tunnel_message
_SETPOINT_PAYLOAD = SETPOINT.unpacker  # wire order: time_boot_ms, x y z, vx vy vz, afx afy afz, yaw, yaw_rate, ...
_TUNNEL_HEAD = struct.Struct("<HBBB")  # payload_type, target_system, target_component, payload_length
TUNNEL_PAYLOAD_MAX = 128


_add_reduce = np.add.reduce  # ndarray.sum without its Python-level wrapper


def all_finite(a: np.ndarray) -> bool:
    """No NaN or inf in ``a`` (a finite sum says so at once; an overflowing one is checked element by element)."""
    return math.isfinite(float(_add_reduce(a, None))) or bool(np.isfinite(a).all())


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
_tuple_new = tuple.__new__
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
        crc_extra = _SETPOINT_CRC
    elif msgid == _TUNNEL_ID:
        crc_extra = _TUNNEL_CRC
    else:
        return None
    if data[n - 2] | (data[n - 1] << 8) != crc16(data[1:n - 2], crc_extra):
        return None
    return _fields(data)


def _fields(data: bytes) -> LeanFrame:
    """The fields of one checked SET_POSITION_TARGET_LOCAL_NED or TUNNEL frame (all of ``data``)."""
    n = len(data)
    payload = data[10:n - 2]
    if data[7] == _SETPOINT_ID & 0xFF and data[8] == _SETPOINT_ID >> 8 and data[9] == 0:
        if len(payload) < _SETPOINT_SIZE:  # MAVLink 2 cut the trailing zeros
            payload += bytes(_SETPOINT_SIZE - len(payload))
        # (tuple.__new__ builds the same NamedTuples as their constructors, without a Python-level call each)
        return _tuple_new(LeanFrame, (data[5], data[6], _SETPOINT_NAME,
                                      _tuple_new(SetpointFields, _unpack_setpoint(payload))))
    if len(payload) < _TUNNEL_SIZE:
        payload += bytes(_TUNNEL_SIZE - len(payload))
    # pymavlink too reads only the message's own size of the array
    fields = _tuple_new(TunnelFields, (*_unpack_tunnel_head(payload), payload[_TUNNEL_HEAD.size:_TUNNEL_SIZE]))
    return _tuple_new(LeanFrame, (data[5], data[6], _TUNNEL_NAME, fields))


#: the fields of one frame that passed ``decode_lean``'s checks (``scan_frames``, ``decode_lean_batch``)
lean_fields = _fields


def decode_lean_many(data: bytes) -> list[tuple[bytes, LeanFrame]] | None:
    """``decode_lean`` for a datagram of one or more such frames back to back (the policy link sends a tick's
    frames in one): per frame its bytes and fields; None if any part of ``data`` is anything else."""
    one = decode_lean(data)
    if one is not None:
        return [(data, one)]
    ends = scan_frames(data)
    if ends is None:
        return None
    out = []
    start = 0
    for end in ends:
        frame = data[start:end]
        out.append((frame, _fields(frame)))
        start = end
    return out

# --- one tick of the policy link, compiled ----------------------------------------------------------------
# The policy sends per UAV one SET_POSITION_TARGET_LOCAL_NED and (m > 0) one TUNNEL power split every tick:
# ``PolicyTickPacker`` frames them all in one pass (the bytes ``pack_v2`` gives, frame by frame) and
# ``scan_frames`` checks a datagram of such frames at once (what ``decode_lean`` checks, per frame).

_SETPOINT_LEN = _SETPOINT_SIZE  # 53: its last byte (coordinate_frame) is never 0 for a valid frame
SPLIT_HEAD_LEN = 6  # the split's TUNNEL data: uint32 time_boot_ms, uint8 first, uint8 m, then float32 values


@numba.njit(cache=True)
def _crc_mcrf4xx(buf: np.ndarray, start: int, end: int, extra: int) -> int:
    """CRC-16/MCRF4XX (MAVLink's X.25) of buf[start:end] followed by ``extra``."""
    crc = 0xFFFF
    for k in range(start, end + 1):
        b = buf[k] if k < end else extra
        tmp = (b ^ (crc & 0xFF)) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


@numba.njit(cache=True)
def _frame(out: np.ndarray, at: int, payload: np.ndarray, plen: int, msgid: int, crc_extra: int, seq: int,
           sysid: int, compid: int) -> int:
    """Write one unsigned MAVLink 2 frame of ``payload[:plen]`` (trailing zeros cut, one byte kept) at ``at``;
    returns the end."""
    n = plen
    while n > 1 and payload[n - 1] == 0:
        n -= 1
    out[at] = 0xFD
    out[at + 1] = n
    out[at + 2] = 0
    out[at + 3] = 0
    out[at + 4] = seq & 0xFF
    out[at + 5] = sysid
    out[at + 6] = compid
    out[at + 7] = msgid & 0xFF
    out[at + 8] = (msgid >> 8) & 0xFF
    out[at + 9] = (msgid >> 16) & 0xFF
    for k in range(n):
        out[at + 10 + k] = payload[k]
    crc = _crc_mcrf4xx(out, at + 1, at + 10 + n, crc_extra)
    out[at + 10 + n] = crc & 0xFF
    out[at + 11 + n] = crc >> 8
    return at + 12 + n


@numba.njit(cache=True)
def _pack_policy_tick(t_ms: int, seq: int, sysids: np.ndarray, vel_ned: np.ndarray, split: np.ndarray,
                      c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # c: src sysid, src compid, target compid, coordinate frame, type mask, TUNNEL payload type, SETPOINT id and
    # CRC_EXTRA, TUNNEL id and CRC_EXTRA
    n = sysids.shape[0]
    m4 = split.shape[1]  # 4 bytes per value; 0: no split frames
    per = 2 if m4 else 1
    out = np.empty(n * per * 280, np.uint8)
    ends = np.empty(n * per, np.int64)
    sp = np.zeros(_SETPOINT_LEN, np.uint8)
    tun = np.zeros(5 + TUNNEL_PAYLOAD_MAX, np.uint8)
    at = 0
    k = 0
    for i in range(n):
        # time_boot_ms, x y z (0), vx vy vz, afx afy afz yaw yaw_rate (0), type_mask, target sys/comp, frame
        for b in range(4):
            sp[b] = (t_ms >> (8 * b)) & 0xFF
        for b in range(12):
            sp[16 + b] = vel_ned[i, b]
        sp[48] = c[4] & 0xFF
        sp[49] = (c[4] >> 8) & 0xFF
        sp[50] = sysids[i]
        sp[51] = c[2]
        sp[52] = c[3]
        at = _frame(out, at, sp, _SETPOINT_LEN, c[6], c[7], seq, c[0], c[1])
        ends[k] = at
        k += 1
        seq += 1
        if m4 == 0:
            continue
        # TUNNEL: payload_type, target sys/comp, payload_length, then the split's data (zeros after it)
        dlen = SPLIT_HEAD_LEN + m4
        tun[0] = c[5] & 0xFF
        tun[1] = (c[5] >> 8) & 0xFF
        tun[2] = sysids[i]
        tun[3] = c[2]
        tun[4] = dlen
        for b in range(4):
            tun[5 + b] = (t_ms >> (8 * b)) & 0xFF
        tun[9] = 0
        tun[10] = m4 // 4
        for b in range(m4):
            tun[11 + b] = split[i, b]
        at = _frame(out, at, tun, 5 + dlen, c[8], c[9], seq, c[0], c[1])
        ends[k] = at
        k += 1
        seq += 1
    return out[:at], ends


@numba.njit(cache=True)
def _pack_policy_tick_enu(t_ms: int, seq: int, sysids: np.ndarray, vel_enu: np.ndarray, split: np.ndarray,
                          c: np.ndarray) -> tuple[np.ndarray, int, int]:
    """``_pack_policy_tick`` of ENU velocities and a split given as float64 (n, m, m = 0: no split): made float32
    and NED here -> (the frames, how many, 0), or (nothing, 0, 1 / 2) when a velocity / split value is not a finite
    float32."""
    n = sysids.shape[0]
    v32 = np.empty((n, 3), np.float32)
    for i in range(n):  # ENU -> NED: north = y, east = x, down = -z
        v32[i, 0] = vel_enu[i, 1]
        v32[i, 1] = vel_enu[i, 0]
        v32[i, 2] = -vel_enu[i, 2]
    if not np.all(np.isfinite(v32)):
        return np.empty(0, np.uint8), 0, 1
    s32 = np.empty(split.shape, np.float32)
    for i in range(n):
        for j in range(split.shape[1]):
            s32[i, j] = split[i, j]
    if not np.all(np.isfinite(s32)):
        return np.empty(0, np.uint8), 0, 2
    out, ends = _pack_policy_tick(t_ms, seq, sysids, v32.view(np.uint8), s32.view(np.uint8), c)
    return out, len(ends), 0


class PolicyTickPacker:
    """Frames one tick of the policy link (``pack``): per UAV i (``sysids[i]``) a velocity-only
    SET_POSITION_TARGET_LOCAL_NED and, with a power split, a TUNNEL carrying it (``policy.power_split_payloads``'
    layout, the whole split in one frame), sequence numbers counting up; byte for byte what ``pack_v2`` gives
    frame by frame."""

    def __init__(self, sysids: list[int], src_sys: int, src_comp: int, target_comp: int, coord_frame: int,
                 type_mask: int, ptype: int):
        self.sysids = np.asarray(sysids, np.uint8)
        self._c = np.array([src_sys, src_comp, target_comp, coord_frame, type_mask, ptype, SETPOINT.id,
                            int(SETPOINT.crc_extra), TUNNEL.id, int(TUNNEL.crc_extra)], np.int64)
        self._no_split = np.zeros((len(sysids), 0), np.uint8)
        self._no_split64 = np.zeros((len(sysids), 0), np.float64)

    def pack(self, t_ms: int, seq: int, vel_ned: np.ndarray, split: np.ndarray | None) -> tuple[bytes, list[int]]:
        """``vel_ned`` (n, 3) and ``split`` (n, m <= 30, or None / m = 0: no TUNNEL), both made float32 here ->
        (the frames back to back, each frame's end offset)."""
        n = len(self.sysids)
        v32 = np.ascontiguousarray(vel_ned, dtype="<f4")
        s32 = None if split is None else np.ascontiguousarray(split, dtype="<f4")
        if not all_finite(v32) or (s32 is not None and not all_finite(s32)):
            raise ValueError("PolicyTickPacker: a value is not a finite float32 (MAVLink's type)")
        v = v32.view(np.uint8).reshape(n, 12)
        s8 = self._no_split if s32 is None else s32.view(np.uint8).reshape(n, -1)
        if s8.shape[1] > 4 * 30:
            raise ValueError("PolicyTickPacker: at most 30 power split values per UAV")
        buf, ends = _pack_policy_tick(int(t_ms) & 0xFFFFFFFF, int(seq), self.sysids, v, s8, self._c)
        return buf.tobytes(), ends.tolist()

    def pack_enu(self, t_ms: int, seq: int, vel_enu: np.ndarray, split: np.ndarray | None) -> tuple[bytes, int]:
        """:meth:`pack` of ENU velocities (n, 3) and a split (n, m <= 30, or None), both float64, in one compiled
        pass (the NED swap and the float32 rounding included) -> (the frames back to back, how many). Raises
        ValueError when a value is not a finite float32 (MAVLink's type)."""
        s = self._no_split64 if split is None else split
        if s.shape[1] > 30:
            raise ValueError("PolicyTickPacker: at most 30 power split values per UAV")
        buf, count, bad = _pack_policy_tick_enu(int(t_ms) & 0xFFFFFFFF, int(seq), self.sysids, vel_enu, s, self._c)
        if bad:
            raise ValueError(f"{'vel_enu' if bad == 1 else 'power_split'}: a value is not a finite float32 "
                             "(MAVLink's type)")
        return buf.tobytes(), count


# --- a datagram of such frames, checked and decoded in one compiled pass ----------------------------------------
#: ``decode_lean_batch`` codes: what a frame asks of the fleet
LEAN_VELOCITY = 0  # SET_POSITION_TARGET_LOCAL_NED in LOCAL_NED, velocity only (position, acceleration, yaw ignored)
LEAN_SPLIT = 1  # TUNNEL power split carrying the whole split (first index 0, all m values, m = the fleet's width)
LEAN_OTHER = 2  # any other setpoint or power split: the vehicle's general handler decides (``_fields``)
LEAN_IGNORED = 3  # TUNNEL of another payload type: counted and recorded, not handled
#: the columns of ``decode_lean_batch``'s rows
LEAN_COLUMNS = ("end", "sysid", "compid", "target_system", "target_component", "code")


@numba.njit(cache=True)
def _byte(f: np.ndarray, at: int, plen: int) -> int:
    """Byte ``at`` of the payload of frame ``f`` (``plen`` bytes from f[10]); MAVLink 2's cut trailing zeros read
    as zeros."""
    return f[10 + at] if at < plen else 0


@numba.njit(cache=True)
def _f32_at(buf: np.ndarray, at: int, plen: int, word: np.ndarray) -> float:
    """The little-endian float32 at payload offset ``at`` of a frame whose payload (``plen`` bytes) starts at
    buf[10 + ...] (MAVLink 2's cut trailing zeros read as zeros), as a float64. ``word``: a (1,) uint32 scratch."""
    v = 0
    for b in range(4):
        if at + b < plen:
            v |= np.uint32(buf[10 + at + b]) << np.uint32(8 * b)
    word[0] = v
    return np.float64(word.view(np.float32)[0])


@numba.njit(cache=True)
def _decode_lean_batch(buf: np.ndarray, n_power: int, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # c: SETPOINT id and CRC_EXTRA, TUNNEL id and CRC_EXTRA, LOCAL_NED, the power split's payload type, then the
    # type_mask bits POS, VEL, ACC, YAW
    n = buf.shape[0]
    cap = n // 12 + 1
    rows = np.empty((cap, 6), np.int64)
    vals = np.zeros((cap, max(3, n_power)), np.float64)
    word = np.empty(1, np.uint32)
    k = 0
    at = 0
    while at < n:
        if n - at < 12 or buf[at] != 0xFD or buf[at + 2] != 0:
            return rows[:0], vals[:0]
        plen = buf[at + 1]
        end = at + 12 + plen
        if end > n:
            return rows[:0], vals[:0]
        msgid = buf[at + 7] | (buf[at + 8] << 8) | (buf[at + 9] << 16)
        if msgid == c[0]:
            extra = c[1]
        elif msgid == c[2]:
            extra = c[3]
        else:
            return rows[:0], vals[:0]
        if (buf[end - 2] | (buf[end - 1] << 8)) != _crc_mcrf4xx(buf, at + 1, end - 2, extra):
            return rows[:0], vals[:0]
        f = buf[at:end]  # the frame; its payload is f[10:10 + plen], zeros after it
        rows[k, 0] = end
        rows[k, 1] = f[5]
        rows[k, 2] = f[6]
        code = LEAN_OTHER
        if msgid == c[0]:  # time_boot_ms, x y z, vx vy vz, afx afy afz, yaw, yaw_rate, type_mask, target, frame
            mask = _byte(f, 48, plen) | (_byte(f, 49, plen) << 8)
            rows[k, 3] = _byte(f, 50, plen)
            rows[k, 4] = _byte(f, 51, plen)
            frame = _byte(f, 52, plen)
            if (frame == c[4] and mask & c[6] == c[6] and mask & c[7] == 0 and mask & c[8] == c[8]
                    and mask & c[9] != 0):
                vx = _f32_at(f, 16, plen, word)
                vy = _f32_at(f, 20, plen, word)
                vz = _f32_at(f, 24, plen, word)
                if np.isfinite(vx) and np.isfinite(vy) and np.isfinite(vz):
                    vals[k, 0] = vy  # NED -> ENU: east = y, north = x, up = -down
                    vals[k, 1] = vx
                    vals[k, 2] = -vz
                    code = LEAN_VELOCITY
        else:  # payload_type, target sys/comp, payload_length, then the data (uint32 t_ms, uint8 first, uint8 m, f32s)
            ptype = _byte(f, 0, plen) | (_byte(f, 1, plen) << 8)
            rows[k, 3] = _byte(f, 2, plen)
            rows[k, 4] = _byte(f, 3, plen)
            if ptype != c[5]:
                code = LEAN_IGNORED
            else:
                dlen = min(_byte(f, 4, plen), TUNNEL_PAYLOAD_MAX)
                m = (dlen - SPLIT_HEAD_LEN) // 4
                first = _byte(f, 9, plen)
                total = _byte(f, 10, plen)
                if (dlen >= SPLIT_HEAD_LEN and (dlen - SPLIT_HEAD_LEN) % 4 == 0 and m >= 1 and first == 0
                        and m == total and total == n_power):
                    ok = True
                    for j in range(m):
                        x = _f32_at(f, 5 + SPLIT_HEAD_LEN + 4 * j, plen, word)
                        if not np.isfinite(x):
                            ok = False
                        vals[k, j] = x
                    if ok:
                        code = LEAN_SPLIT
        rows[k, 5] = code
        k += 1
        at = end
    return rows[:k], vals[:k]


_LEAN_CONSTS = np.array([_SETPOINT_ID, _SETPOINT_CRC, _TUNNEL_ID, _TUNNEL_CRC, mavlink2.MAV_FRAME_LOCAL_NED,
                         px4.TUNNEL_POWER_SPLIT, px4.MASK_POS, px4.MASK_VEL, px4.MASK_ACC, px4.MASK_YAW], np.int64)


def decode_lean_batch(data: bytes, n_power: int) -> tuple[list[list[int]], np.ndarray] | None:
    """A datagram of one or more unsigned MAVLink 2 SET_POSITION_TARGET_LOCAL_NED / TUNNEL frames back to back, each
    passing ``decode_lean``'s checks, decoded in one pass: (rows, values) with per frame a row ``LEAN_COLUMNS``
    (its end offset in ``data``, sender, target, a ``LEAN_*`` code) and a row of ``values``: for LEAN_VELOCITY the
    velocity in ENU (``Vehicle.handle_setpoint``'s conversion of the float32 fields), for LEAN_SPLIT the m values.
    None if any byte of ``data`` is anything else (the caller hands it to the full parser, which counts it)."""
    batch = decode_lean_rows(data, n_power)
    return (batch[0].tolist(), batch[1]) if batch is not None else None


def decode_lean_rows(data: bytes, n_power: int) -> tuple[np.ndarray, np.ndarray] | None:
    """:func:`decode_lean_batch` with the rows as an (frames, 6) int64 array."""
    rows, vals = _decode_lean_batch(np.frombuffer(data, np.uint8), int(n_power), _LEAN_CONSTS)
    return (rows, vals) if len(rows) else None


def scan_frames(data: bytes) -> list[int] | None:
    """The end offsets of the frames of a datagram of two or more unsigned MAVLink 2 SET_POSITION_TARGET_LOCAL_NED
    / TUNNEL frames back to back, each passing ``decode_lean``'s checks; None if any byte of ``data`` is anything
    else (the caller hands the datagram to the full parser, which counts what is wrong)."""
    rows, _ = _decode_lean_batch(np.frombuffer(data, np.uint8), 0, _LEAN_CONSTS)  # (its checks, its frame ends)
    return rows[:, 0].tolist() if len(rows) >= 2 else None
