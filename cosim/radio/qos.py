"""MEC quality of service: heterogeneous service types, their utility of capacity, and seeded changes.

The paper says QoS grows with channel capacity and that devices request different service types
that change over time by some distribution; it gives neither the utility nor the distribution.
cosim uses (docs/RADIO.md, docs/DEVIATIONS.md):

- **elastic** traffic (telemetry, offloading, bulk): u(C) = 1 - 2^(-C / r), concave, u(r) = 1/2;
- **inelastic** (real-time video, AR): a logistic in C / r centred at the rate r, rescaled so that
  u(0) = 0 and u -> 1 (u(r) = 0.499 at the default slope; Shenker 1995's two classes);

with u in [0, 1) per link and a per-type weight. A device's type follows a Markov chain: each tick
it keeps its type with probability 1 - p_switch, else draws anew from the stationary mix ``probs``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ServiceType:
    """One service class: reference rate ``rate_bps`` (u = 1/2 there), elastic or inelastic, weight."""

    name: str
    rate_bps: float
    elastic: bool = True
    weight: float = 1.0
    steepness: float = 6.0  # logistic slope in units of C / r (inelastic only)

    def __post_init__(self) -> None:
        if not self.rate_bps > 0 or not self.weight > 0 or not self.steepness > 0:
            raise ValueError(f"service {self.name!r}: rate, weight and steepness must be > 0")


#: default mix: (type, stationary probability)
DEFAULT_SERVICES: tuple[ServiceType, ...] = (
    ServiceType("telemetry", 0.5e6, elastic=True),
    ServiceType("offload", 5e6, elastic=True),
    ServiceType("video", 2e6, elastic=False),
    ServiceType("ar", 20e6, elastic=False),
)
DEFAULT_PROBS: tuple[float, ...] = (0.4, 0.3, 0.2, 0.1)


def _table(services: tuple[ServiceType, ...]) -> np.ndarray:
    """(5, n_types): 1/rate, elastic, steepness, weight, logistic offset sigma(-a)."""
    a = np.array([s.steepness for s in services])
    return np.stack([1.0 / np.array([s.rate_bps for s in services]), np.array([s.elastic for s in services], float),
                     a, np.array([s.weight for s in services]), 1.0 / (1.0 + np.exp(a))])


_NEG_LN2 = -np.log(2.0)


def utility(capacity_bps: np.ndarray, service: np.ndarray,
            services: tuple[ServiceType, ...] = DEFAULT_SERVICES, table: np.ndarray | None = None) -> np.ndarray:
    """QoS utility of each link's capacity for its service type index, weighted, in [0, weight]."""
    tab = _table(services) if table is None else table
    inv_rate, el, a, w, s0 = tab[:, np.asarray(service, np.int64)]
    x = np.maximum(np.asarray(capacity_bps, float), 0.0) * inv_rate
    u_el = -np.expm1(_NEG_LN2 * x)
    u_in = (1.0 / (1.0 + np.exp(-a * (x - 1.0))) - s0) / (1.0 - s0)
    u = w * np.where(el > 0, u_el, u_in)
    return u if u.ndim else u[()]


class ServiceProcess:
    """Service type per device (n,), changing by a seeded Markov chain (see the module doc)."""

    def __init__(self, n: int, rng: np.random.Generator, services: tuple[ServiceType, ...] = DEFAULT_SERVICES,
                 probs: tuple[float, ...] = DEFAULT_PROBS, p_switch: float = 0.02):
        p = np.asarray(probs, float)
        if len(p) != len(services) or np.any(p < 0) or not np.isclose(p.sum(), 1.0):
            raise ValueError("probs must be one probability per service, summing to 1")
        if not 0.0 <= p_switch <= 1.0:
            raise ValueError("p_switch must be in [0, 1]")
        self.services = tuple(services)
        self.probs = p / p.sum()
        self.p_switch = float(p_switch)
        self.rng = rng
        self._cum = np.cumsum(self.probs)
        self._cum[-1] = 1.0
        self._table = _table(self.services)
        self.types = self._draw(n)

    def _draw(self, n: int) -> np.ndarray:
        return np.minimum(self._cum.searchsorted(self.rng.random(n), side="right"), len(self._cum) - 1)

    def step(self) -> np.ndarray:
        """Advance one tick; returns the types (n,) int."""
        n = len(self.types)
        switch = (self.rng.random(n) < self.p_switch).nonzero()[0]
        if len(switch):
            self.types = self.types.copy()
            self.types[switch] = self._draw(len(switch))
        return self.types

    def utility(self, capacity_bps: np.ndarray, device: np.ndarray) -> np.ndarray:
        """Utility of capacities for devices ``device`` (same shape)."""
        return utility(capacity_bps, self.types[np.asarray(device)], self.services, self._table)
