"""The policy's side of the in-process link: a companion computer (sysid 190, compid 191) that
commands every vehicle through MAVLink, the way an onboard computer commands PX4.

Each action becomes, per UAV, one SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED, type_mask 3527:
velocity only) and, when the fleet has a power split (m > 0), TUNNEL frames carrying the split
(``wire.power_split_payloads``, docs/MAVLINK.md), all packed by pymavlink. Frames carry sim time
(time_boot_ms), never wall time. The link is a client of the fleet's in-process transport: it knows the
vehicles' sysids, the split's width and the sim clock, not the fleet.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from cosim.mavlink import px4
from cosim.mavlink.px4 import Mode
from cosim.mavlink.transport import MAX_FRAMES_PER_DATAGRAM, InProcTransport, LinkStats, Parser
from cosim.mavlink.wire import TUNNEL_PAYLOAD_LEN, power_split_payloads

POLICY_SYSID = 190  # not a vehicle id, nor 245 (MAVSDK) or 255 (QGC, MAVProxy)
POLICY_COMPID = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
POLICY_TRANSPORT = "policy"
_SETPOINT = mavlink2.MAVLink_set_position_target_local_ned_message
_TUNNEL = mavlink2.MAVLink_tunnel_message
_ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
_F32_MAX = float(np.finfo(np.float32).max)


class PolicyLink:
    """Encodes the policy's actions as MAVLink into an in-process transport to the vehicles ``sysids``.

    ``n_power``: the split's width m; ``time_boot_ms()``: the sim clock the frames carry; ``serve()``: lets the
    vehicles' side handle what was sent (the fleet's poll), for the calls that wait for an answer.

    The policy streams setpoints to every UAV every tick, as a companion computer does; a vehicle
    applies them only while it is in OFFBOARD with this link as the setpoint owner (see
    docs/MAVLINK.md, "Control ownership"). ``engage`` arms the UAVs and switches them to OFFBOARD.
    """

    def __init__(self, transport: InProcTransport, sysids: list[int], n_power: int, *,
                 time_boot_ms: Callable[[], int], serve: Callable[[], None], sysid: int = POLICY_SYSID,
                 compid: int = POLICY_COMPID):
        self._tr = transport
        self.sysids = list(sysids)
        self.n_power = int(n_power)
        self._time_boot_ms = time_boot_ms
        self._serve = serve
        self._mav = mavlink2.MAVLink(None, sysid, compid)
        self._parser = Parser(None)
        self.stats = LinkStats()
        self._acks: dict[tuple[int, int], int] = {}
        self.inbox: deque[Any] = deque(maxlen=10_000)  # non-ACK replies (PARAM_VALUE, telemetry if asked for)

    def _pack(self, msg: Any) -> bytes:
        mav = self._mav
        data = msg.pack(mav)
        mav.seq = (mav.seq + 1) & 0xFF
        self.stats.tx_frames += 1
        return data

    def _setpoint(self, sysid: int, t_ms: int, ve: float, vn: float, vu: float) -> Any:
        return _SETPOINT(t_ms, sysid, px4.VEHICLE_COMPID, mavlink2.MAV_FRAME_LOCAL_NED, px4.MASK_VELOCITY,
                         0.0, 0.0, 0.0, vn, ve, -vu, 0.0, 0.0, 0.0, 0.0, 0.0)

    def send_actions(self, vel_enu: np.ndarray, power_split: np.ndarray | None = None) -> None:
        """One tick's action: velocities (n, 3) ENU m/s and, if m > 0, the split (n, m).

        Values travel as float32 (MAVLink's type), so the vehicles see them rounded to float32; a value that is
        not a finite float32 raises ValueError. The tick's frames (per UAV its setpoint, then its split) go in
        datagrams of up to MAX_FRAMES_PER_DATAGRAM frames, as a companion computer batches them over UDP.
        """
        n, m = len(self.sysids), self.n_power
        vel = np.asarray(vel_enu, dtype=float)
        if vel.shape != (n, 3):
            raise ValueError(f"vel_enu must be a finite ({n}, 3) array, got shape {vel.shape}")
        ok = np.abs(vel).max() <= _F32_MAX  # (False for NaN)
        split = None
        if power_split is not None and m > 0:
            split = np.asarray(power_split, dtype=float)
            if split.shape != (n, m):
                raise ValueError(f"power_split must be a finite ({n}, {m}) array, got shape {split.shape}")
            ok = ok and np.abs(split).max() <= _F32_MAX
        if not ok:
            raise ValueError("vel_enu and power_split must be finite float32 values (MAVLink's type)")
        t_ms = self._time_boot_ms()
        msgs = []
        for i, (sysid, (ve, vn, vu)) in enumerate(zip(self.sysids, vel.tolist(), strict=True)):
            msgs.append(self._setpoint(sysid, t_ms, ve, vn, vu))  # (pymavlink rounds to float32)
            if split is not None:
                msgs += [_TUNNEL(sysid, px4.VEHICLE_COMPID, px4.TUNNEL_POWER_SPLIT, len(p),
                                 p.ljust(TUNNEL_PAYLOAD_LEN, b"\0")) for p in power_split_payloads(t_ms, split[i])]
        frames = [self._pack(msg) for msg in msgs]
        for k in range(0, len(frames), MAX_FRAMES_PER_DATAGRAM):
            self._tr.client_send(b"".join(frames[k:k + MAX_FRAMES_PER_DATAGRAM]))

    def _send_command(self, sysid: int, command: int, *params: float) -> None:
        p = [*params, *[0.0] * (7 - len(params))]
        self._acks.pop((sysid, command), None)
        self._tr.client_send(self._pack(mavlink2.MAVLink_command_long_message(sysid, px4.VEHICLE_COMPID, command, 0,
                                                                              *p[:7])))

    def _collect(self) -> None:
        for data in self._tr.client_recv():
            for msg in self._parser.parse(data, self.stats):
                self.stats.rx_frames += 1
                if msg.get_type() == "COMMAND_ACK":
                    self._acks[(msg.get_srcSystem(), int(msg.command))] = int(msg.result)
                else:
                    self.inbox.append(msg)

    def command(self, uav: int, command: int, *params: float) -> int | None:
        """Send COMMAND_LONG to UAV ``uav`` (index), let the vehicles handle it; the MAV_RESULT, or None."""
        sysid = self.sysids[uav]
        self._send_command(sysid, command, *params)
        self._serve()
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
        n = len(self.sysids)
        idx = list(range(n)) if uavs is None else [int(i) for i in uavs]
        vel = np.zeros((n, 3)) if vel_enu is None else np.asarray(vel_enu, dtype=float).reshape(n, 3)
        t_ms = self._time_boot_ms()
        arm, mode = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, mavlink2.MAV_CMD_DO_SET_MODE
        main, sub = Mode.OFFBOARD.value
        for i in idx:
            sysid = self.sysids[i]
            self._tr.client_send(self._pack(self._setpoint(sysid, t_ms, *vel[i].tolist())))
            self._send_command(sysid, arm, 1.0)
            self._send_command(sysid, mode, float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub))
        self._serve()
        self._collect()
        ok = np.zeros(n, dtype=bool)
        for i in idx:
            sysid = self.sysids[i]
            results = self._acks.pop((sysid, arm), None), self._acks.pop((sysid, mode), None)
            ok[i] = results == (_ACCEPTED, _ACCEPTED)
        return ok

    def receive(self) -> list[Any]:
        """Non-ACK messages the vehicles sent to the policy since the last call."""
        self._collect()
        out = list(self.inbox)
        self.inbox.clear()
        return out
