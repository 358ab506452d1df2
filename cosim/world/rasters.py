"""Single-band raster files without GDAL: GeoTIFF (tifffile), ESRI ASCII grid, ``.npy`` + ``.json`` sidecar.

Readers return a north-up :class:`Raster` in the file's own CRS (NaN where nodata); every bad file is
a :class:`~cosim.errors.DataError` naming it. :func:`cosim.world.dsm.load_dsm` resamples rasters onto
the scenario grid.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cosim.errors import DataError


@dataclass(frozen=True)
class Raster:
    """A single-band raster as stored: north-up, in the file's CRS, NaN where nodata.

    Pixel (row r, col c) covers x in [x_ul + c*dx, x_ul + (c+1)*dx) and y in
    (y_ul - (r+1)*dy, y_ul - r*dy].
    """

    values: np.ndarray  # (rows, cols) float32, NaN = nodata
    x_ul: float
    y_ul: float
    dx: float
    dy: float
    crs: str | None
    source: str

    @property
    def shape(self) -> tuple[int, int]:
        return self.values.shape  # type: ignore[return-value]

    def sample(self, x: np.ndarray, y: np.ndarray, method: str = "nearest") -> np.ndarray:
        """Values at points in the raster's CRS; NaN outside. ``method``: nearest or bilinear."""
        rows, cols = self.shape
        fc = (np.asarray(x, float) - self.x_ul) / self.dx
        fr = (self.y_ul - np.asarray(y, float)) / self.dy
        if method == "nearest":
            c = np.floor(fc)
            r = np.floor(fr)
            ok = (c >= 0) & (c < cols) & (r >= 0) & (r < rows)
            ci = np.clip(c, 0, cols - 1).astype(np.intp)
            ri = np.clip(r, 0, rows - 1).astype(np.intp)
            return np.where(ok, self.values[ri, ci], np.nan)
        if method != "bilinear":
            raise ValueError(f"unknown resampling method {method!r}")
        fc = fc - 0.5
        fr = fr - 0.5
        ok = (fc >= -0.5) & (fc <= cols - 0.5) & (fr >= -0.5) & (fr <= rows - 0.5)
        fc = np.clip(fc, 0, cols - 1)
        fr = np.clip(fr, 0, rows - 1)
        c0 = np.minimum(np.floor(fc).astype(np.intp), max(cols - 2, 0))
        r0 = np.minimum(np.floor(fr).astype(np.intp), max(rows - 2, 0))
        c1 = np.minimum(c0 + 1, cols - 1)
        r1 = np.minimum(r0 + 1, rows - 1)
        tc = fc - c0
        tr = fr - r0
        v = self.values
        top = v[r0, c0] * (1 - tc) + v[r0, c1] * tc
        bot = v[r1, c0] * (1 - tc) + v[r1, c1] * tc
        return np.where(ok, top * (1 - tr) + bot * tr, np.nan)


def _finite_dims(path: Path, rows: int, cols: int) -> None:
    if rows <= 0 or cols <= 0:
        raise DataError(f"raster has no pixels ({rows} x {cols})", file=path)


def read_npy(path: str | Path) -> Raster:
    """A ``.npy`` array (north-up) with a ``.json`` sidecar: ``x_ul, y_ul, dx, dy[, crs, nodata]``."""
    path = Path(path)
    side = path.with_suffix(".json")
    try:
        meta = json.loads(side.read_text())
    except FileNotFoundError:
        raise DataError("missing sidecar with the geotransform (x_ul, y_ul, dx, dy, crs)",
                        file=side) from None
    except json.JSONDecodeError as exc:
        raise DataError(f"sidecar is not valid JSON: {exc}", file=side) from None
    if not isinstance(meta, dict):
        raise DataError("sidecar must be a JSON object", file=side)
    for key in ("x_ul", "y_ul", "dx", "dy"):
        if key not in meta:
            raise DataError("missing key", file=side, field=key)
        val = meta[key]
        if isinstance(val, bool) or not isinstance(val, int | float) or not math.isfinite(val):
            raise DataError(f"expected a finite number, got {val!r}", file=side, field=key)
    for key in ("dx", "dy"):
        if meta[key] <= 0:
            raise DataError(f"expected a pixel size > 0, got {meta[key]!r}", file=side, field=key)
    unknown = set(meta) - {"x_ul", "y_ul", "dx", "dy", "crs", "nodata"}
    if unknown:
        raise DataError(f"unknown key(s) {sorted(unknown)}", file=side)
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise DataError(f"cannot read .npy array: {exc}", file=path) from None
    if arr.ndim != 2 or arr.dtype.kind not in "iuf":
        raise DataError(f"expected a 2-D numeric array, got shape {arr.shape} dtype {arr.dtype}", file=path)
    _finite_dims(path, *arr.shape)
    vals = arr.astype(np.float32)
    nodata = meta.get("nodata")
    if nodata is not None:
        vals[arr == nodata] = np.nan
    crs = meta.get("crs")
    return Raster(vals, float(meta["x_ul"]), float(meta["y_ul"]), float(meta["dx"]), float(meta["dy"]),
                  None if crs in (None, "") else str(crs), str(path))


# --- GeoTIFF (tifffile; no GDAL/rasterio) --------------------------------------------------------

_TAG_PIXEL_SCALE = 33550
_TAG_TIEPOINT = 33922
_TAG_TRANSFORM = 34264
_TAG_GEOKEYS = 34735
_TAG_GDAL_NODATA = 42113
_KEY_RASTER_TYPE = 1025  # 1 = PixelIsArea, 2 = PixelIsPoint
_KEY_GEOGRAPHIC_TYPE = 2048
_KEY_PROJECTED_TYPE = 3072


def _geokeys(raw: tuple[int, ...] | None) -> dict[int, int]:
    """Short-valued GeoKeys from GeoKeyDirectoryTag (header of 4, then 4 per key)."""
    if not raw or len(raw) < 4:
        return {}
    keys: dict[int, int] = {}
    n = raw[3]
    for i in range(n):
        k = 4 + 4 * i
        if k + 3 >= len(raw):
            break
        key, loc, _count, value = raw[k : k + 4]
        if loc == 0:
            keys[int(key)] = int(value)
    return keys


def read_geotiff(path: str | Path) -> Raster:
    """Read band 1 of a GeoTIFF: pixel scale + tie point (or the transformation matrix), GDAL_NODATA,
    EPSG from the GeoKeys, int or float samples, stripped or tiled, any compression tifffile reads."""
    import tifffile  # imported here: only this reader needs it

    path = Path(path)
    try:
        with tifffile.TiffFile(path) as tif:
            page = tif.pages[0]
            tags = page.tags
            scale = tags[_TAG_PIXEL_SCALE].value if _TAG_PIXEL_SCALE in tags else None
            tie = tags[_TAG_TIEPOINT].value if _TAG_TIEPOINT in tags else None
            mat = tags[_TAG_TRANSFORM].value if _TAG_TRANSFORM in tags else None
            nodata_tag = tags[_TAG_GDAL_NODATA].value if _TAG_GDAL_NODATA in tags else None
            keys = _geokeys(tags[_TAG_GEOKEYS].value if _TAG_GEOKEYS in tags else None)
            arr = page.asarray()
    except FileNotFoundError:
        raise DataError("file not found", file=path) from None
    except (tifffile.TiffFileError, ValueError, OSError, EOFError, IndexError, KeyError, RuntimeError) as exc:
        raise DataError(f"not a readable GeoTIFF (truncated or corrupt?): {exc}", file=path) from None
    if arr.ndim == 3:  # (samples, rows, cols) or (rows, cols, samples): take band 1
        arr = arr[0] if arr.shape[0] <= 4 and arr.shape[0] < arr.shape[-1] else arr[..., 0]
    if arr.ndim != 2 or arr.dtype.kind not in "iuf":
        raise DataError(f"expected one numeric band, got shape {arr.shape} dtype {arr.dtype}", file=path)
    _finite_dims(path, *arr.shape)
    if mat is not None:
        m = [float(v) for v in mat]
        if len(m) != 16 or m[1] != 0.0 or m[4] != 0.0:
            raise DataError("rotated/sheared ModelTransformationTag is not supported", file=path,
                            field="ModelTransformationTag")
        dx, dy, x_ul, y_ul = m[0], -m[5], m[3], m[7]
    elif scale is not None and tie is not None:
        s = [float(v) for v in scale]
        t = [float(v) for v in tie]
        if len(s) < 2 or len(t) < 6:
            raise DataError("malformed ModelPixelScaleTag/ModelTiepointTag", file=path)
        dx, dy = s[0], s[1]
        x_ul = t[3] - t[0] * dx
        y_ul = t[4] + t[1] * dy
    else:
        raise DataError("no georeference (needs ModelPixelScaleTag + ModelTiepointTag or "
                        "ModelTransformationTag)", file=path, field="ModelTiepointTag")
    if not (dx > 0 and dy > 0 and all(map(math.isfinite, (dx, dy, x_ul, y_ul)))):
        raise DataError(f"bad pixel size ({dx}, {dy}): expected positive sizes, north-up", file=path,
                        field="ModelPixelScaleTag")
    if keys.get(_KEY_RASTER_TYPE) == 2:  # PixelIsPoint: the tie point is a pixel centre
        x_ul -= dx / 2
        y_ul += dy / 2
    epsg = keys.get(_KEY_PROJECTED_TYPE) or keys.get(_KEY_GEOGRAPHIC_TYPE)
    crs = f"EPSG:{epsg}" if epsg and epsg != 32767 else None
    vals = arr.astype(np.float32)
    if nodata_tag is not None:
        text = str(nodata_tag).strip().strip("\x00")
        try:
            nodata = float(text)
        except ValueError:
            raise DataError(f"GDAL_NODATA is not a number: {text!r}", file=path, field="GDAL_NODATA") from None
        if not math.isnan(nodata):
            vals[arr == (arr.dtype.type(nodata) if arr.dtype.kind in "iu" else nodata)] = np.nan
    return Raster(vals, x_ul, y_ul, dx, dy, crs, str(path))


def write_geotiff(path: str | Path, values_north_up: np.ndarray, x_ul: float, y_ul: float, dx: float,
                  dy: float, nodata: float | None = None, epsg: int | None = None) -> None:
    """Write a one-band, deflate-compressed GeoTIFF (predictor 2/3) that :func:`read_geotiff` and GDAL read.

    Without ``epsg`` no CRS is stored: the scenario then says ``crs = "local"`` (or the CRS)."""
    import tifffile

    arr = np.ascontiguousarray(values_north_up)
    extratags = [
        (_TAG_PIXEL_SCALE, "d", 3, (float(dx), float(dy), 0.0), False),
        (_TAG_TIEPOINT, "d", 6, (0.0, 0.0, 0.0, float(x_ul), float(y_ul), 0.0), False),
    ]
    if epsg is not None:
        geographic = 4000 <= epsg < 5000
        keys = [1, 1, 0, 3,
                1024, 0, 1, 2 if geographic else 1,   # GTModelType: geographic / projected
                1025, 0, 1, 1,                        # PixelIsArea
                2048 if geographic else 3072, 0, 1, int(epsg)]
        extratags.append((_TAG_GEOKEYS, "H", len(keys), tuple(keys), False))
    if nodata is not None:
        extratags.append((_TAG_GDAL_NODATA, "s", 0, f"{nodata:g}", False))
    predictor = 3 if arr.dtype.kind == "f" else 2
    tifffile.imwrite(path, arr, compression="zlib", predictor=predictor, extratags=extratags,
                     metadata=None, photometric="minisblack")


# --- ESRI ASCII grid -----------------------------------------------------------------------------

_ASC_KEYS = {"ncols", "nrows", "xllcorner", "xllcenter", "yllcorner", "yllcenter", "cellsize", "dx", "dy",
             "nodata_value"}


def read_esri_ascii(path: str | Path) -> Raster:
    """Read an ESRI ASCII grid (``.asc``): ncols, nrows, xll{corner,center}, yll{corner,center},
    cellsize (or dx/dy), optional NODATA_value, then nrows lines of ncols values, north row first."""
    path = Path(path)
    try:
        text = path.read_text(encoding="ascii", errors="strict")
    except FileNotFoundError:
        raise DataError("file not found", file=path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"cannot read ESRI ASCII grid: {exc}", file=path) from None
    tokens = text.split()
    header: dict[str, float] = {}
    i = 0
    while i + 1 < len(tokens) and tokens[i][:1].isalpha():
        key = tokens[i].lower()
        if key not in _ASC_KEYS:
            raise DataError(f"unknown header keyword {tokens[i]!r}", file=path, field=tokens[i])
        try:
            header[key] = float(tokens[i + 1])
        except ValueError:
            raise DataError(f"header value is not a number: {tokens[i + 1]!r}", file=path,
                            field=tokens[i]) from None
        i += 2
    for key in ("ncols", "nrows"):
        if key not in header:
            raise DataError("missing header keyword", file=path, field=key)
        if header[key] != int(header[key]) or header[key] <= 0:
            raise DataError(f"expected a positive integer, got {header[key]:g}", file=path, field=key)
    if "cellsize" in header:
        dx = dy = header["cellsize"]
    elif "dx" in header and "dy" in header:
        dx, dy = header["dx"], header["dy"]
    else:
        raise DataError("missing header keyword (cellsize, or dx and dy)", file=path, field="cellsize")
    if not (dx > 0 and dy > 0):
        raise DataError(f"expected a cell size > 0, got {dx:g}", file=path, field="cellsize")
    ncols, nrows = int(header["ncols"]), int(header["nrows"])
    if "xllcorner" in header:
        x_ll = header["xllcorner"]
    elif "xllcenter" in header:
        x_ll = header["xllcenter"] - dx / 2
    else:
        raise DataError("missing header keyword (xllcorner or xllcenter)", file=path, field="xllcorner")
    if "yllcorner" in header:
        y_ll = header["yllcorner"]
    elif "yllcenter" in header:
        y_ll = header["yllcenter"] - dy / 2
    else:
        raise DataError("missing header keyword (yllcorner or yllcenter)", file=path, field="yllcorner")
    body = tokens[i:]
    if len(body) != ncols * nrows:
        raise DataError(f"expected {nrows} x {ncols} = {nrows * ncols} values, found {len(body)}", file=path)
    try:
        arr = np.array(body, dtype=np.float64).reshape(nrows, ncols)
    except ValueError as exc:
        raise DataError(f"non-numeric value in the grid: {exc}", file=path) from None
    vals = arr.astype(np.float32)
    if "nodata_value" in header:
        vals[arr == header["nodata_value"]] = np.nan
    return Raster(vals, x_ll, y_ll + nrows * dy, dx, dy, None, str(path))


def write_esri_ascii(path: str | Path, raster: Raster, nodata: float = -9999.0, fmt: str = "%.10g") -> None:
    """Write a :class:`Raster` as an ESRI ASCII grid (xllcorner form, NaN -> ``nodata``)."""
    rows, cols = raster.shape
    if raster.dx != raster.dy:
        head_size = f"dx {raster.dx!r}\ndy {raster.dy!r}\n"
    else:
        head_size = f"cellsize {raster.dx!r}\n"
    header = (f"ncols {cols}\nnrows {rows}\nxllcorner {raster.x_ul!r}\n"
              f"yllcorner {raster.y_ul - rows * raster.dy!r}\n{head_size}NODATA_value {nodata:g}\n")
    data = np.where(np.isnan(raster.values), nodata, raster.values.astype(np.float64))
    with open(path, "w", encoding="ascii") as fh:
        fh.write(header)
        np.savetxt(fh, data, fmt=fmt)


def read_raster(path: str | Path) -> Raster:
    """Dispatch on the suffix: ``.tif``/``.tiff``, ``.asc``, ``.npy`` (+ ``.json`` sidecar)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in (".tif", ".tiff"):
        return read_geotiff(path)
    if suffix == ".asc":
        return read_esri_ascii(path)
    if suffix == ".npy":
        return read_npy(path)
    raise DataError(f"unsupported raster format {suffix!r} (expected .tif, .tiff, .asc or .npy)", file=path)
