"""Scenario files (``sumo_scenarios/<name>/scenario.toml``): schema, defaults and validation.

Only the standard library: every later layer reads a :class:`Scenario`. Loading checks unknown keys,
types, ranges and that every named file exists; each problem is a :class:`ScenarioError` naming the
file and the dotted key. The format is documented in ``docs/SCENARIO.md``.
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from cosim.errors import ScenarioError

_NAME_RE = re.compile(r"^[A-Za-z0-9_.-]+$")
RASTER_SUFFIXES = (".tif", ".tiff", ".asc", ".npy")
PATHLOSS_MODELS = ("UMa-AV", "UMi-AV", "RMa-AV")
UAV_RULES = ("random",)
RADIO_TYPES = ("GSM", "UMTS", "CDMA", "LTE", "NR")
SUMO_DEMANDS = ("hold", "routes")
SUMO_MODELS = ("striping", "nonInteracting")


class _Table:
    """A TOML table being read: typed getters that record which keys were used."""

    def __init__(self, data: dict[str, Any], file: Path, prefix: str):
        self.data = data
        self.file = file
        self.prefix = prefix
        self.used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.prefix}{name}"

    def error(self, name: str, message: str) -> ScenarioError:
        return ScenarioError(message, file=self.file, field=self.key(name))

    def _get(self, name: str, default: Any) -> Any:
        self.used.add(name)
        if name not in self.data:
            if default is _REQUIRED:
                raise self.error(name, "missing required key")
            return default
        return self.data[name]

    def number(self, name: str, default: Any = None, *, lo: float | None = None, hi: float | None = None,
               lo_open: bool = False) -> float:
        v = self._get(name, default)
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise self.error(name, f"expected a number, got {_show(v)}")
        v = float(v)
        if not math.isfinite(v):
            raise self.error(name, f"expected a finite number, got {v}")
        if lo is not None and (v <= lo if lo_open else v < lo):
            raise self.error(name, f"expected a number {'>' if lo_open else '>='} {lo:g}, got {v:g}")
        if hi is not None and v > hi:
            raise self.error(name, f"expected a number <= {hi:g}, got {v:g}")
        return v

    def integer(self, name: str, default: Any = None, *, lo: int | None = None, hi: int | None = None) -> int:
        v = self._get(name, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(name, f"expected an integer, got {_show(v)}")
        if lo is not None and v < lo:
            raise self.error(name, f"expected an integer >= {lo}, got {v}")
        if hi is not None and v > hi:
            raise self.error(name, f"expected an integer <= {hi}, got {v}")
        return v

    def string(self, name: str, default: Any = None, *, choices: tuple[str, ...] | None = None) -> str:
        v = self._get(name, default)
        if not isinstance(v, str):
            raise self.error(name, f"expected a string, got {_show(v)}")
        if choices is not None and v not in choices:
            raise self.error(name, f"expected one of {', '.join(choices)}, got {v!r}")
        return v

    def path(self, name: str, default: Any = None, *, suffixes: tuple[str, ...] | None = None) -> Path:
        v = self.string(name, default)
        if not v:
            raise self.error(name, "expected a file path, got an empty string")
        p = Path(v)
        p = p if p.is_absolute() else (self.file.parent / p)
        if suffixes and not any(str(p).lower().endswith(s) for s in suffixes):
            raise self.error(name, f"expected a file ending in {', '.join(suffixes)}, got {v!r}")
        if not p.is_file():
            raise self.error(name, f"file not found: {p}")
        return p

    def list_of(self, name: str, default: Any, kind: type, *, choices: tuple[str, ...] | None = None) -> list:
        v = self._get(name, default)
        if not isinstance(v, list):
            raise self.error(name, f"expected a list, got {_show(v)}")
        out = []
        for i, item in enumerate(v):
            if kind is float:
                ok = isinstance(item, int | float) and not isinstance(item, bool) and math.isfinite(item)
                item = float(item) if ok else item
            elif kind is int:
                ok = isinstance(item, int) and not isinstance(item, bool)
            else:
                ok = isinstance(item, kind)
            if not ok:
                raise self.error(f"{name}[{i}]", f"expected {kind.__name__}, got {_show(item)}")
            if choices is not None and item not in choices:
                raise self.error(f"{name}[{i}]", f"expected one of {', '.join(choices)}, got {item!r}")
            out.append(item)
        return out

    def table(self, name: str, required: bool = True) -> _Table:
        self.used.add(name)
        if name not in self.data:
            if required:
                raise ScenarioError("missing required table", file=self.file, field=self.key(name))
            return _Table({}, self.file, f"{self.prefix}{name}.")
        v = self.data[name]
        if not isinstance(v, dict):
            raise ScenarioError(f"expected a table [{self.key(name)}], got {_show(v)}", file=self.file,
                                field=self.key(name))
        return _Table(v, self.file, f"{self.prefix}{name}.")

    def has(self, name: str) -> bool:
        return name in self.data

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            raise ScenarioError(f"unknown key (known: {', '.join(sorted(self.used))})", file=self.file,
                                field=self.key(unknown[0]))


_REQUIRED = object()


def _show(v: Any) -> str:
    if isinstance(v, dict):
        return "a table"
    if isinstance(v, list):
        return "a list"
    if isinstance(v, str):
        return f"the string {v!r}"
    if isinstance(v, bool):
        return f"the boolean {str(v).lower()}"
    return f"{type(v).__name__} {v!r}"


@dataclass(frozen=True)
class Origin:
    lat: float
    lon: float
    alt_m: float = 0.0


@dataclass(frozen=True)
class Area:
    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max)."""
        return (self.x_min_m, self.y_min_m, self.x_max_m, self.y_max_m)

    @property
    def size_m(self) -> tuple[float, float]:
        return (self.x_max_m - self.x_min_m, self.y_max_m - self.y_min_m)


@dataclass(frozen=True)
class DSMSpec:
    file: Path
    kind: str = "surface"
    dem: Path | None = None
    crs: str | None = None
    resolution_m: float = 1.0
    nodata_fill_m: float = 0.0


@dataclass(frozen=True)
class BaseStationSpec:
    file: Path
    radio: tuple[str, ...] = ()
    mcc: tuple[int, ...] = ()
    mnc: tuple[int, ...] = ()
    site_merge_m: float = 30.0
    mast_m: float = 3.0
    sector_azimuths_deg: tuple[float, ...] = (30.0, 150.0, 270.0)
    downtilt_deg: float = 0.0
    max_sites: int = 0


@dataclass(frozen=True)
class SumoSpec:
    net: Path
    routes: tuple[Path, ...] = ()
    offset_m: tuple[float, float] = (0.0, 0.0)
    pd_min: int = 0
    pd_max: int = 50
    device_height_m: float = 1.5
    demand: str = "hold"
    model: str = "striping"


@dataclass(frozen=True)
class GroundDeviceSpec:
    count: int = 30
    file: Path | None = None
    height_m: float = 1.0


@dataclass(frozen=True)
class UAVSpec:
    count: int = 4
    start_m: tuple[tuple[float, float, float], ...] = ()
    destination_m: tuple[tuple[float, float, float], ...] = ()
    rule: str | None = None
    min_trip_m: float = 400.0
    altitude_min_m: float = 30.0
    altitude_max_m: float = 120.0
    type: str = "quad-2kg"


@dataclass(frozen=True)
class EpisodeSpec:
    tick_s: float = 1.0
    t_end_s: float = 300.0
    d_end_m: float = 10.0


@dataclass(frozen=True)
class RadioSpec:
    carrier_ghz: float = 2.0
    bandwidth_mhz: float = 10.0
    bs_tx_power_dbm: float = 46.0
    uav_tx_power_dbm: float = 23.0
    iot_tx_power_dbm: float = 23.0
    noise_figure_db: float = 9.0
    m_devices: int = 5
    power_budget: float = 1.0
    pathloss: str = "UMa-AV"


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. Paths are absolute."""

    path: Path
    name: str
    origin: Origin
    area: Area
    dsm: DSMSpec
    base_stations: BaseStationSpec
    sumo: SumoSpec
    uavs: UAVSpec
    description: str = ""
    seed: int = 0
    ground_devices: GroundDeviceSpec = field(default_factory=GroundDeviceSpec)
    episode: EpisodeSpec = field(default_factory=EpisodeSpec)
    radio: RadioSpec = field(default_factory=RadioSpec)

    @property
    def folder(self) -> Path:
        return self.path.parent


def _defaults(cls: type) -> dict[str, Any]:
    return {f.name: f.default for f in fields(cls)}


def _points(t: _Table, name: str, n: int, area: Area, zmin: float, zmax: float) -> tuple:
    v = t._get(name, _REQUIRED)
    if not isinstance(v, list) or len(v) != n:
        raise t.error(name, f"expected a list of {n} [x, y, z] points (uavs.count), got "
                      f"{_show(v) if not isinstance(v, list) else f'{len(v)} items'}")
    pts = []
    for i, p in enumerate(v):
        if not (isinstance(p, list) and len(p) == 3 and all(
                isinstance(c, int | float) and not isinstance(c, bool) and math.isfinite(c) for c in p)):
            raise t.error(f"{name}[{i}]", f"expected [x, y, z] numbers, got {_show(p)}")
        x, y, z = (float(c) for c in p)
        if not (area.x_min_m <= x <= area.x_max_m and area.y_min_m <= y <= area.y_max_m):
            raise t.error(f"{name}[{i}]", f"point ({x:g}, {y:g}) lies outside the area {area.bounds}")
        if not (zmin <= z <= zmax):
            raise t.error(f"{name}[{i}]", f"z = {z:g} outside the altitude bounds [{zmin:g}, {zmax:g}]")
        pts.append((x, y, z))
    return tuple(pts)


def load_scenario(path: str | os.PathLike[str]) -> Scenario:
    """Read and validate a ``scenario.toml``. Raises :class:`ScenarioError` naming file and key."""
    file = Path(path).expanduser()
    if file.is_dir():
        file = file / "scenario.toml"
    file = file.resolve() if file.exists() else file
    try:
        raw = tomllib.loads(file.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ScenarioError("scenario file not found", file=file) from None
    except IsADirectoryError:
        raise ScenarioError("expected a scenario.toml file, got a directory", file=file) from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"not UTF-8 text: {exc}", file=file) from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"invalid TOML: {exc}", file=file) from None
    except OSError as exc:
        raise ScenarioError(f"cannot read: {exc.strerror}", file=file) from None

    top = _Table(raw, file, "")
    name = top.string("name", _REQUIRED)
    if not _NAME_RE.match(name):
        raise top.error("name", f"expected letters, digits, '_', '.', '-', got {name!r}")
    description = top.string("description", "")
    seed = top.integer("seed", 0, lo=0, hi=2**31 - 1)

    t = top.table("origin")
    origin = Origin(t.number("lat", _REQUIRED, lo=-89.9, hi=89.9), t.number("lon", _REQUIRED, lo=-180, hi=180),
                    t.number("alt_m", 0.0, lo=-500, hi=9000))
    t.done()

    t = top.table("area")
    area = Area(t.number("x_min_m", _REQUIRED), t.number("x_max_m", _REQUIRED),
                t.number("y_min_m", _REQUIRED), t.number("y_max_m", _REQUIRED))
    for lo, hi in (("x_min_m", "x_max_m"), ("y_min_m", "y_max_m")):
        a, b = getattr(area, lo), getattr(area, hi)
        if not b > a:
            raise t.error(hi, f"expected {t.key(hi)} > {t.key(lo)} ({b:g} <= {a:g})")
        if b - a > 20000:
            raise t.error(hi, f"area larger than 20 km ({b - a:g} m)")
    t.done()

    d = _defaults(DSMSpec)
    t = top.table("dsm")
    kind = t.string("kind", d["kind"], choices=("surface", "normalised"))
    dsm = DSMSpec(
        file=t.path("file", _REQUIRED, suffixes=RASTER_SUFFIXES),
        kind=kind,
        dem=t.path("dem", suffixes=RASTER_SUFFIXES) if t.has("dem") else None,
        crs=t.string("crs") if t.has("crs") else None,
        resolution_m=t.number("resolution_m", d["resolution_m"], lo=0.25, hi=10.0),
        nodata_fill_m=t.number("nodata_fill_m", d["nodata_fill_m"], lo=0.0, hi=500.0),
    )
    if dsm.crs is not None and dsm.crs != "local" and not re.match(r"^(EPSG:\d+|\+proj=.+)$", dsm.crs):
        raise t.error("crs", f"expected \"local\", \"EPSG:<code>\" or a PROJ string, got {dsm.crs!r}")
    t.done()

    d = _defaults(BaseStationSpec)
    t = top.table("base_stations")
    az = t.list_of("sector_azimuths_deg", list(d["sector_azimuths_deg"]), float)
    if len(az) != 3:
        raise t.error("sector_azimuths_deg", f"expected 3 azimuths (three sectors), got {len(az)}")
    if any(not 0 <= a < 360 for a in az):
        raise t.error("sector_azimuths_deg", "expected azimuths in [0, 360)")
    bs = BaseStationSpec(
        file=t.path("file", _REQUIRED),
        radio=tuple(t.list_of("radio", [], str, choices=RADIO_TYPES)),
        mcc=tuple(t.list_of("mcc", [], int)),
        mnc=tuple(t.list_of("mnc", [], int)),
        site_merge_m=t.number("site_merge_m", d["site_merge_m"], lo=0.0, hi=1000.0),
        mast_m=t.number("mast_m", d["mast_m"], lo=0.0, hi=100.0),
        sector_azimuths_deg=tuple(az),
        downtilt_deg=t.number("downtilt_deg", d["downtilt_deg"], lo=0.0, hi=90.0),
        max_sites=t.integer("max_sites", d["max_sites"], lo=0, hi=10000),
    )
    t.done()

    d = _defaults(SumoSpec)
    t = top.table("sumo")
    routes = t.list_of("routes", [], str)
    route_paths = []
    for i, r in enumerate(routes):
        p = Path(r) if Path(r).is_absolute() else file.parent / r
        if not p.is_file():
            raise t.error(f"routes[{i}]", f"file not found: {p}")
        route_paths.append(p)
    offset = t.list_of("offset_m", list(d["offset_m"]), float)
    if len(offset) != 2:
        raise t.error("offset_m", f"expected [x, y], got {len(offset)} values")
    sumo = SumoSpec(
        net=t.path("net", _REQUIRED, suffixes=(".net.xml", ".net.xml.gz")),
        routes=tuple(route_paths),
        offset_m=(offset[0], offset[1]),
        pd_min=t.integer("pd_min", d["pd_min"], lo=0, hi=100000),
        pd_max=t.integer("pd_max", d["pd_max"], lo=0, hi=100000),
        device_height_m=t.number("device_height_m", d["device_height_m"], lo=0.0, hi=10.0),
        demand=t.string("demand", d["demand"], choices=SUMO_DEMANDS),
        model=t.string("model", d["model"], choices=SUMO_MODELS),
    )
    if sumo.pd_max < sumo.pd_min:
        raise t.error("pd_max", f"expected pd_max >= pd_min ({sumo.pd_max} < {sumo.pd_min})")
    t.done()

    d = _defaults(GroundDeviceSpec)
    t = top.table("ground_devices", required=False)
    if t.has("file") and t.has("count"):
        raise t.error("count", "give either count or file, not both")
    gd = GroundDeviceSpec(
        count=0 if t.has("file") else t.integer("count", d["count"], lo=0, hi=100000),
        file=t.path("file", suffixes=(".csv",)) if t.has("file") else None,
        height_m=t.number("height_m", d["height_m"], lo=0.0, hi=50.0),
    )
    t.done()

    d = _defaults(UAVSpec)
    t = top.table("uavs")
    count = t.integer("count", d["count"], lo=1, hi=64)
    zmin = t.number("altitude_min_m", d["altitude_min_m"], lo=0.0, hi=1000.0)
    zmax = t.number("altitude_max_m", d["altitude_max_m"], lo=0.0, hi=1000.0)
    if zmax <= zmin:
        raise t.error("altitude_max_m", f"expected altitude_max_m > altitude_min_m ({zmax:g} <= {zmin:g})")
    if t.has("rule"):
        if t.has("start_m") or t.has("destination_m"):
            raise t.error("rule", "give either rule or start_m/destination_m, not both")
        rule = t.string("rule", choices=UAV_RULES)
        start: tuple = ()
        dest: tuple = ()
    else:
        rule = None
        if not t.has("start_m"):
            raise t.error("start_m", "missing: give start_m and destination_m, or rule = \"random\"")
        start = _points(t, "start_m", count, area, zmin, zmax)
        dest = _points(t, "destination_m", count, area, zmin, zmax)
    diag = math.hypot(*area.size_m)
    uavs = UAVSpec(count=count, start_m=start, destination_m=dest, rule=rule,
                   min_trip_m=t.number("min_trip_m", d["min_trip_m"], lo=0.0, hi=diag if rule else None),
                   altitude_min_m=zmin, altitude_max_m=zmax, type=t.string("type", d["type"]))
    t.done()

    d = _defaults(EpisodeSpec)
    t = top.table("episode", required=False)
    episode = EpisodeSpec(tick_s=t.number("tick_s", d["tick_s"], lo=0.01, hi=60.0),
                          t_end_s=t.number("t_end_s", d["t_end_s"], lo=0.0, hi=86400.0, lo_open=True),
                          d_end_m=t.number("d_end_m", d["d_end_m"], lo=0.0, hi=1000.0, lo_open=True))
    if episode.t_end_s < episode.tick_s:
        raise t.error("t_end_s", f"expected t_end_s >= tick_s ({episode.t_end_s:g} < {episode.tick_s:g})")
    t.done()

    d = _defaults(RadioSpec)
    t = top.table("radio", required=False)
    radio = RadioSpec(
        carrier_ghz=t.number("carrier_ghz", d["carrier_ghz"], lo=0.5, hi=100.0),
        bandwidth_mhz=t.number("bandwidth_mhz", d["bandwidth_mhz"], lo=0.0, hi=1000.0, lo_open=True),
        bs_tx_power_dbm=t.number("bs_tx_power_dbm", d["bs_tx_power_dbm"], lo=-30.0, hi=80.0),
        uav_tx_power_dbm=t.number("uav_tx_power_dbm", d["uav_tx_power_dbm"], lo=-30.0, hi=60.0),
        iot_tx_power_dbm=t.number("iot_tx_power_dbm", d["iot_tx_power_dbm"], lo=-30.0, hi=60.0),
        noise_figure_db=t.number("noise_figure_db", d["noise_figure_db"], lo=0.0, hi=30.0),
        m_devices=t.integer("m_devices", d["m_devices"], lo=1, hi=256),
        power_budget=t.number("power_budget", d["power_budget"], lo=0.0, hi=1.0, lo_open=True),
        pathloss=t.string("pathloss", d["pathloss"], choices=PATHLOSS_MODELS),
    )
    t.done()
    top.done()
    return Scenario(path=file, name=name, description=description, seed=seed, origin=origin, area=area, dsm=dsm,
                    base_stations=bs, sumo=sumo, ground_devices=gd, uavs=uavs, episode=episode, radio=radio)


def scenario_search_path() -> list[Path]:
    """Folders searched for a scenario given by name: $COSIM_SCENARIOS, ./sumo_scenarios, the source tree's."""
    out = []
    env = os.environ.get("COSIM_SCENARIOS")
    if env:
        out.extend(Path(p) for p in env.split(os.pathsep) if p)
    out.append(Path.cwd() / "sumo_scenarios")
    out.append(Path(__file__).resolve().parent.parent / "sumo_scenarios")
    return out


DEFAULT_SCENARIO = "city-0"


def resolve_scenario(name_or_path: str | None) -> Path:
    """A scenario name (``city-0``) or a path (file or folder) -> the ``scenario.toml`` path."""
    target = name_or_path or DEFAULT_SCENARIO
    p = Path(target).expanduser()
    if p.suffix == ".toml" or os.sep in target or p.exists():
        return p / "scenario.toml" if p.is_dir() else p
    for folder in scenario_search_path():
        cand = folder / target / "scenario.toml"
        if cand.is_file():
            return cand
    where = ", ".join(str(f) for f in scenario_search_path())
    raise ScenarioError(f"no scenario named {target!r} (looked in {where})", field="--scenario")
