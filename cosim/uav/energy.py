"""UAV energy: the rotary-wing propulsion model of Zeng, Xu, Zhang (IEEE TWC 2019), the paper's
printed model as an option, UAV types and a battery meter (paper eqs. EC, EC_cmp, EC_comm, EC_fly, BR).

Default flight power (``model="zeng"``), V the horizontal speed:

    P(V) = P0 (1 + 3 V^2 / U_tip^2) + P_i (sqrt(1 + V^4 / (4 v0^4)) - V^2 / (2 v0^2))^(1/2)
           + d0 rho s A V^3 / 2 + W max(v_z, 0)

with P0 = delta/8 rho s A Omega^3 R^3, P_i = (1 + k) W^1.5 / sqrt(2 rho A), v0 = sqrt(W / (2 rho A)).
Climbing adds W v_z; descending is taken as free (no regeneration). The model is continuous, so no
speed threshold is needed.

``model="paper"`` is the paper's piecewise form with its unit errors fixed (hover (m g)^1.5 over
sqrt(2 rho A_disc) eta; forward c1 |v|^3 + c2 v_h^2 / |v|^3 + m g max(v_z, 0), c2 = (m g)^2 /
(2 eta rho A_disc)); ``model="paper-printed"`` is the formula exactly as printed. Both are kept to
document where they break (docs/DEVIATIONS.md): no blade-profile power, an induced term that only
holds far above v0, no induced power in vertical flight, a jump at v_th.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

G = 9.80665


@dataclass(frozen=True)
class RotorParams:
    """Zeng et al. 2019 Table I rotorcraft: weight W (N), air density, rotor radius R (m), disc area A
    (m^2), blade speed Omega (rad/s), tip speed U_tip, solidity s, fuselage drag ratio d0, induced
    power correction k, profile drag coefficient delta."""

    weight_n: float = 20.0
    rho: float = 1.225
    radius_m: float = 0.4
    area_m2: float = 0.503
    omega: float = 300.0
    u_tip: float = 120.0
    solidity: float = 0.05
    d0: float = 0.6
    k: float = 0.1
    delta: float = 0.012

    @property
    def p0_w(self) -> float:
        """Blade profile power in hover."""
        return self.delta / 8.0 * self.rho * self.solidity * self.area_m2 * self.omega**3 * self.radius_m**3

    @property
    def pi_w(self) -> float:
        """Induced power in hover."""
        return (1.0 + self.k) * self.weight_n**1.5 / math.sqrt(2.0 * self.rho * self.area_m2)

    @property
    def v0(self) -> float:
        """Mean rotor induced velocity in hover (m/s)."""
        return math.sqrt(self.weight_n / (2.0 * self.rho * self.area_m2))

    @property
    def hover_w(self) -> float:
        return self.p0_w + self.pi_w


def zeng_power_w(v_h: np.ndarray, p: RotorParams = RotorParams()) -> np.ndarray:
    """Level-flight propulsion power (W) at horizontal speed ``v_h`` (Zeng 2019 eq. 12)."""
    v = np.abs(np.asarray(v_h, float))
    v0 = p.v0
    blade = p.p0_w * (1.0 + 3.0 * v**2 / p.u_tip**2)
    induced = p.pi_w * np.sqrt(np.sqrt(1.0 + v**4 / (4.0 * v0**4)) - v**2 / (2.0 * v0**2))
    parasite = 0.5 * p.d0 * p.rho * p.solidity * p.area_m2 * v**3
    return blade + induced + parasite


def _golden_min(f, lo: float, hi: float, tol: float = 1e-7) -> float:
    r = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = lo, hi
    c, d = b - r * (b - a), a + r * (b - a)
    while b - a > tol:
        if f(c) < f(d):
            b = d
        else:
            a = c
        c, d = b - r * (b - a), a + r * (b - a)
    return 0.5 * (a + b)


def max_endurance_speed(p: RotorParams = RotorParams()) -> float:
    """Speed minimising power, V_me (m/s)."""
    return _golden_min(lambda v: float(zeng_power_w(v, p)), 0.0, 60.0)


def max_range_speed(p: RotorParams = RotorParams()) -> float:
    """Speed minimising energy per metre P(V)/V, V_mr (m/s)."""
    return _golden_min(lambda v: float(zeng_power_w(v, p)) / v, 0.5, 60.0)


@dataclass(frozen=True)
class PaperParams:
    """Parameters of the paper's printed model: mass, rotors, efficiency eta, drag coefficient C_d,
    body surface A_surf (m^2), speed threshold v_th (the paper gives none)."""

    mass_kg: float = 2.0
    n_rotors: int = 4
    rotor_radius_m: float = 0.12
    eta: float = 0.7
    drag_coeff: float = 1.0
    surface_m2: float = 0.05
    v_th: float = 1.0
    rho: float = 1.225

    @property
    def disc_m2(self) -> float:
        return self.n_rotors * math.pi * self.rotor_radius_m**2

    @property
    def a_uav_m2(self) -> float:
        """A_UAV = A_surf + n pi R^2 as printed."""
        return self.surface_m2 + self.disc_m2

    @property
    def c1(self) -> float:
        """c1 = rho A_UAV C_d / 2 (as printed)."""
        return 0.5 * self.rho * self.a_uav_m2 * self.drag_coeff


def paper_power_w(v: np.ndarray, p: PaperParams = PaperParams(), printed: bool = False) -> np.ndarray:
    """The paper's flight power for velocities ``v`` (..., 3): unit-corrected, or exactly as printed."""
    v = np.asarray(v, float)
    speed = np.linalg.norm(v, axis=-1)
    vh2 = v[..., 0] ** 2 + v[..., 1] ** 2
    m, g, rho, eta = p.mass_kg, G, p.rho, p.eta
    safe = np.maximum(speed, 1e-12)
    if printed:
        hover = m * g**1.5 / (math.sqrt(2.0 * rho * p.a_uav_m2) * eta)
        c2 = m**2 / (eta * rho * p.n_rotors * math.pi * p.rotor_radius_m**2)
        fwd = p.c1 * speed**2 + c2 * vh2 / safe**3 + m * g * speed
    else:
        w = m * g
        hover = w**1.5 / (math.sqrt(2.0 * rho * p.disc_m2) * eta)
        c2 = w**2 / (2.0 * eta * rho * p.disc_m2)
        fwd = p.c1 * speed**3 + c2 * vh2 / safe**3 + w * np.maximum(v[..., 2], 0.0)
    return np.where(speed < p.v_th, hover, fwd)


@dataclass(frozen=True)
class UavType:
    """Energy-relevant parameters of a UAV type (see :data:`UAV_TYPES`)."""

    name: str
    rotor: RotorParams = field(default_factory=RotorParams)
    paper: PaperParams = field(default_factory=PaperParams)
    battery_wh: float = 100.0
    compute_power_w: float = 10.0
    v_max_h: float = 20.0
    v_max_z: float = 5.0

    @property
    def mass_kg(self) -> float:
        return self.rotor.weight_n / G

    @property
    def battery_j(self) -> float:
        return self.battery_wh * 3600.0


#: known UAV types by ``[uavs] type``. ``quad-2kg``: Zeng's 20 N rotorcraft (2.04 kg), 100 Wh battery
#: (about 35 min of hover), 10 W on-board MEC computer.
UAV_TYPES: dict[str, UavType] = {
    "quad-2kg": UavType("quad-2kg"),
    "quad-2kg-200wh": UavType("quad-2kg-200wh", battery_wh=200.0),
}


def uav_type(name: str) -> UavType:
    """The UAV type called ``name``; ValueError naming the known ones otherwise."""
    try:
        return UAV_TYPES[name]
    except KeyError:
        raise ValueError(f"unknown UAV type {name!r}; known: {sorted(UAV_TYPES)}") from None


def flight_power_w(v: np.ndarray, t: UavType, model: str = "zeng") -> np.ndarray:
    """Flight power (W) for velocities ``v`` (..., 3) of a UAV type; ``model``: zeng | paper | paper-printed."""
    v = np.asarray(v, float)
    if model == "zeng":
        return zeng_power_w(np.hypot(v[..., 0], v[..., 1]), t.rotor) + t.rotor.weight_n * np.maximum(v[..., 2], 0.0)
    if model == "paper":
        return paper_power_w(v, t.paper)
    if model == "paper-printed":
        return paper_power_w(v, t.paper, printed=True)
    raise ValueError(f"unknown flight power model {model!r}; expected zeng, paper or paper-printed")


class EnergyMeter:
    """Cumulative energy per UAV: EC = EC_cmp + EC_comm + EC_fly (J), battery BR = BC - EC.

    :meth:`step` integrates over a tick of ``dt_s`` with constant velocity and powers (rectangle rule,
    exact for piecewise-constant inputs). ``comm_power_w`` is the radio power of the tick: the paper's
    Pw_ut + Pw_ur (transmit power actually used plus the received signal power).
    """

    def __init__(self, n: int, t: UavType, model: str = "zeng"):
        flight_power_w(np.zeros((1, 3)), t, model)  # validate the model name
        self.type = t
        self.model = model
        self.ec_cmp = np.zeros(n)
        self.ec_comm = np.zeros(n)
        self.ec_fly = np.zeros(n)

    @property
    def ec_j(self) -> np.ndarray:
        return self.ec_cmp + self.ec_comm + self.ec_fly

    @property
    def battery_j(self) -> np.ndarray:
        """Remaining battery BR (J); negative once depleted."""
        return self.type.battery_j - self.ec_j

    @property
    def soc(self) -> np.ndarray:
        """State of charge BR / BC, clipped to [0, 1]."""
        return np.clip(self.battery_j / self.type.battery_j, 0.0, 1.0)

    @property
    def depleted(self) -> np.ndarray:
        return self.battery_j <= 0.0

    def step(self, v: np.ndarray, dt_s: float, comm_power_w: np.ndarray | float = 0.0,
             active: np.ndarray | None = None) -> np.ndarray:
        """Add one tick for velocities ``v`` (n, 3); ``active`` masks UAVs that consume (default all).
        Returns the tick's energy (n,) in J."""
        if dt_s < 0:
            raise ValueError("dt_s must be >= 0")
        on = 1.0 if active is None else np.asarray(active, float)
        fly = flight_power_w(v, self.type, self.model) * dt_s * on
        cmp = self.type.compute_power_w * dt_s * on
        comm = np.maximum(np.asarray(comm_power_w, float), 0.0) * dt_s * on
        self.ec_fly = self.ec_fly + fly
        self.ec_cmp = self.ec_cmp + cmp
        self.ec_comm = self.ec_comm + comm
        return fly + cmp + comm

    def recharge(self, mask: np.ndarray) -> None:
        """Full battery for UAVs in ``mask`` (a fresh UAV from the docking station)."""
        m = np.asarray(mask, bool)
        for a in (self.ec_cmp, self.ec_comm, self.ec_fly):
            a[m] = 0.0
