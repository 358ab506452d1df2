"""JSON Schemas (encoding ``jsonschema``) of the recorder's own topics; see docs/RECORDING.md."""

from __future__ import annotations

import json

_TIME = {
    "type": "object",
    "title": "time",
    "description": "Simulated time of the message (same as its MCAP log_time)",
    "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0}},
    "required": ["sec", "nsec"],
}


def _num(desc: str) -> dict:
    return {"type": ["number", "null"], "description": desc}


def _vec(item: dict, desc: str) -> dict:
    return {"type": "array", "items": item, "description": desc}


def _header(title: str, desc: str, props: dict) -> dict:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "description": desc,
        "type": "object",
        "properties": {"timestamp": _TIME,
                       "t_s": {"type": "number", "description": "simulated time, s"},
                       "step": {"type": "integer", "description": "tick index"}, **props,
                       "nonfinite": _NONFINITE},
        "required": ["timestamp", "t_s", "step", *props],
    }


_NONFINITE = {
    "type": "object",
    "description": "present only when a float array holds NaN/inf (written as null): "
                   "field -> [[flat index, 'nan'|'inf'|'-inf'], ...]",
    "additionalProperties": {"type": "array", "items": {"type": "array"}},
}

_XYZ = _vec(_num("m"), "x east, y north, z up")

UAV_STATE = _header("cosim.UavState", "Per-UAV kinematic and energy state; index i is UAV uav_i (sysid i+1)", {
    "pos_m": _vec(_XYZ, "(n, 3) position in the local frame, m"),
    "vel_mps": _vec(_vec(_num("m/s"), "vx vy vz"), "(n, 3) velocity, m/s"),
    "battery_frac": _vec(_num("0..1"), "(n,) battery state of charge"),
    "energy_j": _vec(_num("J"), "(n,) energy used so far, J"),
    "mode": _vec({"type": "string"}, "(n,) flight mode"),
})

RADIO_LINKS = _header("cosim.RadioLinks", "UAV-BS and UAV-device links; arrays (n,) or (n, m)", {
    "serving_antenna": _vec({"type": "integer"}, "(n,) serving BS antenna (site-major), -1 = none"),
    "sinr_ub_db": _vec(_num("dB"), "(n,) UAV-BS SINR, dB"),
    "link_dev": _vec(_vec({"type": "integer"}, "slots"), "(n, m) device per slot: GD row, or number of GDs + PD row"),
    "link_mask": _vec(_vec({"type": "boolean"}, "slots"), "(n, m) slot in use"),
    "link_capacity_bps": _vec(_vec(_num("bit/s"), "slots"), "(n, m) link capacity, bit/s"),
    "power_split": _vec(_vec(_num("fraction"), "slots"), "(n, m) share of the UAV's transmit power"),
})

RL_STEP = _header("cosim.RlStep", "Policy actions and rewards of one tick", {
    "action": _vec(_vec(_num("policy units"), "components"), "(n, a) action"),
    "r": _vec(_num("reward"), "(n,) primary-task reward r"),
    "r_hat": _vec(_num("reward"), "(n,) secondary-task reward r_hat"),
    "qos": _vec(_num("utility"), "(n,) QoS of each UAV's devices"),
})

MAVLINK_FRAME = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "cosim.MavlinkFrame",
    "description": "One raw MAVLink frame, as sent or received on the wire",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "t_s": {"type": "number", "description": "simulated time, s"},
        "sysid": {"type": "integer", "description": "system id of the UAV (1 + index)"},
        "msgid": {"type": "integer", "description": "message id from the frame header, -1 if unparsable"},
        "len": {"type": "integer", "description": "frame length, bytes"},
        "data": {"type": "string", "contentEncoding": "base64", "description": "the frame, base64"},
    },
    "required": ["timestamp", "t_s", "sysid", "msgid", "len", "data"],
}


def schema_bytes(schema: dict) -> bytes:
    """Canonical bytes of a schema (sorted keys: identical across runs)."""
    return json.dumps(schema, sort_keys=True, separators=(",", ":")).encode()
