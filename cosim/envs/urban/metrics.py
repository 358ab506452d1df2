"""Per-UAV episode metrics (the paper's tables report success, QoS and completion time)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from cosim.envs.urban.events import StepEvents


@dataclass
class EpisodeMetrics:
    """Per-UAV episode metrics, (n_uav,) each; ``outcome`` is "" while flying, then the event's name or "timeout"."""

    success: np.ndarray
    completion_time_s: np.ndarray  # NaN where not arrived
    qos_sum: np.ndarray
    qos_steps: np.ndarray
    energy_j: np.ndarray
    collisions: np.ndarray
    outcome: list[str]

    @classmethod
    def zeros(cls, n: int) -> EpisodeMetrics:
        return cls(np.zeros(n, bool), np.full(n, np.nan), np.zeros(n), np.zeros(n, np.int64), np.zeros(n),
                   np.zeros(n, np.int64), [""] * n)

    def record(self, flying: np.ndarray, qos: np.ndarray, ec_j: np.ndarray, ev: StepEvents, t_s: float) -> None:
        """Add one step: ``flying`` the UAVs flying at its start, ``qos`` their Q_S after it, ``ec_j`` the energy
        used so far, ``ev`` the step's events, ``t_s`` the time after it."""
        np.add(self.qos_sum, qos, out=self.qos_sum, where=flying)
        self.qos_steps += flying
        self.energy_j[:] = ec_j
        if np.count_nonzero(ev.done):  # (every event ends a flight: most steps have none)
            self.collisions += ev.crash
            for i in np.flatnonzero(ev.done).tolist():
                self.outcome[i] = ev.outcome(i)
            self.success |= ev.arrived
            self.completion_time_s[ev.arrived] = t_s

    def time_out(self) -> None:
        """The episode ended at T_end: UAVs still flying get the outcome "timeout"."""
        for i, o in enumerate(self.outcome):
            if not o:
                self.outcome[i] = "timeout"

    def summary(self) -> dict[str, Any]:
        ok = self.success
        return {
            "success_rate": float(ok.mean()),
            "completion_time_s": float(np.nanmean(self.completion_time_s)) if ok.any() else None,
            "mean_qos": float(self.qos_sum.sum() / max(self.qos_steps.sum(), 1)),
            "energy_j": float(self.energy_j.sum()),
            "collisions": int(self.collisions.sum()),
        }
