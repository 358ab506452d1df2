"""A stand-alone fleet on trivial kinematics, for trying ground stations and APIs against cosim's vehicles.

    python benchmarks/mavlink_demo.py --uavs 3 --duration 120
    python benchmarks/mavlink_demo.py --endpoint gcs=udpin:127.0.0.1:14560 --policy circle

Kinematics: position += commanded velocity * dt (no dynamics), clamped at the ground (z = 0);
the battery drains 0.1 %/s while armed. With ``--policy circle`` a PolicyLink flies every UAV on
a circle until an outside client takes it over. ``KinematicSim`` also drives the fleet of the
ground-station tests (tests/mavlink/test_mavlink_gcs.py).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import select
import sys
import threading
import time
from collections.abc import Callable

import numpy as np

from cosim.errors import CosimError
from cosim.mavlink import DEFAULT_ENDPOINTS, Fleet, FleetCommands, PolicyLink, Signing
from cosim.mavlink.transport import UdpTransport
from cosim.world.geo import GeoFrame

PolicyFn = Callable[[float, np.ndarray], np.ndarray]


def circle_policy(speed: float = 3.0, period_s: float = 40.0) -> PolicyFn:
    """Velocity along a circle (climbing to 10 m first), a stand-in for a trained actor."""
    def act(t: float, pos: np.ndarray) -> np.ndarray:
        w = 2 * math.pi / period_s
        v = np.zeros_like(pos)
        v[:, 0] = -speed * math.sin(w * t)
        v[:, 1] = speed * math.cos(w * t)
        v[:, 2] = np.clip(10.0 - pos[:, 2], -1.0, 2.0)
        return v
    return act


class KinematicSim:
    """Drives a Fleet the way the co-simulation loop does: publish, act, poll, read commands, integrate."""

    def __init__(self, fleet: Fleet, *, dt: float = 0.02, policy: PolicyFn | None = None,
                 engage: list[int] | None = None):
        self.fleet = fleet
        self.dt = dt
        self.t = 0.0
        self.pos = fleet.state.home.copy()
        self.vel = np.zeros_like(self.pos)
        self.battery = np.ones(fleet.n)
        self.policy_fn = policy
        self.link: PolicyLink | None = fleet.policy_link() if policy is not None else None
        self.lock = threading.Lock()
        self.history: dict[int, np.ndarray] = {}  # time_boot_ms -> published positions
        self.last: FleetCommands | None = None
        self.policy_vel: np.ndarray | None = None  # the policy's last action
        self._engage = engage
        self._engaged = False

    def step(self) -> FleetCommands:
        f = self.fleet
        with self.lock:
            f.publish_state(self.t, self.pos, self.vel, self.battery)
            self.history[f.state.time_boot_ms] = self.pos.copy()
            if len(self.history) > 20_000:
                self.history.pop(next(iter(self.history)))
            if self.link is not None and self.policy_fn is not None:
                if not self._engaged:
                    ok = self.link.engage(self._engage)
                    self._engaged = bool(ok[self._engage].all() if self._engage is not None else ok.all())
                self.policy_vel = self.policy_fn(self.t, self.pos)
                self.link.send_actions(self.policy_vel)
            f.poll()
            cmds = f.commands()
            self.last = cmds
            self.vel = cmds.vel_enu.copy()
            self.pos = self.pos + self.vel * self.dt
            ground = f.state.ground_z
            below = self.pos[:, 2] < ground
            self.pos[below, 2] = ground[below]
            self.vel[below, 2] = 0.0
            self.battery = np.clip(self.battery - cmds.armed * 0.001 * self.dt, 0.0, 1.0)
            self.t = round(self.t + self.dt, 9)
        return cmds

    def run(self, duration_s: float, stop: threading.Event | None = None) -> None:
        """Real-time: one step per dt of wall time, serving the links in between."""
        socks = [tr.sock for tr in self.fleet.transports.values() if isinstance(tr, UdpTransport)]
        t_end = time.monotonic() + duration_s
        next_t = time.monotonic()
        while time.monotonic() < t_end and not (stop is not None and stop.is_set()):
            self.step()
            next_t += self.dt
            while (left := next_t - time.monotonic()) > 0:  # serve the links until the next step
                if socks:
                    select.select(socks, [], [], min(left, 0.01))
                else:
                    time.sleep(left)
                with self.lock:
                    self.fleet.poll()

    def start(self, duration_s: float) -> tuple[threading.Thread, threading.Event]:
        stop = threading.Event()
        th = threading.Thread(target=self.run, args=(duration_s, stop), daemon=True)
        th.start()
        return th, stop


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python benchmarks/mavlink_demo.py", description=__doc__.split("\n")[0])
    ap.add_argument("--uavs", type=int, default=3)
    ap.add_argument("--lat", type=float, default=40.4168)
    ap.add_argument("--lon", type=float, default=-3.7038)
    ap.add_argument("--alt", type=float, default=650.0)
    ap.add_argument("--endpoint", action="append", help=f"repeatable; default {' '.join(DEFAULT_ENDPOINTS)}")
    ap.add_argument("--duration", type=float, default=3600.0)
    ap.add_argument("--policy", choices=["none", "circle"], default="none")
    ap.add_argument("--signing-passphrase")
    ap.add_argument("--signing-key-file")
    args = ap.parse_args(argv)
    try:
        signing = None
        if args.signing_passphrase:
            signing = Signing.from_passphrase(args.signing_passphrase)
        elif args.signing_key_file:
            signing = Signing.from_file(args.signing_key_file)
        frame = GeoFrame(args.lat, args.lon, args.alt)
        home = np.array([[10.0 * i, 0.0, 0.0] for i in range(args.uavs)])
        fleet = Fleet(frame, home, endpoints=args.endpoint or DEFAULT_ENDPOINTS, signing=signing,
                      record_frames=False)
    except CosimError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    with fleet:
        sim = KinematicSim(fleet, policy=circle_policy() if args.policy == "circle" else None)
        print(json.dumps({"ready": True, "sysids": fleet.sysids,
                          "endpoints": {n: list(fleet.endpoint_address(n)) for n in fleet.transports
                                        if n != "policy"}}), flush=True)
        with contextlib.suppress(KeyboardInterrupt):
            sim.run(args.duration)
        print(json.dumps({"stats": fleet.stats}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
