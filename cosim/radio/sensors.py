"""Sensor links of the agricultural application: BPSK BER, packet loss and age of information.

- BER = Q(sqrt(2 SINR)) = erfc(sqrt(SINR)) / 2 exactly (paper eq. 19); the paper's approximation
  Q(x) ~ exp(-x^2 / 2) / 2 (eq. 21, the Chernoff bound) is ``method="chernoff"``.
- PLR = 1 - (1 - BER)^L (eq. 18), computed as -expm1(L log1p(-BER)).
- AoI: at each of a sensor's update instants (every T_update of its type), the age becomes 1 if its
  packet was collected, else min(age + 1, AoI_max); the sensor retries at its next instant.
"""

from __future__ import annotations

import math

import numpy as np

from cosim.radio.links import dbm_to_mw

_erfc = np.frompyfunc(math.erfc, 1, 1)


def erfc(x: np.ndarray) -> np.ndarray:
    """Complementary error function (double precision, via math.erfc), vectorised."""
    return np.asarray(_erfc(np.asarray(x, float)), float)


def q_function(x: np.ndarray) -> np.ndarray:
    """Gaussian tail Q(x) = erfc(x / sqrt 2) / 2."""
    return 0.5 * erfc(np.asarray(x, float) / math.sqrt(2.0))


def ber_bpsk(sinr: np.ndarray, method: str = "exact") -> np.ndarray:
    """Bit error rate of BPSK at linear SINR: ``exact`` Q(sqrt(2 SINR)), or ``chernoff`` exp(-SINR)/2."""
    g = np.maximum(np.asarray(sinr, float), 0.0)
    if method == "exact":
        return 0.5 * erfc(np.sqrt(g))
    if method == "chernoff":
        return 0.5 * np.exp(-g)
    raise ValueError(f"unknown BER method {method!r}; expected 'exact' or 'chernoff'")


def packet_loss(ber: np.ndarray, bits: int | np.ndarray) -> np.ndarray:
    """PLR = 1 - (1 - BER)^L, stable for tiny BER."""
    b = np.clip(np.asarray(ber, float), 0.0, 1.0)
    with np.errstate(divide="ignore"):
        return -np.expm1(np.asarray(bits, float) * np.log1p(-b))


def aoi_step(aoi: np.ndarray, success: np.ndarray, aoi_max: float, due: np.ndarray | None = None) -> np.ndarray:
    """One update instant: 1 where collected, else min(age + 1, AoI_max); unchanged where not due."""
    aoi = np.asarray(aoi)
    new = np.where(success, 1, np.minimum(aoi + 1, aoi_max))
    return new if due is None else np.where(due, new, aoi)


class SensorNetwork:
    """Wireless sensors: per-type update intervals, AoI, collection by UAVs over BPSK links.

    Static sensors ``xyz_m`` (n, 3) with ``sensor_type`` (n,) indexing ``interval_s``. Sensor j has
    update instants at ``phase_j + k * interval``; at an instant it sends one packet of ``bits`` to
    the UAV with the strongest received power, if that UAV still has a free slot (at most
    ``m_per_uav`` packets per UAV and tick, strongest first); sensors served by one UAV are
    orthogonal, those served by other UAVs in the same tick interfere. Success is drawn with
    probability 1 - PLR from ``rng``.
    """

    def __init__(self, xyz_m: np.ndarray, sensor_type: np.ndarray, interval_s: np.ndarray, aoi_max: float,
                 rng: np.random.Generator, bits: int = 1000, m_per_uav: int = 5, ber_method: str = "exact",
                 tx_power_dbm: float = 14.0, antenna_gain_dbi: float = 0.0):
        self.xyz_m = np.asarray(xyz_m, float).reshape(-1, 3)
        n = len(self.xyz_m)
        self.sensor_type = np.asarray(sensor_type, np.int64).reshape(n)
        self.interval_s = np.asarray(interval_s, float)[self.sensor_type]
        if np.any(self.interval_s <= 0) or not aoi_max >= 1:
            raise ValueError("update intervals must be > 0 and aoi_max >= 1")
        self.aoi_max = float(aoi_max)
        self.rng = rng
        self.bits = int(bits)
        self.m_per_uav = int(m_per_uav)
        self.ber_method = ber_method
        self.tx_power_dbm = float(tx_power_dbm)
        self.antenna_gain_dbi = float(antenna_gain_dbi)
        self.phase_s = rng.random(n) * self.interval_s
        self.aoi = np.ones(n)
        self.t_s = 0.0

    def due(self, t0_s: float, t1_s: float) -> np.ndarray:
        """Sensors with an update instant in [t0, t1)."""
        k0 = np.ceil((t0_s - self.phase_s) / self.interval_s)
        return self.phase_s + k0 * self.interval_s < t1_s

    def step(self, dt_s: float, gain_db: np.ndarray, noise_dbm_: float) -> dict[str, np.ndarray]:
        """Advance ``dt_s``. ``gain_db`` (n_uav, n) = G - PL per UAV-sensor pair (UAV gain included).

        Returns a dict of (n,) arrays: ``due``, ``uav`` (-1 if none), ``sinr``, ``plr``, ``success``,
        ``aoi`` (after the update).
        """
        g = np.asarray(gain_db, float)
        n_uav, n = g.shape
        due = self.due(self.t_s, self.t_s + dt_s)
        self.t_s += dt_s
        rx = g + self.tx_power_dbm + self.antenna_gain_dbi  # (n_uav, n) dBm
        best = np.argmax(rx, axis=0) if n_uav else np.zeros(n, np.int64)
        uav = np.where(due & (n_uav > 0), best, -1)
        # at most m packets per UAV and tick, strongest first
        if n_uav and due.any():
            strength = np.where(uav >= 0, rx[np.maximum(uav, 0), np.arange(n)], -np.inf)
            order = np.lexsort((-strength, uav))
            su = uav[order]
            start = np.searchsorted(su, su, side="left")
            rank = np.arange(n) - start
            drop = order[(su >= 0) & (rank >= self.m_per_uav)]
            uav[drop] = -1
        sending = uav >= 0
        p = dbm_to_mw(rx) * sending[None, :]  # (n_uav, n) mW from the sending sensors
        at_uav = p.sum(axis=1)  # total at each UAV
        own = np.zeros(n_uav)
        if n_uav:
            np.add.at(own, uav[sending], p[uav[sending], np.nonzero(sending)[0]])
        sinr = np.zeros(n)
        if sending.any():
            j = np.nonzero(sending)[0]
            u = uav[j]
            sig = p[u, j]
            interf = at_uav[u] - own[u]
            sinr[j] = sig / (np.maximum(interf, 0.0) + dbm_to_mw(noise_dbm_))
        plr = np.where(sending, packet_loss(ber_bpsk(sinr, self.ber_method), self.bits), 1.0)
        success = sending & (self.rng.random(n) >= plr)
        self.aoi = aoi_step(self.aoi, success, self.aoi_max, due)
        return {"due": due, "uav": uav, "sinr": sinr, "plr": plr, "success": success, "aoi": self.aoi.copy()}
