"""The ``cosim`` command line. User errors (:class:`CosimError`) print one line and exit with code 2."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

from cosim import __version__
from cosim.errors import CosimError


def _add_scenario_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", "-s", default=None, metavar="NAME|PATH",
                   help="bundled scenario name (default: city-0) or a scenario.toml / its folder")


def _load(name_or_path: str | None):
    from cosim.config import load_scenario, resolve_scenario
    from cosim.world.world import load_world

    return load_world(load_scenario(resolve_scenario(name_or_path)))


def summary_lines(world, n_gd: int | None = None) -> list[str]:
    """A human summary of a loaded world (used by ``scenario check`` and ``run``)."""
    sc = world.scenario
    dsm = world.dsm
    w, h = sc.area.size_m
    bmask = dsm.building_mask
    heights = dsm.object_height_m[bmask]
    sites = world.sites
    gd = sc.ground_devices
    gd_text = f"{gd.count} (random on open ground)" if gd.file is None else f"{n_gd} from {gd.file.name}"
    uav = sc.uavs
    tasks = f"random tasks, min trip {uav.min_trip_m:g} m" if uav.rule else "fixed tasks"
    uav_text = f"{uav.count} ({tasks})"
    return [
        f"scenario   {sc.name}  ({sc.path})",
        f"origin     lat {sc.origin.lat:.6f}, lon {sc.origin.lon:.6f}, alt {sc.origin.alt_m:g} m",
        f"area       {w:g} m x {h:g} m  (x {sc.area.x_min_m:g}..{sc.area.x_max_m:g}, "
        f"y {sc.area.y_min_m:g}..{sc.area.y_max_m:g})",
        f"dsm        {dsm.shape[1]} x {dsm.shape[0]} cells at {dsm.res_m:g} m from {sc.dsm.file.name}; "
        f"buildings {100 * bmask.mean():.1f}% of cells"
        + (f", height {heights.min():.1f}..{heights.max():.1f} m (mean {heights.mean():.1f})" if heights.size else ""),
        f"sites      {sites.n_sites} sites, {sites.n_antennas} sectors from {sc.base_stations.file.name} "
        f"({sites.stats['cells_used']} cells used, {sites.stats['skipped']} rows skipped)",
        f"GDs        {gd_text}",
        (f"PD routes  trip pool of {len(sc.sumo.routes)} file(s) on {sc.sumo.net.name}; PDs held in "
         f"[{sc.sumo.pd_min}, {sc.sumo.pd_max}]" if sc.sumo.demand == "hold" else
         f"PD routes  {len(sc.sumo.routes)} person file(s) replayed on {sc.sumo.net.name}"),
        f"UAVs       {uav_text}, altitude {uav.altitude_min_m:g}..{uav.altitude_max_m:g} m, type {uav.type}",
        f"episode    tick {sc.episode.tick_s:g} s, T_end {sc.episode.t_end_s:g} s, d_end {sc.episode.d_end_m:g} m",
        f"radio      {sc.radio.pathloss} at {sc.radio.carrier_ghz:g} GHz, {sc.radio.bandwidth_mhz:g} MHz, "
        f"m = {sc.radio.m_devices} devices per UAV",
    ]


def cmd_scenario_check(args: argparse.Namespace) -> int:
    import numpy as np

    from cosim.world.world import place_ground_devices, uav_tasks

    t0 = time.perf_counter()
    world = _load(args.path)
    rng = np.random.default_rng(world.scenario.seed)
    gds = place_ground_devices(world, rng)
    start, dest = uav_tasks(world, rng)
    _check_tasks(world, start, dest)
    for line in summary_lines(world, len(gds)):
        print(line)
    print(f"ok         valid ({time.perf_counter() - t0:.2f} s)")
    return 0


def _check_tasks(world, start, dest) -> None:
    """UAV start/destination points must lie above the DSM surface."""
    from cosim.errors import ScenarioError

    for what, pts in (("start_m", start), ("destination_m", dest)):
        surf = world.dsm.surface_at(pts[:, 0], pts[:, 1])
        bad = pts[:, 2] <= surf
        if bad.any():
            i = int(bad.nonzero()[0][0])
            raise ScenarioError(f"UAV {i} at z = {pts[i, 2]:g} m is inside the DSM surface ({surf[i]:.1f} m)",
                                file=world.scenario.path, field=f"uavs.{what}[{i}]")


def cmd_run(args: argparse.Namespace) -> int:
    import numpy as np

    from cosim.world.world import place_ground_devices, uav_tasks

    world = _load(args.scenario)
    sc = world.scenario
    seed = sc.seed if args.seed is None else args.seed
    rng = np.random.default_rng(seed)
    gds = place_ground_devices(world, rng)
    start, dest = uav_tasks(world, rng)
    _check_tasks(world, start, dest)
    for line in summary_lines(world, len(gds)):
        print(line)
    print(f"seed       {seed}: {len(gds)} GDs placed, {len(start)} UAV tasks, "
          f"mean trip {np.mean(np.linalg.norm(dest[:, :2] - start[:, :2], axis=1)):.0f} m")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cosim",
        description="Multi-UAV co-simulation over real cities: SUMO pedestrians, 3GPP radio over a DSM, "
                    "FM-EAC control, MAVLink and MCAP.")
    parser.add_argument("--version", action="version", version=f"cosim {__version__}")
    sub = parser.add_subparsers(dest="verb", metavar="VERB")
    sub.required = True

    p = sub.add_parser("run", help="run a scenario headless", description="Run a scenario headless.")
    _add_scenario_arg(p)
    p.add_argument("--seed", type=int, default=None, help="run seed (default: the scenario's seed)")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("scenario", help="check or build scenarios", description="Check or build scenarios.")
    ssub = p.add_subparsers(dest="scenario_verb", metavar="ACTION")
    ssub.required = True
    c = ssub.add_parser("check", help="validate a scenario and print a summary",
                        description="Validate a scenario file (every key, every file it names) and summarise it.")
    c.add_argument("path", nargs="?", default=None, metavar="NAME|PATH",
                   help="scenario name or path (default: city-0)")
    c.set_defaults(func=cmd_scenario_check)
    from cosim.record import cli as record_cli
    from cosim.traffic import build_cli

    build_cli.register(ssub)
    record_cli.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except CosimError as exc:
        print(f"cosim: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("cosim: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
