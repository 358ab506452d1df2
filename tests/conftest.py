"""Shared test setup: one thread for numeric libraries (2-core machines), shared-data location, a
small synthetic scenario factory."""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import subprocess  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

try:  # torch is a runtime dependency; keep it to one thread in every test process
    import torch

    torch.set_num_threads(1)
except ImportError:  # pragma: no cover
    pass

REPO = Path(__file__).resolve().parent.parent
SHARED_DATA = REPO.parent / "shared" / "data"


def assert_same_record(got, want) -> None:
    """Two ``TickRecord``s field for field: arrays of one dtype and shape with the same bytes (object arrays: the
    same items), scalars equal and of one type."""
    from dataclasses import fields

    for f in fields(want):
        x, y = getattr(got, f.name), getattr(want, f.name)
        if isinstance(y, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape, f.name
            assert x.tolist() == y.tolist() if y.dtype == object else x.tobytes() == y.tobytes(), f.name
        else:
            assert x == y and type(x) is type(y), f.name


def shared_file(rel: str) -> Path:
    """A file under ../shared/data, or skip the test when it is absent (a user's fresh clone)."""
    p = SHARED_DATA / rel
    if not p.exists():
        pytest.skip(f"real-data file absent: {p}")
    return p


def sumo_bin(name: str) -> str:
    import sumo

    return str(Path(sumo.SUMO_HOME) / "bin" / name)


SCENARIO_TOML = """\
name = "tiny"
seed = 3

[origin]
lat = 52.5
lon = 13.4

[area]
x_min_m = 0.0
x_max_m = 200.0
y_min_m = 0.0
y_max_m = 200.0

[dsm]
file = "dsm.npy"
crs = "local"
resolution_m = 1.0

[base_stations]
file = "cells.csv"

[sumo]
net = "grid.net.xml"
pd_max = 20

[ground_devices]
count = 10

[uavs]
count = 2
start_m = [[10.0, 10.0, 40.0], [190.0, 10.0, 40.0]]
destination_m = [[190.0, 190.0, 60.0], [10.0, 190.0, 60.0]]

[episode]
t_end_s = 100.0
"""


def write_tiny_scenario(folder: Path, toml: str = SCENARIO_TOML) -> Path:
    """A 200 m x 200 m scenario: two 20 m blocks, three LTE sites (9 cells), a 3x3 grid net."""
    from cosim.world.cellsites import write_opencellid
    from cosim.world.dsm import DSM
    from cosim.world.geo import GeoFrame

    folder.mkdir(parents=True, exist_ok=True)
    surf = np.zeros((200, 200), np.float32)
    surf[20:60, 20:60] = 20.0  # rows = y (south-up), cols = x
    surf[120:180, 130:170] = 35.0
    DSM(surf, np.zeros_like(surf), 0.0, 0.0, 1.0).save_npy(folder / "dsm.npy")
    frame = GeoFrame(52.5, 13.4)
    sx = np.repeat([40.0, 150.0, 100.0], 3) + np.tile([0.0, 3.0, -2.0], 3)
    sy = np.repeat([40.0, 150.0, 100.0], 3) + np.tile([1.0, -2.0, 2.0], 3)
    lon, lat = frame.to_wgs84(sx, sy)
    write_opencellid(folder / "cells.csv", lon, lat, cell=np.arange(9) + 256 * 7)
    net = folder / "grid.net.xml"
    if not net.exists():
        subprocess.run([sumo_bin("netgenerate"), "--grid", "--grid.number", "3", "--grid.length", "100",
                        "--sidewalks.guess", "--no-turnarounds", "-o", str(net), "--no-warnings"],
                       check=True, capture_output=True)
    path = folder / "scenario.toml"
    path.write_text(toml)
    return path


@pytest.fixture()
def tiny_scenario(tmp_path: Path) -> Path:
    return write_tiny_scenario(tmp_path / "tiny")
