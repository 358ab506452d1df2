"""``cosim scenario build city|osm|net|bundled``: the scenario builders on the command line.

``register(scenario_subparsers)`` adds the ``build`` verb; user errors raise :class:`CosimError`
(the CLI prints one line and exits with code 2).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import fields
from pathlib import Path
from typing import Any

from cosim.errors import CosimError


def _floats(text: str, n: int | tuple[int, ...], what: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    ok = (n,) if isinstance(n, int) else n
    if len(vals) not in ok:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
    return vals


def _pair(what: str):
    return lambda t: _floats(t, 2, what)


def _common(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("scenario contents")
    g.add_argument("--out", "-o", required=True, type=Path, metavar="DIR", help="scenario folder to write")
    g.add_argument("--name", default=None, help="scenario name (default: the folder name)")
    g.add_argument("--seed", type=int, default=0, help="seed of every random draw (default 0)")
    g.add_argument("--res", type=float, default=None, metavar="M", help="DSM pitch in metres (default 1)")
    g.add_argument("--sites", type=int, default=None, metavar="N",
                   help="generated rooftop BS sites (default 6; capped at one per 150 m x 150 m)")
    g.add_argument("--site-layout", choices=("hex", "random"), default=None, help="generated site layout")
    g.add_argument("--gds", type=int, default=None, metavar="N", help="ground devices on open ground (default 30)")
    g.add_argument("--pd", type=_pair("MIN,MAX"), default=None, metavar="MIN,MAX",
                   help="pedestrian device count range the demand holds (default 0,50)")
    g.add_argument("--trips", type=int, default=None, metavar="N", help="randomTrips walks in the pool (200)")
    g.add_argument("--uavs", type=int, default=None, metavar="N", help="UAV tasks (default 4)")
    g.add_argument("--tick", type=float, default=None, metavar="S", help="env tick = SUMO step (default 1 s)")
    g.add_argument("--t-end", type=float, default=None, metavar="S", help="episode deadline (default 300 s)")


def _data_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("real data")
    g.add_argument("--origin", type=_pair("LAT,LON"), default=None, metavar="LAT,LON",
                   help="origin of the local frame (default: the south-west corner of the input)")
    g.add_argument("--dsm", type=Path, default=None, metavar="FILE",
                   help="a real DSM (GeoTIFF, .asc, .npy) instead of OSM buildings; referenced, not copied")
    g.add_argument("--dsm-kind", choices=("surface", "normalised"), default="surface",
                   help="surface = absolute heights; normalised = above ground (then --dem)")
    g.add_argument("--dem", type=Path, default=None, metavar="FILE", help="terrain raster for a normalised DSM")
    g.add_argument("--dsm-crs", default=None, metavar="CRS",
                   help='CRS of --dsm/--dem when the file has none ("local", "EPSG:25830")')
    g.add_argument("--cells", type=Path, default=None, metavar="CSV",
                   help="OpenCellID CSV: the cells within the area become the BS sites (default: rooftop sites)")
    g.add_argument("--cells-margin", type=float, default=0.0, metavar="M",
                   help="also keep cells up to M metres outside the area")


def _params(cls: type, args: argparse.Namespace, **extra: Any) -> Any:
    kw: dict[str, Any] = {"seed": args.seed}
    for key, attr in (("res_m", "res"), ("sites", "sites"), ("site_layout", "site_layout"),
                      ("gd_count", "gds"), ("trips", "trips"), ("uavs", "uavs"), ("tick_s", "tick"),
                      ("t_end_s", "t_end")):
        v = getattr(args, attr, None)
        if v is not None:
            kw[key] = v
    if args.pd is not None:
        lo, hi = args.pd
        if lo != int(lo) or hi != int(hi):
            raise CosimError(f"expected two integers, got {args.pd}", field="--pd")
        kw["pd_min"], kw["pd_max"] = int(lo), int(hi)
    kw.update({k: v for k, v in extra.items() if v is not None})
    names = {f.name for f in fields(cls)}
    try:
        p = cls(**{k: v for k, v in kw.items() if k in names})
        p.check()
    except (ValueError, TypeError) as exc:
        raise CosimError(str(exc), field="arguments") from None
    return p


def _heights(text: str):
    from cosim.scenarios.city import HeightDist

    parts = text.split(":")
    try:
        if parts[0] == "lognormal" and len(parts) == 5:
            return HeightDist("lognormal", *(float(v) for v in parts[1:]))
        if parts[0] == "uniform" and len(parts) == 3:
            return HeightDist("uniform", 0.0, 0.0, float(parts[1]), float(parts[2]))
    except ValueError:
        pass
    raise argparse.ArgumentTypeError(f"expected lognormal:MEDIAN:SIGMA:MIN:MAX or uniform:MIN:MAX, got {text!r}")


def _print(reports: list, t0: float) -> None:
    for r in reports:
        for line in r.lines():
            print(line)
    print(f"ok         built in {time.perf_counter() - t0:.1f} s")


def cmd_city(args: argparse.Namespace) -> int:
    from cosim.scenarios.city import CityParams, build_city

    block = None if args.block is None else (args.block * 2 if len(args.block) == 1 else args.block)
    p = _params(CityParams, args, layout=args.layout, block_m=block, lanes=args.lanes, density=args.density,
                heights=args.heights, size_m=args.size, origin=args.origin)
    t0 = time.perf_counter()
    _print([build_city(args.out, p, name=args.name, cells_csv=args.cells_out)], t0)
    return 0


def cmd_osm(args: argparse.Namespace) -> int:
    from cosim.scenarios.osm import build_osm
    from cosim.scenarios.scenario_files import ScenarioParams

    p = _params(ScenarioParams, args)
    t0 = time.perf_counter()
    _print([build_osm(args.out, args.file, p, name=args.name, origin=args.origin, area=args.area, dsm=args.dsm,
                      dsm_kind=args.dsm_kind, dem=args.dem, dsm_crs=args.dsm_crs, cells=args.cells,
                      cells_margin_m=args.cells_margin, default_height_m=args.default_height)], t0)
    return 0


def cmd_net(args: argparse.Namespace) -> int:
    from cosim.scenarios.osm import build_from_net
    from cosim.scenarios.scenario_files import ScenarioParams

    p = _params(ScenarioParams, args)
    t0 = time.perf_counter()
    _print([build_from_net(args.out, args.file, p, name=args.name, origin=args.origin, dsm=args.dsm,
                           dsm_kind=args.dsm_kind, dem=args.dem, dsm_crs=args.dsm_crs, cells=args.cells,
                           cells_margin_m=args.cells_margin)], t0)
    return 0


def cmd_bundled(args: argparse.Namespace) -> int:
    from cosim.scenarios.bundled import BUNDLED, build_bundled, check_bundled, default_root

    root = args.root or default_root()
    names = None if not args.only else [n.strip() for n in args.only.split(",") if n.strip()]
    for n in names or []:
        if n not in BUNDLED:
            raise CosimError(f"no bundled map {n!r} (known: {', '.join(BUNDLED)})", field="--only")
    t0 = time.perf_counter()
    if args.check:
        problems = check_bundled(root, names)
        for line in problems:
            print(f"differs    {line}")
        if problems:
            raise CosimError(f"{len(problems)} bundled file(s) do not match their seeds", field="--check")
        print(f"ok         {len(names or BUNDLED)} bundled maps reproduce from their seeds "
              f"({time.perf_counter() - t0:.1f} s)")
        return 0
    (root / "sumo_scenarios").mkdir(parents=True, exist_ok=True)
    _print(build_bundled(root, names), t0)
    return 0


def register(scenario_subparsers: argparse._SubParsersAction) -> None:
    """Add ``build`` (with ``city``, ``osm``, ``net``, ``bundled``) to ``cosim scenario``."""
    b = scenario_subparsers.add_parser(
        "build", help="build a scenario (procedural city, OSM extract, SUMO network, bundled maps)",
        description="Build a scenario folder: SUMO network, pedestrian trip pool, DSM, BS sites (OpenCellID CSV), "
                    "GDs, UAV tasks and scenario.toml.")
    sub = b.add_subparsers(dest="build_kind", metavar="KIND")
    sub.required = True

    c = sub.add_parser("city", help="procedural city (seeded)", description=(
        "A seeded procedural city: netgenerate streets with sidewalks and crossings, buildings on lots between "
        "the streets, rooftop BS sites, GDs on open ground, randomTrips pedestrians, UAV tasks."))
    _common(c)
    g = c.add_argument_group("city")
    g.add_argument("--layout", choices=("grid", "perturbed", "superblock", "spider"), default=None)
    g.add_argument("--block", type=lambda t: _floats(t, (1, 2), "X[,Y]"), default=None, metavar="X[,Y]",
                   help="street spacing in metres (grid layouts; default 120)")
    g.add_argument("--lanes", type=int, default=None, help="lanes per direction (default 1)")
    g.add_argument("--density", type=float, default=None, help="share of lots built, 0..1 (default 0.75)")
    g.add_argument("--heights", type=_heights, default=None, metavar="DIST",
                   help="lognormal:MEDIAN:SIGMA:MIN:MAX or uniform:MIN:MAX (default lognormal:18:0.45:4:90)")
    g.add_argument("--size", type=float, default=None, metavar="M", help="side of the square area (default 800)")
    g.add_argument("--origin", type=_pair("LAT,LON"), default=None, metavar="LAT,LON",
                   help="WGS84 position of the area's south-west corner")
    g.add_argument("--cells-out", type=Path, default=None, metavar="CSV",
                   help="where to write the sites (default: OUT/cells.csv)")
    c.set_defaults(func=cmd_city)

    o = sub.add_parser("osm", help="from an OpenStreetMap extract (.osm, .osm.gz)", description=(
        "A scenario from an OSM extract: netconvert with the pedestrian typemaps (sidewalks, crossings), "
        "unreachable sidewalks removed, buildings rasterised (height, building:levels x 3 m, or a default)."))
    o.add_argument("file", type=Path, help="the .osm or .osm.gz file")
    _common(o)
    _data_args(o)
    o.add_argument("--area", type=lambda t: _floats(t, 4, "X0,Y0,X1,Y1"), default=None, metavar="X0,Y0,X1,Y1",
                   help="task area in local metres from the origin (default: the extract's bounds)")
    o.add_argument("--default-height", type=float, default=10.0, metavar="M",
                   help="height of buildings without height or levels tags (default 10)")
    o.set_defaults(func=cmd_osm)

    n = sub.add_parser("net", help="from an existing SUMO network (.net.xml[.gz])", description=(
        "A scenario around an existing SUMO network: flat ground unless --dsm is given."))
    n.add_argument("file", type=Path, help="the .net.xml or .net.xml.gz file")
    _common(n)
    _data_args(n)
    n.set_defaults(func=cmd_net)

    a = sub.add_parser("bundled", help="regenerate the bundled maps city-0..city-9",
                       description="Rebuild the bundled maps (sumo_scenarios/city-*, opencellid_data/city-*.csv) "
                                   "from their fixed seeds, or --check that they reproduce.")
    a.add_argument("--only", default=None, metavar="NAMES", help="comma-separated subset, e.g. city-0,city-3")
    a.add_argument("--check", action="store_true", help="build into a temporary folder and compare, write nothing")
    a.add_argument("--root", type=Path, default=None, metavar="DIR",
                   help="folder holding sumo_scenarios/ and opencellid_data/ (default: the source tree)")
    a.set_defaults(func=cmd_bundled)
