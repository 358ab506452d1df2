"""A vehicle's PX4 parameters (``px4.PARAMS``): their values and the PARAM_* protocol over them."""

from __future__ import annotations

import struct
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from cosim.mavlink import px4


def _param_id(raw: Any) -> str:
    if isinstance(raw, bytes | bytearray):
        raw = bytes(raw).split(b"\0", 1)[0].decode("ascii", "replace")
    return str(raw).split("\0", 1)[0]


def _int_as_float(v: int) -> float:
    """PX4's byte-wise INT32 encoding in PARAM_VALUE.param_value."""
    return struct.unpack("<f", struct.pack("<i", int(v)))[0]


def _float_as_int(f: float) -> int:
    return struct.unpack("<i", struct.pack("<f", f))[0]


class Params:
    """The values of ``px4.PARAMS`` for one vehicle (REAL32, or INT32 sent byte-wise as PX4 does)."""

    def __init__(self, sysid: int):
        self.values = [float(p.default) for p in px4.PARAMS]
        self.values[px4.PARAM_INDEX["MAV_SYS_ID"]] = float(sysid)

    def __getitem__(self, name: str) -> float:
        return self.values[px4.PARAM_INDEX[name]]

    def value_message(self, i: int) -> Any:
        """PARAM_VALUE of parameter ``i``."""
        spec, v = px4.PARAMS[i], self.values[i]
        if spec.is_int:
            value, ptype = _int_as_float(int(v)), mavlink2.MAV_PARAM_TYPE_INT32
        else:
            value, ptype = float(v), mavlink2.MAV_PARAM_TYPE_REAL32
        return mavlink2.MAVLink_param_value_message(spec.name.encode(), value, ptype, len(px4.PARAMS), i)

    def index(self, m: Any) -> int | None:
        """PARAM_REQUEST_READ's parameter: by index, or by name when the index is -1; None if unknown."""
        if m.param_index >= 0:
            return m.param_index if m.param_index < len(px4.PARAMS) else None
        return px4.PARAM_INDEX.get(_param_id(m.param_id))

    def set(self, m: Any) -> Any | None:
        """PARAM_SET: store when valid and writable; the PARAM_VALUE now in force, or None for an unknown name."""
        i = px4.PARAM_INDEX.get(_param_id(m.param_id))
        if i is None:
            return None
        spec = px4.PARAMS[i]
        value = float(_float_as_int(m.param_value)) if spec.is_int else float(m.param_value)
        if not spec.read_only and spec.accepts(value):
            self.values[i] = value
        return self.value_message(i)
