"""Path loss for aerial and ground links: TR 36.777 Annex B, with the TR 38.901 formulas below it.

All functions are vectorised over links (any broadcastable shapes), fc in GHz, distances and
heights in metres, float64. ``h_ut`` is the height of the aerial end (the UAV) above ground and
``h_bs`` that of the other end (a BS antenna or an IoT device); the aerial formulas depend only on
d3D and h_UT (so UAV-IoT links use them by reciprocity). Scenarios: ``UMa-AV`` (default),
``UMi-AV``, ``RMa-AV``. Below the aerial height range (h_UT <= 22.5 m; <= 10 m for RMa) the ground-UE
model of TR 38.901 Table 7.4.1-1 (UMa, UMi-Street Canyon, RMa) applies. NLoS is always clamped to
at least LoS. LoS/NLoS itself comes from the DSM (:mod:`cosim.radio.los`); :func:`p_los` is the
3GPP stochastic fallback.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

SCENARIOS = ("UMa-AV", "UMi-AV", "RMa-AV")
#: TR 38.901 Table 7.4.1-1 note 1 takes c = 3.0e8 m/s in the breakpoint distance
C_LIGHT = 3.0e8
#: lowest height (m) of the aerial model per scenario; at or below it the 38.901 ground model is used
AERIAL_MIN_H = {"UMa-AV": 22.5, "UMi-AV": 22.5, "RMa-AV": 10.0}
AERIAL_MAX_H = 300.0
#: nominal BS heights (m) of the scenarios (TR 36.777 Table A-1), used only by the test vectors
NOMINAL_H_BS = {"UMa-AV": 25.0, "UMi-AV": 10.0, "RMa-AV": 35.0}
#: RMa ground model: average building height and street width (TR 38.901 Table 7.4.1-1 defaults)
RMA_H_BUILD = 5.0
RMA_W_STREET = 20.0
_MIN_D = 1.0


def _check(scenario: str) -> None:
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown path-loss scenario {scenario!r}; expected one of {SCENARIOS}")


def fspl_db(d3d: np.ndarray, fc_ghz: float) -> np.ndarray:
    """Free-space loss 20 log10(40 pi d fc / 3) (d in m, fc in GHz)."""
    return 20.0 * np.log10(40.0 * np.pi * np.maximum(d3d, _MIN_D) * fc_ghz / 3.0)


# --- TR 36.777 Annex B (aerial UE) -------------------------------------------------------------

def aerial_los_db(d3d: np.ndarray, h_ut: np.ndarray, fc_ghz: float, scenario: str = "UMa-AV") -> np.ndarray:
    """LoS path loss of TR 36.777 Tables B-1..B-3 (h_UT clipped to the aerial range)."""
    _check(scenario)
    d = np.maximum(d3d, _MIN_D)
    lg = np.log10(d)
    h = np.clip(h_ut, AERIAL_MIN_H[scenario], AERIAL_MAX_H)
    if scenario == "UMa-AV":
        return 28.0 + 22.0 * lg + 20.0 * np.log10(fc_ghz)
    if scenario == "UMi-AV":
        return np.maximum(fspl_db(d, fc_ghz), 30.9 + (22.25 - 0.5 * np.log10(h)) * lg + 20.0 * np.log10(fc_ghz))
    return np.maximum(23.9 - 1.8 * np.log10(h), 20.0) * lg + 20.0 * np.log10(40.0 * np.pi * fc_ghz / 3.0)


def aerial_nlos_db(d3d: np.ndarray, h_ut: np.ndarray, fc_ghz: float, scenario: str = "UMa-AV") -> np.ndarray:
    """NLoS path loss of TR 36.777 Annex B, clamped to >= LoS (the UMa-AV table omits the clamp)."""
    _check(scenario)
    d = np.maximum(d3d, _MIN_D)
    lg = np.log10(d)
    h = np.clip(h_ut, AERIAL_MIN_H[scenario], AERIAL_MAX_H)
    if scenario == "UMa-AV":
        nlos = -17.5 + (46.0 - 7.0 * np.log10(h)) * lg + 20.0 * np.log10(40.0 * np.pi * fc_ghz / 3.0)
    elif scenario == "UMi-AV":
        nlos = 32.4 + (43.2 - 7.6 * np.log10(h)) * lg + 20.0 * np.log10(fc_ghz)
    else:
        nlos = -12.0 + (35.0 - 5.3 * np.log10(h)) * lg + 20.0 * np.log10(40.0 * np.pi * fc_ghz / 3.0)
    return np.maximum(nlos, aerial_los_db(d, h, fc_ghz, scenario))


def aerial_pathloss_db(d3d: np.ndarray, h_ut: np.ndarray, fc_ghz: float, los: np.ndarray,
                       scenario: str = "UMa-AV") -> np.ndarray:
    """LoS or NLoS aerial path loss per link in one pass (same numbers as the two functions above)."""
    _check(scenario)
    lg = np.log10(np.maximum(d3d, _MIN_D))
    lh = np.log10(np.minimum(np.maximum(h_ut, AERIAL_MIN_H[scenario]), AERIAL_MAX_H))  # = np.clip
    lf, lfs = (_frequency_terms if isinstance(fc_ghz, (int, float)) else _frequency_terms.__wrapped__)(fc_ghz)
    if scenario == "UMa-AV":
        pl_los = 28.0 + lf + 22.0 * lg
        nlos = -17.5 + lfs + (46.0 - 7.0 * lh) * lg
    elif scenario == "UMi-AV":
        pl_los = np.maximum(lfs + 20.0 * lg, 30.9 + lf + (22.25 - 0.5 * lh) * lg)
        nlos = 32.4 + lf + (43.2 - 7.6 * lh) * lg
    else:
        pl_los = np.maximum(23.9 - 1.8 * lh, 20.0) * lg + lfs
        nlos = -12.0 + lfs + (35.0 - 5.3 * lh) * lg
    return np.where(los, pl_los, np.maximum(nlos, pl_los))


@lru_cache(maxsize=16)
def _frequency_terms(fc_ghz: float) -> tuple[float, float]:
    """20 log10(fc) and 20 log10(40 pi fc / 3) (the same numpy values, once per carrier)."""
    return 20.0 * np.log10(fc_ghz), 20.0 * np.log10(40.0 * np.pi * fc_ghz / 3.0)


# --- TR 38.901 Table 7.4.1-1 (ground UE) -------------------------------------------------------

def ground_los_db(d2d: np.ndarray, d3d: np.ndarray, h_bs: np.ndarray, h_ut: np.ndarray, fc_ghz: float,
                  scenario: str = "UMa-AV") -> np.ndarray:
    """TR 38.901 LoS (UMa / UMi-Street Canyon / RMa for the three scenarios), breakpoint included."""
    _check(scenario)
    d3 = np.maximum(d3d, _MIN_D)
    d2 = np.maximum(d2d, 0.0)
    lf = 20.0 * np.log10(fc_ghz)
    hb = np.maximum(h_bs, 1.0 + 1e-3)
    hu = np.maximum(h_ut, 1.0 + 1e-3)
    if scenario in ("UMa-AV", "UMi-AV"):
        d_bp = 4.0 * (hb - 1.0) * (hu - 1.0) * fc_ghz * 1e9 / C_LIGHT  # h_E = 1 m
        if scenario == "UMa-AV":
            pl1 = 28.0 + 22.0 * np.log10(d3) + lf
            pl2 = 28.0 + 40.0 * np.log10(d3) + lf - 9.0 * np.log10(d_bp**2 + (hb - hu) ** 2)
        else:
            pl1 = 32.4 + 21.0 * np.log10(d3) + lf
            pl2 = 32.4 + 40.0 * np.log10(d3) + lf - 9.5 * np.log10(d_bp**2 + (hb - hu) ** 2)
        return np.where(d2 <= d_bp, pl1, pl2)
    h = RMA_H_BUILD
    d_bp = 2.0 * np.pi * hb * hu * fc_ghz * 1e9 / C_LIGHT

    def pl1(dd: np.ndarray) -> np.ndarray:
        return (20.0 * np.log10(40.0 * np.pi * dd * fc_ghz / 3.0) + min(0.03 * h**1.72, 10.0) * np.log10(dd)
                - min(0.044 * h**1.72, 14.77) + 0.002 * np.log10(h) * dd)

    d3_bp = np.sqrt(d_bp**2 + (hb - hu) ** 2)
    return np.where(d2 <= d_bp, pl1(d3), pl1(d3_bp) + 40.0 * np.log10(d3 / d3_bp))


def ground_nlos_db(d2d: np.ndarray, d3d: np.ndarray, h_bs: np.ndarray, h_ut: np.ndarray, fc_ghz: float,
                   scenario: str = "UMa-AV") -> np.ndarray:
    """TR 38.901 NLoS, max(LoS, PL'_NLoS)."""
    _check(scenario)
    d3 = np.maximum(d3d, _MIN_D)
    hu = np.asarray(h_ut, float)
    if scenario == "UMa-AV":
        nlos = 13.54 + 39.08 * np.log10(d3) + 20.0 * np.log10(fc_ghz) - 0.6 * (hu - 1.5)
    elif scenario == "UMi-AV":
        nlos = 35.3 * np.log10(d3) + 22.4 + 21.3 * np.log10(fc_ghz) - 0.3 * (hu - 1.5)
    else:
        h, w = RMA_H_BUILD, RMA_W_STREET
        hb = np.maximum(h_bs, 1.0)
        nlos = (161.04 - 7.1 * np.log10(w) + 7.5 * np.log10(h) - (24.37 - 3.7 * (h / hb) ** 2) * np.log10(hb)
                + (43.42 - 3.1 * np.log10(hb)) * (np.log10(d3) - 3.0) + 20.0 * np.log10(fc_ghz)
                - (3.2 * np.log10(11.75 * np.maximum(hu, 1.0)) ** 2 - 4.97))
    return np.maximum(nlos, ground_los_db(d2d, d3d, h_bs, h_ut, fc_ghz, scenario))


# --- combined ----------------------------------------------------------------------------------

def pathloss_db(d2d: np.ndarray, d3d: np.ndarray, h_bs: np.ndarray, h_ut: np.ndarray, fc_ghz: float,
                los: np.ndarray, scenario: str = "UMa-AV") -> np.ndarray:
    """Path loss (dB) per link: TR 36.777 above the aerial threshold, TR 38.901 at or below it."""
    _check(scenario)
    los = np.asarray(los, bool)
    h_ut = np.asarray(h_ut, float)
    shape = np.broadcast_shapes(np.shape(d2d), np.shape(d3d), np.shape(h_bs), h_ut.shape, los.shape)
    aerial = np.broadcast_to(h_ut > AERIAL_MIN_H[scenario], shape)
    out = np.broadcast_to(aerial_pathloss_db(d3d, h_ut, fc_ghz, los, scenario), shape)
    if aerial.all():
        return np.array(out)
    ground = np.where(los, ground_los_db(d2d, d3d, h_bs, h_ut, fc_ghz, scenario),
                      ground_nlos_db(d2d, d3d, h_bs, h_ut, fc_ghz, scenario))
    return np.where(aerial, out, ground)


def p_los(d2d: np.ndarray, h_ut: np.ndarray, scenario: str = "UMa-AV") -> np.ndarray:
    """LoS probability: TR 36.777 Tables B-1..B-3 in the aerial range, TR 38.901 Table 7.4.2-1 below."""
    _check(scenario)
    d = np.maximum(np.asarray(d2d, float), 1e-9)
    h = np.asarray(h_ut, float)
    hl = np.log10(np.clip(h, 1.0, None))

    def fit(d1: np.ndarray, p1: np.ndarray) -> np.ndarray:
        return np.where(d <= d1, 1.0, d1 / d + np.exp(-d / p1) * (1.0 - d1 / d))

    if scenario == "UMa-AV":
        air = fit(np.maximum(460.0 * hl - 700.0, 18.0), np.maximum(4300.0 * hl - 3800.0, 1.0))
        air = np.where(h > 100.0, 1.0, air)
        c = np.where(h <= 13.0, 0.0, ((np.clip(h, 13.0, 23.0) - 13.0) / 10.0) ** 1.5)
        gnd = np.where(d <= 18.0, 1.0, (18.0 / d + np.exp(-d / 63.0) * (1.0 - 18.0 / d))
                       * (1.0 + c * 1.25 * (d / 100.0) ** 3 * np.exp(-d / 150.0)))
    elif scenario == "UMi-AV":
        air = fit(np.maximum(294.05 * hl - 432.94, 18.0), np.maximum(233.98 * hl - 0.95, 1.0))
        gnd = np.where(d <= 18.0, 1.0, 18.0 / d + np.exp(-d / 36.0) * (1.0 - 18.0 / d))
    else:
        air = fit(np.maximum(1350.8 * hl - 1602.0, 18.0), np.maximum(15021.0 * hl - 16053.0, 1000.0))
        air = np.where(h > 40.0, 1.0, air)
        gnd = np.where(d <= 10.0, 1.0, np.exp(-(d - 10.0) / 1000.0))
    return np.clip(np.where(h > AERIAL_MIN_H[scenario], air, gnd), 0.0, 1.0)


def shadow_sigma_db(h_ut: np.ndarray, los: np.ndarray, scenario: str = "UMa-AV") -> np.ndarray:
    """Shadow-fading standard deviation (dB): TR 36.777 Annex B aerial, TR 38.901 below."""
    _check(scenario)
    h = np.clip(np.asarray(h_ut, float), AERIAL_MIN_H[scenario], AERIAL_MAX_H)
    los = np.asarray(los, bool)
    if scenario == "UMa-AV":
        air = np.where(los, 4.64 * np.exp(-0.0066 * h), 6.0)
        gnd = np.where(los, 4.0, 6.0)
    elif scenario == "UMi-AV":
        air = np.where(los, np.maximum(5.0 * np.exp(-0.01 * h), 2.0), 8.0)
        gnd = np.where(los, 4.0, 7.82)
    else:
        air = np.where(los, 4.2 * np.exp(-0.0046 * h), 6.0)
        gnd = np.where(los, 4.0, 8.0)
    return np.where(np.asarray(h_ut, float) > AERIAL_MIN_H[scenario], air, gnd)


class ShadowFading:
    """Seeded log-normal shadowing per link, correlated along the path (Gudmundson AR(1)).

    ``step(moved_m, sigma_db)`` returns the shadowing (dB) of a fixed link set of shape ``shape``:
    s <- rho s + sqrt(1 - rho^2) N(0, 1) with rho = exp(-moved / d_corr), scaled by sigma per link.
    The first call draws the stationary value. d_corr = 25 m is a mid value of TR 36.777 / 38.901
    Table 7.5-6 (37-50 m UMa, 10-13 m UMi, 37-120 m RMa).
    """

    def __init__(self, shape: tuple[int, ...], rng: np.random.Generator, d_corr_m: float = 25.0):
        if not d_corr_m > 0:
            raise ValueError("d_corr_m must be > 0")
        self.rng = rng
        self.d_corr_m = float(d_corr_m)
        self._unit = rng.standard_normal(shape)

    def step(self, moved_m: np.ndarray, sigma_db: np.ndarray) -> np.ndarray:
        rho = np.exp(-np.abs(np.asarray(moved_m, float)) / self.d_corr_m)
        self._unit = rho * self._unit + np.sqrt(1.0 - rho**2) * self.rng.standard_normal(self._unit.shape)
        return self._unit * sigma_db

    @property
    def unit(self) -> np.ndarray:
        """Current unit-variance state, the shape given at construction."""
        return self._unit
