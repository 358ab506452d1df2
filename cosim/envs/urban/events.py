"""What ends a UAV's flight in a step: arrival, a crash into the DSM or another UAV, an empty battery, leaving the box.

docs/ENVIRONMENT.md, "Rewards" (terminations). The clearance check under a move is a compiled per-sample loop
(:func:`max_surface_along`); the rest is numpy over the (n_uav,) arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numba
import numpy as np

from cosim.world.dsm import DSM


@dataclass
class StepEvents:
    """The events of one step, (n_uav,) bool each; only UAVs flying at the step's start have any."""

    crash_building: np.ndarray  # some sample of the straight move at or below the DSM surface
    out_of_box: np.ndarray  # outside the area bounds or the altitude range after the move
    crash_uav: np.ndarray  # closer than uav_collision_m to another flying UAV (both crash)
    arrived: np.ndarray  # 3D distance to the destination <= d_end, and no crash
    battery: np.ndarray  # battery depleted (BR <= 0), and not arrived
    crash: np.ndarray = field(init=False)  # crashed (into the DSM or another UAV)
    done: np.ndarray = field(init=False)  # the flight ends this step

    def __post_init__(self) -> None:
        self.crash = self.crash_building | self.crash_uav
        self.done = self.arrived | self.crash | self.battery | self.out_of_box

    def outcome(self, i: int) -> str:
        """The name of UAV i's ending (in this order of precedence), "" if it flies on."""
        for name in ("arrived", "crash_building", "crash_uav", "battery", "out_of_box"):
            if getattr(self, name)[i]:
                return name
        return ""


def step_events(pos: np.ndarray, alive: np.ndarray, z_surface_m: np.ndarray, d_D_m: np.ndarray, d_u_m: np.ndarray,
                depleted: np.ndarray, low: np.ndarray, high: np.ndarray, d_end_m: float,
                collision_m: float) -> StepEvents:
    """The events after the move: ``pos`` (n, 3) the new positions, ``alive`` flying at the step's start,
    ``z_surface_m`` from :func:`max_surface_along`, ``d_D_m`` / ``d_u_m`` the distances to the destination and
    the closest flying UAV, ``low`` / ``high`` (3,) the box (x_min, y_min, z_min) / (x_max, y_max, z_max)."""
    crash_b = alive & (pos[:, 2] <= z_surface_m)
    out = alive & np.logical_or.reduce((pos < low) | (pos > high), axis=1)
    crash_u = alive & (d_u_m < collision_m)
    arrived = alive & (d_D_m <= d_end_m) & ~(crash_b | crash_u)
    battery = alive & depleted & ~arrived
    return StepEvents(crash_b, out, crash_u, arrived, battery)


def max_surface_along(dsm: DSM, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The effective surface under each straight move a -> b (n, 3), sampled at the DSM pitch: ``b_z`` minus
    the smallest clearance along the move, so ``b_z <= result`` iff some sample touches the DSM (-inf if the
    whole move is off the grid)."""
    d = np.hypot(b[:, 0] - a[:, 0], b[:, 1] - a[:, 1])
    k = max(1, int(np.ceil(d.max() / dsm.res_m)))
    out = np.empty(len(a))
    ny, nx = dsm.shape
    _min_clearance(a, b - a, _unit_steps(k), dsm.surface_m.reshape(-1), nx, ny, float(dsm.x0_m), float(dsm.y0_m),
                   float(dsm.res_m), out)
    return b[:, 2] + out


@numba.njit(cache=True)
def _min_clearance(a: np.ndarray, ab: np.ndarray, t: np.ndarray, surface: np.ndarray, nx: int, ny: int, x0: float,
                   y0: float, res: float, out: np.ndarray) -> None:
    """``out[i]`` = max over the samples a + (b - a) t of (surface at the sample's cell - sample height); samples
    off the grid are ignored (-inf if all are)."""
    for i in range(a.shape[0]):
        worst = -np.inf
        for j in range(t.shape[0]):
            px, py, pz = a[i, 0] + ab[i, 0] * t[j], a[i, 1] + ab[i, 1] * t[j], a[i, 2] + ab[i, 2] * t[j]
            fx = math.floor((px - x0) / res)
            fy = math.floor((py - y0) / res)
            if fx >= 0 and fx < nx and fy >= 0 and fy < ny:
                worst = max(worst, surface[int(fy) * nx + int(fx)] - pz)
        out[i] = worst


@lru_cache(maxsize=64)
def _unit_steps(k: int) -> np.ndarray:
    """np.linspace(0, 1, k + 1), read-only (cached: the move length in cells changes little)."""
    t = np.linspace(0.0, 1.0, k + 1)
    t.flags.writeable = False
    return t
