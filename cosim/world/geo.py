"""The scenario's local frame and conversions at the edges (WGS84, a raster's CRS, a SUMO network).

Inside cosim every position is in one local frame per scenario: x east, y north, z up, in metres,
with (0, 0) at the scenario origin. Horizontally it is a transverse Mercator projection centred on
the origin (scale 1), which is conformal and metric to better than 1e-5 over the few kilometres of
a city scenario; z is height above the DSM's vertical datum (the origin's ``alt_m`` shifts it).
Conversions to lon/lat, a raster's CRS and SUMO's net coordinates happen only at the edges.
"""

from __future__ import annotations

import gzip
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import pyproj

from cosim.errors import DataError

ArrayLike = np.ndarray | float


class GeoFrame:
    """Local frame centred on (lat0, lon0): ``to_local`` / ``to_wgs84`` and CRS transforms."""

    def __init__(self, lat0: float, lon0: float, alt0_m: float = 0.0):
        if not (-90.0 < lat0 < 90.0) or not (-180.0 <= lon0 <= 180.0):
            raise ValueError(f"origin out of range: lat={lat0}, lon={lon0}")
        self.lat0 = float(lat0)
        self.lon0 = float(lon0)
        self.alt0_m = float(alt0_m)
        self.crs = pyproj.CRS.from_proj4(
            f"+proj=tmerc +lat_0={self.lat0!r} +lon_0={self.lon0!r} +k=1 +x_0=0 +y_0=0 "
            "+ellps=WGS84 +units=m +no_defs"
        )
        self._to_local = pyproj.Transformer.from_crs("EPSG:4326", self.crs, always_xy=True)
        self._to_wgs = pyproj.Transformer.from_crs(self.crs, "EPSG:4326", always_xy=True)
        self._crs_cache: dict[str, tuple[pyproj.Transformer, pyproj.Transformer]] = {}

    def __repr__(self) -> str:
        return f"GeoFrame(lat0={self.lat0}, lon0={self.lon0}, alt0_m={self.alt0_m})"

    def to_local(self, lon: ArrayLike, lat: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """WGS84 lon/lat (degrees) -> local x, y (m)."""
        x, y = self._to_local.transform(np.asarray(lon, float), np.asarray(lat, float))
        return np.asarray(x), np.asarray(y)

    def to_wgs84(self, x: ArrayLike, y: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Local x, y (m) -> WGS84 lon/lat (degrees)."""
        lon, lat = self._to_wgs.transform(np.asarray(x, float), np.asarray(y, float))
        return np.asarray(lon), np.asarray(lat)

    def _transformers(self, crs: str) -> tuple[pyproj.Transformer, pyproj.Transformer]:
        if crs not in self._crs_cache:
            try:
                other = pyproj.CRS.from_user_input(crs)
            except pyproj.exceptions.CRSError as exc:
                raise ValueError(f"unknown CRS {crs!r}: {exc}") from None
            self._crs_cache[crs] = (
                pyproj.Transformer.from_crs(other, self.crs, always_xy=True),
                pyproj.Transformer.from_crs(self.crs, other, always_xy=True),
            )
        return self._crs_cache[crs]

    def from_crs(self, crs: str, x: ArrayLike, y: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Coordinates in ``crs`` (e.g. ``"EPSG:25830"``) -> local x, y."""
        fwd, _ = self._transformers(crs)
        a, b = fwd.transform(np.asarray(x, float), np.asarray(y, float))
        return np.asarray(a), np.asarray(b)

    def to_crs(self, crs: str, x: ArrayLike, y: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Local x, y -> coordinates in ``crs``."""
        _, inv = self._transformers(crs)
        a, b = inv.transform(np.asarray(x, float), np.asarray(y, float))
        return np.asarray(a), np.asarray(b)


@dataclass(frozen=True)
class SumoNetLocation:
    """A SUMO network's ``<location>``: net xy = projection(lon, lat) + netOffset.

    ``proj`` is the PROJ string of ``projParameter``; ``"!"`` means the network has no geo
    reference (netgenerate output): its coordinates are then taken as local coordinates shifted by
    ``offset_m`` (given by the scenario), never silently as lon/lat.
    """

    path: str
    net_offset: tuple[float, float]
    conv_boundary: tuple[float, float, float, float]
    orig_boundary: tuple[float, float, float, float]
    proj: str

    @property
    def georeferenced(self) -> bool:
        return self.proj.strip() not in ("!", "")

    @classmethod
    def read(cls, path: str | Path) -> SumoNetLocation:
        """Read the ``<location>`` element of a ``.net.xml`` or ``.net.xml.gz`` (streamed: the file is not
        parsed past it)."""
        path = Path(path)
        try:
            source = gzip.open(path, "rb") if path.suffix == ".gz" else open(path, "rb")  # noqa: SIM115
        except OSError as exc:
            raise DataError(f"cannot read SUMO network: {exc.strerror}", file=path) from None
        try:
            with source:
                return cls._read(path, source)
        except (ET.ParseError, EOFError, gzip.BadGzipFile) as exc:
            raise DataError(f"not a valid SUMO network (XML error: {exc})", file=path) from None
        except OSError as exc:
            raise DataError(f"cannot read SUMO network: {exc}", file=path) from None

    @classmethod
    def from_element(cls, elem: ET.Element, path: str | Path) -> SumoNetLocation:
        """From a parsed ``<location>`` element of the network ``path``."""
        a = elem.attrib
        try:
            off = tuple(float(v) for v in a["netOffset"].split(","))
            conv = tuple(float(v) for v in a["convBoundary"].split(","))
            orig = tuple(float(v) for v in a.get("origBoundary", "0,0,0,0").split(","))
        except (KeyError, ValueError) as exc:
            raise DataError(f"bad <location> element: {exc}", file=path, field="location") from None
        if len(off) != 2 or len(conv) != 4 or len(orig) != 4:
            raise DataError("bad <location> element: wrong number of values", file=path, field="location")
        return cls(str(path), off, conv, orig, a.get("projParameter", "!"))  # type: ignore[arg-type]

    @classmethod
    def _read(cls, path: Path, source) -> SumoNetLocation:
        for _event, elem in ET.iterparse(source, events=("start",)):
            if elem.tag == "location":
                return cls.from_element(elem, path)
            if elem.tag == "edge":
                break
        raise DataError("no <location> element: not a SUMO network", file=path, field="location")


class SumoFrame:
    """Conversions between a SUMO network's coordinates and the scenario's local frame."""

    def __init__(self, location: SumoNetLocation, frame: GeoFrame, offset_m: tuple[float, float] = (0.0, 0.0)):
        self.location = location
        self.frame = frame
        self.offset_m = (float(offset_m[0]), float(offset_m[1]))

    @cached_property
    def _proj(self) -> pyproj.Transformer | None:
        if not self.location.georeferenced:
            return None
        try:
            crs = pyproj.CRS.from_proj4(self.location.proj)
        except pyproj.exceptions.CRSError as exc:
            raise DataError(f"unusable projParameter {self.location.proj!r}: {exc}",
                            file=self.location.path, field="location.projParameter") from None
        return pyproj.Transformer.from_crs(crs, self.frame.crs, always_xy=True)

    @cached_property
    def _proj_inv(self) -> pyproj.Transformer | None:
        if self._proj is None:
            return None
        return pyproj.Transformer.from_crs(self.frame.crs, pyproj.CRS.from_proj4(self.location.proj),
                                           always_xy=True)

    def to_local(self, x_net: ArrayLike, y_net: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """SUMO net x, y -> local x, y."""
        xn = np.asarray(x_net, float)
        yn = np.asarray(y_net, float)
        ox, oy = self.location.net_offset
        if self._proj is None:
            return xn - ox + self.offset_m[0], yn - oy + self.offset_m[1]
        a, b = self._proj.transform(xn - ox, yn - oy)
        return np.asarray(a), np.asarray(b)

    def to_net(self, x: ArrayLike, y: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Local x, y -> SUMO net x, y."""
        x = np.asarray(x, float)
        y = np.asarray(y, float)
        ox, oy = self.location.net_offset
        if self._proj_inv is None:
            return x - self.offset_m[0] + ox, y - self.offset_m[1] + oy
        a, b = self._proj_inv.transform(x, y)
        return np.asarray(a) + ox, np.asarray(b) + oy

    def is_identity_affine(self) -> bool:
        """True when the mapping is a pure shift (ungeoreferenced net): callers may skip pyproj."""
        return self._proj is None

    def affine_to_local(self, max_error_m: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
        """An affine map (A, b) with local ~= A @ net + b over the network's boundary, for hot loops.

        Fitted by least squares on a 9x9 grid over ``convBoundary``; raises ``DataError`` if the
        worst residual on a finer check grid exceeds ``max_error_m`` (then use ``to_local``).
        """
        x0, y0, x1, y1 = self.location.conv_boundary
        pad = 50.0
        gx, gy = np.meshgrid(np.linspace(x0 - pad, x1 + pad, 9), np.linspace(y0 - pad, y1 + pad, 9))
        lx, ly = self.to_local(gx.ravel(), gy.ravel())
        design = np.column_stack([gx.ravel(), gy.ravel(), np.ones(gx.size)])
        coef, *_ = np.linalg.lstsq(design, np.column_stack([lx, ly]), rcond=None)
        a = coef[:2].T.copy()
        b = coef[2].copy()
        cx, cy = np.meshgrid(np.linspace(x0 - pad, x1 + pad, 17), np.linspace(y0 - pad, y1 + pad, 17))
        tx, ty = self.to_local(cx.ravel(), cy.ravel())
        pred = np.column_stack([cx.ravel(), cy.ravel()]) @ a.T + b
        err = float(np.max(np.hypot(pred[:, 0] - tx, pred[:, 1] - ty)))
        if err > max_error_m:
            raise DataError(f"network too large for an affine frame map ({err:.3f} m > {max_error_m} m)",
                            file=self.location.path, field="location")
        return a, b
