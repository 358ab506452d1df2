"""The BS antenna model in angle form, as TR 38.901 writes it: the reference for
:meth:`cosim.radio.antenna.SectorAntennas.gain_and_distance` (which works on direction cosines).

- Element: TR 38.901 Table 7.3-1 (= TR 36.873 Table 7.1-1), squared terms and the 30 dB floor.
- Mechanical downtilt: the frame rotation of TR 38.901 eq. 7.1-7/7.1-8 (gamma = 0).
- Array: M x N uniform planar array, TR 38.901 eq. 7.3-3 phases, unit-norm weights (ns-3
  ``UniformPlanarArray``); optional electrical tilt.
"""

from __future__ import annotations

import numpy as np

from cosim.radio.antenna import (
    A_MAX_DB,
    ELEMENT_GAIN_DBI,
    PHI_3DB_DEG,
    SLA_V_DB,
    THETA_3DB_DEG,
    SectorAntennas,
    wrap_deg,
)


def element_attenuation_db(theta_deg: np.ndarray, phi_deg: np.ndarray) -> np.ndarray:
    """A(theta, phi) <= 0 dB, TR 38.901 Table 7.3-1 (local frame)."""
    theta = np.asarray(theta_deg, float)
    phi = wrap_deg(phi_deg)
    a_v = -np.minimum(12.0 * ((theta - 90.0) / THETA_3DB_DEG) ** 2, SLA_V_DB)
    a_h = -np.minimum(12.0 * (phi / PHI_3DB_DEG) ** 2, A_MAX_DB)
    return -np.minimum(-(a_v + a_h), A_MAX_DB)


def element_gain_dbi(theta_deg: np.ndarray, phi_deg: np.ndarray) -> np.ndarray:
    """Element gain G_E,max + A(theta, phi) in dBi (8 dBi at boresight, -22 dBi floor)."""
    return ELEMENT_GAIN_DBI + element_attenuation_db(theta_deg, phi_deg)


def global_to_local(theta_deg: np.ndarray, phi_deg: np.ndarray, bearing_deg: np.ndarray,
                    downtilt_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """TR 38.901 eq. 7.1-7/7.1-8 with gamma = 0: global (theta, phi) to the local frame.

    ``phi_deg`` and ``bearing_deg`` (alpha) are mathematical azimuths (counter-clockwise from x);
    ``downtilt_deg`` (beta) > 0 points the boresight below the horizon.
    """
    th = np.radians(theta_deg)
    dp = np.radians(np.asarray(phi_deg, float) - bearing_deg)
    b = np.radians(downtilt_deg)
    ct = np.clip(np.cos(b) * np.cos(th) + np.sin(b) * np.cos(dp) * np.sin(th), -1.0, 1.0)
    re = np.cos(b) * np.sin(th) * np.cos(dp) - np.sin(b) * np.cos(th)
    im = np.sin(dp) * np.sin(th)
    return np.degrees(np.arccos(ct)), np.degrees(np.arctan2(im, re))


def _dirichlet_sq(psi: np.ndarray, n: int) -> np.ndarray:
    """|sum_{k<n} exp(j k psi)|^2 = (sin(n psi/2) / sin(psi/2))^2, n^2 at psi = 0 (mod 2 pi)."""
    half = 0.5 * np.asarray(psi, float)
    s = np.sin(half)
    small = np.abs(s) < 1e-9
    num = np.sin(n * half)
    out = np.where(small, float(n * n), (num / np.where(small, 1.0, s)) ** 2)
    return out


def upa_array_factor(theta_deg: np.ndarray, phi_deg: np.ndarray, rows: int = 8, cols: int = 8,
                     d_v: float = 0.5, d_h: float = 0.5, etilt_deg: float | None = None) -> np.ndarray:
    """Normalised power array factor |w^H a|^2 of an M x N panel (local angles), in [0, M N].

    Element (m, n) has phase 2 pi (n d_h sin(theta) sin(phi) + m d_v cos(theta)) (spacings in
    wavelengths, TR 38.901 eq. 7.3-3); the weights are unit-norm, steered to (etilt, 0) when
    ``etilt_deg`` is set and uniform (broadside, theta = 90) otherwise.
    """
    th = np.radians(theta_deg)
    ph = np.radians(phi_deg)
    cos_s = 0.0 if etilt_deg is None else np.cos(np.radians(etilt_deg))
    psi_v = 2.0 * np.pi * d_v * (np.cos(th) - cos_s)
    psi_h = 2.0 * np.pi * d_h * np.sin(th) * np.sin(ph)
    return _dirichlet_sq(psi_v, rows) * _dirichlet_sq(psi_h, cols) / (rows * cols)


def array_gain_db(theta_deg: np.ndarray, phi_deg: np.ndarray, rows: int = 8, cols: int = 8,
                  d_v: float = 0.5, d_h: float = 0.5, etilt_deg: float | None = None,
                  floor_db: float = -200.0) -> np.ndarray:
    """10 log10 of :func:`upa_array_factor`, floored at ``floor_db`` in the nulls."""
    af = upa_array_factor(theta_deg, phi_deg, rows, cols, d_v, d_h, etilt_deg)
    return np.maximum(10.0 * np.log10(np.maximum(af, 1e-300)), floor_db)


def local_angles(ant: SectorAntennas, points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(theta', phi', d3d) from every antenna to every point, each (n_pt, n_ant), degrees and metres."""
    p = np.asarray(points_m, float).reshape(-1, 3)
    v = p[:, None, :] - ant.xyz_m[None, :, :]  # (n_pt, n_ant, 3)
    loc = np.einsum("akj,paj->pak", ant.axes, v)
    d = np.sqrt(np.einsum("pak,pak->pa", loc, loc))
    dz = np.divide(loc[..., 2], d, out=np.ones_like(d), where=d > 0)
    theta = np.degrees(np.arccos(np.clip(dz, -1.0, 1.0)))
    phi = np.degrees(np.arctan2(loc[..., 1], loc[..., 0]))
    return theta, phi, d


def gain_dbi(ant: SectorAntennas, points_m: np.ndarray) -> np.ndarray:
    """G_E,max + A + 10 log10 AF (dBi) of every antenna towards every point, (n_pt, n_ant)."""
    theta, phi, _ = local_angles(ant, points_m)
    p = ant.panel
    return element_gain_dbi(theta, phi) + array_gain_db(theta, phi, p.rows, p.cols, p.d_v, p.d_h, p.etilt_deg)
