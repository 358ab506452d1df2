"""The policy's side of the in-process link: a companion computer (sysid 190, compid 191) that
commands every vehicle through MAVLink, the way an onboard computer commands PX4.

Each action becomes, per UAV, one SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED, type_mask 3527:
velocity only) and, when the fleet has a power split (m > 0), TUNNEL frames carrying the split (see
``power_split_payloads`` and docs/MAVLINK.md). Frames carry sim time (time_boot_ms), never wall time.
"""

from __future__ import annotations

import struct
from collections import deque
from typing import TYPE_CHECKING, Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from cosim.mavlink import px4, wire
from cosim.mavlink.px4 import Mode
from cosim.mavlink.transport import MAX_FRAMES_PER_DATAGRAM, InProcTransport, LinkStats, Parser
from cosim.mavlink.vehicle import Source
from cosim.mavlink.wire import all_finite

if TYPE_CHECKING:
    from cosim.mavlink.fleet import Fleet

POLICY_SYSID = 190  # not a vehicle id, nor 245 (MAVSDK) or 255 (QGC, MAVProxy)
POLICY_COMPID = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
POLICY_TRANSPORT = "policy"
SPLIT_PER_FRAME = 30  # 6-byte header + 30 float32 = 126 of TUNNEL's 128 payload bytes
_HEADER = struct.Struct("<IBB")


def power_split_payloads(time_boot_ms: int, values: np.ndarray) -> list[bytes]:
    """TUNNEL payloads for one UAV's power split (m <= 255 values).

    Each payload: uint32 time_boot_ms (sim ms, little-endian), uint8 first index, uint8 m, then up to
    30 float32 values ``values[first:first+k]``. A vehicle applies the split once all m values with
    the same time_boot_ms have arrived.
    """
    vals = np.asarray(values, dtype="<f4").ravel()
    m = vals.size
    out = []
    for first in range(0, m, SPLIT_PER_FRAME):
        chunk = vals[first:first + SPLIT_PER_FRAME]
        out.append(_HEADER.pack(time_boot_ms & 0xFFFFFFFF, first, m) + chunk.tobytes())
    return out


class PolicyLink:
    """Encodes the policy's actions as MAVLink into the fleet's in-process transport.

    The policy streams setpoints to every UAV every tick, as a companion computer does; a vehicle
    applies them only while it is in OFFBOARD with this link as the setpoint owner (see
    docs/MAVLINK.md, "Control ownership"). ``engage`` arms the UAVs and switches them to OFFBOARD.
    """

    def __init__(self, fleet: Fleet, transport: InProcTransport, source: Source):
        self._fleet = fleet
        self._tr = transport
        self.source = source
        self._enc = mavlink2.MAVLink(None, source.sysid, source.compid)
        self._parser = Parser(None)
        self.stats = LinkStats()
        self._acks: dict[tuple[int, int], int] = {}
        self.inbox: deque[Any] = deque(maxlen=10_000)  # non-ACK replies (PARAM_VALUE, telemetry if asked for)
        self._packer: wire.PolicyTickPacker | None = None

    def _send(self, msg: Any) -> None:
        self._tr.to_fleet.append(msg.pack(self._enc))
        self._enc.seq = (self._enc.seq + 1) & 0xFF
        self.stats.tx_frames += 1

    def _send_payload(self, msgtype: Any, payload: bytes) -> None:
        """Frame a payload as ``msgtype`` (the bytes pymavlink would pack) and send it."""
        enc = self._enc
        self._tr.to_fleet.append(wire.pack_v2(msgtype.id, msgtype.crc_extra, payload, enc.seq, enc.srcSystem,
                                              enc.srcComponent))
        enc.seq = (enc.seq + 1) & 0xFF
        self.stats.tx_frames += 1

    def _setpoint(self, sysid: int, t_ms: int, v: np.ndarray | list[float]) -> None:
        # ENU -> NED: north = y, east = x, down = -z
        self._send_payload(wire.SETPOINT, wire.setpoint_velocity_payload(
            t_ms, sysid, px4.VEHICLE_COMPID, mavlink2.MAV_FRAME_LOCAL_NED, px4.MASK_VELOCITY,
            float(v[1]), float(v[0]), -float(v[2])))

    def send_actions(self, vel_enu: np.ndarray, power_split: np.ndarray | None = None) -> None:
        """One tick's action: velocities (n, 3) ENU m/s and, if the fleet has m > 0, the split (n, m).

        Values travel as float32 (MAVLink's type), so the env sees them rounded to float32. With m <= 30 the
        tick's frames (per UAV a setpoint, then its split) go as one datagram, as a companion computer batches
        them over UDP; with m > 30 each frame is its own datagram.
        """
        fl = self._fleet
        n = fl.n
        vel = np.asarray(vel_enu, dtype=float)
        if vel.shape != (n, 3):
            raise ValueError(f"vel_enu must be a finite ({n}, 3) array, got shape {vel.shape}")
        m = fl.state.n_power
        split = None
        if power_split is not None and m > 0:
            split = np.asarray(power_split, dtype=float)
            if split.shape != (n, m):
                raise ValueError(f"power_split must be a finite ({n}, {m}) array, got shape {split.shape}")
        t_ms = fl.state.time_boot_ms
        enc = self._enc
        if split is None or m <= SPLIT_PER_FRAME:  # the tick's frames in one datagram, framed in one compiled pass
            if self._packer is None:
                self._packer = wire.PolicyTickPacker(fl.sysids, enc.srcSystem, enc.srcComponent, px4.VEHICLE_COMPID,
                                                     mavlink2.MAV_FRAME_LOCAL_NED, px4.MASK_VELOCITY,
                                                     px4.TUNNEL_POWER_SPLIT)
            # (checks that every value is a finite float32, the NED swap and the framing, in one pass)
            data, count = self._packer.pack_enu(t_ms, enc.seq, vel if vel.flags.c_contiguous else vel.copy(),
                                                split if split is None or split.flags.c_contiguous else split.copy())
            if count <= MAX_FRAMES_PER_DATAGRAM:
                self._tr.to_fleet.append(data)
            else:  # a large fleet: datagrams of at most MAX_FRAMES_PER_DATAGRAM frames, as the parser takes them
                ends = wire.scan_frames(data)
                cuts = [0, *ends[MAX_FRAMES_PER_DATAGRAM - 1::MAX_FRAMES_PER_DATAGRAM]]
                if cuts[-1] != ends[-1]:
                    cuts.append(ends[-1])
                self._tr.to_fleet.extend(data[a:b] for a, b in zip(cuts[:-1], cuts[1:], strict=True))
            enc.seq = (enc.seq + count) & 0xFF
            self.stats.tx_frames += count
            return
        if not all_finite(vel) or not all_finite(split):
            raise ValueError("vel_enu and power_split must be finite")
        seq, src_sys, src_comp = enc.seq, enc.srcSystem, enc.srcComponent
        pack, setpoint_payload, tunnel_payload = wire.pack_v2, wire.setpoint_velocity_payload, wire.tunnel_payload
        sp_id, sp_crc = wire.SETPOINT.id, wire.SETPOINT.crc_extra
        tun_id, tun_crc = wire.TUNNEL.id, wire.TUNNEL.crc_extra
        compid, frame, mask = px4.VEHICLE_COMPID, mavlink2.MAV_FRAME_LOCAL_NED, px4.MASK_VELOCITY
        ptype = px4.TUNNEL_POWER_SPLIT
        frames = []  # m > 30: the split over several TUNNEL frames per UAV (power_split_payloads), one datagram each
        for i, (ve, vn, vu) in enumerate(vel.tolist()):  # ENU -> NED: north = y, east = x, down = -z
            sysid = fl.sysids[i]
            frames.append(pack(sp_id, sp_crc, setpoint_payload(t_ms, sysid, compid, frame, mask, vn, ve, -vu), seq,
                               src_sys, src_comp))
            seq += 1
            for payload in power_split_payloads(t_ms, split[i]):
                frames.append(pack(tun_id, tun_crc, tunnel_payload(sysid, compid, ptype, payload), seq, src_sys,
                                   src_comp))
                seq += 1
        self._tr.to_fleet.extend(frames)
        enc.seq = seq & 0xFF
        self.stats.tx_frames += len(frames)

    def _command_msg(self, sysid: int, command: int, params: tuple[float, ...]) -> Any:
        p = list(params) + [0.0] * (7 - len(params))
        return mavlink2.MAVLink_command_long_message(sysid, px4.VEHICLE_COMPID, command, 0, *p[:7])

    def _collect(self) -> None:
        q = self._tr.to_client
        while q:
            for msg in self._parser.parse(q.popleft(), self.stats):
                self.stats.rx_frames += 1
                if msg.get_type() == "COMMAND_ACK":
                    self._acks[(msg.get_srcSystem(), int(msg.command))] = int(msg.result)
                else:
                    self.inbox.append(msg)

    def command(self, uav: int, command: int, *params: float) -> int | None:
        """Send COMMAND_LONG to UAV ``uav`` (index), let the fleet handle it; the MAV_RESULT, or None."""
        sysid = self._fleet.sysids[uav]
        self._acks.pop((sysid, command), None)
        self._send(self._command_msg(sysid, command, params))
        self._fleet.poll()
        self._collect()
        return self._acks.pop((sysid, command), None)

    def set_mode(self, uav: int, mode: Mode) -> int | None:
        """DO_SET_MODE with PX4's (main, sub) mode pair."""
        main, sub = mode.value
        return self.command(uav, mavlink2.MAV_CMD_DO_SET_MODE, float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                            float(main), float(sub))

    def engage(self, uavs: list[int] | None = None, *, vel_enu: np.ndarray | None = None) -> np.ndarray:
        """Start of a run: per UAV a first setpoint (zero velocity unless given), ARM, then OFFBOARD.

        Call after the first ``fleet.publish_state`` (a vehicle refuses to arm before it has a state).
        Returns (n,) bool: True where both ARM and OFFBOARD were accepted.
        """
        fl = self._fleet
        idx = list(range(fl.n)) if uavs is None else [int(i) for i in uavs]
        vel = np.zeros((fl.n, 3)) if vel_enu is None else np.asarray(vel_enu, dtype=float).reshape(fl.n, 3)
        t_ms = fl.state.time_boot_ms
        arm, mode = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, mavlink2.MAV_CMD_DO_SET_MODE
        main, sub = Mode.OFFBOARD.value
        for i in idx:
            sysid = fl.sysids[i]
            self._acks.pop((sysid, arm), None)
            self._acks.pop((sysid, mode), None)
            self._setpoint(sysid, t_ms, vel[i])
            self._send(self._command_msg(sysid, arm, (1.0,)))
            self._send(self._command_msg(sysid, mode, (float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                                                       float(main), float(sub))))
        fl.poll()
        self._collect()
        ok = np.zeros(fl.n, dtype=bool)
        for i in idx:
            sysid = fl.sysids[i]
            ok[i] = (self._acks.pop((sysid, arm), None) == mavlink2.MAV_RESULT_ACCEPTED
                     and self._acks.pop((sysid, mode), None) == mavlink2.MAV_RESULT_ACCEPTED)
        return ok

    def receive(self) -> list[Any]:
        """Non-ACK messages the vehicles sent to the policy since the last call."""
        self._collect()
        out = list(self.inbox)
        self.inbox.clear()
        return out
