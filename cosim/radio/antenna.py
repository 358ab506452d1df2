"""BS sector antennas: the TR 38.901 / TR 36.873 element pattern and a normalised planar array.

:meth:`SectorAntennas.gain_and_distance` is the one evaluation (per tick, every UAV x antenna): the
pattern from the local direction cosines in compiled kernels. The same model in angle form, as the
standards write it, is the tests' reference (``tests/reference/antenna.py``).

Angles in degrees. In a sector's local frame theta is the zenith angle (90 = horizon) and phi the
azimuth from boresight, counter-clockwise seen from above, wrapped to [-180, 180). Boresight
azimuths come in compass degrees (clockwise from north, as OpenCellID and ``[base_stations]``);
the world frame is x east, y north, z up.

- Element: TR 38.901 Table 7.3-1 (= TR 36.873 Table 7.1-1), squared terms and the 30 dB floor.
- Mechanical downtilt: the frame rotation of TR 38.901 eq. 7.1-7/7.1-8 (gamma = 0).
- Array: M x N uniform planar array in the local y-z plane, TR 38.901 eq. 7.3-3 phases, with
  unit-norm weights so the array gain at the steering direction is 10 log10(MN) (ns-3
  ``UniformPlanarArray``). Optional electrical tilt steers the columns to ``etilt_deg``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

#: maximum directional gain of one element, dBi (TR 38.901 Table 7.3-1)
ELEMENT_GAIN_DBI = 8.0
#: 3 dB beamwidths (deg) and the side-lobe / front-back floor (dB)
THETA_3DB_DEG = 65.0
PHI_3DB_DEG = 65.0
SLA_V_DB = 30.0
A_MAX_DB = 30.0


def wrap_deg(a: np.ndarray) -> np.ndarray:
    """Wrap angles to [-180, 180)."""
    return (np.asarray(a, float) + 180.0) % 360.0 - 180.0


def compass_to_math_deg(azimuth_deg: np.ndarray) -> np.ndarray:
    """Compass azimuth (clockwise from north) to mathematical azimuth (counter-clockwise from east)."""
    return wrap_deg(90.0 - np.asarray(azimuth_deg, float))


@dataclass(frozen=True)
class PanelSpec:
    """A sector panel: rows x cols elements, spacings in wavelengths, optional electrical tilt."""

    rows: int = 8
    cols: int = 8
    d_v: float = 0.5
    d_h: float = 0.5
    etilt_deg: float | None = None

    def __post_init__(self) -> None:
        if self.rows < 1 or self.cols < 1:
            raise ValueError("panel rows and cols must be >= 1")
        if not (self.d_v > 0 and self.d_h > 0):
            raise ValueError("element spacings must be > 0")
        if self.etilt_deg is not None and not 0.0 <= self.etilt_deg <= 180.0:
            raise ValueError("etilt_deg must be a zenith angle in [0, 180]")

    @property
    def max_gain_dbi(self) -> float:
        """Peak gain: 8 dBi element + 10 log10(rows cols)."""
        return ELEMENT_GAIN_DBI + 10.0 * float(np.log10(self.rows * self.cols))


class SectorAntennas:
    """Static sector antennas; :meth:`gain_and_distance` gives gain and distance to points, (n_pt, n_ant).

    ``azimuth_deg`` is the compass boresight per antenna, ``downtilt_deg`` the mechanical tilt
    (scalar or per antenna). The 38.901 frame rotation is done once as a rotation matrix per antenna,
    so a gain evaluation is a small matrix product plus the pattern.
    """

    def __init__(self, xyz_m: np.ndarray, azimuth_deg: np.ndarray, downtilt_deg: float | np.ndarray = 0.0,
                 panel: PanelSpec | None = None):
        self.xyz_m = np.asarray(xyz_m, float).reshape(-1, 3)
        n = len(self.xyz_m)
        az = np.broadcast_to(np.asarray(azimuth_deg, float), (n,))
        tilt = np.broadcast_to(np.asarray(downtilt_deg, float), (n,))
        if not np.all(np.isfinite(az)) or not np.all((tilt >= -90.0) & (tilt <= 90.0)):
            raise ValueError("azimuths must be finite and downtilts in [-90, 90] deg")
        self.azimuth_deg = az.copy()
        self.downtilt_deg = tilt.copy()
        self.panel = panel or PanelSpec()
        a = np.radians(compass_to_math_deg(az))
        b = np.radians(tilt)
        # local axes in world coordinates: x' boresight, y' its left, z' up (tilted with the panel)
        h = np.stack([np.cos(a), np.sin(a), np.zeros(n)], axis=-1)
        ex = np.cos(b)[:, None] * h - np.sin(b)[:, None] * np.array([0.0, 0.0, 1.0])
        ey = np.stack([-np.sin(a), np.cos(a), np.zeros(n)], axis=-1)
        ez = np.cross(ex, ey)
        #: (n_ant, 3, 3) the local axes x' (boresight), y' (its left), z' in world coordinates, one per row
        self.axes = np.stack([ex, ey, ez], axis=1)

    def __len__(self) -> int:
        return len(self.xyz_m)

    def gain_and_distance(self, points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(gain dBi, d3d m), each (n_pt, n_ant): G_E,max + A(theta', phi') + 10 log10 AF from the local
        direction cosines (sin(theta') sin(phi') = y', cos(theta') = z'); -200 dB floor in the nulls.

        The arithmetic runs in compiled kernels, the trig and log in numpy ufuncs."""
        p = np.ascontiguousarray(points_m, float).reshape(-1, 3)
        pn = self.panel
        cos_s = 0.0 if pn.etilt_deg is None else float(np.cos(np.radians(pn.etilt_deg)))
        d, zc, x, y, z = _panel_directions(self.axes, self.xyz_m, p)
        theta = np.arccos(zc)
        phi = np.arctan2(y, x)
        att, half = _attenuation_and_phases(theta, phi, z, y, np.pi * pn.d_v, cos_s, np.pi * pn.d_h,
                                            float(pn.rows), float(pn.cols))
        np.sin(half, out=half)
        af = _array_factor(half, float(pn.rows), float(pn.cols), 1.0 / (pn.rows * pn.cols))
        np.log10(af, out=af)
        return _gain_db(att, af), d


# -- compiled arithmetic of SectorAntennas.gain_and_distance ----------------------------------------------------

@numba.njit(cache=True)
def _panel_directions(rot: np.ndarray, xyz: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, ...]:
    """Distance and local direction cosines (n_pt, n_ant) of points seen from each antenna: (d, z clipped to
    [-1, 1], x', y', z'); z' = 1 at d = 0."""
    n_pt, n_ant = p.shape[0], xyz.shape[0]
    d = np.empty((n_pt, n_ant))
    zc, x, y, z = np.empty_like(d), np.empty_like(d), np.empty_like(d), np.empty_like(d)
    for i in range(n_pt):
        for a in range(n_ant):
            v0, v1, v2 = p[i, 0] - xyz[a, 0], p[i, 1] - xyz[a, 1], p[i, 2] - xyz[a, 2]
            # the local frame (rows of rot[a]), summed in np.einsum's order from +0.0 (so -0.0 sums give +0.0)
            l0 = 0.0 + ((rot[a, 0, 0] * v0 + rot[a, 0, 2] * v2) + rot[a, 0, 1] * v1)
            l1 = 0.0 + ((rot[a, 1, 0] * v0 + rot[a, 1, 2] * v2) + rot[a, 1, 1] * v1)
            l2 = 0.0 + ((rot[a, 2, 0] * v0 + rot[a, 2, 2] * v2) + rot[a, 2, 1] * v1)
            dd = math.sqrt(l0 * l0 + l1 * l1 + l2 * l2)
            inv = 1.0 / max(dd, 1e-12)
            d[i, a] = dd
            x[i, a] = l0 * inv
            y[i, a] = l1 * inv
            zz = l2 * inv if dd > 0 else 1.0
            z[i, a] = zz
            zc[i, a] = min(max(zz, -1.0), 1.0)
    return d, zc, x, y, z


@numba.njit(cache=True)
def _attenuation_and_phases(theta: np.ndarray, phi: np.ndarray, z: np.ndarray, y: np.ndarray, k_v: float,
                            cos_s: float, k_h: float, rows: float, cols: float) -> tuple[np.ndarray, np.ndarray]:
    """Element attenuation (dB, >= 0; Table 7.3-1) from theta = arccos z', phi = atan2(y', x') in radians, and
    the half phases (4, ...) h_v, rows h_v, h_h, cols h_h of the array factor (eq. 7.3-3)."""
    c = 12.0 / THETA_3DB_DEG**2
    att = np.empty_like(theta)
    half = np.empty((4, *theta.shape))
    for i in range(theta.shape[0]):
        for a in range(theta.shape[1]):
            t = theta[i, a] * (180.0 / np.pi) - 90.0
            f = phi[i, a] * (180.0 / np.pi)
            att[i, a] = min(min(c * t * t, SLA_V_DB) + min(c * f * f, A_MAX_DB), A_MAX_DB)
            h_v = k_v * (z[i, a] - cos_s)
            h_h = k_h * y[i, a]
            half[0, i, a] = h_v
            half[1, i, a] = rows * h_v
            half[2, i, a] = h_h
            half[3, i, a] = cols * h_h
    return att, half


@numba.njit(cache=True)
def _array_factor(sines: np.ndarray, rows: float, cols: float, norm: float) -> np.ndarray:
    """Normalised array factor (floored at 1e-300) from the sines of :func:`_attenuation_and_phases`."""
    af = np.empty(sines.shape[1:])
    for i in range(af.shape[0]):
        for a in range(af.shape[1]):
            s = sines[0, i, a]
            r_v = rows if abs(s) < 1e-9 else sines[1, i, a] / s
            s = sines[2, i, a]
            r_h = cols if abs(s) < 1e-9 else sines[3, i, a] / s
            af[i, a] = max((r_v * r_v) * (r_h * r_h) * norm, 1e-300)
    return af


@numba.njit(cache=True)
def _gain_db(att: np.ndarray, log_af: np.ndarray) -> np.ndarray:
    """G_E,max - A + 10 log10 AF (floored at -200 dB in the nulls)."""
    out = np.empty_like(att)
    for i in range(att.shape[0]):
        for a in range(att.shape[1]):
            out[i, a] = ELEMENT_GAIN_DBI - att[i, a] + max(10.0 * log_af[i, a], -200.0)
    return out
