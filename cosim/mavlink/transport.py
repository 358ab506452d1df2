"""Links between the vehicles and their clients: a UDP socket per endpoint, an in-process queue pair.

Every inbound datagram is parsed on its own, cut into frames and each frame decoded by pymavlink, so a
truncated datagram can never swallow the start of the next one (as a stream parser's carried-over buffer
would). Bad frames are dropped and counted by kind, never raised.
"""

from __future__ import annotations

import hashlib
import ipaddress
import socket
from collections import deque
from dataclasses import dataclass, fields

from pymavlink.dialects.v20 import common as mavlink2

from cosim.errors import CosimError
from cosim.mavlink.signing import Signing, signing_timestamp_now

Address = tuple[str, int]

MAX_DATAGRAMS_PER_POLL = 512
MAX_FRAMES_PER_DATAGRAM = 64
CLIENT_TIMEOUT_S = 10.0
MAX_CLIENTS = 16


@dataclass
class LinkStats:
    """Counters of one link. The drop counters never change a vehicle's state: the frame is discarded."""

    rx_datagrams: int = 0
    rx_frames: int = 0  # frames that parsed, passed signing and were dispatched
    tx_frames: int = 0
    malformed: int = 0  # bad prefix / length / incompat flags / undecodable payload
    bad_crc: int = 0
    truncated: int = 0  # the datagram ended inside a frame
    unknown: int = 0  # a message id outside the common dialect
    unsigned: int = 0  # signing on and the frame carries no signature
    bad_signature: int = 0  # wrong key, replayed or stale timestamp
    wrong_target: int = 0  # addressed to a system/component that is none of ours
    own_echo: int = 0  # a frame from one of our own sysids (a router looping our traffic back)
    overflow: int = 0  # frames or datagrams beyond the per-poll bounds, dropped
    send_errors: int = 0

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


_V1, _V2 = mavlink2.PROTOCOL_MARKER_V1, mavlink2.PROTOCOL_MARKER_V2
_FRAME_V1 = mavlink2.HEADER_LEN_V1 + 2  # header + CRC around the payload
_FRAME_V2 = mavlink2.HEADER_LEN_V2 + 2
_SIGNED, _SIGNATURE = mavlink2.MAVLINK_IFLAG_SIGNED, mavlink2.MAVLINK_SIGNATURE_BLOCK_LEN


class Parser:
    """A per-datagram MAVLink parser over pymavlink's common dialect (MAVLink 1 and 2 frames).

    With ``signing``, every frame must carry a valid MAVLink 2 signature (except the message types
    ``signing.allow_unsigned``), with a timestamp newer than the last one accepted on its stream
    (link id, sysid, compid); a stream's first frame may be at most a minute old. The check is done
    here rather than by pymavlink, which records a stream's timestamp before it checks the signature
    (so one forged frame with a future timestamp would lock the real sender out).
    """

    def __init__(self, signing: Signing | None = None):
        self._mav = mavlink2.MAVLink(None, 0, 0)
        self._mav.robust_parsing = True
        self._signing = signing
        self._key = bytes(signing.key) if signing is not None else b""
        self._allowed = signing.allowed_ids if signing is not None else frozenset()
        self._streams: dict[tuple[int, int, int], int] = {}

    def parse(self, data: bytes, stats: LinkStats) -> list[mavlink2.MAVLink_message]:
        """The good messages in one datagram (at most MAX_FRAMES_PER_DATAGRAM); everything else is counted in
        ``stats`` and dropped.

        The datagram is cut into frames by their start marker, length and incompat flags (as pymavlink's stream
        parser reads them) and each frame is decoded by pymavlink's ``MAVLink.decode``. A run of bytes before a
        start marker is one malformed item; a datagram that ends inside a frame counts ``truncated``.
        """
        out: list[mavlink2.MAVLink_message] = []
        buf = bytearray(data)
        end, i, n = len(buf), 0, 0
        decode = self._mav.decode
        try:
            while i < end:
                n += 1
                if n > MAX_FRAMES_PER_DATAGRAM:
                    stats.overflow += 1
                    break
                magic = buf[i]
                if magic != _V2 and magic != _V1:  # skip to the next start marker
                    starts = [k for k in (buf.find(_V2, i), buf.find(_V1, i)) if k >= 0]
                    i = min(starts) if starts else end
                    stats.malformed += 1
                    continue
                if end - i < 3:
                    stats.truncated += 1
                    break
                flags = buf[i + 2]
                size = buf[i + 1] + (_FRAME_V2 + (_SIGNATURE if flags & _SIGNED else 0) if magic == _V2 else _FRAME_V1)
                if i + size > end:
                    stats.truncated += 1
                    break
                frame = buf[i:i + size]
                i += size
                if magic == _V2 and flags & ~_SIGNED:
                    stats.malformed += 1  # an incompat flag we do not know
                    continue
                try:
                    msg = decode(frame)
                except mavlink2.MAVError as exc:
                    if str(exc.message).startswith("invalid MAVLink CRC"):
                        stats.bad_crc += 1
                    else:
                        stats.malformed += 1
                    continue
                if isinstance(msg, mavlink2.MAVLink_unknown):
                    stats.unknown += 1
                elif self._signing is None or self._signature_ok(msg, stats):
                    out.append(msg)
        except Exception:  # noqa: BLE001 - pymavlink may raise anything on hostile input; drop the rest
            stats.malformed += 1
        return out

    def _signature_ok(self, msg: mavlink2.MAVLink_message, stats: LinkStats) -> bool:
        buf = bytes(msg.get_msgbuf())
        if not (buf[0] == mavlink2.PROTOCOL_MARKER_V2 and buf[2] & mavlink2.MAVLINK_IFLAG_SIGNED):
            if msg.get_msgId() in self._allowed:
                return True
            stats.unsigned += 1
            return False
        if hashlib.sha256(self._key + buf[:-6]).digest()[:6] != buf[-6:]:
            stats.bad_signature += 1
            return False
        stream = (buf[-13], msg.get_srcSystem(), msg.get_srcComponent())
        ts = int.from_bytes(buf[-12:-6], "little")
        last = self._streams.get(stream)
        if (last is not None and ts <= last) or (last is None and ts + _NEW_STREAM_MAX_AGE < signing_timestamp_now()):
            stats.bad_signature += 1  # replayed, or a stale new stream
            return False
        self._streams[stream] = ts
        return True


_NEW_STREAM_MAX_AGE = 60 * 100_000  # one minute in signing units (10 us)


@dataclass(frozen=True)
class Endpoint:
    """A UDP endpoint: ``udpout`` sends to a remote port until a client answers (PX4's way to reach a
    GCS on 14550 / an API on 14540), ``udpin`` waits on a local port for clients."""

    name: str
    mode: str  # "udpout" | "udpin"
    host: str  # udpout: the remote host; udpin: the local bind host
    port: int
    bind_host: str = "127.0.0.1"
    bind_port: int = 0

    @classmethod
    def parse(cls, spec: str, *, name: str | None = None, field: str = "mavlink.endpoints") -> Endpoint:
        """``[NAME=]udpout:HOST:PORT[@BINDHOST:BINDPORT]`` or ``[NAME=]udpin:HOST:PORT``."""
        s = spec.strip()
        label = name
        if "=" in s:
            label, s = s.split("=", 1)
            label = label.strip()
        bad = CosimError(f"bad MAVLink endpoint {spec!r}: expected [NAME=]udpout:HOST:PORT[@BINDHOST:BINDPORT] "
                         "or [NAME=]udpin:HOST:PORT", field=field)
        bind = None
        if "@" in s:
            s, bind = s.split("@", 1)
        parts = s.split(":")
        if len(parts) != 3 or parts[0] not in ("udpout", "udpin"):
            raise bad
        mode = parts[0]
        host, port = _host_port(parts[1], parts[2], bad, allow_zero=(mode == "udpin"))
        bind_host, bind_port = "127.0.0.1", 0
        if bind is not None:
            if mode != "udpout":
                raise bad
            bp = bind.split(":")
            if len(bp) != 2:
                raise bad
            bind_host, bind_port = _host_port(bp[0], bp[1], bad, allow_zero=True)
        if mode == "udpin":
            bind_host, bind_port = host, port
        if label is None:
            label = mode if mode == "udpin" else f"udp{port}"
        if not label or not label.replace("_", "").replace("-", "").isalnum():
            raise CosimError(f"bad MAVLink endpoint name {label!r} in {spec!r}", field=field)
        return cls(label, mode, host, port, bind_host, bind_port)

    def __str__(self) -> str:
        if self.mode == "udpin":
            return f"{self.name}=udpin:{self.host}:{self.port}"
        return f"{self.name}=udpout:{self.host}:{self.port}@{self.bind_host}:{self.bind_port}"

    @property
    def loopback_only(self) -> bool:
        return ipaddress.ip_address(self.bind_host).is_loopback and ipaddress.ip_address(self.host).is_loopback


def _host_port(host: str, port: str, bad: CosimError, *, allow_zero: bool) -> tuple[str, int]:
    host = host.strip()
    if host == "localhost":
        host = "127.0.0.1"
    try:
        addr = ipaddress.ip_address(host)
        p = int(port)
    except ValueError:
        raise bad from None
    if addr.version != 4 or not (0 if allow_zero else 1) <= p <= 65535:
        raise bad
    return str(addr), p


# PX4's defaults: ground stations listen on 14550, offboard APIs (MAVSDK, MAVROS) on 14540
DEFAULT_ENDPOINTS = ("gcs=udpout:127.0.0.1:14550", "api=udpout:127.0.0.1:14540")


class InProcTransport:
    """A pair of in-process queues of datagrams, never lost, never reordered: the fleet's side (``recv``,
    ``send``) and its one client's side (``client_send``, ``client_recv``)."""

    def __init__(self, name: str = "policy"):
        self.name = name
        self._to_fleet: deque[bytes] = deque()
        self._to_client: deque[bytes] = deque()
        self.stats = LinkStats()
        self.parser = Parser(None)

    def recv(self) -> list[tuple[bytes, Address | None]]:
        out = [(d, None) for d in self._to_fleet]
        self._to_fleet.clear()
        return out

    def send(self, data: bytes, addr: Address | None = None) -> None:
        self._to_client.append(data)
        self.stats.tx_frames += 1

    def client_send(self, data: bytes) -> None:
        self._to_fleet.append(data)

    def client_recv(self) -> list[bytes]:
        out = list(self._to_client)
        self._to_client.clear()
        return out

    def destinations(self, now: float) -> list[Address | None]:
        return [None]  # its default rates are all zero: telemetry only when SET_MESSAGE_INTERVAL asks

    def note_client(self, addr: Address | None, now: float) -> None:
        pass

    def close(self) -> None:
        pass


class UdpTransport:
    """One non-blocking UDP socket shared by all vehicles of the fleet (one MAVLink system each).

    Replies go to the address that sent the request; telemetry goes to every client heard from in the
    last ``CLIENT_TIMEOUT_S`` seconds, or, for ``udpout`` while no client is known, to the remote port.
    """

    def __init__(self, endpoint: Endpoint, *, signing: Signing | None = None, allow_remote: bool = False):
        if not endpoint.loopback_only and not allow_remote:
            raise CosimError(f"endpoint {endpoint} is not on loopback; allow remote MAVLink access explicitly",
                             field="mavlink.endpoints")
        self.endpoint = endpoint
        self.name = endpoint.name
        self.stats = LinkStats()
        self.parser = Parser(signing)
        self.clients: dict[Address, float] = {}
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setblocking(False)
            self.sock.bind((endpoint.bind_host, endpoint.bind_port))
        except OSError as exc:
            self.sock.close()
            raise CosimError(f"cannot bind {endpoint.bind_host}:{endpoint.bind_port} for endpoint {endpoint}: "
                             f"{exc.strerror or exc}", field="mavlink.endpoints") from None
        self.remote: Address | None = (endpoint.host, endpoint.port) if endpoint.mode == "udpout" else None

    @property
    def local_address(self) -> Address:
        return self.sock.getsockname()

    def recv(self) -> list[tuple[bytes, Address | None]]:
        out: list[tuple[bytes, Address | None]] = []
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data, addr = self.sock.recvfrom(65535)
            except BlockingIOError:
                return out
            except OSError:  # ICMP port unreachable from an earlier send surfaces here; keep reading
                continue
            out.append((data, addr))
        return out  # more may be waiting: they are read on the next poll

    def note_client(self, addr: Address | None, now: float) -> None:
        if addr is None:
            return
        self.clients[addr] = now
        if len(self.clients) > MAX_CLIENTS:
            oldest = min(self.clients, key=self.clients.__getitem__)
            del self.clients[oldest]

    def destinations(self, now: float) -> list[Address | None]:
        stale = [a for a, t in self.clients.items() if now - t > CLIENT_TIMEOUT_S]
        for a in stale:
            del self.clients[a]
        if self.clients:
            return list(self.clients)
        return [self.remote] if self.remote is not None else []

    def send(self, data: bytes, addr: Address | None = None) -> None:
        if addr is None:
            return
        try:
            self.sock.sendto(data, addr)
            self.stats.tx_frames += 1
        except OSError:  # nobody listening (ECONNREFUSED), buffer full: UDP drops, so do we
            self.stats.send_errors += 1

    def close(self) -> None:
        self.sock.close()


Transport = InProcTransport | UdpTransport
