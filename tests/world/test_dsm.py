"""DSM readers and resampling: synthetic files written by independent code paths, the real Bilbao rasters."""

from __future__ import annotations

import json

import numpy as np
import pytest
import tifffile

from cosim.errors import DataError
from cosim.world.dsm import DSM, load_dsm
from cosim.world.geo import GeoFrame
from cosim.world.rasters import (
    read_esri_ascii,
    read_geotiff,
    read_npy,
    read_raster,
    write_esri_ascii,
    write_geotiff,
)
from tests.conftest import shared_file

FRAME = GeoFrame(43.3, -2.95)


def _tiff_raw(path, arr, tags, **kw):
    """Write a GeoTIFF with tifffile directly (not through our writer)."""
    tifffile.imwrite(path, arr, extratags=tags, photometric="minisblack", metadata=None, **kw)


def test_geotiff_tiepoint_scale_nodata_epsg(tmp_path):
    arr = np.arange(12, dtype=np.int16).reshape(3, 4)
    arr[1, 2] = -32767
    keys = (1, 1, 0, 3, 1024, 0, 1, 1, 1025, 0, 1, 1, 3072, 0, 1, 25830)
    tags = [(33550, "d", 3, (2.0, 3.0, 0.0), False), (33922, "d", 6, (0, 0, 0, 1000.0, 5000.0, 0), False),
            (34735, "H", len(keys), keys, False), (42113, "s", 0, "-32767", False)]
    _tiff_raw(tmp_path / "a.tif", arr, tags, compression="zlib")
    r = read_geotiff(tmp_path / "a.tif")
    assert r.crs == "EPSG:25830"
    assert (r.x_ul, r.y_ul, r.dx, r.dy) == (1000.0, 5000.0, 2.0, 3.0)
    assert np.isnan(r.values[1, 2]) and np.isnan(r.values).sum() == 1
    assert r.values[2, 3] == 11
    # pixel (row 2, col 3) covers x in [1006, 1008), y in (4991, 4994]
    assert r.sample(np.array([1007.0]), np.array([4992.0]))[0] == 11
    assert np.isnan(r.sample(np.array([999.0]), np.array([4992.0]))[0])


def test_geotiff_tiled_lzw_float_pixel_is_point(tmp_path):
    rng = np.random.default_rng(0)
    arr = rng.uniform(0, 50, (130, 70)).astype(np.float32)
    keys = (1, 1, 0, 2, 1025, 0, 1, 2, 3072, 0, 1, 32630)
    tags = [(33550, "d", 3, (1.0, 1.0, 0.0), False), (33922, "d", 6, (0, 0, 0, 500.5, 900.5, 0), False),
            (34735, "H", len(keys), keys, False)]
    _tiff_raw(tmp_path / "t.tif", arr, tags, compression="lzw", tile=(32, 32))
    r = read_geotiff(tmp_path / "t.tif")
    np.testing.assert_array_equal(r.values, arr)
    assert (r.x_ul, r.y_ul) == (500.0, 901.0)  # PixelIsPoint: tie point is the centre of pixel (0, 0)
    assert r.crs == "EPSG:32630"


def test_geotiff_transformation_matrix(tmp_path):
    arr = np.ones((4, 4), np.uint8)
    m = (0.5, 0, 0, 10.0, 0, -0.5, 0, 20.0, 0, 0, 0, 0, 0, 0, 0, 1)
    _tiff_raw(tmp_path / "m.tif", arr, [(34264, "d", 16, m, False)])
    r = read_geotiff(tmp_path / "m.tif")
    assert (r.x_ul, r.y_ul, r.dx, r.dy, r.crs) == (10.0, 20.0, 0.5, 0.5, None)


def test_write_geotiff_round_trip(tmp_path):
    arr = np.random.default_rng(1).integers(0, 400, (50, 60)).astype(np.int16)
    write_geotiff(tmp_path / "w.tif", arr, 100.0, 300.0, 1.5, 1.5, nodata=-1, epsg=25830)
    r = read_geotiff(tmp_path / "w.tif")
    np.testing.assert_array_equal(r.values, arr.astype(np.float32))
    assert (r.x_ul, r.y_ul, r.dx, r.crs) == (100.0, 300.0, 1.5, "EPSG:25830")
    with tifffile.TiffFile(tmp_path / "w.tif") as t:
        assert t.pages[0].compression == 8  # deflate


def test_ascii_corner_and_center_forms_agree(tmp_path):
    body = "1 2 3\n4 -9999 6\n"
    (tmp_path / "c.asc").write_text(f"ncols 3\nnrows 2\nxllcorner 10\nyllcorner 20\ncellsize 2\n"
                                    f"NODATA_value -9999\n{body}")
    (tmp_path / "m.asc").write_text(f"NCOLS 3\nNROWS 2\nXLLCENTER 11\nYLLCENTER 21\nCELLSIZE 2\n"
                                    f"NODATA_VALUE -9999\n{body}")
    a, b = read_esri_ascii(tmp_path / "c.asc"), read_esri_ascii(tmp_path / "m.asc")
    for r in (a, b):
        assert (r.x_ul, r.y_ul, r.dx) == (10.0, 24.0, 2.0)
        assert r.values[0, 0] == 1 and np.isnan(r.values[1, 1])
    # north row first: the value 4 sits in the southern row, x in [10, 12), y in [20, 22)
    assert a.sample(np.array([11.0]), np.array([21.0]))[0] == 4


def test_npy_sidecar_round_trip(tmp_path):
    surf = np.random.default_rng(2).uniform(0, 30, (40, 50)).astype(np.float32)
    DSM(surf, np.zeros_like(surf), 5.0, 7.0, 2.0).save_npy(tmp_path / "d.npy")
    r = read_npy(tmp_path / "d.npy")
    assert r.crs == "local" and (r.x_ul, r.y_ul, r.dx) == (5.0, 7.0 + 80.0, 2.0)
    dsm = load_dsm(tmp_path / "d.npy", FRAME, (5.0, 7.0, 105.0, 87.0), 2.0)
    np.testing.assert_array_equal(dsm.surface_m, surf)


def test_normalised_plus_dem_on_different_grids(tmp_path):
    # DEM: plane z = 0.1 x + 5 at 5 m pixels; nDSM: one 12 m block at 1 m pixels; both in local metres
    xs = np.arange(0, 200, 5.0) + 2.5
    ys = np.arange(200, 0, -5.0) - 2.5
    dem = (0.1 * xs[None, :] + 5 + 0 * ys[:, None]).astype(np.float32)
    np.save(tmp_path / "dem.npy", dem)
    (tmp_path / "dem.json").write_text(json.dumps({"x_ul": 0, "y_ul": 200, "dx": 5, "dy": 5, "crs": "local"}))
    nd = np.zeros((200, 200), np.float32)
    nd[50:80, 100:140] = 12.0  # north-up rows 50..79 = y in (120, 150]
    np.save(tmp_path / "nd.npy", nd)
    (tmp_path / "nd.json").write_text(json.dumps({"x_ul": 0, "y_ul": 200, "dx": 1, "dy": 1, "crs": "local"}))
    dsm = load_dsm(tmp_path / "nd.npy", FRAME, (0, 0, 200, 200), 1.0, kind="normalised", dem=tmp_path / "dem.npy")
    x = np.array([20.0, 120.0, 120.0])
    y = np.array([20.0, 135.0, 50.0])
    np.testing.assert_allclose(dsm.ground_at(x, y), 0.1 * x + 5, atol=0.06)
    np.testing.assert_allclose(dsm.surface_at(x, y) - dsm.ground_at(x, y), [0, 12, 0], atol=1e-4)
    assert dsm.building_mask.sum() == 30 * 40


def test_surface_at_is_vectorised_and_nan_outside():
    surf = np.arange(6, dtype=np.float32).reshape(2, 3)
    dsm = DSM(surf, np.zeros_like(surf), 0.0, 0.0, 10.0)
    out = dsm.surface_at(np.array([5.0, 25.0, 31.0, 5.0]), np.array([5.0, 15.0, 5.0, -1.0]))
    np.testing.assert_array_equal(out[:2], [0.0, 5.0])
    assert np.isnan(out[2:]).all()
    edge = dsm.surface_at(np.array([31.0, 5.0]), np.array([5.0, -1.0]), outside=None)
    np.testing.assert_array_equal(edge, [2.0, 0.0])  # the nearest edge cells
    assert dsm.extent == (0.0, 0.0, 30.0, 20.0)


def test_bilbao_tif_and_asc_give_the_same_heights(tmp_path):
    bdsm = shared_file("dsm/bilbao/BDSM.tif")
    dem = shared_file("dsm/bilbao/DEM.tif")
    r = read_geotiff(bdsm)
    assert r.shape == (1359, 1359) and r.crs == "EPSG:25830"
    assert abs(r.dx - 2.502) < 1e-3
    write_esri_ascii(tmp_path / "bdsm.asc", r)
    lon, lat = FRAME.to_wgs84(0, 0)
    # centre the scenario on the raster
    import pyproj

    lon, lat = pyproj.Transformer.from_crs("EPSG:25830", "EPSG:4326", always_xy=True).transform(
        r.x_ul + 1700, r.y_ul - 1700)
    frame = GeoFrame(lat, lon)
    box = (-400.0, -400.0, 400.0, 400.0)
    a = load_dsm(bdsm, frame, box, 1.0, kind="normalised", dem=dem)
    b = load_dsm(tmp_path / "bdsm.asc", frame, box, 1.0, kind="normalised", dem=dem, crs="EPSG:25830")
    np.testing.assert_array_equal(a.surface_m, b.surface_m)
    # absolute DSM = DEM (bilinear on its 5 m grid) + nDSM (nearest on its 2.5 m grid), checked by hand
    d = read_geotiff(dem)
    iy, ix = np.unravel_index(np.argmax(a.object_height_m), a.shape)  # the tallest building's cell
    tall = [a.x0_m + ix + 0.5, a.y0_m + iy + 0.5]
    pts = np.array([[0.5, 0.5], [123.5, -250.5], [-376.5, 310.5], tall])  # cell centres
    ux, uy = frame.to_crs("EPSG:25830", pts[:, 0], pts[:, 1])
    c = np.floor((ux - r.x_ul) / r.dx).astype(int)
    rr = np.floor((r.y_ul - uy) / r.dy).astype(int)
    nd = r.values[rr, c]
    fc = (ux - d.x_ul) / d.dx - 0.5
    fr = (d.y_ul - uy) / d.dy - 0.5
    c0, r0 = np.floor(fc).astype(int), np.floor(fr).astype(int)
    tc, tr = fc - c0, fr - r0
    v = d.values
    top = v[r0, c0] * (1 - tc) + v[r0, c0 + 1] * tc
    g = top * (1 - tr) + (v[r0 + 1, c0] * (1 - tc) + v[r0 + 1, c0 + 1] * tc) * tr
    np.testing.assert_allclose(a.ground_at(pts[:, 0], pts[:, 1]), g, atol=1e-3)
    np.testing.assert_allclose(a.surface_at(pts[:, 0], pts[:, 1]), g + nd, atol=1e-3)
    assert nd.max() > 0  # at least one of the points is on a building
    assert 0.1 < a.building_mask.mean() < 0.6
    assert a.surface_m.max() > 40


# --- malformed inputs: each error names the file and the problem ------------------------------------


def test_truncated_geotiff(tmp_path):
    arr = np.random.default_rng(0).integers(0, 100, (300, 300)).astype(np.int16)
    write_geotiff(tmp_path / "full.tif", arr, 0, 300, 1, 1)
    data = (tmp_path / "full.tif").read_bytes()
    (tmp_path / "cut.tif").write_bytes(data[: len(data) // 3])
    with pytest.raises(DataError, match=r"cut\.tif.*(truncated|corrupt)"):
        read_geotiff(tmp_path / "cut.tif")


def test_not_a_tiff(tmp_path):
    (tmp_path / "x.tif").write_text("hello")
    with pytest.raises(DataError, match=r"x\.tif.*not a readable GeoTIFF"):
        read_geotiff(tmp_path / "x.tif")


def test_tiff_without_georeference(tmp_path):
    tifffile.imwrite(tmp_path / "plain.tif", np.zeros((4, 4), np.uint8))
    with pytest.raises(DataError, match=r"plain\.tif.*no georeference"):
        read_geotiff(tmp_path / "plain.tif")


@pytest.mark.parametrize("text, match", [
    ("ncols 2\nnrows 2\nxllcorner 0\nyllcorner 0\ncelsize 1\n1 2 3 4\n", "unknown header keyword 'celsize'"),
    ("nrows 2\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 2 3 4\n", "ncols: missing header keyword"),
    ("ncols 2\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 2 3\n", r"expected 2 x 2 = 4 values, found 3"),
    ("ncols 2\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize 0\n1 2 3 4\n", "cellsize: expected a cell size > 0"),
    ("ncols 2.5\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 2 3 4\n", "ncols: expected a positive integer"),
    ("ncols 2\nnrows 2\nyllcorner 0\ncellsize 1\n1 2 3 4\n", "xllcorner: missing header keyword"),
    ("ncols 2\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 2 x3 4\n", "non-numeric value"),
])
def test_bad_ascii(tmp_path, text, match):
    (tmp_path / "bad.asc").write_text(text)
    with pytest.raises(DataError, match=match) as info:
        read_esri_ascii(tmp_path / "bad.asc")
    assert "bad.asc" in str(info.value)


def test_npy_missing_and_bad_sidecar(tmp_path):
    np.save(tmp_path / "a.npy", np.zeros((3, 3)))
    with pytest.raises(DataError, match=r"a\.json.*missing sidecar"):
        read_npy(tmp_path / "a.npy")
    (tmp_path / "a.json").write_text("{not json")
    with pytest.raises(DataError, match=r"a\.json.*not valid JSON"):
        read_npy(tmp_path / "a.npy")
    (tmp_path / "a.json").write_text(json.dumps({"x_ul": 0, "y_ul": 0, "dx": -1, "dy": 1}))
    with pytest.raises(DataError, match=r"a\.json: dx: expected a pixel size > 0"):
        read_npy(tmp_path / "a.npy")
    (tmp_path / "a.json").write_text(json.dumps({"x_ul": 0, "y_ul": 0, "dx": 1}))
    with pytest.raises(DataError, match=r"a\.json: dy: missing key"):
        read_npy(tmp_path / "a.npy")


def test_npy_not_2d(tmp_path):
    np.save(tmp_path / "v.npy", np.zeros(5))
    (tmp_path / "v.json").write_text(json.dumps({"x_ul": 0, "y_ul": 0, "dx": 1, "dy": 1}))
    with pytest.raises(DataError, match=r"v\.npy.*expected a 2-D numeric array"):
        read_npy(tmp_path / "v.npy")


def test_unsupported_suffix(tmp_path):
    (tmp_path / "d.png").write_bytes(b"\x89PNG")
    with pytest.raises(DataError, match=r"d\.png.*unsupported raster format"):
        read_raster(tmp_path / "d.png")


def test_raster_without_crs_needs_scenario_crs(tmp_path):
    (tmp_path / "n.asc").write_text("ncols 2\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize 100\n1 2 3 4\n")
    with pytest.raises(DataError, match=r"n\.asc: crs: the raster carries no CRS"):
        load_dsm(tmp_path / "n.asc", FRAME, (0, 0, 200, 200), 1.0)


def test_dsm_not_covering_the_area(tmp_path):
    (tmp_path / "s.asc").write_text("ncols 2\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize 10\n1 2 3 4\n")
    with pytest.raises(DataError, match=r"s\.asc.*covers only 1\.0% of the scenario area"):
        load_dsm(tmp_path / "s.asc", FRAME, (0, 0, 200, 200), 1.0, crs="local")


def test_compiled_nearest_cell_lookup_matches_numpy():
    """``ground_at``/``surface_at(outside=None)`` (compiled) = the numpy floor/clip/index, on float64 grids and on
    the float32 grids ``load_dsm`` makes (same values, same dtype), for 1-D, 2-D, scalar and broadcast points;
    non-finite points are an error."""
    rng = np.random.default_rng(4)
    for dtype in (np.float64, np.float32):
        g = (rng.random((30, 40)) * 50).astype(dtype)
        d = DSM(surface_m=g + dtype(5), ground_m=g, x0_m=-13.7, y0_m=22.1, res_m=1.5)
        _check_nearest(d, g, rng)


def _check_nearest(d, g, rng):
    ny, nx = g.shape
    for _ in range(200):
        x, y = rng.uniform(-100, 120, 7), rng.uniform(-50, 100, 7)
        x[0], y[1] = d.x0_m + 3 * d.res_m, d.y0_m  # on cell edges
        fx, fy = np.floor((x - d.x0_m) / d.res_m), np.floor((y - d.y0_m) / d.res_m)
        iy = np.minimum(np.maximum(fy, 0), ny - 1).astype(np.intp)
        ix = np.minimum(np.maximum(fx, 0), nx - 1).astype(np.intp)
        got = d.ground_at(x, y, outside=None)
        assert got.dtype == g.dtype and np.array_equal(got, g[iy, ix])
        assert np.array_equal(d.surface_at(x, y, outside=None), d.surface_m[iy, ix])
    assert d.ground_at(np.array([2.0]), np.array([30.0]), outside=None).shape == (1,)
    x2, y2 = rng.uniform(-100, 120, (3, 4)), rng.uniform(-50, 100, (3, 4))
    iy = np.minimum(np.maximum(np.floor((y2 - d.y0_m) / d.res_m), 0), ny - 1).astype(np.intp)
    ix = np.minimum(np.maximum(np.floor((x2 - d.x0_m) / d.res_m), 0), nx - 1).astype(np.intp)
    assert np.array_equal(d.ground_at(x2, y2, outside=None), g[iy, ix])  # 2-D
    assert np.array_equal(d.ground_at(x2, y2[0, 0], outside=None), g[iy[0, 0], ix])  # broadcast
    assert d.ground_at(float(x2[0, 0]), float(y2[0, 0]), outside=None) == g[iy[0, 0], ix[0, 0]]  # scalars
    with pytest.raises(ValueError, match="finite"):
        d.ground_at(np.array([1.0, np.nan]), np.array([30.0, 30.0]), outside=None)
