"""The env's latest state of every UAV, as the fleet's vehicles read it (``Fleet.publish_state``)."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from cosim.world.geo import GeoFrame

HEADING_MIN_SPEED_MPS = 0.3  # below this horizontal speed the course-derived heading stays as it was

GroundFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


def default_voltage(frac: np.ndarray) -> np.ndarray:
    """A 4S LiPo: 3.5 V per cell empty .. 4.2 V full."""
    return 4.0 * (3.5 + 0.7 * np.clip(frac, 0.0, 1.0))


def _finite(a: np.ndarray | None, n: int, name: str) -> np.ndarray | None:
    if a is None:
        return None
    out = np.array(a, dtype=float).reshape(n)
    if not np.isfinite(out).all():
        raise ValueError(f"publish_state: non-finite {name}")
    return out


class FleetState:
    """Positions, velocities (ENU, m, m/s), battery, heading and ground of all UAVs, and the sim time."""

    def __init__(self, frame: GeoFrame, home_enu: np.ndarray, n_power: int):
        self.frame = frame
        self.n = home_enu.shape[0]
        self.n_power = n_power
        self.set_home(home_enu)

    def set_home(self, home_enu: np.ndarray) -> None:
        """New episode: the UAVs at ``home_enu``, sim time 0, no state published yet."""
        self.home = np.array(home_enu, dtype=float).reshape(self.n, 3)
        lon, lat = self.frame.to_wgs84(self.home[:, 0], self.home[:, 1])
        self.home_lat = np.atleast_1d(np.asarray(lat, float))
        self.home_lon = np.atleast_1d(np.asarray(lon, float))
        self.t_sim = 0.0
        self.dt_last = 0.0  # the last sim step (t_sim increment between publishes)
        self.have_state = False
        self.pos = self.home.copy()
        self.vel = np.zeros((self.n, 3))
        self.battery = np.ones(self.n)
        self._voltage: np.ndarray | None = None  # V; None: default_voltage(battery), computed when asked
        self._ground_z = self.home[:, 2].copy()
        self._ground_fn: GroundFn | None = None
        self.heading = np.zeros(self.n)  # compass (NED yaw), rad
        self._geo: tuple[np.ndarray, np.ndarray] | None = None

    def publish(self, t_sim_s: float, pos_enu: np.ndarray, vel_enu: np.ndarray, battery_frac: np.ndarray, *,
                battery_voltage_v: np.ndarray | None = None, heading_rad: np.ndarray | None = None,
                ground_z_m: np.ndarray | GroundFn | None = None) -> None:
        """Take the env's state (copied); a non-finite value anywhere raises ValueError and changes nothing."""
        n = self.n
        pos = np.array(pos_enu, dtype=float).reshape(n, 3)
        vel = np.array(vel_enu, dtype=float).reshape(n, 3)
        bat = np.array(battery_frac, dtype=float).reshape(n)
        if not (math.isfinite(t_sim_s) and t_sim_s >= 0 and np.isfinite(pos).all() and np.isfinite(vel).all()
                and np.isfinite(bat).all()):
            raise ValueError("publish_state: non-finite state or negative time")
        voltage = _finite(battery_voltage_v, n, "battery_voltage_v")
        heading = _finite(heading_rad, n, "heading_rad")
        ground = None if ground_z_m is None or callable(ground_z_m) else _finite(ground_z_m, n, "ground_z_m")
        if heading is None:  # the course, where the UAV moves fast enough to have one
            vx, vy = vel[:, 0], vel[:, 1]
            heading = self.heading.copy()
            np.arctan2(vx, vy, out=heading, where=np.hypot(vx, vy) > HEADING_MIN_SPEED_MPS)
        if self.have_state and t_sim_s > self.t_sim:
            self.dt_last = float(t_sim_s) - self.t_sim
        self.t_sim = float(t_sim_s)
        self.pos, self.vel, self.battery, self.heading = pos, vel, bat, heading
        self._voltage = voltage
        if callable(ground_z_m):
            self._ground_fn = ground_z_m
        elif ground is not None:
            self._ground_z, self._ground_fn = ground, None
        self.have_state = True
        self._geo = None

    @property
    def voltage(self) -> np.ndarray:
        """Battery voltage of each UAV, V: the published one, else ``default_voltage`` of the fraction."""
        if self._voltage is None:
            self._voltage = default_voltage(self.battery)
        return self._voltage

    @property
    def ground_z(self) -> np.ndarray:
        """Ground height under each UAV, m: the published one, or what the published ground function gives at the
        published positions, evaluated when first asked (only landing detection needs it)."""
        fn = self._ground_fn
        if fn is not None:
            z = np.array(fn(self.pos[:, 0], self.pos[:, 1]), dtype=float).reshape(self.n)
            if not np.isfinite(z).all():
                raise ValueError("publish_state: non-finite ground_z_m (from its ground function)")
            self._ground_z, self._ground_fn = z, None
        return self._ground_z

    def latlon(self) -> tuple[np.ndarray, np.ndarray]:
        """lat, lon (degrees) of every UAV, once per publish; a position far outside the projection's domain clips."""
        if self._geo is None:
            lon, lat = self.frame.to_wgs84(self.pos[:, 0], self.pos[:, 1])
            lat = np.clip(np.nan_to_num(np.atleast_1d(np.asarray(lat, float)), nan=self.frame.lat0), -90, 90)
            lon = np.clip(np.nan_to_num(np.atleast_1d(np.asarray(lon, float)), nan=self.frame.lon0), -180, 180)
            self._geo = (lat, lon)
        return self._geo

    @property
    def time_boot_ms(self) -> int:
        """Sim time, not wall time: keeps published frames independent of the wall clock."""
        return int(self.t_sim * 1000.0) & 0xFFFFFFFF
