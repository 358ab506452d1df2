"""Link budgets, SINR and capacity (paper eqs. for SINR_U-B, Pw_U-I, SINR_U-I and C), vectorised.

Powers in dBm, gains in dBi, losses in dB; SINR returned in linear units unless named ``_db``.
Noise is thermal k_B T B at T = 290 K (-173.98 dBm/Hz) plus the receiver noise figure.
"""

from __future__ import annotations

import numba
import numpy as np

K_BOLTZMANN = 1.380649e-23
T_NOISE_K = 290.0
#: thermal noise density at 290 K, dBm/Hz (-173.975)
NOISE_DENSITY_DBM_HZ = 10.0 * np.log10(K_BOLTZMANN * T_NOISE_K) + 30.0


def noise_dbm(bandwidth_hz: float, noise_figure_db: float = 0.0) -> float:
    """Noise power k_B T B + NF in dBm (paper P_n = k_B T_K Bw, plus the noise figure)."""
    return float(NOISE_DENSITY_DBM_HZ + 10.0 * np.log10(bandwidth_hz) + noise_figure_db)


_LN10_10 = float(np.log(10.0) / 10.0)


def dbm_to_mw(p_dbm: np.ndarray) -> np.ndarray:
    """10^(p / 10)."""
    return np.exp(np.asarray(p_dbm, float) * _LN10_10)


def lin_to_db(x: np.ndarray) -> np.ndarray:
    """10 log10(x), -inf where x <= 0 (no warnings)."""
    x = np.asarray(x, float)
    out = np.full(x.shape, -np.inf)
    np.log10(x, out=out, where=x > 0)
    out *= 10.0
    return out if out.ndim else float(out)


def mw_to_dbm(p_mw: np.ndarray) -> np.ndarray:
    return lin_to_db(p_mw)


def serving_sinr(rx_dbm: np.ndarray, noise_dbm_: float) -> tuple[np.ndarray, np.ndarray]:
    """(serving index (n,), SINR (n,) linear) from received powers (n, n_ant): the strongest antenna
    serves, all others interfere (paper S_U-B, I_U-B, SINR_U-B)."""
    p = dbm_to_mw(rx_dbm)
    serving = p.argmax(axis=-1)
    s = p.max(axis=-1)
    i = p.sum(axis=-1) - s
    return serving, s / (np.maximum(i, 0.0) + 10.0 ** (0.1 * noise_dbm_))


def associate(rx_dbm: np.ndarray, active: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Per UAV, the (at most) ``m`` active devices with the strongest received power, strongest first.

    Returns (index (n_uav, m) int, -1 where unused; mask (n_uav, m) bool). Paper: {j_1..j_m} = argmax.
    Ties go to the lower index (the order of ``np.argsort(-rx, kind="stable")``, NaN last); only finite
    powers connect (a slot +inf or NaN would take stays -1, False). A compiled top-m selection.
    """
    rx = np.ascontiguousarray(rx_dbm, float)
    n_uav, n_dev = rx.shape
    idx = np.empty((n_uav, m), np.int64)
    mask = np.empty((n_uav, m), bool)
    _top_m(rx, np.ascontiguousarray(active, bool).reshape(n_dev), idx, mask)
    return idx, mask


@numba.njit(cache=True)
def _top_m(rx: np.ndarray, active: np.ndarray, idx: np.ndarray, mask: np.ndarray) -> None:
    """The m strongest finite active entries per row, strongest first, ties to the lower index, as the stable
    argsort orders them: active +inf entries come first and, not being finite, leave unused slots (-1, False)
    in front; then -1 and False where there are too few."""
    n_dev, m = rx.shape[1], idx.shape[1]
    taken = np.zeros(n_dev, np.bool_)
    for i in range(rx.shape[0]):
        taken[:] = False
        k = 0
        for j in range(n_dev):
            if k < m and active[j] and rx[i, j] == np.inf:
                idx[i, k] = -1
                mask[i, k] = False
                k += 1
        while k < m:
            best = -1
            for j in range(n_dev):
                v = rx[i, j]
                if taken[j] or not active[j] or not (-np.inf < v < np.inf):  # NaN and +-inf: never connected
                    continue
                if best < 0 or v > rx[i, best]:
                    best = j
            if best < 0:
                break
            taken[best] = True
            idx[i, k] = best
            mask[i, k] = True
            k += 1
        for kk in range(k, m):
            idx[i, kk] = -1
            mask[i, kk] = False


def power_split(logits: np.ndarray, epsilon: float = 1.0, mask: np.ndarray | None = None) -> np.ndarray:
    """delta = epsilon * softmax(logits) over the valid entries of the last axis (0 elsewhere).

    The paper's actor output: sum(delta) = epsilon (<= epsilon with masked-out slots).
    """
    z = np.asarray(logits, float)
    if mask is not None:
        z = np.where(mask, z, -np.inf)
    zmax = np.max(z, axis=-1, keepdims=True)
    zmax = np.where(np.isfinite(zmax), zmax, 0.0)
    e = np.exp(z - zmax)
    tot = e.sum(axis=-1, keepdims=True)
    return epsilon * np.divide(e, tot, out=np.zeros_like(e), where=tot > 0)


def iot_sinr(gain_db: np.ndarray, connected: np.ndarray, mask: np.ndarray, split: np.ndarray, active: np.ndarray,
             uav_tx_dbm: float, iot_tx_dbm: float, noise_dbm_: float) -> tuple[np.ndarray, np.ndarray]:
    """SINR (linear) of each UAV's connected links and the interference (mW) at each UAV.

    ``gain_db`` (n_uav, n_dev) is the channel gain G_uav + G_iot - PL. Link k of UAV i carries the
    share ``split[i, k]`` of the UAV's power ``uav_tx_dbm`` (paper Pw_ut delta_rj); the interference
    at UAV i is the sum over active devices not connected to i, each at ``iot_tx_dbm`` (paper
    I_U-I(i) = sum_j Pw_U-I(i, j) - sum_k Pw_U-I(i, j_k)).
    """
    g = dbm_to_mw(gain_db)  # linear gain, (n_uav, n_dev)
    n_uav = g.shape[0]
    if g.shape[1] == 0:
        return np.zeros(np.shape(connected)), np.zeros(n_uav)
    rows = np.arange(n_uav)[:, None]
    col = np.where(mask, connected, 0)
    g_link = g[rows, col] * mask
    act = np.asarray(active, bool)
    p_it = 10.0 ** (0.1 * iot_tx_dbm)
    total = (g @ act.astype(float)) * p_it
    own = (g_link * act[col]).sum(axis=1) * p_it
    interference = np.maximum(total - own, 0.0)
    scale = (10.0 ** (0.1 * uav_tx_dbm)) / (interference + 10.0 ** (0.1 * noise_dbm_))
    sinr = np.asarray(split, float) * g_link * scale[:, None]
    return sinr, interference


def capacity_bps(sinr: np.ndarray, bandwidth_hz: float) -> np.ndarray:
    """Shannon capacity B log2(1 + SINR) in bit/s (paper C(i, j_k, t))."""
    return bandwidth_hz * np.log2(1.0 + np.maximum(sinr, 0.0))
