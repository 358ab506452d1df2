"""Base-station sites from OpenCellID CSV files, in the scenario's local frame.

Reads the modern export (header ``radio,mcc,net,area,cell,unit,lon,lat,range,samples,changeable,
created,updated,averageSignal``), the headerless per-country export (same columns, same order) and
gzip'd files of either. Cells are filtered by bounding box, radio type and MCC/MNC, then grouped into
sites: cells closer than ``site_merge_m`` (single linkage) are one site, placed at the mean of its
cells. Each site carries three sectors (the paper: three antennas 120 deg apart) and sits on the
DSM surface plus a mast (the paper puts BSs on rooftops).
"""

from __future__ import annotations

import csv
import gzip
import io
import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cosim.errors import DataError

OPENCELLID_COLUMNS = ("radio", "mcc", "net", "area", "cell", "unit", "lon", "lat", "range", "samples",
                      "changeable", "created", "updated", "averageSignal")
RADIO_TYPES = ("GSM", "UMTS", "CDMA", "LTE", "NR")
_REQUIRED = ("radio", "mcc", "net", "area", "cell", "lon", "lat")


@dataclass(frozen=True)
class CellTable:
    """Cells read from one OpenCellID file (valid rows only) and how many rows were skipped."""

    radio: np.ndarray  # (n,) str
    mcc: np.ndarray  # (n,) int64
    net: np.ndarray  # (n,) int64, the MNC
    area: np.ndarray  # (n,) int64, LAC/TAC
    cell: np.ndarray  # (n,) int64, CID/ECI/NCI
    lon: np.ndarray  # (n,) float64, degrees
    lat: np.ndarray  # (n,) float64, degrees
    rows: int
    skipped: int
    skipped_examples: tuple[str, ...] = ()
    source: str = ""

    def __len__(self) -> int:
        return len(self.lon)


def _open_text(path: Path) -> io.TextIOBase:
    with open(path, "rb") as fh:
        magic = fh.read(2)
    if magic == b"\x1f\x8b":
        return io.TextIOWrapper(gzip.open(path, "rb"), encoding="utf-8", errors="replace", newline="")
    return open(path, encoding="utf-8", errors="replace", newline="")


def read_opencellid(path: str | Path) -> CellTable:
    """Parse an OpenCellID CSV (plain or gzip, with or without header). Malformed rows are skipped
    and counted; a file with no parsable row at all is a ``DataError``."""
    path = Path(path)
    if not path.is_file():
        raise DataError("file not found", file=path)
    radio: list[str] = []
    ints: list[tuple[int, int, int, int]] = []
    coords: list[tuple[float, float]] = []
    rows = skipped = 0
    examples: list[str] = []
    try:
        with _open_text(path) as fh:
            reader = csv.reader(fh)
            first = next(reader, None)
            if first is None:
                raise DataError("empty file: no OpenCellID rows", file=path)
            if first and first[0].strip().lower() == "radio":
                names = [c.strip() for c in first]
                missing = [c for c in _REQUIRED if c not in names]
                if missing:
                    raise DataError(f"header lacks column(s) {missing}; expected OpenCellID columns "
                                    f"{','.join(OPENCELLID_COLUMNS)}", file=path, field="header")
                idx = [names.index(c) for c in _REQUIRED]
                ncols = len(names)
                pending: list[list[str]] = []
                line0 = 2
            else:
                idx = [OPENCELLID_COLUMNS.index(c) for c in _REQUIRED]
                ncols = len(OPENCELLID_COLUMNS)
                pending = [first]
                line0 = 1
            i_radio, i_mcc, i_net, i_area, i_cell, i_lon, i_lat = idx

            def consume(row: list[str], line: int) -> None:
                nonlocal rows, skipped
                rows += 1
                why = None
                if len(row) != ncols:
                    why = f"{len(row)} columns, expected {ncols}"
                else:
                    try:
                        r = row[i_radio].strip().upper()
                        vals = (int(row[i_mcc]), int(row[i_net]), int(row[i_area]), int(row[i_cell]))
                        lon, lat = float(row[i_lon]), float(row[i_lat])
                        if r not in RADIO_TYPES:
                            why = f"unknown radio {row[i_radio]!r}"
                        elif not (math.isfinite(lon) and math.isfinite(lat) and -180 <= lon <= 180
                                  and -90 <= lat <= 90):
                            why = f"lon/lat out of range ({lon}, {lat})"
                        elif min(vals) < 0:
                            why = "negative mcc/net/area/cell"
                    except ValueError as exc:
                        why = str(exc)
                if why is not None:
                    skipped += 1
                    if len(examples) < 3:
                        examples.append(f"line {line}: {why}")
                    return
                radio.append(r)
                ints.append(vals)
                coords.append((lon, lat))

            for k, row in enumerate(pending):
                consume(row, line0 + k)
            for k, row in enumerate(reader, start=line0 + len(pending)):
                if not row or (len(row) == 1 and not row[0].strip()):
                    continue
                consume(row, k)
    except (OSError, EOFError, gzip.BadGzipFile, csv.Error) as exc:
        raise DataError(f"cannot read OpenCellID CSV: {exc}", file=path) from None
    if rows == 0:
        raise DataError("no data rows", file=path)
    if not radio:
        raise DataError(f"no valid row among {rows} ({'; '.join(examples)})", file=path)
    iv = np.array(ints, dtype=np.int64).reshape(-1, 4)
    cv = np.array(coords, dtype=np.float64).reshape(-1, 2)
    return CellTable(np.array(radio), iv[:, 0], iv[:, 1], iv[:, 2], iv[:, 3], cv[:, 0], cv[:, 1],
                     rows, skipped, tuple(examples), str(path))


def _merge_labels(x: np.ndarray, y: np.ndarray, radius: float) -> np.ndarray:
    """Single-linkage clusters of points within ``radius`` (grid buckets + union-find)."""
    n = len(x)
    parent = np.arange(n)

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    if radius > 0 and n > 1:
        bx = np.floor(x / radius).astype(np.int64)
        by = np.floor(y / radius).astype(np.int64)
        buckets: dict[tuple[int, int], list[int]] = {}
        for i, key in enumerate(zip(bx.tolist(), by.tolist(), strict=True)):
            buckets.setdefault(key, []).append(i)
        r2 = radius * radius
        for (cx, cy), members in buckets.items():
            near = [j for dx in (-1, 0, 1) for dy in (-1, 0, 1) for j in buckets.get((cx + dx, cy + dy), ())]
            m = np.array(members)
            o = np.array(near)
            close = (x[m, None] - x[None, o]) ** 2 + (y[m, None] - y[None, o]) ** 2 <= r2
            for a, b in zip(*np.nonzero(close), strict=True):
                ra, rb = find(int(m[a])), find(int(o[b]))
                if ra != rb:
                    parent[max(ra, rb)] = min(ra, rb)
    roots = np.array([find(i) for i in range(n)])
    _, labels = np.unique(roots, return_inverse=True)
    return labels


@dataclass(frozen=True)
class CellSites:
    """BS sites (local frame) with three sectors each; antenna arrays are sector-major per site."""

    site_xyz_m: np.ndarray  # (n_site, 3): x, y, antenna height z
    site_cells: np.ndarray  # (n_site,) number of OpenCellID cells merged into the site
    site_radio: np.ndarray  # (n_site,) str, the most common radio type of its cells
    sector_azimuth_deg: np.ndarray  # (n_sector_per_site,) compass azimuths, clockwise from north
    downtilt_deg: float
    source: str
    stats: dict[str, int] = field(default_factory=dict)

    @property
    def n_sites(self) -> int:
        return len(self.site_xyz_m)

    @property
    def n_antennas(self) -> int:
        return self.n_sites * len(self.sector_azimuth_deg)

    @property
    def antenna_xyz_m(self) -> np.ndarray:
        """(n_ant, 3): antenna k belongs to site k // 3."""
        return np.repeat(self.site_xyz_m, len(self.sector_azimuth_deg), axis=0)

    @property
    def antenna_azimuth_deg(self) -> np.ndarray:
        """(n_ant,) boresight azimuths, compass degrees."""
        return np.tile(self.sector_azimuth_deg, self.n_sites).astype(np.float64)

    @property
    def antenna_site(self) -> np.ndarray:
        """(n_ant,) index of each antenna's site."""
        return np.repeat(np.arange(self.n_sites), len(self.sector_azimuth_deg))


def sites_from_cells(cells: CellTable, frame, bounds_m: tuple[float, float, float, float], *,
                     dsm=None, radio: tuple[str, ...] = (), mcc: tuple[int, ...] = (),
                     mnc: tuple[int, ...] = (), site_merge_m: float = 30.0, mast_m: float = 3.0,
                     sector_azimuths_deg: tuple[float, ...] = (30.0, 150.0, 270.0), downtilt_deg: float = 0.0,
                     max_sites: int = 0) -> CellSites:
    """Filter ``cells`` to the area ``bounds_m`` (local x_min, y_min, x_max, y_max) and the radio/MCC/MNC
    filters, group them into sites, and put each site on the DSM surface (+ ``mast_m``)."""
    x, y = frame.to_local(cells.lon, cells.lat)
    x_min, y_min, x_max, y_max = bounds_m
    keep = (x >= x_min) & (x <= x_max) & (y >= y_min) & (y <= y_max)
    n_area = int(keep.sum())
    if radio:
        keep &= np.isin(cells.radio, [r.upper() for r in radio])
    if mcc:
        keep &= np.isin(cells.mcc, list(mcc))
    if mnc:
        keep &= np.isin(cells.net, list(mnc))
    n_kept = int(keep.sum())
    stats = {"rows": cells.rows, "skipped": cells.skipped, "cells_in_area": n_area, "cells_used": n_kept}
    if n_kept == 0:
        why = "no cell lies in the scenario area" if n_area == 0 else \
            f"{n_area} cells lie in the area but none passes the radio/mcc/mnc filters"
        raise DataError(f"no usable cell site: {why} (read {cells.rows} rows, skipped {cells.skipped})",
                        file=cells.source)
    kx, ky, kr = x[keep], y[keep], cells.radio[keep]
    labels = _merge_labels(kx, ky, site_merge_m)
    n_site = int(labels.max()) + 1
    counts = np.bincount(labels, minlength=n_site)
    sx = np.bincount(labels, weights=kx, minlength=n_site) / counts
    sy = np.bincount(labels, weights=ky, minlength=n_site) / counts
    site_radio = np.array([Counter(kr[labels == s].tolist()).most_common(1)[0][0] for s in range(n_site)])
    order = np.lexsort((sy, sx))  # deterministic site order: by x then y
    if max_sites and n_site > max_sites:
        cx, cy = (x_min + x_max) / 2, (y_min + y_max) / 2
        order = order[np.argsort(np.hypot(sx[order] - cx, sy[order] - cy), kind="stable")[:max_sites]]
        order = order[np.lexsort((sy[order], sx[order]))]
    sx, sy, counts, site_radio = sx[order], sy[order], counts[order], site_radio[order]
    ground = np.zeros_like(sx) if dsm is None else dsm.surface_at(sx, sy, outside=np.nan)
    if np.isnan(ground).any():
        ground = np.where(np.isnan(ground), np.nanmin(dsm.surface_m), ground)
    xyz = np.column_stack([sx, sy, ground + mast_m])
    stats["sites"] = len(sx)
    return CellSites(xyz, counts, site_radio, np.asarray(sector_azimuths_deg, float), float(downtilt_deg),
                     cells.source, stats)


def write_opencellid(path: str | Path, lon: np.ndarray, lat: np.ndarray, *, radio: str = "LTE", mcc: int = 901,
                     net: int = 70, area: int = 1, cell: np.ndarray | None = None, created: int = 0) -> None:
    """Write cells in OpenCellID's modern CSV format (for generated scenarios)."""
    lon = np.asarray(lon, float)
    lat = np.asarray(lat, float)
    cell = np.arange(len(lon)) if cell is None else np.asarray(cell)
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(OPENCELLID_COLUMNS)
        for lo, la, c in zip(lon, lat, cell, strict=True):
            w.writerow([radio, mcc, net, area, int(c), 0, f"{lo:.6f}", f"{la:.6f}", 1000, 1, 1, created, created, 0])
