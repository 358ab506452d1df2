"""``cosim record recover`` and ``cosim replay``: wired into cosim/cli.py by ``register(subparsers)``.

Replay hooks: a caller may attach sinks before running the command, via
``parser.set_defaults(replay_sinks=[...], replay_tick_sinks=[...])`` or on the parsed ``args``:
``replay_sinks`` get every :class:`~cosim.record.reader.LogMessage` in the window (paced),
``replay_tick_sinks`` every :class:`~cosim.record.types.TickRecord`. With a sink attached and no
``--rate``, playback runs at 1x real time.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from cosim.errors import CosimError


def _seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a time in seconds, got {text!r}") from None
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"expected a time >= 0 s, got {text!r}")
    return v


def _rate(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"expected a rate >= 0 (0 = as fast as possible), got {text!r}")
    return v


def default_recovered_path(path: Path) -> Path:
    """``run.mcap`` -> ``run.recovered.mcap``."""
    return path.with_name(f"{path.stem}.recovered{path.suffix or '.mcap'}")


def cmd_recover(args: argparse.Namespace) -> int:
    from cosim.record.reader import recover

    src = Path(args.file)
    if not src.is_file():
        raise CosimError("no such file", file=src)
    out = Path(args.out) if args.out else default_recovered_path(src)
    rep = recover(src, out)
    print(rep.line())
    return rep.exit_code


def _tick_line(tick) -> str:
    def fmt(a: np.ndarray, spec: str = ".2f") -> str:
        return "[" + " ".join(format(float(v), spec) for v in a) + "]"

    return (f"t {tick.t_s:10.3f} s  step {tick.step:6d}  bat {fmt(tick.uav_battery_frac)}  "
            f"r {fmt(tick.r)}  r_hat {fmt(tick.r_hat)}  qos {fmt(tick.qos)}  PDs {len(tick.pd_ids)}")


def cmd_replay(args: argparse.Namespace) -> int:
    from cosim.record.reader import LogReader, Replayer, TickAssembler

    path = Path(args.file)
    if not path.is_file():
        raise CosimError("no such file", file=path)
    if args.start is not None and args.end is not None and args.end < args.start:
        raise CosimError(f"--end {args.end:g} is before --start {args.start:g}")
    sinks = list(getattr(args, "replay_sinks", None) or [])
    tick_sinks = list(getattr(args, "replay_tick_sinks", None) or [])
    with LogReader(path) as r:
        summary = r.summary()
    for line in summary.lines(topics=args.topics):
        print(line)
    windowed = args.start is not None or args.end is not None
    if args.rate is None and not (windowed or sinks or tick_sinks):
        if args.plot:
            n = _plot(args, path)
            print(f"plot       {args.plot} ({n} ticks)")
        return 0
    rate = args.rate if args.rate is not None else (1.0 if sinks or tick_sinks else 0.0)
    echo = args.rate is not None
    player = Replayer(path, start_s=args.start, end_s=args.end, rate=rate)
    asm = TickAssembler()
    first = last = None
    for msg in player.messages():
        for sink in sinks:
            sink(msg)
        tick = asm.push(msg)
        if tick is None:
            continue
        player.stats.ticks += 1
        first = first or tick
        last = tick
        for sink in tick_sinks:
            sink(tick)
        if echo:
            print(_tick_line(tick), flush=True)
    st = player.stats
    span = "" if st.first_s is None else f" over {st.first_s:.3f}..{st.last_s:.3f} s"
    pace = "as fast as possible" if rate == 0 else f"rate {rate:g}, max lag {st.max_lag_s * 1e3:.1f} ms"
    print(f"window     {st.ticks} ticks, {st.messages} messages{span}; {st.wall_s:.3f} s wall ({pace})")
    if args.topics:
        for topic, n in sorted(st.per_topic.items()):
            print(f"  {topic}  {n}")
    if first is not None and last is not None:
        dist = np.linalg.norm(last.uav_pos - first.uav_pos, axis=1)
        for i in range(len(last.uav_pos)):
            x, y, z = last.uav_pos[i]
            print(f"uav_{i}      at ({x:.1f}, {y:.1f}, {z:.1f}) m, {last.uav_mode[i]}, battery "
                  f"{last.uav_battery_frac[i] * 100:.1f}%, moved {dist[i]:.1f} m, energy "
                  f"{(last.uav_energy_j[i] - first.uav_energy_j[i]) / 1e3:.1f} kJ in the window")
    if args.plot:
        n = _plot(args, path)
        print(f"plot       {args.plot} ({n} ticks)")
    return 0


def _plot(args: argparse.Namespace, path: Path) -> int:
    from cosim.record.plot import plot_log

    return plot_log(path, args.plot, args.start, args.end)


def register(subparsers: argparse._SubParsersAction) -> dict[str, argparse.ArgumentParser]:
    """Add ``record`` (with ``recover``) and ``replay``; returns the parsers by name for further options."""
    p = subparsers.add_parser("record", help="MCAP log tools (recover)", description="Tools for cosim MCAP logs.")
    rsub = p.add_subparsers(dest="record_verb", metavar="ACTION")
    rsub.required = True
    r = rsub.add_parser(
        "recover", help="salvage a truncated log (killed recorder)",
        description="Copy every readable record of a truncated or unfinished MCAP log into a finished, indexed "
                    "one. Exit 0: the input was complete; 3: its unreadable tail was dropped.")
    r.add_argument("file", metavar="FILE", help="the MCAP log to salvage")
    r.add_argument("-o", "--out", metavar="OUT", default=None,
                   help="output file (default: FILE with .recovered before the extension)")
    r.set_defaults(func=cmd_recover)

    q = subparsers.add_parser(
        "replay", help="summarise or play back a log",
        description="Print a summary of a cosim MCAP log (span, ticks, metadata, attachments). With --start/--end "
                    "or --rate, play back the window in simulated-time order and summarise it.")
    q.add_argument("file", metavar="FILE", help="the MCAP log")
    q.add_argument("--topics", action="store_true", help="list topics with message counts and schemas")
    q.add_argument("--start", type=_seconds, metavar="S", default=None, help="window start, simulated s")
    q.add_argument("--end", type=_seconds, metavar="S", default=None, help="window end, simulated s (inclusive)")
    q.add_argument("--rate", type=_rate, metavar="R", default=None,
                   help="play back at R x real time, printing each tick (0 = as fast as possible)")
    q.add_argument("--plot", metavar="PNG", default=None, help="write the 3-D trajectory plot to PNG")
    q.set_defaults(func=cmd_replay, replay_sinks=[], replay_tick_sinks=[])
    return {"record": p, "recover": r, "replay": q}
