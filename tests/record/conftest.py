"""Fixtures for the recorder tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from cosim.record import TickRecord

from .helpers import record_run


@pytest.fixture(scope="module")
def run60(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[TickRecord]]:
    """A 60-tick recording (1 s ticks) shared by the read-back tests."""
    path = tmp_path_factory.mktemp("rec") / "run60.mcap"
    return path, record_run(path, 60)
