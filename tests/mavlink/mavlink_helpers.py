"""Shared pieces of the MAVLink tests: a frame, free ports, a manual clock, a raw pymavlink UDP client."""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Callable
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from cosim.mavlink import Fleet, Signing  # noqa: E402
from cosim.world.geo import GeoFrame  # noqa: E402

FRAME = GeoFrame(40.4168, -3.7038, 650.0)
HOME3 = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [20.0, 5.0, 2.0]])


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class Clock:
    """A wall clock the test moves by hand."""

    def __init__(self, t: float = 1000.0):
        self.t = t

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        self.t += dt


def make_fleet(n: int = 3, *, clock: Callable[[], float] | None = None, signing: Signing | None = None,
               n_power: int = 0, home: np.ndarray | None = None, **kw: Any) -> Fleet:
    """A fleet with one ``udpin`` endpoint named ``gcs`` on a free loopback port."""
    h = HOME3[:n] if home is None and n <= 3 else (home if home is not None else
                                                   np.column_stack([np.arange(n) * 10.0, np.zeros(n), np.zeros(n)]))
    return Fleet(FRAME, h, endpoints=["gcs=udpin:127.0.0.1:0"], signing=signing, n_power=n_power,
                 clock=clock or time.monotonic, **kw)


class Client:
    """A raw pymavlink endpoint on its own UDP socket, talking to a fleet's ``gcs`` endpoint.

    Single-threaded use: ``send`` a frame, ``fleet.poll()``, then ``recv`` what came back.
    """

    def __init__(self, fleet: Fleet, sysid: int = 255, compid: int = 190, key: bytes | None = None,
                 endpoint: str = "gcs"):
        self.fleet = fleet
        self.addr = fleet.endpoint_address(endpoint)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.mav = mavlink2.MAVLink(None, sysid, compid)
        self.parser = mavlink2.MAVLink(None, 0, 0)
        self.parser.robust_parsing = True
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 7
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 100_000)

    @property
    def sysid(self) -> int:
        return self.mav.srcSystem

    @property
    def compid(self) -> int:
        return self.mav.srcComponent

    def pack(self, msg: Any) -> bytes:
        data = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        return data

    def send(self, msg: Any) -> bytes:
        data = self.pack(msg)
        self.sock.sendto(data, self.addr)
        return data

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.addr)

    def recv(self) -> list[Any]:
        out = []
        while True:
            try:
                data, _ = self.sock.recvfrom(65535)
            except BlockingIOError:
                return out
            self.parser.buf = bytearray()
            self.parser.buf_index = 0
            self.parser.expected_length = 8
            msgs = self.parser.parse_buffer(data) or []
            out.extend(m for m in msgs if m.get_type() not in ("BAD_DATA",))

    def exchange(self, msg: Any | None = None, *, polls: int = 3) -> list[Any]:
        """Send (optionally), let the fleet poll, return the replies."""
        if msg is not None:
            self.send(msg)
        got: list[Any] = []
        for _ in range(polls):
            time.sleep(0.002)
            self.fleet.poll()
            time.sleep(0.002)
            got.extend(self.recv())
        return got

    def command(self, sysid: int, command: int, *params: float, compid: int = 1) -> int | None:
        """COMMAND_LONG; the result of the ACK addressed to us, or None."""
        p = list(params) + [0.0] * (7 - len(params))
        replies = self.exchange(mavlink2.MAVLink_command_long_message(sysid, compid, command, 0, *p[:7]))
        acks = [m for m in replies if m.get_type() == "COMMAND_ACK" and m.command == command
                and m.get_srcSystem() == sysid]
        for a in acks:
            assert (a.target_system, a.target_component) == (self.sysid, self.compid)
        return acks[-1].result if acks else None

    def set_mode(self, sysid: int, main: int, sub: int = 0) -> int | None:
        return self.command(sysid, mavlink2.MAV_CMD_DO_SET_MODE, 1.0, float(main), float(sub))

    def setpoint_vel_ned(self, sysid: int, vn: float, ve: float, vd: float, *, mask: int = 3527,
                         frame: int = 1, yaw: float = 0.0) -> Any:
        return mavlink2.MAVLink_set_position_target_local_ned_message(0, sysid, 1, frame, mask, 0, 0, 0, vn, ve, vd,
                                                                      0, 0, 0, yaw, 0)

    def close(self) -> None:
        self.sock.close()


def types(msgs: list[Any], name: str) -> list[Any]:
    return [m for m in msgs if m.get_type() == name]
