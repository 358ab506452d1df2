"""Pedestrian demand that holds the number of persons within ``[pd_min, pd_max]`` for ever.

The loop injects persons itself (``person.add`` + ``appendWalkingStage`` along
``simulation.findIntermodalRoute``): no person file covers a horizon, so memory is constant and a
run never runs out of pedestrians. Each person keeps one walk queued behind the current one; a
round-robin check (every person at least every ``check_period_s``) sees who is on their last walk
and either appends the next walk or lets them leave (arrive and disappear). A person may only leave
while the others still number at least ``pd_min``, and new persons are added only up to the current
target, so the count stays in range (SUMO removing a person on its own is repaired on the next
tick). The target is drawn uniformly in the range at each reset and redrawn on average every
``retarget_s``. Origins and destinations come from a trip pool (the walks of randomTrips person
files) or, without one, from all walkable edges weighted by length, as randomTrips draws them.
Every draw uses a ``numpy.random.Generator`` seeded from the episode seed, so a seed reproduces the
traces step for step.
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cosim.errors import DataError
from cosim.traffic.netfile import PedestrianNetwork, open_xml


@dataclass(frozen=True)
class HoldParams:
    """Tuning of :class:`HoldDemand` (defaults suit a 1 s tick and 0..50 persons)."""

    retarget_s: float = 300.0  # mean time between redraws of the target count
    p_leave: float = 0.5  # chance a person at the end of a walk leaves when the count is on target
    min_walk_m: float = 100.0  # walks are drawn at least this long where the network allows
    check_period_s: float = 20.0  # every person is checked at least this often
    max_speed_ms: float = 2.8  # fastest walker (SUMO's default pedestrian: 1.39 m/s x speedFactor <= 2)
    refill_s: float = 30.0  # an empty population refills to the target within about this long
    max_tries: int = 8  # destination draws before giving up on a walk
    route_cache: int = 50000  # memoised (from, to) routes, kept across episodes; cleared when full


@dataclass(frozen=True)
class TripPool:
    """Origin and destination edges to draw walks from (aligned arrays: trip i = origins[i] -> dests[i])."""

    origins: tuple[str, ...]
    dests: tuple[str, ...]
    source: str = "network"


def read_trip_pool(files: list[str | os.PathLike[str]], walkable: set[str]) -> TripPool:
    """The person walks of SUMO route files (``<person><walk from to>`` / ``edges``, ``<personTrip>``).

    Walks whose ends are not both in ``walkable`` are dropped; a file without any usable walk is an error."""
    origins: list[str] = []
    dests: list[str] = []
    for f in files:
        p = Path(f)
        n_before = len(origins)
        try:
            with open_xml(p) as fh:
                for _ev, elem in ET.iterparse(fh, events=("end",)):
                    if elem.tag not in ("walk", "personTrip"):
                        if elem.tag == "person":
                            elem.clear()
                        continue
                    a, b = elem.get("from"), elem.get("to")
                    if elem.get("edges"):
                        es = elem.get("edges", "").split()
                        a, b = es[0], es[-1]
                    if a in walkable and b in walkable:
                        origins.append(a)  # type: ignore[arg-type]
                        dests.append(b)  # type: ignore[arg-type]
        except ET.ParseError as exc:
            raise DataError(f"not a valid SUMO route file (XML error: {exc})", file=p) from None
        except (OSError, EOFError) as exc:
            raise DataError(f"cannot read route file: {exc}", file=p) from None
        if len(origins) == n_before:
            raise DataError("no person walk between walkable edges of the network", file=p, field="person")
    return TripPool(tuple(origins), tuple(dests), ", ".join(str(f) for f in files))


class HoldDemand:
    """Keeps the person count in ``[pd_min, pd_max]``; call :meth:`reset` then :meth:`tick` each step."""

    def __init__(self, api: Any, ped: PedestrianNetwork, pd_min: int, pd_max: int, step_s: float,
                 n_slots: int, params: HoldParams | None = None, pool: TripPool | None = None,
                 walk_edges: np.ndarray | None = None):
        if not 0 <= pd_min <= pd_max:
            raise ValueError(f"need 0 <= pd_min <= pd_max, got {pd_min}, {pd_max}")
        self.api = api
        self.p = params or HoldParams()
        self.pd_min, self.pd_max = int(pd_min), int(pd_max)
        self.step_s = float(step_s)
        keep = ped.walk_edges() if walk_edges is None else walk_edges
        if not keep.any():
            raise DataError("no walkable edge to start or end a walk on", file=ped.path)
        self.edges = [e for e, k in zip(ped.edges, keep, strict=True) if k]
        self.length = {e: float(v) for e, v in zip(ped.edges, ped.lengths, strict=True)}
        w = np.cumsum(ped.lengths[keep])
        self._cdf = w / w[-1] if len(w) and w[-1] > 0 else np.linspace(1.0 / max(len(w), 1), 1.0, len(w))
        self.pool = pool
        self._routes: dict[tuple[str, str], tuple[tuple[str, ...], float] | None] = {}
        self._safe_m = self.p.check_period_s * self.p.max_speed_ms
        self.route_lookups = self.route_hits = 0
        self.n_slots = int(n_slots)
        self.per_tick_checks = max(1, min(self.n_slots, math.ceil(self.n_slots * step_s / self.p.check_period_s)))
        self.max_add = max(1, math.ceil(self.pd_max * step_s / self.p.refill_s))
        self.rng = np.random.default_rng(0)
        self.target = 0
        self.leaving: set[str] = set()
        self.pending: set[str] = set()
        self.tail: dict[str, str] = {}
        self._rr = 0
        self._next_retarget = 0.0
        self._serial = 0

    # ---- draws ----------------------------------------------------------------------------------
    def _edge(self) -> str:
        if self.pool is not None:
            return self.pool.dests[int(self.rng.integers(len(self.pool.dests)))]
        return self.edges[min(int(np.searchsorted(self._cdf, self.rng.random())), len(self.edges) - 1)]

    def _pos(self, edge: str) -> float:
        return float(self.length[edge] * self.rng.uniform(0.1, 0.9))

    def _route(self, a: str, b: str) -> tuple[tuple[str, ...], float] | None:
        """SUMO's walking route a -> b: (edges, guaranteed length), memoised. Computed from fixed end
        positions, so a cached answer equals a fresh one and the cache never changes the traces. The
        guaranteed length counts only the edges between the first and the last (walked in full)."""
        key = (a, b)
        hit = self._routes.get(key, False)
        self.route_lookups += 1
        if hit is not False:
            self.route_hits += 1
            return hit  # type: ignore[return-value]
        if len(self._routes) >= self.p.route_cache:
            self._routes.clear()
        try:
            stages = self.api.simulation.findIntermodalRoute(a, b, departPos=0.0,
                                                             arrivalPos=0.5 * self.length[b])
        except Exception:  # libsumo/traci TraCIException: unknown edge or no route
            stages = ()
        edges = tuple(e for s in stages for e in s.edges)
        out = (edges, float(sum(self.length.get(e, 0.0) for e in edges[1:-1]))) if edges else None
        self._routes[key] = out
        return out

    def _walk(self, start: str, dest: str | None = None) -> tuple[tuple[str, ...], str, float, float] | None:
        """A walk from ``start`` to ``dest`` (or a drawn one): edges, end edge, end position, guaranteed
        length; the first of ``max_tries`` draws at least ``min_walk_m`` long, else the longest."""
        best = None
        for i in range(self.p.max_tries):
            d = dest if (dest is not None and i == 0) else self._edge()
            r = self._route(start, d)
            if r is None or (best is not None and r[1] <= best[3]):
                continue
            best = (r[0], d, self._pos(d), r[1])
            if r[1] >= self.p.min_walk_m:
                break
        return best

    def _queue(self, pid: str, start: str) -> bool:
        """Append walks from ``start`` until one surely lasts longer than the check period: the last
        queued walk then cannot end unseen. False if none could be found (the person will leave)."""
        for _ in range(self.p.max_tries):
            w = self._walk(start)
            if w is None:
                return False
            self.api.person.appendWalkingStage(pid, w[0], w[2])
            start = self.tail[pid] = w[1]
            if w[3] >= self._safe_m:
                return True
        return False

    # ---- episode --------------------------------------------------------------------------------
    def reset(self, seed: int) -> None:
        """New episode (after SUMO's ``load``): reseed, draw the target, add the first persons."""
        self.rng = np.random.default_rng([int(seed), 0x5EED])
        self.leaving.clear()
        self.pending.clear()
        self.tail.clear()
        self._rr = 0
        self._serial = 0
        self.target = int(self.rng.integers(self.pd_min, self.pd_max + 1))
        self._next_retarget = float(self.rng.exponential(self.p.retarget_s))
        self._add(self.target, 0)

    def _add(self, n: int, staying: int) -> int:
        """Add ``n`` persons; each new one leaves after its first walk with ``p_leave`` while the
        ``staying`` others (returned updated) still number at least ``pd_min``."""
        api = self.api
        for _ in range(n):
            if self.pool is not None:
                k = int(self.rng.integers(len(self.pool.origins)))
                origin, dest = self.pool.origins[k], self.pool.dests[k]
            else:
                origin, dest = self._edge(), None
            opos = self._pos(origin)
            first = self._walk(origin, dest)
            if first is None:
                continue
            leave = staying >= self.pd_min and self.rng.random() < self.p.p_leave
            pid = f"pd{self._serial}"
            self._serial += 1
            api.person.add(pid, origin, opos, depart=-3)  # -3: depart now (inserted in the next step)
            api.person.appendWalkingStage(pid, first[0], first[2])
            self.tail[pid] = first[1]
            if leave or not self._queue(pid, first[1]):
                self.leaving.add(pid)
            else:
                staying += 1
            self.pending.add(pid)
        return staying

    def gone(self, pids: list[str]) -> None:
        """Persons that left the simulation."""
        for p in pids:
            self.leaving.discard(p)
            self.pending.discard(p)
            self.tail.pop(p, None)

    def seen(self, pids: list[str]) -> None:
        """Persons that appeared in the simulation."""
        for p in pids:
            self.pending.discard(p)

    def tick(self, t_s: float, slot_ids: list[str | None], n_alive: int) -> None:
        """After a step: retarget, check persons on their last walk, add persons up to the target."""
        if t_s >= self._next_retarget:
            self.target = int(self.rng.integers(self.pd_min, self.pd_max + 1))
            self._next_retarget = t_s + float(self.rng.exponential(self.p.retarget_s))
        api = self.api
        total = n_alive + len(self.pending)
        staying = total - len(self.leaving)  # persons that will not arrive before we decide again
        n = self.n_slots
        for _ in range(self.per_tick_checks):
            s = self._rr
            self._rr = s + 1 if s + 1 < n else 0
            pid = slot_ids[s]
            if pid is None or pid in self.leaving:
                continue
            rem = api.person.getRemainingStages(pid)
            if rem >= 2:
                if staying > self.target:  # shrink: drop the queued walks, leave after this one
                    for _ in range(rem - 1):
                        api.person.removeStage(pid, 1)
                    self.leaving.add(pid)
                    staying -= 1
                continue
            # on its last queued walk: leave at its end, or queue the next walks
            if staying > self.target or (staying - 1 >= self.pd_min and self.rng.random() < self.p.p_leave) \
                    or not self._queue(pid, self.tail[pid]):
                self.leaving.add(pid)
                staying -= 1
        room = self.target - total
        if room > 0:
            self._add(min(room, self.max_add), staying)
