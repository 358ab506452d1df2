"""Local frame conversions: WGS84 round trips, CRS transforms, SUMO network coordinates."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from cosim.errors import DataError
from cosim.world.geo import GeoFrame, SumoFrame, SumoNetLocation


def _haversine_m(lon1, lat1, lon2, lat2, r=6371008.8):
    p1, p2 = math.radians(lat1), math.radians(lat2)
    a = math.sin((p2 - p1) / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(math.radians(lon2 - lon1) / 2) ** 2
    return 2 * r * math.asin(math.sqrt(a))


def test_origin_and_round_trip():
    f = GeoFrame(52.52, 13.405)
    x, y = f.to_local(13.405, 52.52)
    assert abs(x) < 1e-6 and abs(y) < 1e-6
    xs = np.array([-800.0, 0.0, 350.5, 800.0])
    ys = np.array([400.0, -800.0, 12.25, 800.0])
    lon, lat = f.to_wgs84(xs, ys)
    bx, by = f.to_local(lon, lat)
    np.testing.assert_allclose(bx, xs, atol=1e-6)
    np.testing.assert_allclose(by, ys, atol=1e-6)


def test_local_distances_match_haversine():
    f = GeoFrame(43.26, -2.935)
    lon, lat = f.to_wgs84(np.array([0.0, 800.0]), np.array([0.0, 600.0]))
    d = _haversine_m(lon[0], lat[0], lon[1], lat[1])
    assert abs(d - 1000.0) < 3.0  # a sphere vs the ellipsoid: agreement to 0.3 %
    x, _ = f.to_local(-2.935 + 0.01, 43.26)
    assert abs(float(x) - 0.01 * math.radians(1) * 6378137 * math.cos(math.radians(43.26)) / 1.0) < 3.0


def test_crs_transform_utm():
    f = GeoFrame(43.31, -2.99)
    ex, ny = f.to_crs("EPSG:25830", 0.0, 0.0)
    assert 490000 < float(ex) < 510000 and 4790000 < float(ny) < 4800000
    bx, by = f.from_crs("EPSG:25830", ex + 100.0, ny)
    assert abs(math.hypot(float(bx), float(by)) - 100.0) < 0.1  # UTM scale factor ~0.9996
    with pytest.raises(ValueError, match="unknown CRS"):
        f.to_crs("EPSG:0", 0.0, 0.0)


def test_sumo_berlin_network_round_trip_under_half_metre():
    import libsumo
    import sumo

    net = Path(sumo.SUMO_HOME) / "tools" / "game" / "DRT" / "osm.net.xml"
    if not net.exists():
        pytest.skip("SUMO package ships no DRT network")
    loc = SumoNetLocation.read(net)
    assert loc.georeferenced and "+proj=utm" in loc.proj
    x0, y0, x1, y1 = loc.conv_boundary
    frame = GeoFrame(52.442, 13.515)
    sf = SumoFrame(loc, frame)
    rng = np.random.default_rng(0)
    pts = rng.uniform([x0, y0], [x1, y1], (25, 2))
    lx, ly = sf.to_local(pts[:, 0], pts[:, 1])
    nx, ny = sf.to_net(lx, ly)
    assert np.max(np.hypot(nx - pts[:, 0], ny - pts[:, 1])) < 0.5
    a, b = sf.affine_to_local()
    ax = pts @ a.T + b
    assert np.max(np.hypot(ax[:, 0] - lx, ax[:, 1] - ly)) < 0.01
    libsumo.start(["sumo", "-n", str(net), "--no-step-log", "--no-warnings"])
    try:  # SUMO's own geo conversion is the independent reference
        geo = np.array([libsumo.simulation.convertGeo(float(px), float(py)) for px, py in pts])
    finally:
        libsumo.close()
    gx, gy = frame.to_local(geo[:, 0], geo[:, 1])
    assert np.max(np.hypot(gx - lx, gy - ly)) < 0.5


def test_ungeoreferenced_net_is_a_shift(tmp_path):
    (tmp_path / "n.net.xml").write_text(
        '<net version="1.20"><location netOffset="10.00,-5.00" convBoundary="0,0,100,100" '
        'origBoundary="0,0,100,100" projParameter="!"/><edge id="e"/></net>')
    loc = SumoNetLocation.read(tmp_path / "n.net.xml")
    assert not loc.georeferenced
    sf = SumoFrame(loc, GeoFrame(0.5, 0.5), offset_m=(100.0, 200.0))
    x, y = sf.to_local(10.0, -5.0)
    assert (float(x), float(y)) == (100.0, 200.0)
    assert sf.is_identity_affine()


@pytest.mark.parametrize("text, match", [
    ("<net><edge id='e'/></net>", "no <location> element"),
    ("<net><location netOffset='a,b' convBoundary='0,0,1,1'/></net>", "bad <location> element"),
    ("<net><location", "not a valid SUMO network"),
])
def test_bad_networks(tmp_path, text, match):
    (tmp_path / "b.net.xml").write_text(text)
    with pytest.raises(DataError, match=match) as info:
        SumoNetLocation.read(tmp_path / "b.net.xml")
    assert "b.net.xml" in str(info.value)
