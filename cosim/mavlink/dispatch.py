"""Inbound MAVLink messages to the vehicles, as PX4's MAVLink receiver routes them: one handler per message
type, PX4's target rule, and the replies (COMMAND_ACK, PARAM_VALUE, ...) to the sender.

Every decoded frame takes this path, whichever link it came in on (the policy's in-process link or UDP).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from cosim.mavlink import px4, telemetry
from cosim.mavlink.px4 import Mode
from cosim.mavlink.transport import Address, Transport
from cosim.mavlink.vehicle import ACCEPTED, DENIED, Command, Source, Vehicle

MAVFTP_NAK = 129
MAVFTP_ERR_FILE_NOT_FOUND = 10

Reply = Callable[[Transport, Vehicle, Address | None, Any], None]


class Dispatcher:
    """Hands each message to its handler. ``reply(transport, vehicle, addr, msg)`` sends ``msg`` from ``vehicle``
    back to ``addr``; ``counters`` are the fleet's (``setpoints_rejected``, ``splits_rejected``, ``commands``,
    ``commands_refused``); ``link_now(transport)`` is a link's clock."""

    def __init__(self, vehicles: list[Vehicle], counters: dict[str, int], reply: Reply,
                 link_now: Callable[[str], float]):
        self.vehicles = vehicles
        self._by_sysid = {v.sysid: v for v in vehicles}
        self.counters = counters
        self._reply = reply
        self._link_now = link_now
        self._handlers: dict[str, Callable[[Transport, Source, Address | None, Any], None]] = {
            "COMMAND_LONG": self._on_command, "COMMAND_INT": self._on_command,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_setpoint, "SET_MODE": self._on_set_mode,
            "TUNNEL": self._on_tunnel, "PARAM_REQUEST_LIST": self._on_param_list,
            "PARAM_REQUEST_READ": self._on_param_read, "PARAM_SET": self._on_param_set,
            "MISSION_REQUEST_LIST": self._on_mission_list, "MISSION_COUNT": self._on_mission_count,
            "MISSION_CLEAR_ALL": self._on_mission_clear, "MISSION_REQUEST_INT": self._on_mission_request,
            "MISSION_REQUEST": self._on_mission_request, "FILE_TRANSFER_PROTOCOL": self._on_ftp,
            "PING": self._on_ping, "TIMESYNC": self._on_timesync,
        }

    def handle(self, tr: Transport, src: Source, addr: Address | None, msg: Any) -> None:
        """One good message from ``src``; types without a handler (HEARTBEAT, ...) need no action."""
        handler = self._handlers.get(msg.get_type())
        if handler is not None:
            handler(tr, src, addr, msg)

    def _targets(self, tr: Transport, sysid: int, compid: int | None, *, broadcast: bool) -> list[Vehicle]:
        """PX4's rule: exact sysid and compid 1 or 0 (MAV_COMP_ID_ALL); sysid 0 only where PX4 allows it."""
        if compid is not None and compid not in (0, px4.VEHICLE_COMPID):
            tr.stats.wrong_target += 1
            return []
        if sysid == 0 and broadcast:
            return self.vehicles
        v = self._by_sysid.get(sysid)
        if v is None:
            tr.stats.wrong_target += 1
            return []
        return [v]

    def _ack(self, tr: Transport, v: Vehicle, addr: Address | None, src: Source, command: int, result: int) -> None:
        self.counters["commands"] += 1
        if result != ACCEPTED:
            self.counters["commands_refused"] += 1
        self._reply(tr, v, addr, mavlink2.MAVLink_command_ack_message(command, result, 0, 0, src.sysid, src.compid))

    def _on_command(self, tr: Transport, src: Source, addr: Address | None, m: Any) -> None:
        cmd = Command.from_message(m)
        broadcast = cmd.command in (mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                                    mavlink2.MAV_CMD_REQUEST_PROTOCOL_VERSION)
        compid = None if broadcast and m.target_system == 0 else m.target_component
        for v in self._targets(tr, m.target_system, compid, broadcast=broadcast):
            answer = telemetry.message_command(v, cmd, tr.name, self._link_now(tr.name))
            result, extra = answer if answer is not None else (v.handle_command(cmd, src), [])
            self._ack(tr, v, addr, src, cmd.command, result)
            for msg in extra:
                self._reply(tr, v, addr, msg)

    def _on_set_mode(self, tr: Transport, src: Source, addr: Address | None, m: Any) -> None:
        for v in self._targets(tr, m.target_system, None, broadcast=False):
            if not m.base_mode & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                result = DENIED
            else:
                result = v.request_mode(Mode.from_custom_mode(int(m.custom_mode)), src)
            self._ack(tr, v, addr, src, mavlink2.MAV_CMD_DO_SET_MODE, result)

    def _on_setpoint(self, tr: Transport, src: Source, addr: Address | None, m: Any) -> None:
        for v in self._targets(tr, m.target_system, m.target_component, broadcast=False):
            if not v.handle_setpoint(m, src):
                self.counters["setpoints_rejected"] += 1

    def _on_tunnel(self, tr: Transport, src: Source, addr: Address | None, m: Any) -> None:
        if m.payload_type != px4.TUNNEL_POWER_SPLIT:
            return
        for v in self._targets(tr, m.target_system, m.target_component, broadcast=False):
            if not v.handle_power_split(bytes(m.payload[:m.payload_length]), src):
                self.counters["splits_rejected"] += 1

    def _on_param_list(self, tr: Transport, src: Source, addr: Address | None, m: Any) -> None:
        for v in self._targets(tr, m.target_system, m.target_component, broadcast=True):
            for i in range(len(px4.PARAMS)):
                self._reply(tr, v, addr, v.params.value_message(i))

    def _on_param_read(self, tr: Transport, src: Source, addr: Address | None, m: Any) -> None:
        for v in self._targets(tr, m.target_system, m.target_component, broadcast=True):
            i = v.params.index(m)
            if i is not None:
                self._reply(tr, v, addr, v.params.value_message(i))

    def _on_param_set(self, tr: Transport, src: Source, addr: Address | None, m: Any) -> None:
        for v in self._targets(tr, m.target_system, m.target_component, broadcast=False):
            reply = v.params.set(m)
            if reply is not None:
                self._reply(tr, v, addr, reply)

    def _mission_ack(self, tr: Transport, src: Source, addr: Address | None, m: Any, result: int) -> None:
        for v in self._targets(tr, m.target_system, m.target_component, broadcast=False):
            self._reply(tr, v, addr, mavlink2.MAVLink_mission_ack_message(src.sysid, src.compid, result,
                                                                           m.mission_type))

    def _on_mission_list(self, tr: Transport, src: Source, addr: Address | None, m: Any) -> None:
        for v in self._targets(tr, m.target_system, m.target_component, broadcast=False):
            self._reply(tr, v, addr, mavlink2.MAVLink_mission_count_message(src.sysid, src.compid, 0,
                                                                             m.mission_type))

    def _on_mission_count(self, tr: Transport, src: Source, addr: Address | None, m: Any) -> None:
        """Uploads are refused (no mission support) except an empty one, which clears."""
        self._mission_ack(tr, src, addr, m, mavlink2.MAV_MISSION_ACCEPTED if m.count == 0
                          else mavlink2.MAV_MISSION_UNSUPPORTED)

    def _on_mission_clear(self, tr: Transport, src: Source, addr: Address | None, m: Any) -> None:
        self._mission_ack(tr, src, addr, m, mavlink2.MAV_MISSION_ACCEPTED)

    def _on_mission_request(self, tr: Transport, src: Source, addr: Address | None, m: Any) -> None:
        self._mission_ack(tr, src, addr, m, mavlink2.MAV_MISSION_INVALID_SEQUENCE)

    def _on_ftp(self, tr: Transport, src: Source, addr: Address | None, m: Any) -> None:
        """MAVFTP is not offered: NAK every request with FileNotFound, so MAVProxy falls back to PARAM_*."""
        for v in self._targets(tr, m.target_system, m.target_component, broadcast=False):
            req = bytes(m.payload)
            payload = bytearray(251)
            payload[0:2] = ((int.from_bytes(req[0:2], "little") + 1) & 0xFFFF).to_bytes(2, "little")  # seq + 1
            payload[2] = req[2]  # session
            payload[3] = MAVFTP_NAK
            payload[4] = 1  # size
            payload[5] = req[3]  # the opcode refused
            payload[12] = MAVFTP_ERR_FILE_NOT_FOUND
            self._reply(tr, v, addr, mavlink2.MAVLink_file_transfer_protocol_message(
                0, src.sysid, src.compid, list(payload)))

    def _on_ping(self, tr: Transport, src: Source, addr: Address | None, m: Any) -> None:
        if m.target_system != 0 or m.target_component != 0:
            return  # a reply to someone's ping, not a request
        for v in self.vehicles:
            self._reply(tr, v, addr, mavlink2.MAVLink_ping_message(m.time_usec, m.seq, src.sysid, src.compid))

    def _on_timesync(self, tr: Transport, src: Source, addr: Address | None, m: Any) -> None:
        if m.tc1 != 0:
            return
        now_ns = time.time_ns()
        for v in self.vehicles:
            self._reply(tr, v, addr, mavlink2.MAVLink_timesync_message(now_ns, m.ts1))
