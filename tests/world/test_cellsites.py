"""OpenCellID reading, filtering and grouping into 3-sector sites."""

from __future__ import annotations

import gzip

import numpy as np
import pytest

from cosim.errors import DataError
from cosim.world.cellsites import read_opencellid, sites_from_cells, write_opencellid
from cosim.world.dsm import DSM
from cosim.world.geo import GeoFrame
from tests.conftest import shared_file

FRAME = GeoFrame(52.5, 13.4)
HEADER = "radio,mcc,net,area,cell,unit,lon,lat,range,samples,changeable,created,updated,averageSignal\n"
BOX = (-500.0, -500.0, 500.0, 500.0)


def _row(radio, mcc, net, cell, x, y):
    lon, lat = FRAME.to_wgs84(x, y)
    return f"{radio},{mcc},{net},1,{cell},0,{float(lon):.7f},{float(lat):.7f},1000,5,1,0,0,0\n"


def _cells_text():
    return "".join([
        _row("LTE", 262, 1, 100, 0.0, 0.0), _row("LTE", 262, 1, 101, 5.0, 4.0), _row("LTE", 262, 1, 102, -3.0, 8.0),
        _row("GSM", 262, 2, 7, 200.0, 100.0),
        _row("UMTS", 262, 3, 9, -300.0, 250.0), _row("UMTS", 262, 3, 10, -290.0, 262.0),
        _row("LTE", 440, 10, 5, 100.0, -400.0),
        _row("LTE", 262, 1, 103, 3000.0, 0.0),  # outside the box
    ])


def test_modern_header_grouping_and_sectors(tmp_path):
    (tmp_path / "c.csv").write_text(HEADER + _cells_text())
    cells = read_opencellid(tmp_path / "c.csv")
    assert len(cells) == 8 and cells.skipped == 0
    surf = np.full((100, 100), 10.0, np.float32)
    dsm = DSM(surf, np.zeros_like(surf), -500.0, -500.0, 10.0)
    s = sites_from_cells(cells, FRAME, BOX, dsm=dsm, site_merge_m=30.0, mast_m=4.0)
    assert s.n_sites == 4 and s.n_antennas == 12
    assert sorted(s.site_cells.tolist()) == [1, 1, 2, 3]
    lte = np.argmax(s.site_cells)
    np.testing.assert_allclose(s.site_xyz_m[lte], [2 / 3, 4.0, 14.0], atol=0.05)  # mean of 3 cells, roof + mast
    np.testing.assert_array_equal(s.antenna_azimuth_deg[:3], [30.0, 150.0, 270.0])
    np.testing.assert_array_equal(s.antenna_site, np.repeat(np.arange(4), 3))
    assert s.stats["cells_in_area"] == 7


def test_headerless_and_gzip_read_the_same(tmp_path):
    (tmp_path / "h.csv").write_text(HEADER + _cells_text())
    (tmp_path / "n.csv").write_text(_cells_text())
    with gzip.open(tmp_path / "g.csv.gz", "wt") as fh:
        fh.write(_cells_text())
    a, b, c = (read_opencellid(tmp_path / f) for f in ("h.csv", "n.csv", "g.csv.gz"))
    for t in (b, c):
        np.testing.assert_array_equal(a.cell, t.cell)
        np.testing.assert_array_equal(a.lon, t.lon)
        assert t.rows == 8


def test_filters_radio_mcc_mnc(tmp_path):
    (tmp_path / "c.csv").write_text(HEADER + _cells_text())
    cells = read_opencellid(tmp_path / "c.csv")
    assert sites_from_cells(cells, FRAME, BOX, radio=("UMTS",)).n_sites == 1
    assert sites_from_cells(cells, FRAME, BOX, mcc=(440,)).n_sites == 1
    assert sites_from_cells(cells, FRAME, BOX, mcc=(262,), mnc=(1, 2)).n_sites == 2
    assert sites_from_cells(cells, FRAME, BOX, max_sites=2).n_sites == 2
    assert sites_from_cells(cells, FRAME, BOX, site_merge_m=0.0).n_sites == 7


def test_bad_rows_are_skipped_and_counted(tmp_path):
    bad = ("LTE,262,1,1,5,0,13.4\n"                              # too few columns
           "LTE,262,x,1,5,0,13.4,52.5,1,1,1,0,0,0\n"             # non-numeric mnc
           "LTE,262,1,1,5,0,13.4,95.0,1,1,1,0,0,0\n"             # latitude out of range
           "WIMAX,262,1,1,5,0,13.4,52.5,1,1,1,0,0,0\n")          # unknown radio
    (tmp_path / "c.csv").write_text(HEADER + _cells_text() + bad)
    cells = read_opencellid(tmp_path / "c.csv")
    assert (cells.rows, cells.skipped, len(cells)) == (12, 4, 8)
    assert any("line 10" in e for e in cells.skipped_examples)


def test_no_row_in_area_is_a_clear_error(tmp_path):
    (tmp_path / "far.csv").write_text(HEADER + _row("LTE", 262, 1, 5, 9000.0, 9000.0))
    with pytest.raises(DataError, match=r"far\.csv.*no cell lies in the scenario area"):
        sites_from_cells(read_opencellid(tmp_path / "far.csv"), FRAME, BOX)


def test_filtered_out_is_a_clear_error(tmp_path):
    (tmp_path / "c.csv").write_text(HEADER + _cells_text())
    with pytest.raises(DataError, match=r"none passes the radio/mcc/mnc filters"):
        sites_from_cells(read_opencellid(tmp_path / "c.csv"), FRAME, BOX, radio=("NR",))


@pytest.mark.parametrize("content, match", [
    ("", "empty file"),
    (HEADER, "no data rows"),
    ("radio,mcc,lon\nLTE,262,13.4\n", r"header lacks column\(s\) \['net', 'area', 'cell', 'lat'\]"),
    (HEADER + "garbage\n,,,\n", r"no valid row among 2"),
])
def test_unusable_files(tmp_path, content, match):
    (tmp_path / "u.csv").write_text(content)
    with pytest.raises(DataError, match=match) as info:
        read_opencellid(tmp_path / "u.csv")
    assert "u.csv" in str(info.value)


def test_missing_file(tmp_path):
    with pytest.raises(DataError, match=r"nope\.csv: file not found"):
        read_opencellid(tmp_path / "nope.csv")


def test_writer_round_trip(tmp_path):
    lon, lat = FRAME.to_wgs84(np.array([10.0, 20.0]), np.array([-5.0, 7.0]))
    write_opencellid(tmp_path / "w.csv", lon, lat, cell=np.array([512, 513]))
    cells = read_opencellid(tmp_path / "w.csv")
    assert cells.cell.tolist() == [512, 513] and cells.radio.tolist() == ["LTE", "LTE"]
    x, y = FRAME.to_local(cells.lon, cells.lat)
    np.testing.assert_allclose(x, [10.0, 20.0], atol=0.1)  # 6 decimals of a degree ~ 0.1 m


def test_real_export_berlin_mitte_and_tokyo():
    path = shared_file("opencellid/OCID-diff-cell-export-2022-09-10.csv")
    cells = read_opencellid(path)
    assert cells.rows == 45745 and cells.skipped == 0
    in_box = (cells.lon >= 13.37) & (cells.lon <= 13.42) & (cells.lat >= 52.50) & (cells.lat <= 52.53)
    assert 120 <= in_box.sum() <= 140  # "about 131 cells"
    frame = GeoFrame(52.515, 13.395)
    x0, y0 = frame.to_local(13.37, 52.50)
    x1, y1 = frame.to_local(13.42, 52.53)
    s = sites_from_cells(cells, frame, (float(x0), float(y0), float(x1), float(y1)), site_merge_m=30.0)
    assert 120 <= s.stats["cells_used"] <= 140
    assert 50 <= s.n_sites <= s.stats["cells_used"]
    tokyo = (cells.mcc == 440) & (cells.lon >= 139.5) & (cells.lon <= 140.0) & (cells.lat >= 35.5) & (cells.lat <= 35.9)
    assert 1100 <= tokyo.sum() <= 1400  # "about 1,200 in central Tokyo"
    s = sites_from_cells(cells, GeoFrame(35.7, 139.75), (-20000.0, -20000.0, 20000.0, 20000.0), mcc=(440,))
    assert s.stats["cells_used"] >= 1100 and s.n_sites <= s.stats["cells_used"]
