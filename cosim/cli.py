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


def _default_policy() -> str | None:
    """The shipped checkpoint for the bundled maps, if present (else the direct baseline)."""
    from pathlib import Path

    for cand in (Path.cwd() / "checkpoints" / "pan-eac.pt", Path(__file__).resolve().parent.parent / "checkpoints"
                 / "pan-eac.pt"):
        if cand.is_file():
            return str(cand)
    return None


def cmd_run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from cosim.config import load_scenario, resolve_scenario
    from cosim.loop import CoSimulation, RunConfig
    from cosim.mavlink import Signing

    if args.ticks is not None and args.ticks < 1:
        raise CosimError(f"expected a number of ticks >= 1, got {args.ticks}", field="--ticks")
    if args.realtime < 0:
        raise CosimError(f"expected a factor >= 0, got {args.realtime}", field="--realtime")
    sc = load_scenario(resolve_scenario(args.scenario))
    seed = sc.seed if args.seed is None else args.seed
    out = None if args.no_record else Path(args.out or f"runs/{sc.name}-seed{seed}.mcap")
    signing = None
    if args.mavlink_signing_key_file:
        signing = Signing.from_file(args.mavlink_signing_key_file)
    elif args.mavlink_signing_passphrase:
        signing = Signing.from_passphrase(args.mavlink_signing_passphrase)
    policy = args.policy if args.policy is not None else _default_policy()
    cfg = RunConfig(scenario=str(sc.path), policy=policy, seed=seed, ticks=args.ticks, realtime=args.realtime,
                    mavlink_udp=not args.no_mavlink_udp, endpoints=tuple(args.mavlink) if args.mavlink else None,
                    sysid_base=args.mavlink_sysid_base, allow_remote=args.mavlink_allow_remote, signing=signing,
                    out=out, foxglove_port=args.foxglove)
    progress = _Progress(sc.episode.t_end_s / sc.episode.tick_s if args.ticks is None else args.ticks,
                         enabled=not args.quiet)
    from cosim.record import install_signal_handlers

    with CoSimulation(cfg) as sim:
        restore = install_signal_handlers(sim.recorder) if sim.recorder is not None else None
        try:
            print(f"cosim run: {sc.name}, seed {seed}, policy {getattr(sim.policy, 'name', policy)}, "
                  f"{sim.env.n_uav} UAVs; MAVLink "
                  + (", ".join(f"{e}" for e in sim.fleet.transports if e != "policy") or "in-process only")
                  + (f"; recording to {out}" if out else "")
                  + (f"; Foxglove live on ws://127.0.0.1:{sim.live.port}" if sim.live else ""), flush=True)
            summary = sim.run(on_tick=progress.update)
        finally:
            progress.close()
            if restore is not None:
                restore()
    for row in summary.table():
        print(row)
    if out is not None:
        print(f"recorded {out} ({out.stat().st_size / 1e6:.1f} MB)")
    return 0


class _Progress:
    """A one-line progress bar on stderr (only on a terminal)."""

    def __init__(self, total: float, enabled: bool = True):
        self.total = max(int(total), 1)
        self.enabled = enabled and sys.stderr.isatty()
        self.t0 = time.perf_counter()

    def update(self, sim) -> None:
        if not self.enabled or sim.tick % 5:
            return
        frac = min(sim.tick / self.total, 1.0)
        bar = "#" * int(30 * frac)
        rate = sim.tick / max(time.perf_counter() - self.t0, 1e-9)
        print(f"\r[{bar:<30}] {sim.tick}/{self.total} ticks, {rate:.0f} ticks/s, "
              f"{len(sim.env.agents)} UAVs flying", end="", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.enabled:
            print(file=sys.stderr)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cosim",
        description="Multi-UAV co-simulation over real cities: SUMO pedestrians, 3GPP radio over a DSM, "
                    "FM-EAC control, MAVLink and MCAP.")
    parser.add_argument("--version", action="version", version=f"cosim {__version__}")
    sub = parser.add_subparsers(dest="verb", metavar="VERB")
    sub.required = True

    p = sub.add_parser("run", help="run a scenario headless (SUMO + radio + policy + MAVLink + MCAP)",
                       description="Run the co-simulation headless: SUMO pedestrians, the radio model, the policy "
                                   "commanding the UAVs through MAVLink, every tick recorded to MCAP.")
    _add_scenario_arg(p)
    p.add_argument("--policy", default=None, metavar="CKPT|direct",
                   help="policy checkpoint (default: the shipped checkpoints/pan-eac.pt, else the direct baseline)")
    p.add_argument("--seed", type=int, default=None, help="run seed (default: the scenario's seed)")
    p.add_argument("--ticks", type=int, default=None, help="stop after N ticks (default: the whole episode)")
    p.add_argument("--realtime", type=float, default=0.0, metavar="FACTOR",
                   help="pace to FACTOR x real time (default 0: as fast as possible)")
    p.add_argument("--out", default=None, metavar="FILE.mcap",
                   help="MCAP output (default runs/<scenario>-seed<S>.mcap)")
    p.add_argument("--no-record", action="store_true", help="do not write an MCAP file")
    p.add_argument("--foxglove", type=int, nargs="?", const=8765, default=None, metavar="PORT",
                   help="also serve the run live to the Foxglove app (WebSocket on 127.0.0.1, default port 8765)")
    p.add_argument("--mavlink", action="append", default=None, metavar="NAME=udpout:HOST:PORT",
                   help="a MAVLink UDP endpoint (repeatable; default gcs=udpout:127.0.0.1:14550 and "
                        "api=udpout:127.0.0.1:14540)")
    p.add_argument("--no-mavlink-udp", action="store_true", help="in-process MAVLink only (no UDP endpoints)")
    p.add_argument("--mavlink-sysid-base", type=int, default=1, help="sysid of uav_0 (default 1)")
    p.add_argument("--mavlink-allow-remote", action="store_true", help="allow endpoints beyond loopback")
    p.add_argument("--mavlink-signing-passphrase", default=None, help="MAVLink 2 signing key from a passphrase")
    p.add_argument("--mavlink-signing-key-file", default=None, help="MAVLink 2 signing key file (32 bytes)")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("scenario", help="check or build scenarios", description="Check or build scenarios.")
    ssub = p.add_subparsers(dest="scenario_verb", metavar="ACTION")
    ssub.required = True
    c = ssub.add_parser("check", help="validate a scenario and print a summary",
                        description="Validate a scenario file (every key, every file it names) and summarise it.")
    c.add_argument("path", nargs="?", default=None, metavar="NAME|PATH",
                   help="scenario name or path (default: city-0)")
    c.set_defaults(func=cmd_scenario_check)
    from cosim.fmeac import cli as fmeac_cli
    from cosim.record import cli as record_cli
    from cosim.scenarios import build_cli

    build_cli.register(ssub)
    fmeac_cli.register(sub)
    q = record_cli.register(sub)["replay"]
    q.add_argument("--verify", action="store_true",
                   help="re-simulate from the recorded scenario, seed and policy; report whether every step matches")
    q.add_argument("--mavlink", action="append", default=None, metavar="NAME=udpout:HOST:PORT",
                   help="re-emit the recorded vehicles as live MAVLink on this endpoint (repeatable; paced at "
                        "--rate, default 1)")
    q.set_defaults(func=cmd_replay)
    return parser


def cmd_replay(args: argparse.Namespace) -> int:
    from cosim.record import cli as record_cli

    if args.verify:
        from cosim.loop import verify_log

        rep = verify_log(args.file)
        if rep.ok:
            print(f"verify     OK: all {rep.ticks} recorded ticks match the re-simulation")
            return 0
        print(f"verify     MISMATCH at step {rep.first_mismatch} ({rep.matched}/{rep.ticks} ticks matched); "
              f"fields: {', '.join(rep.fields)}")
        return 1
    sink = None
    if args.mavlink:
        from cosim.loop import MavlinkReplay
        from cosim.record import LogReader

        with LogReader(args.file) as r:
            frame = r.frame()
        sink = MavlinkReplay(frame, args.mavlink)
        args.replay_tick_sinks = [*args.replay_tick_sinks, sink]
    try:
        return record_cli.cmd_replay(args)
    finally:
        if sink is not None:
            sink.close()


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
