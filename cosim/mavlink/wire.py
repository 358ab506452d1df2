"""What cosim puts on the wire beyond pymavlink's common dialect: the power split's TUNNEL payload
(payload_type ``px4.TUNNEL_POWER_SPLIT``, see docs/MAVLINK.md) and PROTOCOL_VERSION (id 300, which the
dialect lacks, packed by hand). Everything else is pymavlink's.
"""

from __future__ import annotations

import math
import struct
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

SPLIT_PER_FRAME = 30  # 6-byte header + 30 float32 = 126 of TUNNEL's 128 payload bytes
TUNNEL_PAYLOAD_LEN = 128
_SPLIT_HEAD = struct.Struct("<IBB")  # time_boot_ms, index of the first value in this frame, total m


def power_split_payloads(time_boot_ms: int, values: np.ndarray) -> list[bytes]:
    """TUNNEL payloads for one UAV's power split (m <= 255 values).

    Each payload: uint32 time_boot_ms (sim ms, little-endian), uint8 first index, uint8 m, then up to
    30 float32 values ``values[first:first+k]``. A vehicle applies the split once all m values with
    the same time_boot_ms have arrived.
    """
    vals = np.asarray(values, dtype="<f4").ravel()
    m = vals.size
    return [_SPLIT_HEAD.pack(time_boot_ms & 0xFFFFFFFF, first, m) + vals[first:first + SPLIT_PER_FRAME].tobytes()
            for first in range(0, m, SPLIT_PER_FRAME)]


def read_power_split(payload: bytes, n_power: int) -> tuple[int, int, np.ndarray] | None:
    """One power-split payload -> (time_boot_ms, first index, its values as float64), or None when it is not one
    for a split of ``n_power`` values (short, ragged, empty, out of range, non-finite)."""
    if len(payload) < _SPLIT_HEAD.size or (len(payload) - _SPLIT_HEAD.size) % 4:
        return None
    t_ms, first, total = _SPLIT_HEAD.unpack_from(payload)
    k = (len(payload) - _SPLIT_HEAD.size) // 4
    if total != n_power or k == 0 or first + k > total:
        return None
    values = struct.unpack_from(f"<{k}f", payload, _SPLIT_HEAD.size)  # float32 -> float64, exactly
    if not all(map(math.isfinite, values)):
        return None
    return t_ms, first, np.array(values)


class ProtocolVersionMessage(mavlink2.MAVLink_message):
    """PROTOCOL_VERSION (id 300; not in pymavlink's common dialect): MAVLink 2 supported, hashes unknown.

    QGC asks for it (MAV_CMD_REQUEST_PROTOCOL_VERSION) and falls back to MAVLink 1 when it is refused.
    """

    id = 300
    msgname = "PROTOCOL_VERSION"
    crc_extra = 217  # MAVLINK_MSG_ID_PROTOCOL_VERSION_CRC

    def __init__(self) -> None:
        super().__init__(300, "PROTOCOL_VERSION")
        self._fieldnames = ["version", "min_version", "max_version", "spec_version_hash", "library_version_hash"]
        self.version, self.min_version, self.max_version = 200, 100, 200

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        payload = struct.pack("<HHH8s8s", self.version, self.min_version, self.max_version, bytes(8), bytes(8))
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)
