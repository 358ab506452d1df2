"""Radio parameters: the scenario's ``[radio]`` keys (docs/SCENARIO.md) plus the antenna panel."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from cosim.config import RadioSpec
from cosim.radio.pathloss import SCENARIOS

_SCENARIO = RadioSpec()


@dataclass(frozen=True)
class RadioParams:
    """Link parameters; defaults are those of docs/SCENARIO.md ``[radio]``.

    ``power_budget`` is the paper's epsilon (sum of the power split); ``m_devices`` its m. The panel
    (8 x 8 at lambda/2, optional electrical tilt ``etilt_deg`` as a zenith angle, e.g. 102) and the
    UAV / IoT antenna gains are not scenario keys. ``shadowing`` adds seeded log-normal shadow fading
    (TR 36.777 sigma, correlated over ``shadow_corr_m``).
    """

    # the scenario's [radio] keys: defaults from cosim.config.RadioSpec, the one place they are written
    carrier_ghz: float = _SCENARIO.carrier_ghz
    bandwidth_mhz: float = _SCENARIO.bandwidth_mhz
    bs_tx_power_dbm: float = _SCENARIO.bs_tx_power_dbm
    uav_tx_power_dbm: float = _SCENARIO.uav_tx_power_dbm
    iot_tx_power_dbm: float = _SCENARIO.iot_tx_power_dbm
    noise_figure_db: float = _SCENARIO.noise_figure_db
    m_devices: int = _SCENARIO.m_devices
    power_budget: float = _SCENARIO.power_budget
    pathloss: str = _SCENARIO.pathloss
    panel_rows: int = 8
    panel_cols: int = 8
    etilt_deg: float | None = None
    uav_antenna_gain_dbi: float = 0.0
    iot_antenna_gain_dbi: float = 0.0
    shadowing: bool = False
    shadow_corr_m: float = 25.0

    def __post_init__(self) -> None:
        for name in ("carrier_ghz", "bandwidth_mhz", "power_budget", "shadow_corr_m"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: expected a number > 0, got {v!r}")
        for name in ("bs_tx_power_dbm", "uav_tx_power_dbm", "iot_tx_power_dbm", "noise_figure_db",
                     "uav_antenna_gain_dbi", "iot_antenna_gain_dbi"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v)):
                raise ValueError(f"{name}: expected a finite number, got {v!r}")
        if not (isinstance(self.m_devices, int) and self.m_devices >= 1):
            raise ValueError(f"m_devices: expected an integer >= 1, got {self.m_devices!r}")
        if self.pathloss not in SCENARIOS:
            raise ValueError(f"pathloss: expected one of {SCENARIOS}, got {self.pathloss!r}")
        if self.panel_rows < 1 or self.panel_cols < 1:
            raise ValueError("panel_rows and panel_cols must be >= 1")

    @property
    def bandwidth_hz(self) -> float:
        return self.bandwidth_mhz * 1e6

    @classmethod
    def from_mapping(cls, section: Mapping[str, Any]) -> RadioParams:
        """From a ``[radio]`` table (unknown keys are an error)."""
        names = {f.name for f in fields(cls)}
        unknown = set(section) - names
        if unknown:
            raise ValueError(f"unknown radio key(s) {sorted(unknown)}")
        return cls(**dict(section))
