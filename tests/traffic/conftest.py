"""Fixtures for the traffic tests: small networks and cities, and libsumo always closed afterwards."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from cosim.traffic.sumo_tools import binary


@pytest.fixture(autouse=True)
def libsumo_closed():
    """libsumo holds one simulation per process: every test leaves it closed."""
    yield
    from cosim.traffic import session as sess

    owner = sess.active_libsumo_session()
    if owner is not None:
        owner.close()
    import libsumo

    if libsumo.simulation.isLoaded():
        libsumo.close()


def netgenerate(out: Path, *args: str) -> Path:
    subprocess.run([str(binary("netgenerate")), *args, "--no-warnings", "-o", str(out)], check=True,
                   capture_output=True)
    return out


@pytest.fixture(scope="session")
def grid_net(tmp_path_factory) -> Path:
    """A 5 x 5 grid (100 m blocks) with sidewalks and crossings, ungeoreferenced."""
    return netgenerate(tmp_path_factory.mktemp("grid") / "grid.net.xml", "--grid", "--grid.number", "5",
                       "--grid.length", "100", "--default.speed", "11.11", "--sidewalks.guess",
                       "--crossings.guess", "--no-turnarounds")


@pytest.fixture(scope="session")
def small_city(tmp_path_factory) -> Path:
    """A 400 m procedural city, PDs held in [5, 15] (its scenario.toml)."""
    from cosim.scenarios.city import CityParams, build_city

    p = CityParams(seed=11, size_m=400.0, block_m=(100.0, 100.0), sites=3, gd_count=20, pd_min=5, pd_max=15,
                   trips=60)
    return build_city(tmp_path_factory.mktemp("city") / "small", p).scenario
