"""The fleet: n PX4-like vehicles (sysid ``sysid_base + i``, compid 1) behind shared transports.

Per tick the co-simulation loop calls, in this order::

    fleet.publish_state(t_sim_s, pos_enu, vel_enu, battery_frac)   # the env's state after its last step
    policy_link.send_actions(vel_enu, power_split)                 # the policy's action, as MAVLink
    fleet.poll()                                                   # decode + dispatch everything, send telemetry
    cmds = fleet.commands()                                        # per-UAV velocity / controller / power split
    env.apply(cmds.vel_enu, cmds.power_split)

Vehicles integrate no physics. Every inbound frame, from the policy's in-process link or a UDP endpoint,
is decoded by pymavlink (``transport.Parser``) and handled by ``dispatch.Dispatcher``. Only the in-process
link runs on sim time (its setpoint freshness, its telemetry, if asked for); UDP links run on wall time
(``clock``), so HEARTBEATs keep flowing at 1 Hz whatever the sim's pace. With only the in-process link, a
run is deterministic: the same actions give the same commands and byte-identical frames.
"""

from __future__ import annotations

import select
import struct
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from typing import Any, NamedTuple

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from cosim.errors import CosimError
from cosim.mavlink import px4, telemetry
from cosim.mavlink.dispatch import Dispatcher
from cosim.mavlink.policy import POLICY_COMPID, POLICY_SYSID, POLICY_TRANSPORT, PolicyLink
from cosim.mavlink.signing import Signing, signing_timestamp_now
from cosim.mavlink.state import FleetState, GroundFn
from cosim.mavlink.transport import Address, Endpoint, InProcTransport, Transport, UdpTransport
from cosim.mavlink.vehicle import Control, Source, Vehicle
from cosim.world.geo import GeoFrame


class Frame(NamedTuple):
    """One MAVLink frame as sent or received, for recording."""

    t_wall: float  # the fleet's clock (time.monotonic by default) when it was handled
    direction: str  # "in" | "out"
    transport: str  # "policy" or an endpoint's name
    sysid: int  # the vehicle: sender ("out"), or target ("in"; 0 = broadcast or untargeted)
    data: bytes


class FleetCommands(NamedTuple):
    """What the vehicles ask of the env this tick. Arrays are indexed by UAV (sysid - sysid_base)."""

    t_sim_s: float
    vel_enu: np.ndarray  # (n, 3) m/s: the setpoint to apply (zero when disarmed or holding on target)
    power_split: np.ndarray  # (n, m): the latest decoded power split per UAV (zeros until one arrives)
    controller: tuple[Control, ...]  # per UAV: policy / offboard / hold / takeoff / land / rtl / disarmed
    policy: np.ndarray  # (n,) bool: controller == POLICY
    armed: np.ndarray  # (n,) bool
    mode: tuple[str, ...]  # PX4 mode name per UAV ("OFFBOARD", "AUTO.LOITER", ...)
    owner: tuple[str | None, ...]  # OFFBOARD setpoint owner per UAV ("policy:190/191", "gcs:255/190"), else None


def _validate_sysids(sysid_base: int, n: int) -> list[int]:
    ids = list(range(int(sysid_base), int(sysid_base) + n))
    bad = [i for i in ids if not 1 <= i <= 254 or i in px4.RESERVED_SYSIDS or i == POLICY_SYSID]
    if bad:
        raise CosimError(f"vehicle sysids {ids[0]}..{ids[-1]} include reserved or invalid ids {bad} "
                         f"(0, 245, 255 and the policy's {POLICY_SYSID} are taken)", field="mavlink.sysid_base")
    return ids


def _rates(rates: dict[str, float] | None) -> dict[str, float]:
    out = dict(px4.DEFAULT_RATES_HZ)
    for name, hz in (rates or {}).items():
        if name not in px4.STREAMABLE:
            raise CosimError(f"unknown telemetry stream {name!r}; known: {sorted(px4.STREAMABLE)}",
                             field="mavlink.rates")
        try:
            hz = float(hz)
        except (TypeError, ValueError):
            raise CosimError(f"{name}: expected a rate in Hz, got {hz!r}", field="mavlink.rates") from None
        if not (0.0 <= hz <= px4.MAX_RATE_HZ) or (name == "HEARTBEAT" and hz != 1.0):
            raise CosimError(f"{name}: rate must be 0..{px4.MAX_RATE_HZ} Hz (HEARTBEAT: 1 Hz), got {hz}",
                             field="mavlink.rates")
        out[name] = hz
    return out


class Fleet:
    """n MAVLink vehicles over an in-process policy link and UDP endpoints (loopback unless allowed).

    ``endpoints``: ``Endpoint``s or strings (``"gcs=udpout:127.0.0.1:14550"``, see ``Endpoint.parse``);
    ``signing``: MAVLink 2 signing on the UDP links; ``rates``: Hz per telemetry stream on UDP links
    (defaults ``px4.DEFAULT_RATES_HZ``); ``n_power``: width m of the power split; ``record_frames``: keep every
    frame in and out for ``drain_frames`` (at most ``record_limit``).
    """

    def __init__(self, frame: GeoFrame, home_enu: np.ndarray | Sequence[Sequence[float]], *, sysid_base: int = 1,
                 endpoints: Iterable[Endpoint | str] = (), signing: Signing | None = None,
                 rates: dict[str, float] | None = None, n_power: int = 0,
                 clock: Callable[[], float] = time.monotonic, allow_remote: bool = False,
                 record_frames: bool = True, record_limit: int = 200_000):
        home = np.asarray(home_enu, dtype=float)
        if home.ndim != 2 or home.shape[1] != 3 or home.shape[0] < 1 or not np.all(np.isfinite(home)):
            raise ValueError(f"home_enu must be a finite (n, 3) array, got shape {home.shape}")
        if not 0 <= int(n_power) <= 255:
            raise CosimError(f"power split width must be 0..255, got {n_power}", field="mavlink.n_power")
        self.n = home.shape[0]
        self.sysids = _validate_sysids(sysid_base, self.n)
        self.sysid_base = int(sysid_base)
        self.frame = frame
        self.signing = signing
        self._clock = clock
        self.state = FleetState(frame, home, int(n_power))
        self.vehicles = [Vehicle(i, s, self.state, self._link_now) for i, s in enumerate(self.sysids)]
        self._by_sysid = {v.sysid: v for v in self.vehicles}
        self._transports: dict[str, Transport] = {}
        self._encoders: dict[tuple[int, str], mavlink2.MAVLink] = {}  # per (vehicle, link): its seq and signing
        self._frames: deque[Frame] | None = deque(maxlen=record_limit) if record_frames else None
        self.counters = {"frames_overflow": 0, "setpoints_rejected": 0, "splits_rejected": 0, "commands": 0,
                         "commands_refused": 0, "encode_errors": 0}
        self._dispatcher = Dispatcher(self.vehicles, self.counters, self._reply, self._link_now)
        try:
            udp_rates = _rates(rates)
            for ep in endpoints:
                e = ep if isinstance(ep, Endpoint) else Endpoint.parse(ep)
                if e.name in self._transports or e.name == POLICY_TRANSPORT:
                    raise CosimError(f"duplicate MAVLink endpoint name {e.name!r}", field="mavlink.endpoints")
                self._add_transport(UdpTransport(e, signing=signing, allow_remote=allow_remote), udp_rates)
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------ set-up
    def _add_transport(self, tr: Transport, rates: dict[str, float]) -> None:
        self._transports[tr.name] = tr
        now = self._link_now(tr.name)
        for v in self.vehicles:
            v.streams.add_link(tr.name, rates, now)
            enc = mavlink2.MAVLink(None, v.sysid, px4.VEHICLE_COMPID)
            if isinstance(tr, UdpTransport) and self.signing is not None:
                self.signing.setup_encoder(enc)
            self._encoders[(v.index, tr.name)] = enc

    def policy_link(self, sysid: int = POLICY_SYSID, compid: int = POLICY_COMPID) -> PolicyLink:
        """The policy's in-process link (one per fleet): see ``PolicyLink``."""
        if POLICY_TRANSPORT in self._transports:
            raise RuntimeError("this fleet already has a policy link")
        if sysid in self._by_sysid or not 1 <= sysid <= 254:
            raise CosimError(f"policy sysid {sysid} collides with a vehicle or is invalid",
                             field="mavlink.policy_sysid")
        tr = InProcTransport(POLICY_TRANSPORT)
        self._add_transport(tr, {})
        for v in self.vehicles:
            v.policy = Source(POLICY_TRANSPORT, int(sysid), int(compid))
        st = self.state
        return PolicyLink(tr, self.sysids, st.n_power, time_boot_ms=lambda: st.time_boot_ms, serve=self.poll,
                          sysid=int(sysid), compid=int(compid))

    def endpoint_address(self, name: str) -> Address:
        """The local (host, port) an endpoint's socket is bound to."""
        tr = self._transports[name]
        if not isinstance(tr, UdpTransport):
            raise KeyError(name)
        return tr.local_address

    @property
    def transports(self) -> dict[str, Transport]:
        return dict(self._transports)

    def close(self) -> None:
        for tr in getattr(self, "_transports", {}).values():
            tr.close()

    def __enter__(self) -> Fleet:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def reset(self, home_enu: np.ndarray | None = None) -> None:
        """New episode: every vehicle disarmed in HOLD, setpoints and splits cleared, sim time 0."""
        self.state.set_home(self.state.home if home_enu is None else np.asarray(home_enu, float))
        for v in self.vehicles:
            v.reset()

    # ------------------------------------------------------- state, commands
    def _link_now(self, name: str) -> float:
        return self.state.t_sim if name == POLICY_TRANSPORT else self._clock()

    @property
    def t_sim_s(self) -> float:
        return self.state.t_sim

    def publish_state(self, t_sim_s: float, pos_enu: np.ndarray, vel_enu: np.ndarray, battery_frac: np.ndarray,
                      *, battery_voltage_v: np.ndarray | None = None, heading_rad: np.ndarray | None = None,
                      ground_z_m: np.ndarray | GroundFn | None = None) -> None:
        """The env's latest state: positions and velocities (n, 3) ENU, battery fraction (n,) in [0, 1].

        ``heading_rad``: compass heading (0 north, clockwise); default: the course when moving faster
        than 0.3 m/s, else unchanged. ``ground_z_m``: ground height under each UAV for landing
        detection, or a function ``(x, y) -> z`` evaluated at these positions when landing detection first
        needs it (most ticks it does not); default: as before (at first, the home height). A non-finite value
        raises ValueError and changes nothing.
        """
        self.state.publish(t_sim_s, pos_enu, vel_enu, battery_frac, battery_voltage_v=battery_voltage_v,
                           heading_rad=heading_rad, ground_z_m=ground_z_m)

    def commands(self) -> FleetCommands:
        """Per UAV: the velocity its mode asks for (ENU), who controls it, the latest power split."""
        vs, n = self.vehicles, self.n
        ctrl = tuple(v.control for v in vs)
        return FleetCommands(
            self.state.t_sim, np.array([v.velocity_enu() for v in vs]).reshape(n, 3),
            np.array([v.power_split for v in vs], dtype=float).reshape(n, self.state.n_power), ctrl,
            np.array([c is Control.POLICY for c in ctrl]), np.array([v.armed for v in vs]),
            tuple(v.mode.px4_name for v in vs), tuple(None if v.owner is None else str(v.owner) for v in vs))

    @property
    def stats(self) -> dict[str, dict[str, int]]:
        """Counters per transport (``LinkStats``) plus ``"fleet"``."""
        out = {name: tr.stats.as_dict() for name, tr in self._transports.items()}
        out["fleet"] = {**self.counters, "setpoints_ignored": sum(v.setpoints_ignored for v in self.vehicles)}
        return out

    def drain_frames(self) -> list[Frame]:
        """Frames in and out since the last call (oldest first)."""
        if self._frames is None:
            return []
        out = list(self._frames)
        self._frames.clear()
        return out

    def _record(self, t_wall: float, direction: str, tr: str, sysid: int, data: bytes) -> None:
        frames = self._frames
        if frames is not None:
            if len(frames) == frames.maxlen:
                self.counters["frames_overflow"] += 1
            frames.append(Frame(t_wall, direction, tr, sysid, bytes(data)))

    # -------------------------------------------------------------- I/O
    def poll(self) -> None:
        """Non-blocking: read and dispatch every link, update modes, send due telemetry and heartbeats."""
        wall = self._clock()
        for tr in self._transports.values():
            self._feed(tr, tr.recv())
        for v in self.vehicles:
            v.update()
        self._send_events(wall)
        self._send_telemetry(wall)

    def wait(self, timeout_s: float) -> None:
        """Serve the links until ``timeout_s`` has passed on the clock (use in place of sleep when pacing)."""
        deadline = self._clock() + max(0.0, timeout_s)
        socks = [tr.sock for tr in self._transports.values() if isinstance(tr, UdpTransport)]
        while True:
            self.poll()
            left = deadline - self._clock()
            if left <= 0:
                return
            step = min(left, 0.02)
            if socks:
                select.select(socks, [], [], step)
            else:
                time.sleep(step)

    def feed_datagram(self, transport: str, data: bytes, addr: Address | None = None) -> None:
        """Handle one datagram as if it had arrived on ``transport`` from ``addr``."""
        self._feed(self._transports[transport], [(bytes(data), addr)])

    def _feed(self, tr: Transport, datagrams: list[tuple[bytes, Address | None]]) -> None:
        """One link's datagrams, in order: every frame decoded by the link's parser, recorded, then dispatched."""
        by_sysid, stats, name, handle = self._by_sysid, tr.stats, tr.name, self._dispatcher.handle
        for data, addr in datagrams:
            stats.rx_datagrams += 1
            wall = self._clock()
            accepted = 0
            for msg in tr.parser.parse(data, stats):
                sysid = msg.get_srcSystem()
                if sysid in by_sysid:  # a router looping our own traffic back
                    stats.own_echo += 1
                    continue
                accepted += 1
                target = getattr(msg, "target_system", 0)
                self._record(wall, "in", name, target if target in by_sysid else 0, msg.get_msgbuf())
                handle(tr, Source(name, sysid, msg.get_srcComponent()), addr, msg)
            if accepted:
                stats.rx_frames += accepted
                tr.note_client(addr, wall)

    def _reply(self, tr: Transport, v: Vehicle, addr: Address | None, msg: Any) -> None:
        self._broadcast(tr, v, msg, [addr])

    def _broadcast(self, tr: Transport, v: Vehicle, msg: Any, dests: list[Address | None]) -> None:
        """Pack ``msg`` as vehicle ``v`` on link ``tr`` (signed on a signed link), record it, send it to ``dests``."""
        enc = self._encoders[(v.index, tr.name)]
        if enc.signing.sign_outgoing:  # keep the signing clock at least at wall time (receivers check it)
            enc.signing.timestamp = max(enc.signing.timestamp, signing_timestamp_now())
        try:
            data = msg.pack(enc)
        except (struct.error, OverflowError, ValueError):  # a state value no MAVLink field can hold
            self.counters["encode_errors"] += 1
            return
        enc.seq = (enc.seq + 1) & 0xFF
        self._record(self._clock(), "out", tr.name, v.sysid, data)
        for d in dests:
            tr.send(data, d)

    def _send_telemetry(self, wall: float) -> None:
        for tr in self._transports.values():
            now, dests = self._link_now(tr.name), None
            for v in self.vehicles:
                for name in v.streams.due(tr.name, now):
                    if dests is None:
                        dests = tr.destinations(wall)
                    msg = telemetry.build(v, name) if dests else None
                    if msg is not None:
                        self._broadcast(tr, v, msg, dests)

    def _send_events(self, wall: float) -> None:
        for v in self.vehicles:
            if not v.events:
                continue
            for tr in self._transports.values():
                dests = tr.destinations(wall) if isinstance(tr, UdpTransport) else []
                for sev, text in v.events if dests else ():
                    self._broadcast(tr, v, mavlink2.MAVLink_statustext_message(sev, text.encode(), 0, 0), dests)
            v.events.clear()
