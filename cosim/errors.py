"""The user-error type. The CLI prints a `CosimError` as one line on stderr and exits with code 2."""

from __future__ import annotations

from os import PathLike


class CosimError(Exception):
    """An error caused by the user's input: a file, a field in it, or a command-line value.

    The message names where the problem is (``file``, ``field``) and what was expected, so that
    ``str(err)`` reads ``scenario.toml: radio.carrier_ghz: expected a number > 0, got "x"``.
    """

    def __init__(self, message: str, *, file: str | PathLike[str] | None = None, field: str | None = None):
        self.message = message
        self.file = None if file is None else str(file)
        self.field = field
        super().__init__(self.__str__())

    def __str__(self) -> str:
        parts = [p for p in (self.file, self.field) if p]
        return ": ".join([*parts, self.message])


class ScenarioError(CosimError):
    """A scenario file, or a file it names, is invalid."""


class DataError(CosimError):
    """A data file (DSM raster, OpenCellID CSV, SUMO network, OSM extract) is unreadable or unusable."""


class SimulationError(CosimError):
    """The simulation cannot go on because of its input (e.g. SUMO rejected a network)."""
