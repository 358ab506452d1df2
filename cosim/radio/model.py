"""The per-tick radio model of the urban application: UAV-BS SINR and UAV-IoT links over a DSM.

Build a :class:`RadioModel` once per world (it precomputes the antenna frames and one LoS slope map
per static endpoint: cell sites and ground devices), then call :meth:`RadioModel.step` every tick
with the UAV and pedestrian-device positions. Everything is numpy, vectorised over UAVs x links.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from cosim.radio.antenna import PanelSpec, SectorAntennas
from cosim.radio.links import (
    associate,
    capacity_bps,
    dbm_to_mw,
    iot_sinr,
    lin_to_db,
    noise_dbm,
    serving_sinr,
)
from cosim.radio.los import SlopeMap
from cosim.radio.params import RadioParams
from cosim.radio.pathloss import AERIAL_MIN_H, ShadowFading, aerial_pathloss_db, pathloss_db, shadow_sigma_db
from cosim.radio.qos import ServiceProcess
from cosim.radio.walk import CellWalker
from cosim.world.dsm import DSM


@dataclass
class RadioTick:
    """All link quantities of one tick. Devices are the GDs (first ``n_gd``) then the PDs."""

    # UAV <-> BS antennas, (n_uav, n_ant)
    bs_los: np.ndarray
    bs_pathloss_db: np.ndarray
    bs_gain_dbi: np.ndarray
    bs_rx_dbm: np.ndarray
    serving: np.ndarray  # (n_uav,) antenna index
    sinr_ub_db: np.ndarray  # (n_uav,)
    # UAV <-> IoT devices, (n_uav, n_dev)
    dev_los: np.ndarray
    dev_pathloss_db: np.ndarray
    dev_rx_dbm: np.ndarray  # uplink power received at the UAV from each device at Pw_it (-inf if absent)
    dev_active: np.ndarray  # (n_dev,)
    # the m connected devices per UAV, strongest first, (n_uav, m)
    connected: np.ndarray  # device index, -1 where unused
    connected_mask: np.ndarray
    split: np.ndarray  # power split delta actually applied (0 on unused slots)
    link_pathloss_db: np.ndarray
    link_sinr_db: np.ndarray  # -inf on unused slots
    capacity_bps: np.ndarray
    service: np.ndarray  # service type of the connected device (-1 unused)
    qos: np.ndarray  # utility in [0, 1) per link (0 unused)
    interference_dbm: np.ndarray  # (n_uav,) IoT interference at each UAV

    @property
    def qos_total(self) -> np.ndarray:
        """(n_uav,) sum of the link utilities (the paper's Q_S per UAV)."""
        return self.qos.sum(axis=1)


class RadioModel:
    """UAV radio links over a DSM (see the module doc).

    Static inputs: ``antenna_xyz_m`` (n_ant, 3) with compass boresights ``antenna_azimuth_deg``
    (n_ant,) and ``downtilt_deg``; ground devices ``gd_xyz_m`` (n_gd, 3); ``n_pd`` pedestrian-device
    slots. ``region_m`` (x_min, y_min, x_max, y_max) bounds where the slope maps are kept (the UAV
    task box, default the whole DSM); UAVs outside it fall back to ray marching. ``rng`` seeds the
    service-type process and the optional shadow fading. ``slope_map`` reuses the LoS maps of an
    earlier model of the same world (:attr:`slopes`; its endpoints are the unique antenna
    positions, then the GDs).
    """

    def __init__(self, dsm: DSM, antenna_xyz_m: np.ndarray, antenna_azimuth_deg: np.ndarray, gd_xyz_m: np.ndarray,
                 n_pd: int, params: RadioParams | None = None, *, downtilt_deg: float | np.ndarray = 0.0,
                 region_m: tuple[float, float, float, float] | None = None, rng: np.random.Generator | None = None,
                 services: ServiceProcess | None = None, slope_map: SlopeMap | None = None):
        self.dsm = dsm
        self.params = p = params or RadioParams()
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.antennas = SectorAntennas(antenna_xyz_m, antenna_azimuth_deg, downtilt_deg,
                                       PanelSpec(p.panel_rows, p.panel_cols, etilt_deg=p.etilt_deg))
        self.n_ant = len(self.antennas)
        self.gd_xyz_m = np.ascontiguousarray(np.asarray(gd_xyz_m, float).reshape(-1, 3))
        self.n_gd = len(self.gd_xyz_m)
        self.n_pd = int(n_pd)
        self.n_dev = self.n_gd + self.n_pd
        # co-site sectors share one LoS map
        sites, self._ant_site = np.unique(self.antennas.xyz_m, axis=0, return_inverse=True)
        self._ant_site = self._ant_site.reshape(-1)
        self.n_site = len(sites)
        static = np.concatenate([sites, self.gd_xyz_m])
        if slope_map is None:
            slope_map = SlopeMap(dsm, static, region_m)
        elif slope_map.dsm is not dsm or not np.array_equal(slope_map.endpoints_m, static):
            raise ValueError("slope_map was built for another DSM or other static endpoints (see static_endpoints)")
        self.slopes = slope_map
        self.walker = CellWalker(dsm)
        # heights above ground of the static ends (the 38.901 fallback needs h_BS)
        ant = self.antennas.xyz_m
        self._h_ant = ant[:, 2] - dsm.ground_at(ant[:, 0], ant[:, 1], 0.0)
        self._h_gd = self.gd_xyz_m[:, 2] - dsm.ground_at(self.gd_xyz_m[:, 0], self.gd_xyz_m[:, 1], 0.0)
        self.services = services or ServiceProcess(self.n_dev, self.rng)
        if len(self.services.types) != self.n_dev:
            raise ValueError("services must cover n_gd + n_pd devices")
        self.noise_dbm = noise_dbm(p.bandwidth_hz, p.noise_figure_db)
        self._gflat = dsm.ground_m.ravel()
        self._gx0, self._gy0, self._ginv = float(dsm.x0_m), float(dsm.y0_m), 1.0 / float(dsm.res_m)
        self._witness: np.ndarray | None = None
        self._shadow: ShadowFading | None = None
        self._last_uav: np.ndarray | None = None
        self._last_pd: np.ndarray | None = None

    def _ground(self, p: np.ndarray) -> np.ndarray:
        """Ground height under points (nearest cell; 0 off the grid)."""
        out = np.empty(len(p))
        _ground_at(self._gflat, self.dsm.shape[1], self.dsm.shape[0], self._gx0, self._gy0, self._ginv,
                   np.ascontiguousarray(p, float), out)
        return out

    # -- LoS ------------------------------------------------------------------------------------

    def los(self, uav_xyz_m: np.ndarray, pd_xyz_m: np.ndarray, pd_mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(BS LoS (n_uav, n_ant), device LoS (n_uav, n_dev)) for this tick (absent PDs: False)."""
        uav = np.asarray(uav_xyz_m, float).reshape(-1, 3)
        n_uav = len(uav)
        los_s, inside = self.slopes.los(uav)
        if not inside.all():  # UAVs off the map block: march those links
            out = ~inside
            e = self.slopes.endpoints_m
            a = np.repeat(e[None], out.sum(), axis=0).reshape(-1, 3)
            b = np.repeat(uav[out][:, None], len(e), axis=1).reshape(-1, 3)
            los_s[out] = self.walker.los(a, b).reshape(-1, len(e))
        bs_los = los_s[:, self._ant_site]
        dev_los = np.zeros((n_uav, self.n_dev), bool)
        dev_los[:, : self.n_gd] = los_s[:, self.n_site:]
        mask = np.asarray(pd_mask, bool).reshape(self.n_pd)
        if self.n_pd and mask.any():
            if self._witness is None or self._witness.shape[0] != n_uav:
                self._witness = np.full((n_uav, self.n_pd), np.nan)
            pd = np.asarray(pd_xyz_m, float).reshape(self.n_pd, 3)
            self.walker.los_pairs(pd, np.flatnonzero(mask), uav, self._witness, dev_los, self.n_gd)
        return bs_los, dev_los

    # -- one tick -------------------------------------------------------------------------------

    def step(self, uav_xyz_m: np.ndarray, pd_xyz_m: np.ndarray | None = None, pd_mask: np.ndarray | None = None,
             split: np.ndarray | None = None, advance_services: bool = True) -> RadioTick:
        """All link quantities for UAVs (n_uav, 3) and PD slots (n_pd, 3) with ``pd_mask`` (n_pd,).

        ``split`` (n_uav, m) is the power split delta for the connected slots, strongest first
        (default: epsilon shared equally by the connected devices); it is used as given (the actor's
        softmax output, sum <= epsilon), see :func:`cosim.radio.links.power_split`.
        """
        p = self.params
        uav = np.asarray(uav_xyz_m, float).reshape(-1, 3)
        n_uav = len(uav)
        if pd_xyz_m is None:
            pd_xyz_m = np.zeros((self.n_pd, 3))
        pd = np.asarray(pd_xyz_m, float).reshape(self.n_pd, 3)
        pd_mask = np.ones(self.n_pd, bool) if pd_mask is None else np.asarray(pd_mask, bool).reshape(self.n_pd)
        if advance_services:
            self.services.step()
        bs_los, dev_los = self.los(uav, pd, pd_mask)
        h_ut = uav[:, 2] - self._ground(uav)
        # geometry: antennas (gain from the panel frames) and devices; one path-loss call for both link sets,
        # d3 (n_uav, n_ant + n_dev)
        gain_bs, d3_bs = self.antennas.gain_and_distance(uav)
        d3 = np.empty((n_uav, self.n_ant + self.n_dev))
        d3[:, : self.n_ant] = d3_bs
        d2sq_dev = np.empty((n_uav, self.n_dev))
        _device_distances(np.ascontiguousarray(uav), self.gd_xyz_m, np.ascontiguousarray(pd), d2sq_dev, d3,
                          self.n_ant)
        los = np.concatenate([bs_los, dev_los], axis=1)
        if np.all(h_ut > AERIAL_MIN_H[p.pathloss]):
            pl = aerial_pathloss_db(d3, h_ut[:, None], p.carrier_ghz, los, p.pathloss)
        else:  # low flight: the 38.901 ground model needs d2D and the other end's height above ground
            d2_bs = np.hypot(uav[:, None, 0] - self.antennas.xyz_m[None, :, 0],
                             uav[:, None, 1] - self.antennas.xyz_m[None, :, 1])
            d2 = np.concatenate([d2_bs, np.sqrt(d2sq_dev)], axis=1)
            h_dev = np.concatenate([self._h_gd, pd[:, 2] - self._ground(pd)])
            h_other = np.concatenate([self._h_ant, h_dev])[None, :]
            pl = pathloss_db(d2, d3, h_other, h_ut[:, None], p.carrier_ghz, los, p.pathloss)
        if p.shadowing:
            pl = pl + self._shadowing(uav, pd, h_ut, los)
        pl_bs, pl_dev = pl[:, : self.n_ant], pl[:, self.n_ant:]
        # UAV <- BS downlink
        rx_bs = p.bs_tx_power_dbm + gain_bs + p.uav_antenna_gain_dbi - pl_bs
        serving, sinr_ub = serving_sinr(rx_bs, self.noise_dbm)
        # UAV <- IoT uplink powers, association, split, SINR, capacity, QoS
        active = np.concatenate([np.ones(self.n_gd, bool), pd_mask])
        g_dev = p.uav_antenna_gain_dbi + p.iot_antenna_gain_dbi - pl_dev
        rx_dev = np.where(active[None, :], p.iot_tx_power_dbm + g_dev, -np.inf)
        conn, cmask = associate(rx_dev, active, p.m_devices)
        if split is None:  # epsilon shared equally by the connected devices
            delta = cmask * (p.power_budget / np.maximum(cmask.sum(axis=1, keepdims=True), 1))
        else:
            delta = np.where(cmask, np.asarray(split, float).reshape(n_uav, p.m_devices), 0.0)
        return self._iot(g_dev, pl_dev, conn, cmask, delta, active,
                         dict(bs_los=bs_los, bs_pathloss_db=pl_bs, bs_gain_dbi=gain_bs, bs_rx_dbm=rx_bs,
                              serving=serving, sinr_ub_db=lin_to_db(sinr_ub), dev_los=dev_los,
                              dev_pathloss_db=pl_dev, dev_rx_dbm=rx_dev, dev_active=active))

    def _iot(self, g_dev: np.ndarray, pl_dev: np.ndarray, conn: np.ndarray, cmask: np.ndarray, delta: np.ndarray,
             active: np.ndarray, rest: dict) -> RadioTick:
        p = self.params
        sinr, interf = iot_sinr(g_dev, conn, cmask, delta, active, p.uav_tx_power_dbm, p.iot_tx_power_dbm,
                                self.noise_dbm)
        cap = capacity_bps(sinr, p.bandwidth_hz)  # 0 on unused slots (their SINR is 0)
        if self.n_dev == 0:
            pl_dev = np.full((len(conn), 1), np.nan)
        col = np.where(cmask, conn, 0)
        rows = np.arange(len(conn))[:, None]
        types = self.services.types if self.n_dev else np.zeros(1, np.int64)
        service = np.where(cmask, types[col], -1)
        qos = self.services.utility(cap, col) * cmask if self.n_dev else np.zeros(cap.shape)
        return RadioTick(**rest, connected=conn, connected_mask=cmask, split=delta,
                         link_pathloss_db=np.where(cmask, pl_dev[rows, col], np.nan),
                         link_sinr_db=lin_to_db(sinr), capacity_bps=cap,
                         service=service, qos=qos, interference_dbm=lin_to_db(interf))

    def with_split(self, tick: RadioTick, split: np.ndarray) -> RadioTick:
        """The same tick (geometry, association) with another power split (n_uav, m)."""
        p = self.params
        g_dev = p.uav_antenna_gain_dbi + p.iot_antenna_gain_dbi - tick.dev_pathloss_db
        delta = np.where(tick.connected_mask, np.asarray(split, float).reshape(tick.connected.shape), 0.0)
        keep = {k: getattr(tick, k) for k in ("bs_los", "bs_pathloss_db", "bs_gain_dbi", "bs_rx_dbm", "serving",
                                              "sinr_ub_db", "dev_los", "dev_pathloss_db", "dev_rx_dbm", "dev_active")}
        return self._iot(g_dev, tick.dev_pathloss_db, tick.connected, tick.connected_mask, delta, tick.dev_active,
                         keep)

    def _shadowing(self, uav: np.ndarray, pd: np.ndarray, h_ut: np.ndarray, los: np.ndarray) -> np.ndarray:
        shape = los.shape
        if self._shadow is None or self._shadow.unit.shape != shape:
            self._shadow = ShadowFading(shape, self.rng, self.params.shadow_corr_m)
            moved = np.zeros(shape)
        else:
            mu = np.linalg.norm(uav - self._last_uav, axis=1)[:, None]
            mp = np.concatenate([np.zeros(self.n_ant + self.n_gd),
                                 np.linalg.norm(pd - self._last_pd, axis=1)])[None, :]
            moved = mu + mp
        self._last_uav, self._last_pd = uav.copy(), pd.copy()
        return self._shadow.step(moved, shadow_sigma_db(h_ut[:, None], los, self.params.pathloss))

    def comm_power_w(self, tick: RadioTick) -> np.ndarray:
        """(n_uav,) the paper's Pw_ut + Pw_ur for the energy model: the transmit power used (sum of the
        split times Pw_ut) plus the received signal power of the serving BS, in W."""
        p = self.params
        tx = tick.split.sum(axis=1) * 10.0 ** (0.1 * p.uav_tx_power_dbm) * 1e-3
        rx = dbm_to_mw(tick.bs_rx_dbm.max(axis=1)) * 1e-3
        return tx + rx

    def reset(self) -> None:
        """Forget per-link caches (LoS witnesses, shadowing state), e.g. at an episode start."""
        self._witness = None
        self._shadow = None
        self._last_uav = self._last_pd = None


@numba.njit(cache=True)
def _ground_at(flat: np.ndarray, nx: int, ny: int, x0: float, y0: float, inv_res: float, p: np.ndarray,
               out: np.ndarray) -> None:
    """Ground height (nearest cell of the flat (ny, nx) grid) under points, 0 off the grid."""
    for i in range(p.shape[0]):
        fx = math.floor((p[i, 0] - x0) * inv_res)
        fy = math.floor((p[i, 1] - y0) * inv_res)
        inside = fx >= 0 and fx < nx and fy >= 0 and fy < ny
        out[i] = flat[int(fy) * nx + int(fx)] if inside else 0.0


@numba.njit(cache=True)
def _device_distances(uav: np.ndarray, gd: np.ndarray, pd: np.ndarray, d2sq: np.ndarray, d3: np.ndarray,
                      off: int) -> None:
    """Squared horizontal distances (n_uav, n_dev) and 3-D distances (into ``d3[:, off:]``) from every UAV to
    the GDs then the PDs."""
    n_gd = gd.shape[0]
    for i in range(uav.shape[0]):
        for j in range(n_gd + pd.shape[0]):
            q = gd[j] if j < n_gd else pd[j - n_gd]
            dx, dy, dz = uav[i, 0] - q[0], uav[i, 1] - q[1], uav[i, 2] - q[2]
            h = dx * dx + dy * dy
            d2sq[i, j] = h
            d3[i, off + j] = math.sqrt(h + dz * dz)
