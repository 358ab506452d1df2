"""The fleet: n PX4-like vehicles (sysid ``sysid_base + i``, compid 1) behind shared transports.

Per tick the co-simulation loop calls, in this order::

    fleet.publish_state(t_sim_s, pos_enu, vel_enu, battery_frac)   # the env's state after its last step
    policy_link.send_actions(vel_enu, power_split)                 # the policy's action, as MAVLink
    fleet.poll()                                                   # parse + dispatch everything, send telemetry
    cmds = fleet.commands()                                        # per-UAV velocity / controller / power split
    env.step(cmds.vel_enu, cmds.power_split)

Vehicles integrate no physics. Only the in-process policy link runs on sim time (its setpoint
freshness, its telemetry, if asked for); UDP links run on wall time (``clock``), so HEARTBEATs keep
flowing at 1 Hz whatever the sim's pace. With only the in-process link, a run is deterministic: the
same actions give the same commands and byte-identical frames.
"""

from __future__ import annotations

import math
import select
import struct
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from typing import Any, NamedTuple

import numba
import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from cosim.errors import CosimError
from cosim.mavlink import px4
from cosim.mavlink.policy import POLICY_COMPID, POLICY_SYSID, POLICY_TRANSPORT, PolicyLink
from cosim.mavlink.px4 import PX4_NAMES, Mode
from cosim.mavlink.signing import Signing, signing_timestamp_now
from cosim.mavlink.transport import Address, Endpoint, InProcTransport, Transport, UdpTransport
from cosim.mavlink.vehicle import ACCEPTED, DENIED, Command, Control, FleetState, Source, Vehicle
from cosim.mavlink.wire import LEAN_IGNORED, LEAN_SPLIT, LEAN_VELOCITY, all_finite
from cosim.mavlink.wire import lean_fields as _lean_fields
from cosim.world.geo import GeoFrame

MAVFTP_NAK = 129
MAVFTP_ERR_FILE_NOT_FOUND = 10


_TUNNEL_NAME = mavlink2.MAVLink_tunnel_message.msgname
_tuple_new = tuple.__new__


class Frame(NamedTuple):
    """One MAVLink frame as sent or received, for recording."""

    t_wall: float  # the fleet's clock (time.monotonic by default) when it was handled
    direction: str  # "in" | "out"
    transport: str  # "policy" or an endpoint's name
    sysid: int  # the vehicle: sender ("out"), or target ("in"; 0 = broadcast or untargeted)
    data: bytes


class FrameBatch(NamedTuple):
    """Frames that arrived in one datagram (the policy's per-tick frames), logged as one record."""

    t_wall: float
    direction: str  # "in"
    transport: str
    sysids: tuple[int, ...]  # per frame, as ``Frame.sysid``
    data: bytes  # the frames back to back
    ends: tuple[int, ...]  # each frame's end offset in ``data``

    def frames(self) -> list[Frame]:
        starts = (0, *self.ends[:-1])
        return [Frame(self.t_wall, self.direction, self.transport, s, self.data[a:b])
                for s, a, b in zip(self.sysids, starts, self.ends, strict=True)]


class FleetCommands(NamedTuple):
    """What the vehicles ask of the env this tick. Arrays are indexed by UAV (sysid - sysid_base); ``policy`` and
    ``armed`` may be read-only arrays shared with other ticks' commands."""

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


#: below this horizontal speed (m/s) the heading stays as it was (``publish_state``'s course)
_HEADING_MIN_SPEED = 0.3


@numba.njit(cache=True)
def _state_in(pos: np.ndarray, vel: np.ndarray, bat: np.ndarray, ground: np.ndarray, heading: np.ndarray,
              course: bool, min_speed: float, st_pos: np.ndarray, st_vel: np.ndarray, st_bat: np.ndarray,
              st_ground: np.ndarray, st_heading: np.ndarray) -> int:
    """``publish_state``'s finiteness checks, then its copies of the env's state into the state's own arrays
    (``st_*``; ``ground`` and ``heading`` may be ``st_ground`` and ``st_heading`` themselves) and, with ``course``,
    the heading from the horizontal velocity (compass: 0 north, clockwise) of the UAVs faster than ``min_speed``,
    else as it was. Returns 0, or (nothing written) which input has a non-finite value (1 pos, 2 vel, 3 battery,
    4 ground, 5 heading)."""
    n = pos.shape[0]
    for k, a in enumerate((pos.ravel(), vel.ravel(), bat, ground, heading)):
        for x in a:
            if not np.isfinite(x):
                return k + 1
    st_pos[:] = pos
    st_vel[:] = vel
    st_bat[:] = bat
    st_ground[:] = ground
    st_heading[:] = heading
    if course:
        for i in range(n):
            if math.hypot(st_vel[i, 0], st_vel[i, 1]) > min_speed:
                st_heading[i] = math.atan2(st_vel[i, 0], st_vel[i, 1])
    return 0


class Fleet:
    """n MAVLink vehicles over an in-process policy link and UDP endpoints (loopback unless allowed).

    ``endpoints``: ``Endpoint``s or strings (``"gcs=udpout:127.0.0.1:14550"``, see ``Endpoint.parse``);
    ``signing``: MAVLink 2 signing on the UDP links; ``rates``: Hz per telemetry stream on UDP links
    (defaults ``px4.DEFAULT_RATES_HZ``); ``n_power``: width m of the power split.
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
        self._udp_rates = _rates(rates)
        self.state = FleetState(frame, home, int(n_power))
        self.policy_source: Source | None = None
        self.vehicles = [Vehicle(i, s, self.state, self._link_now, None) for i, s in enumerate(self.sysids)]
        self._by_sysid = {v.sysid: v for v in self.vehicles}
        self._transports: dict[str, Transport] = {}
        self._poller = select.poll()  # the UDP sockets: one non-blocking check per poll for all of them
        self._fds: dict[int, Transport] = {}
        self._encoders: dict[tuple[int, str], mavlink2.MAVLink] = {}
        self._next_due: dict[str, float] = {}  # per transport: the earliest telemetry due (absent = recompute)
        self._frames: deque[Frame] | None = deque(maxlen=record_limit) if record_frames else None
        self._owner_names: dict[Source, str] = {}  # str(owner), per owner seen (commands() reports it every tick)
        self._lane_key: bytes | None = None  # the policy link's per-tick datagram, as ``_feed`` recognises it
        self._lane_targets: tuple[int, ...] = ()
        self._lane_step = 1
        #: what the last policy tick (``_take_policy_tick``) stored: (per UAV its setpoint, its split row; the
        #: velocities (n, 3), the splits (n, m) or None); ``commands`` uses it while every vehicle still holds them
        self._lane: tuple[tuple, np.ndarray, np.ndarray | None] | None = None
        self._steady: tuple | None = None  # commands' fields that are the same while the policy flies every UAV
        self.counters = {"frames_overflow": 0, "setpoints_rejected": 0, "splits_rejected": 0, "commands": 0,
                         "commands_refused": 0, "encode_errors": 0}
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
        try:
            for ep in endpoints:
                e = ep if isinstance(ep, Endpoint) else Endpoint.parse(ep)
                if e.name in self._transports or e.name == POLICY_TRANSPORT:
                    raise CosimError(f"duplicate MAVLink endpoint name {e.name!r}", field="mavlink.endpoints")
                self._add_transport(UdpTransport(e, signing=signing, allow_remote=allow_remote, clock=clock),
                                    self._udp_rates)
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------ set-up
    def _add_transport(self, tr: Transport, rates: dict[str, float]) -> None:
        self._transports[tr.name] = tr
        self._next_due.pop(tr.name, None)
        fd = tr.fileno()
        if fd is not None:
            self._poller.register(fd, select.POLLIN)
            self._fds[fd] = tr
        now = self._link_now(tr.name)
        for v in self.vehicles:
            v.add_link(tr.name, rates, now)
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
        self.policy_source = Source(POLICY_TRANSPORT, int(sysid), int(compid))
        for v in self.vehicles:
            v.policy = self.policy_source
        # the rows (less the end offsets) that ``wire.decode_lean_rows`` gives for the link's own per-tick datagram
        # (``PolicyLink.send_actions``): per UAV in order its velocity setpoint, then (m > 0) its whole split
        codes = (LEAN_VELOCITY, LEAN_SPLIT) if self.state.n_power else (LEAN_VELOCITY,)
        self._lane_key = np.array([(sysid, compid, s, px4.VEHICLE_COMPID, c) for s in self.sysids for c in codes],
                                  np.int64).tobytes()
        self._lane_targets = tuple(s for s in self.sysids for _ in codes)
        self._lane_step = len(codes)
        return PolicyLink(self, tr, self.policy_source)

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
        self._lane = None
        # the sim clock restarts at 0: reschedule the policy link's telemetry; UDP links run on wall time and keep
        # their schedules (rescheduling them would send every stream of every vehicle at once)
        now = self._link_now(POLICY_TRANSPORT)
        for v in self.vehicles:
            for entry in v.streams.get(POLICY_TRANSPORT, {}).values():
                entry[1] = now
        self._next_due.clear()

    # ------------------------------------------------------------- state
    def _link_now(self, name: str) -> float:
        if name == POLICY_TRANSPORT:
            return self.state.t_sim
        return self._clock()

    @property
    def t_sim_s(self) -> float:
        return self.state.t_sim

    def publish_state(self, t_sim_s: float, pos_enu: np.ndarray, vel_enu: np.ndarray, battery_frac: np.ndarray,
                      *, battery_voltage_v: np.ndarray | None = None, heading_rad: np.ndarray | None = None,
                      ground_z_m: np.ndarray | Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None) -> None:
        """The env's latest state: positions and velocities (n, 3) ENU, battery fraction (n,) in [0, 1].

        ``heading_rad``: compass heading (0 north, clockwise); default: the course when moving faster
        than 0.3 m/s, else unchanged. ``ground_z_m``: ground height under each UAV for landing
        detection, or a function ``(x, y) -> z`` evaluated at these positions when landing detection first needs it
        (most ticks it does not); default: its home height.
        """
        st = self.state
        n = self.n
        if not (math.isfinite(t_sim_s) and t_sim_s >= 0):
            raise ValueError("publish_state: non-finite state or negative time")
        asf = np.asarray
        pos, vel, bat = asf(pos_enu, float).reshape(n, 3), asf(vel_enu, float).reshape(n, 3), asf(battery_frac, float)
        voltage = None
        if battery_voltage_v is not None:
            voltage = np.array(battery_voltage_v, dtype=float).reshape(n)
            if not all_finite(voltage):
                raise ValueError("publish_state: non-finite battery_voltage_v")
        # the finiteness checks, the copies and the course in one compiled pass
        lazy_ground = callable(ground_z_m)
        ground = st._ground_z if ground_z_m is None or lazy_ground else asf(ground_z_m, float).reshape(n)
        heading = st.heading if heading_rad is None else asf(heading_rad, float).reshape(n)
        # (the state's arrays are its own: written in place, after the checks)
        bad = _state_in(pos, vel, bat.reshape(n), ground, heading, heading_rad is None, _HEADING_MIN_SPEED, st.pos,
                        st.vel, st.battery, st._ground_z, st.heading)
        if bad:
            if bad == 4:
                raise ValueError("publish_state: non-finite ground_z_m")
            if bad == 5:
                raise ValueError("publish_state: non-finite heading_rad")
            raise ValueError("publish_state: non-finite state or negative time")
        if st.have_state and t_sim_s > st.t_sim:
            st.dt_last = float(t_sim_s) - st.t_sim
        st.t_sim = float(t_sim_s)
        st.voltage = voltage  # None: default_voltage(bat), when telemetry asks
        if lazy_ground:
            st.ground_from(ground_z_m)  # type: ignore[arg-type]
        elif ground_z_m is not None:
            st.ground_z = st._ground_z  # (written above; a pending ground function dropped)
        st.have_state = True
        st.invalidate()

    def commands(self) -> FleetCommands:
        """Per UAV: the velocity its mode asks for (ENU), who controls it, the latest power split."""
        lane = self._lane
        if lane is not None and self.state.have_state:  # the policy flies every UAV with the last tick it sent?
            src, offboard = self.policy_source, Mode.OFFBOARD
            held, vel, split = lane
            for v, (sp, row) in zip(self.vehicles, held, strict=True):
                if not (v.armed and v.mode is offboard and v.owner == src and v.setpoints.get(src) is sp
                        and sp.pos_enu is None and (row is None or v.power_split is row)):
                    break
            else:  # (the loop below would give the same)
                steady = self._steady
                if steady is None:
                    steady = self._steady = self._steady_fields()
                return _tuple_new(FleetCommands, (self.state.t_sim, vel.copy(),
                                                  split.copy() if split is not None else np.zeros((self.n, 0)),
                                                  *steady))
        return self._commands()

    def _steady_fields(self) -> tuple:
        """``FleetCommands``' controller, policy, armed, mode and owner while the policy flies every UAV."""
        n = self.n
        flags = np.ones(n, bool)
        flags.flags.writeable = False
        return ((Control.POLICY,) * n, flags, flags, (PX4_NAMES[Mode.OFFBOARD],) * n, (str(self.policy_source),) * n)

    def _commands(self) -> FleetCommands:
        """:meth:`commands` vehicle by vehicle."""
        names = self._owner_names
        have_state = self.state.have_state
        offboard, control_policy = Mode.OFFBOARD, Control.POLICY
        offboard_name = PX4_NAMES[offboard]  # (an Enum's hash is a Python-level call: looked up once)
        vels, ctrl, armed, modes, owners = [], [], [], [], []
        for v in self.vehicles:  # one pass over the vehicles
            o, mode = v.owner, v.mode
            if v.armed and mode is offboard and o is not None and o == v.policy:  # the policy flies it (most ticks)
                sp = v.setpoints.get(o)
                # (``Vehicle.command_velocity``: the policy's velocity as stored, the env limits it)
                vels.append(sp.vel_enu if have_state and sp is not None and sp.pos_enu is None
                            else v.command_velocity())
                ctrl.append(control_policy)
                armed.append(True)
                modes.append(offboard_name)
            else:
                vels.append(v.command_velocity())
                ctrl.append(v.control)
                armed.append(v.armed)
                modes.append(PX4_NAMES[mode])
            if o is None:
                owners.append(None)
            else:
                name = names.get(o)
                if name is None:
                    name = names[o] = str(o)
                owners.append(name)
        n = self.n
        split = (np.array([v.power_split for v in self.vehicles], dtype=float) if self.state.n_power
                 else np.zeros((n, 0)))
        return FleetCommands(self.state.t_sim, np.array(vels, dtype=float).reshape(n, 3), split, tuple(ctrl),
                             np.array([c is control_policy for c in ctrl]), np.array(armed), tuple(modes),
                             tuple(owners))

    @property
    def stats(self) -> dict[str, dict[str, int]]:
        """Counters per transport (``LinkStats``) plus ``"fleet"``."""
        out = {name: tr.stats.as_dict() for name, tr in self._transports.items()}
        fleet = dict(self.counters)
        fleet["setpoints_ignored"] = sum(v.setpoints_ignored for v in self.vehicles)
        out["fleet"] = fleet
        return out

    def drain_frames(self) -> list[Frame]:
        """Frames in and out since the last call (oldest first)."""
        out: list[Frame] = []
        for rec in self.drain_frame_log():
            if rec.__class__ is FrameBatch:
                out.extend(rec.frames())
            else:
                out.append(rec)
        return out

    def drain_frame_log(self) -> list[Frame | FrameBatch]:
        """:meth:`drain_frames` as logged: the frames of a datagram of policy frames as one :class:`FrameBatch`."""
        if self._frames is None:
            return []
        out = list(self._frames)
        self._frames.clear()
        return out

    def _record(self, direction: str, tr: str, sysid: int, data: bytes) -> None:
        fr = self._frames
        if fr is not None:
            self._log(fr, Frame(self._clock(), direction, tr, sysid, bytes(data)))

    # -------------------------------------------------------------- I/O
    def poll(self) -> None:
        """Non-blocking: read and dispatch every link, update modes, send due telemetry and heartbeats."""
        wall = self._clock()
        # one poll(2) for every socket, then read only those with data (or a pending error): an idle socket costs no
        # recvfrom and no BlockingIOError
        ready = {fd for fd, _ in self._poller.poll(0)} if self._fds else ()
        for tr in self._transports.values():
            fd = tr.fileno()
            if fd is not None and fd not in ready:
                continue
            datagrams = tr.recv()
            if datagrams:
                self._feed(tr, datagrams)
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
        """One link's datagrams of a poll, in order. The per-tick setpoints and power splits (``Parser.lean_batch``:
        a datagram of them checked and decoded in one compiled pass, no pymavlink object) are handled here, with the
        link's counters, the frame log and the senders looked up once: the same checks and counters as ``_dispatch``
        and its handlers, in the same order. Everything else goes through the full parser and ``_dispatch``."""
        stats = tr.stats
        lean = tr.parser.lean_batch
        by_sysid = self._by_sysid
        frames = self._frames
        name = tr.name
        n_power = self.state.n_power
        sources: dict[tuple[int, int], Source] = {}
        wall = None  # one clock reading for the poll's lean frames (the frame log's wall stamp)
        now = None  # and one of the link's clock (the setpoints' receipt time)
        velocity, split, ignored, autopilot = LEAN_VELOCITY, LEAN_SPLIT, LEAN_IGNORED, px4.VEHICLE_COMPID
        lane = self._lane_key if name == POLICY_TRANSPORT else None
        for data, addr in datagrams:
            stats.rx_datagrams += 1
            batch = lean(data, n_power)
            if batch is None:
                for msg in tr.parser.parse(data, stats):
                    header = msg.get_header()
                    self._dispatch(tr, addr, header.srcSystem, header.srcComponent, msg.get_type(), msg,
                                   msg.get_msgbuf())
                continue
            arr, values = batch
            vel_rows, split_rows = values[:, :3], values[:, :n_power]  # (a row of each: one index, no slice)
            if lane is not None and arr[:, 1:].tobytes() == lane:  # the policy's own tick: one frame (pair) per UAV
                if now is None:
                    now = self._link_now(name)
                self._take_policy_tick(vel_rows, split_rows, now)
                stats.rx_frames += len(arr)
                if wall is None:
                    wall = self._clock()
                if frames is not None:
                    self._log(frames, _tuple_new(FrameBatch, (wall, "in", name, self._lane_targets, data,
                                                              tuple(arr[:, 0].tolist()))) if len(arr) > 1 else
                              _tuple_new(Frame, (wall, "in", name, self._lane_targets[0], data)))
                continue
            rows = arr.tolist()
            start = 0
            kept: list[tuple[int, int, int]] = []  # (start, end, logged sysid) of the frames not our own echo
            last = None  # the sender of the frame before, and its Source (a datagram has one sender, most often)
            for k, (end, sysid, compid, target, target_comp, code) in enumerate(rows):
                begin, start = start, end
                if sysid in by_sysid:
                    stats.own_echo += 1
                    continue
                kept.append((begin, end, target if target in by_sysid else 0))
                if last is None or last[0] != sysid or last[1] != compid:
                    src = sources.get((sysid, compid))
                    if src is None:
                        src = sources[(sysid, compid)] = Source(name, sysid, compid)
                    last = (sysid, compid, src)
                else:
                    src = last[2]
                if code == ignored:  # a TUNNEL of another payload type
                    continue
                # PX4's target rule (``_targets``, no broadcast for these two): compid 1 or 0, a sysid of ours
                v = by_sysid.get(target) if target_comp == autopilot or target_comp == 0 else None
                if v is None:
                    stats.wrong_target += 1
                elif code == velocity:
                    if now is None:
                        now = self._link_now(name)
                    v.set_velocity_setpoint(vel_rows[k], src, now)
                elif code == split:
                    if not v.set_power_split(split_rows[k], src):
                        self.counters["splits_rejected"] += 1
                else:  # anything else: the general handlers decide (and refuse what they refuse)
                    _, _, mname, m = _lean_fields(data[begin:end])
                    if mname == _TUNNEL_NAME:
                        if not v.handle_power_split(m.payload[:min(m.payload_length, len(m.payload))], src):
                            self.counters["splits_rejected"] += 1
                    elif not v.handle_setpoint(m, src):
                        self.counters["setpoints_rejected"] += 1
            if not kept:
                continue
            stats.rx_frames += len(kept)
            if wall is None:
                wall = self._clock()
            if addr is not None:
                tr.note_client(addr, wall)
            if frames is not None:  # the frame log: the datagram as one record when all of it is logged
                if len(kept) == 1:
                    begin, end, tgt = kept[0]
                    rec = _tuple_new(Frame, (wall, "in", name, tgt, data if end - begin == len(data) else
                                             data[begin:end]))
                    self._log(frames, rec)
                elif len(kept) == len(rows):
                    self._log(frames, _tuple_new(FrameBatch, (wall, "in", name, tuple([k[2] for k in kept]), data,
                                                              tuple([k[1] for k in kept]))))
                else:
                    for begin, end, tgt in kept:
                        self._log(frames, _tuple_new(Frame, (wall, "in", name, tgt, data[begin:end])))

    def _take_policy_tick(self, vel_rows: np.ndarray, split_rows: np.ndarray, now: float) -> None:
        """The policy link's per-tick datagram (``_lane_key``: per UAV its velocity setpoint, then its whole split),
        decoded: each vehicle's :meth:`Vehicle.take_policy_action`, what ``_feed``'s frame-by-frame loop does for
        these frames. Keeps what it stored for :meth:`commands`."""
        src = self.policy_source
        step = self._lane_step
        with_split = step == 2
        held = []
        for i, v in enumerate(self.vehicles):
            k = step * i
            split = split_rows[k + 1] if with_split else None
            held.append((v.take_policy_action(vel_rows[k], split, src, now), split))
        self._lane = (tuple(held), vel_rows[::step], split_rows[1::2] if with_split else None)

    def _log(self, frames: deque, rec: Frame | FrameBatch) -> None:
        """Append to the frame log; counts the frames of the oldest record when a full log drops it."""
        if len(frames) == frames.maxlen:
            old = frames[0]
            self.counters["frames_overflow"] += len(old.ends) if old.__class__ is FrameBatch else 1
        frames.append(rec)

    def _dispatch(self, tr: Transport, addr: Address | None, sysid: int, compid: int, name: str, msg: Any,
                  raw: bytes | bytearray) -> None:
        """One good frame (a pymavlink message, or ``wire.decode_lean``'s fields): record it, then its handler."""
        by_sysid = self._by_sysid
        if sysid in by_sysid:
            tr.stats.own_echo += 1
            return
        tr.stats.rx_frames += 1
        tr.note_client(addr, self._clock())
        target = getattr(msg, "target_system", 0)
        self._record("in", tr.name, target if target in by_sysid else 0, raw)
        handler = self._handlers.get(name)
        if handler is not None:
            handler(tr, Source(tr.name, sysid, compid), addr, msg)

    def _pack(self, v: Vehicle, tr: Transport, msg: Any) -> bytes:
        enc = self._encoders[(v.index, tr.name)]
        if enc.signing.sign_outgoing:  # keep the signing clock at least at wall time (receivers check it)
            enc.signing.timestamp = max(enc.signing.timestamp, signing_timestamp_now())
        data = msg.pack(enc)
        enc.seq = (enc.seq + 1) & 0xFF
        self._record("out", tr.name, v.sysid, data)
        return data

    def _reply(self, tr: Transport, v: Vehicle, addr: Address | None, msg: Any) -> None:
        self._broadcast(tr, v, msg, [addr])

    def _broadcast(self, tr: Transport, v: Vehicle, msg: Any, dests: list[Address | None]) -> None:
        try:
            data = self._pack(v, tr, msg)
        except (struct.error, OverflowError, ValueError):  # a state value no MAVLink field can hold
            self.counters["encode_errors"] += 1
            return
        for d in dests:
            tr.send(data, d)

    def _send_telemetry(self, wall: float) -> None:
        next_due = self._next_due
        for tr in self._transports.values():
            now = self._link_now(tr.name)
            due = next_due.get(tr.name)
            if due is not None and now < due:
                continue  # nothing due on this link (most polls)
            earliest = math.inf
            dests = None
            for v in self.vehicles:
                for name, entry in v.streams.get(tr.name, {}).items():
                    if now >= entry[1]:
                        entry[1] += entry[0]
                        if entry[1] <= now:
                            entry[1] = now + entry[0]
                        if dests is None:
                            dests = tr.destinations(wall)
                        if dests:
                            msg = v.build(name)
                            if msg is not None:
                                self._broadcast(tr, v, msg, dests)
                    earliest = min(earliest, entry[1])
            next_due[tr.name] = earliest

    def _send_events(self, wall: float) -> None:
        for v in self.vehicles:
            if not v.events:
                continue
            for tr in self._transports.values():
                if isinstance(tr, UdpTransport):
                    dests = tr.destinations(wall)
                    for sev, text in v.events:
                        if dests:
                            self._broadcast(tr, v, mavlink2.MAVLink_statustext_message(sev, text.encode(), 0, 0),
                                            dests)
            v.events.clear()

    # --------------------------------------------------------- dispatch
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
        cmd = Command.from_long(m) if m.get_type() == "COMMAND_LONG" else Command.from_int(m)
        self._next_due.clear()  # SET_MESSAGE_INTERVAL may change a schedule
        broadcast = cmd.command in (mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                                    mavlink2.MAV_CMD_REQUEST_PROTOCOL_VERSION)
        compid = None if broadcast and m.target_system == 0 else m.target_component
        for v in self._targets(tr, m.target_system, compid, broadcast=broadcast):
            result, extra = v.handle_command(cmd, src, tr.name)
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
            n = min(int(m.payload_length), len(m.payload))
            if not v.handle_power_split(bytes(m.payload[:n]), src):
                self.counters["splits_rejected"] += 1

    def _on_param_list(self, tr: Transport, src: Source, addr: Address | None, m: Any) -> None:
        for v in self._targets(tr, m.target_system, m.target_component, broadcast=True):
            for i in range(len(px4.PARAMS)):
                self._reply(tr, v, addr, v.param_value(i))

    def _on_param_read(self, tr: Transport, src: Source, addr: Address | None, m: Any) -> None:
        for v in self._targets(tr, m.target_system, m.target_component, broadcast=True):
            i = v.param_index(m)
            if i is not None:
                self._reply(tr, v, addr, v.param_value(i))

    def _on_param_set(self, tr: Transport, src: Source, addr: Address | None, m: Any) -> None:
        for v in self._targets(tr, m.target_system, m.target_component, broadcast=False):
            reply = v.param_set(m)
            if reply is not None:
                self._reply(tr, v, addr, reply)

    def _on_mission_list(self, tr: Transport, src: Source, addr: Address | None, m: Any) -> None:
        for v in self._targets(tr, m.target_system, m.target_component, broadcast=False):
            self._reply(tr, v, addr, mavlink2.MAVLink_mission_count_message(src.sysid, src.compid, 0,
                                                                             m.mission_type))

    def _on_mission_count(self, tr: Transport, src: Source, addr: Address | None, m: Any) -> None:
        """Uploads are refused (no mission support) except an empty one, which clears."""
        for v in self._targets(tr, m.target_system, m.target_component, broadcast=False):
            res = mavlink2.MAV_MISSION_ACCEPTED if m.count == 0 else mavlink2.MAV_MISSION_UNSUPPORTED
            self._reply(tr, v, addr, mavlink2.MAVLink_mission_ack_message(src.sysid, src.compid, res,
                                                                           m.mission_type))

    def _on_mission_clear(self, tr: Transport, src: Source, addr: Address | None, m: Any) -> None:
        for v in self._targets(tr, m.target_system, m.target_component, broadcast=False):
            self._reply(tr, v, addr, mavlink2.MAVLink_mission_ack_message(
                src.sysid, src.compid, mavlink2.MAV_MISSION_ACCEPTED, m.mission_type))

    def _on_mission_request(self, tr: Transport, src: Source, addr: Address | None, m: Any) -> None:
        for v in self._targets(tr, m.target_system, m.target_component, broadcast=False):
            self._reply(tr, v, addr, mavlink2.MAVLink_mission_ack_message(
                src.sysid, src.compid, mavlink2.MAV_MISSION_INVALID_SEQUENCE, m.mission_type))

    def _on_ftp(self, tr: Transport, src: Source, addr: Address | None, m: Any) -> None:
        """MAVFTP is not offered: NAK every request with FileNotFound, so MAVProxy falls back to PARAM_*."""
        for v in self._targets(tr, m.target_system, m.target_component, broadcast=False):
            req = bytes(m.payload)
            seq = int.from_bytes(req[0:2], "little")
            payload = bytearray(251)
            payload[0:2] = ((seq + 1) & 0xFFFF).to_bytes(2, "little")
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

