"""The SUMO pedestrian session: libsumo in-process (or TraCI), stepped by our loop, PD positions per tick.

One :class:`PedestrianSession` per process under libsumo (libsumo holds one simulation per process;
a second concurrent session raises :class:`~cosim.errors.SimulationError`). Parallel environments
run one session per worker process (``multiprocessing`` with the spawn start method). The loop owns
time: :meth:`~PedestrianSession.step` advances exactly one SUMO step of ``step_s``; SUMO's own
``--end`` is never relied on. A new episode is :meth:`~PedestrianSession.reset` with an explicit seed
(``libsumo.load``, about 75 ms): the same seed gives the same traces step for step.

Per tick the session returns a :class:`PDState` whose arrays are preallocated and updated in place:
``xyz`` (max, 3) in the scenario's local frame (z = walking surface + device height), ``mask``
(max,) for the occupied slots and ``ids`` (slot -> person id). A person keeps its slot from the tick
it appears until the tick it leaves; freed slots are reused lowest first.
"""

from __future__ import annotations

import atexit
import contextlib
import heapq
import itertools
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cosim.errors import DataError, SimulationError
from cosim.traffic.demand import HoldDemand, HoldParams, TripPool, read_trip_pool
from cosim.traffic.netfile import PedestrianNetwork, check_well_formed, net_location, pedestrian_network
from cosim.traffic.sumo_tools import binary, capture_stderr, error_lines
from cosim.world.geo import GeoFrame, SumoFrame

DEMANDS = ("hold", "routes")
BACKENDS = ("libsumo", "traci")
MODELS = ("striping", "nonInteracting")

_owner: PedestrianSession | None = None  # the session holding libsumo in this process
_owner_pid = 0
_labels = itertools.count()
_chain = itertools.chain.from_iterable
_net_cache: dict[tuple[str, int, int], PedestrianNetwork] = {}


def active_libsumo_session() -> PedestrianSession | None:
    """The session holding this process's libsumo simulation, if any."""
    return _owner if _owner_pid == os.getpid() else None


@dataclass
class PDState:
    """Pedestrian devices at one tick. Arrays are reused between ticks: copy what you keep.

    ``xyz``: (max, 3) float64 local x, y, z (z = walking surface + device height), 0 in free slots;
    ``mask``: (max,) bool, slot occupied; ``fresh``: (max,) bool, slot taken by a new person this
    tick; ``ids``: slot -> SUMO person id or None; ``t_s``: SUMO time after the step; ``tick``:
    steps since the reset (0 = the state returned by ``reset``); ``n_active``: persons walking in
    SUMO (``len(getIDList())``); ``n_overflow``: persons without a slot (only with ``demand="routes"``);
    ``seed``: the episode's seed."""

    xyz: np.ndarray
    mask: np.ndarray
    fresh: np.ndarray
    ids: list[str | None]
    t_s: float = 0.0
    tick: int = 0
    n_active: int = 0
    n_overflow: int = 0
    seed: int = 0

    @property
    def n(self) -> int:
        """Occupied slots."""
        return int(self.mask.sum())

    def active_ids(self) -> list[str]:
        return [p for p in self.ids if p is not None]


def _cached_network(path: Path) -> PedestrianNetwork:
    st = path.stat()
    key = (str(path.resolve()), st.st_mtime_ns, st.st_size)
    if key not in _net_cache:
        _net_cache.clear()
        _net_cache[key] = pedestrian_network(path)
    return _net_cache[key]


class PedestrianSession:
    """SUMO pedestrians for one scenario, stepped by our loop.

    ``net``: the SUMO network; ``routes``: person files (the trip pool for ``demand="hold"``,
    loaded by SUMO as they are for ``demand="routes"``); ``step_s``: SUMO step = env tick;
    ``max_persons``: slots in the padded arrays (default ``pd_max``); ``frame``: net -> local
    (default: net coordinates minus ``netOffset``, i.e. a procedural net's own frame);
    ``ground_m``: optional ``f(x, y) -> z`` (e.g. ``DSM.ground_at``) to put PDs on a terrain
    instead of SUMO's lane z; ``backend``: ``"libsumo"`` (default, fastest) or ``"traci"`` (a SUMO
    subprocess; several per process allowed); ``model``: SUMO pedestrian model.
    """

    def __init__(self, net: str | os.PathLike[str], *, routes: Sequence[str | os.PathLike[str]] = (),
                 step_s: float = 1.0, seed: int = 0, pd_min: int = 0, pd_max: int = 50,
                 max_persons: int | None = None, device_height_m: float = 1.5,
                 frame: SumoFrame | None = None, demand: str = "hold", backend: str = "libsumo",
                 model: str = "striping", ground_m: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
                 hold: HoldParams | None = None, area: tuple[float, float, float, float] | None = None,
                 sumo_args: Sequence[str] = ()):
        if demand not in DEMANDS:
            raise ValueError(f"demand must be one of {DEMANDS}, got {demand!r}")
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        if model not in MODELS:
            raise ValueError(f"model must be one of {MODELS}, got {model!r}")
        if not step_s > 0:
            raise ValueError(f"step_s must be > 0, got {step_s}")
        self.net = Path(net)
        self.routes = [Path(r) for r in routes]
        self.step_s = float(step_s)
        self.seed = int(seed)
        self.pd_min, self.pd_max = int(pd_min), int(pd_max)
        if not 0 <= self.pd_min <= self.pd_max:
            raise ValueError(f"need 0 <= pd_min <= pd_max, got {pd_min}, {pd_max}")
        self.max_persons = int(self.pd_max if max_persons is None else max_persons)
        if demand == "hold" and self.max_persons < self.pd_max:
            raise ValueError(f"max_persons ({self.max_persons}) < pd_max ({self.pd_max})")
        self.device_height_m = float(device_height_m)
        self.demand = demand
        self.backend = backend
        self.model = model
        self.ground_m = ground_m
        self.hold_params = hold or HoldParams()
        self.sumo_args = [str(a) for a in sumo_args]

        check_well_formed(self.net, "SUMO network")
        for r in self.routes:
            check_well_formed(r, "SUMO route file")
        self.ped = _cached_network(self.net)
        if not self.ped.main_edges:
            raise DataError("the network has no walkable edge (no lane allows pedestrians)", file=self.net)
        loc = self.ped.location or net_location(self.net)
        if frame is None:
            frame = SumoFrame(loc, GeoFrame(0.0, 0.0)) if not loc.georeferenced else None
            if frame is None:
                raise ValueError("a georeferenced network needs frame= (SumoFrame to the scenario's local frame)")
        self.frame = frame
        self._M, self._add = self._frame_map(frame)
        self.walk_edges = self.ped.walk_edges(None if area is None else self.ped.inside(self.net_to_local, area))
        if demand == "hold" and not self.walk_edges.any():
            raise DataError(f"no walkable edge of the main walkable component lies inside the area {area}",
                            file=self.net)
        self.pool: TripPool | None = None
        if demand == "hold" and self.routes:
            ok = {e for e, k in zip(self.ped.edges, self.walk_edges, strict=True) if k}
            self.pool = read_trip_pool(self.routes, ok)

        n = self.max_persons
        self.state = PDState(np.zeros((n, 3)), np.zeros(n, bool), np.zeros(n, bool), [None] * n)
        self._api: Any = None
        self._label = ""
        self._started = False
        self._hold: HoldDemand | None = None
        self._reset_slots()

    @classmethod
    def from_scenario(cls, scenario: Any, seed: int | None = None, **kw: Any) -> PedestrianSession:
        """A session for a loaded :class:`cosim.config.Scenario` (its ``[sumo]``, ``[episode]`` and area);
        keyword arguments override (e.g. ``pd_max=500``, ``backend="traci"``)."""
        s = scenario.sumo
        gframe = GeoFrame(scenario.origin.lat, scenario.origin.lon, scenario.origin.alt_m)
        frame = SumoFrame(net_location(s.net), gframe, s.offset_m)
        kw.setdefault("demand", s.demand)
        kw.setdefault("model", s.model)
        kw.setdefault("area", scenario.area.bounds)
        for key in ("pd_min", "pd_max", "device_height_m"):
            kw.setdefault(key, getattr(s, key))
        kw.setdefault("step_s", scenario.episode.tick_s)
        return cls(s.net, routes=s.routes, seed=scenario.seed if seed is None else seed, frame=frame, **kw)

    def net_to_local(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Net x, y -> local x, y by the session's (affine) frame map, vectorised."""
        xy = np.column_stack([np.asarray(x, float), np.asarray(y, float), np.zeros(np.size(x))])
        out = (xy if self._M is None else xy @ self._M) + self._add
        return out[:, 0], out[:, 1]

    # ---- frame ----------------------------------------------------------------------------------
    def _frame_map(self, frame: SumoFrame) -> tuple[np.ndarray | None, np.ndarray]:
        """(M, add): local_row = net_row @ M + add; M is None for a pure shift."""
        alt0 = float(frame.frame.alt0_m)
        if frame.is_identity_affine():
            ox, oy = frame.location.net_offset
            return None, np.array([frame.offset_m[0] - ox, frame.offset_m[1] - oy, self.device_height_m - alt0])
        a, b = frame.affine_to_local()
        m = np.eye(3)
        m[:2, :2] = a.T
        return m, np.array([b[0], b[1], self.device_height_m - alt0])

    # ---- lifecycle ------------------------------------------------------------------------------
    def _args(self, seed: int) -> list[str]:
        args = ["-n", str(self.net), "--step-length", repr(self.step_s), "--seed", str(int(seed)),
                "--begin", "0", "--no-step-log", "true", "--no-warnings", "true",
                "--duration-log.disable", "true", "--xml-validation", "never",
                "--pedestrian.model", self.model]
        if self.demand == "routes" and self.routes:
            args += ["-r", ",".join(str(r) for r in self.routes)]
        return args + self.sumo_args

    def _fail(self, exc: BaseException | None, captured: str, what: str) -> SimulationError:
        msg = error_lines(captured) or (str(exc) if exc is not None else "") or "unknown error"
        msg = " ".join(msg.split())
        low = msg.lower()
        culprit: Path | list[Path] = self.net
        for r in self.routes:
            if r.name in msg:
                culprit = r
                break
        else:
            if self.routes and ("person" in low or "route" in low) and self.demand == "routes":
                culprit = self.routes[0] if len(self.routes) == 1 else self.routes
        self.close()
        file = culprit if isinstance(culprit, Path) else ", ".join(str(c) for c in culprit)
        return SimulationError(f"SUMO {what} failed: {msg}", file=file)

    def _claim(self) -> None:
        global _owner, _owner_pid
        if self.backend != "libsumo":
            return
        import libsumo

        if _owner is not None and _owner is not self and _owner_pid == os.getpid():
            raise SimulationError(
                f"a libsumo simulation is already running in this process (network {_owner.net}); libsumo "
                "allows one simulation per process: close it first, or run each environment in its own "
                "process (multiprocessing, spawn)")
        if _owner is None and libsumo.simulation.isLoaded():
            raise SimulationError("libsumo already holds a simulation started outside cosim in this process; "
                                  "libsumo allows one simulation per process")
        _owner, _owner_pid = self, os.getpid()

    def _release(self) -> None:
        global _owner
        if _owner is self:
            _owner = None

    def start(self, seed: int | None = None) -> PDState:
        """Start SUMO (or reload it if started) with ``seed``; return the first state (tick 0)."""
        if self._started:
            return self.reset(self.seed if seed is None else seed)
        self.seed = self.seed if seed is None else int(seed)
        self._claim()
        captured: list[str] = []
        try:
            if self.backend == "libsumo":
                import libsumo

                with capture_stderr() as captured:
                    libsumo.start([str(binary("sumo")), *self._args(self.seed)])
                self._api = libsumo
            else:
                import traci

                self._label = f"cosim-{os.getpid()}-{next(_labels)}"
                with capture_stderr() as captured:
                    traci.start([str(binary("sumo")), *self._args(self.seed)], label=self._label)
                self._api = traci.getConnection(self._label)
        except Exception as exc:  # libsumo.TraCIException / traci FatalTraCIError and friends
            raise self._fail(exc, "".join(captured), "start") from None
        self._bind()
        self._started = True
        atexit.register(self.close)
        return self._begin_episode()

    def _bind(self) -> None:
        """The per-tick getters; under libsumo the raw SWIG functions (no wrapper call per person)."""
        if self.backend == "libsumo":
            from libsumo import _libsumo as raw

            self._get3d = raw.person_getPosition3D
            self._get_ids = raw.person_getIDList
            self._get_arrived = raw.simulation_getArrivedPersonIDList
            self._get_departed = raw.simulation_getDepartedPersonIDList
            self._get_time = raw.simulation_getTime
        else:
            api = self._api
            self._get3d = api.person.getPosition3D
            self._get_ids = api.person.getIDList
            self._get_arrived = api.simulation.getArrivedPersonIDList
            self._get_departed = api.simulation.getDepartedPersonIDList
            self._get_time = api.simulation.getTime

    def reset(self, seed: int) -> PDState:
        """New episode: ``load()`` SUMO with an explicit ``seed``; return the first state (tick 0)."""
        if not self._started:
            return self.start(seed)
        self.seed = int(seed)
        captured: list[str] = []
        try:
            with capture_stderr() as captured:
                self._api.load(self._args(self.seed))
        except Exception as exc:
            raise self._fail(exc, "".join(captured), "reload") from None
        return self._begin_episode()

    def close(self) -> None:
        """Close SUMO (idempotent). The session can be started again."""
        api, self._api = self._api, None
        was = self._started
        self._started = False
        if was and api is not None:
            with contextlib.suppress(Exception):
                api.close()
        elif self.backend == "libsumo" and _owner is self:
            import libsumo

            with contextlib.suppress(Exception):
                if libsumo.simulation.isLoaded():
                    libsumo.close()
        self._release()
        with contextlib.suppress(Exception):
            atexit.unregister(self.close)

    def __enter__(self) -> PedestrianSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def started(self) -> bool:
        return self._started

    # ---- per tick -------------------------------------------------------------------------------
    def _reset_slots(self) -> None:
        st = self.state
        st.xyz[:] = 0.0
        st.mask[:] = False
        st.fresh[:] = False
        st.ids[:] = [None] * self.max_persons
        st.tick = 0
        st.n_active = st.n_overflow = 0
        self._slot_of: dict[str, int] = {}
        self._free = list(range(self.max_persons))
        self._fetch_ids: list[str] = []
        self._fetch_slots = np.zeros(0, dtype=np.intp)
        self._any_fresh = False

    def _begin_episode(self) -> PDState:
        api = self._api
        self._reset_slots()
        self.state.seed = self.seed
        if self.demand == "hold":
            if self._hold is None or self._hold.api is not api:
                self._hold = HoldDemand(api, self.ped, self.pd_min, self.pd_max, self.step_s, self.max_persons,
                                        self.hold_params, self.pool, self.walk_edges)
            self._hold.reset(self.seed)
        self._advance()
        self.state.tick = 0
        return self.state

    def step(self) -> PDState:
        """Advance SUMO by one step and return the updated state."""
        if not self._started:
            raise SimulationError("the pedestrian session is not started (call start() or reset(seed))",
                                  file=self.net)
        self._advance()
        return self.state

    def _advance(self) -> None:
        api = self._api
        try:
            api.simulationStep()
            self.observe()
            self.tick_demand()
        except SimulationError:
            raise
        except Exception as exc:
            raise self._fail(exc, "", f"step at t = {self.state.t_s:g} s") from None

    def tick_demand(self) -> None:
        """The demand part of :meth:`step` (after :meth:`observe`): top up, extend or retire walks."""
        if self._hold is not None:
            self._hold.tick(self.state.t_s, self.state.ids, self.state.n_active)

    def observe(self) -> int:
        """Refresh the state from SUMO after a step (ids, slots, positions, time); return the active count.

        :meth:`step` calls it; it is public for benchmarks that step SUMO themselves. Membership
        changes come from the step's departed/arrived lists (cheap); ``len(getIDList())`` is the
        count and a full re-slot from ``getIDList`` runs whenever the two disagree."""
        st = self.state
        ids = self._get_ids()
        arrived = self._get_arrived()
        departed = self._get_departed()
        if self._any_fresh:
            st.fresh[:] = False
            self._any_fresh = False
        changed = arrived or departed or len(ids) != len(self._slot_of) + st.n_overflow
        if changed and (st.n_overflow or not self._apply(arrived, departed, len(ids))):
            self._reslot(ids)
        if self._fetch_ids:
            self._fetch()
        st.t_s = self._get_time()
        st.tick += 1
        st.n_active = len(ids)
        return st.n_active

    def _free_slot(self, p: str) -> None:
        st = self.state
        s = self._slot_of.pop(p)
        st.ids[s] = None
        st.mask[s] = False
        st.xyz[s] = 0.0
        heapq.heappush(self._free, s)

    def _take_slot(self, p: str) -> None:
        st = self.state
        s = heapq.heappop(self._free)
        self._slot_of[p] = s
        st.ids[s] = p
        st.mask[s] = True
        st.fresh[s] = True
        self._any_fresh = True

    def _apply(self, arrived: Sequence[str], departed: Sequence[str], n_ids: int) -> bool:
        """Incremental slot update from one step's arrivals and departures; False if it does not add up."""
        slot_of = self._slot_of
        gone = [p for p in arrived if p in slot_of]
        arr = set(arrived)
        new = [p for p in departed if p not in slot_of and p not in arr]
        if len(slot_of) - len(gone) + len(new) != n_ids or len(new) > len(self._free) + len(gone):
            return False
        for p in gone:
            self._free_slot(p)
        for p in new:
            self._take_slot(p)
        self._changed(gone, new)
        return True

    def _reslot(self, ids: tuple[str, ...]) -> None:
        """Full slot update from the complete id list."""
        st = self.state
        alive = set(ids)
        slot_of = self._slot_of
        gone = [p for p in slot_of if p not in alive]
        for p in gone:
            self._free_slot(p)
        new = [p for p in ids if p not in slot_of]
        taken = new[: len(self._free)]
        for p in taken:
            self._take_slot(p)
        st.n_overflow = len(new) - len(taken)
        self._changed(gone, taken)

    def _changed(self, gone: list[str], new: list[str]) -> None:
        st = self.state
        if self._hold is not None:
            self._hold.gone(gone)
            self._hold.seen(new)
        self._fetch_ids = list(filter(None, st.ids))  # slot order
        self._fetch_slots = np.flatnonzero(st.mask)
        if self.backend == "traci":
            self._subscribe(new)

    def _fetch(self) -> None:
        if self.backend == "traci":
            arr = self._positions_traci()
        else:
            ids = self._fetch_ids
            arr = np.fromiter(_chain(map(self._get3d, ids)), np.float64, count=3 * len(ids)).reshape(-1, 3)
        if self._M is not None:
            arr = arr @ self._M
        arr += self._add
        if self.ground_m is not None:
            arr[:, 2] = self.ground_m(arr[:, 0], arr[:, 1]) + self.device_height_m
        self.state.xyz[self._fetch_slots] = arr

    # ---- TraCI backend: subscriptions beat getter loops over TCP ------------------------------
    def _subscribe(self, new: list[str]) -> None:
        import traci.constants as tc

        for p in new:
            self._api.person.subscribe(p, [tc.VAR_POSITION3D])

    def _positions_traci(self) -> np.ndarray:
        import traci.constants as tc

        res = self._api.person.getAllSubscriptionResults()
        get = self._api.person.getPosition3D
        var = tc.VAR_POSITION3D
        return np.array([res[p][var] if p in res else get(p) for p in self._fetch_ids], dtype=np.float64)
