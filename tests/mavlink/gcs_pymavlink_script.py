"""A pymavlink ground station, run as its own process by test_mavlink_gcs.py.

    python gcs_pymavlink_script.py PORT N_UAVS UAV

Listens on udpin:127.0.0.1:PORT (where the fleet's udpout endpoint sends, like QGC on 14550), waits
for every vehicle, samples positions, arms UAV, takes it off, flies it offboard north at 2 m/s, then
switches UAV+1 to HOLD. Prints one JSON object; exits 1 on a failed step (the message says which).
"""

from __future__ import annotations

import json
import math
import os
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

PORT, N, UAV = (int(a) for a in sys.argv[1:4])
OUT: dict = {"steps": []}


def fail(msg: str) -> None:
    OUT["error"] = msg
    print(json.dumps(OUT), flush=True)
    sys.exit(1)


gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{PORT}", source_system=255, source_component=190,
                                 dialect="common")
M = gcs.mav


def pump(until: float, want: str | None = None, pred=None):
    """Read until a message of type ``want`` matching ``pred`` (returned), or until the deadline (None)."""
    while time.time() < until:
        m = gcs.recv_match(blocking=True, timeout=0.05)
        if m is None:
            continue
        t = m.get_type()
        if t == "HEARTBEAT" and m.get_srcComponent() == 1:
            OUT.setdefault("hb", {})[str(m.get_srcSystem())] = [m.type, m.autopilot, m.custom_mode, m.base_mode]
            if time.time() - last_hb[0] > 0.9:  # a GCS heartbeat, about 1 Hz
                M.heartbeat_send(6, 8, 0, 0, 4)
                last_hb[0] = time.time()
        if t == "GLOBAL_POSITION_INT":
            OUT.setdefault("positions", []).append([m.get_srcSystem(), m.time_boot_ms, m.lat, m.lon, m.alt,
                                                    m.relative_alt])
        if want is not None and t == want and (pred is None or pred(m)):
            return m
    return None


last_hb = [0.0]
t_end = time.time() + 6
while time.time() < t_end and len(OUT.get("hb", {})) < N:
    pump(time.time() + 0.2)
if sorted(OUT.get("hb", {})) != [str(i) for i in range(1, N + 1)]:
    fail(f"saw heartbeats from {sorted(OUT.get('hb', {}))}")
OUT["steps"].append("heartbeats")
pump(time.time() + 1.0)  # sample positions for a second


def command(sysid: int, cmd: int, *p: float) -> int:
    params = list(p) + [0.0] * (7 - len(p))
    M.command_long_send(sysid, 1, cmd, 0, *params)
    ack = pump(time.time() + 2.0, "COMMAND_ACK", lambda m: m.get_srcSystem() == sysid and m.command == cmd)
    if ack is None:
        fail(f"no ACK for command {cmd} to {sysid}")
    if (ack.target_system, ack.target_component) != (255, 190):
        fail(f"ACK addressed to {ack.target_system}/{ack.target_component}")
    return ack.result


# parameters and missions, as a ground station does on connect
M.param_request_list_send(UAV, 1)
params = {}
t_end = time.time() + 3
while time.time() < t_end:
    m = pump(t_end, "PARAM_VALUE", lambda m: m.get_srcSystem() == UAV)
    if m is None:
        break
    params[m.param_id] = m.param_value
    if len(params) == m.param_count:
        break
OUT["n_params"] = len(params)
M.mission_request_list_send(UAV, 1, 0)
mc = pump(time.time() + 2, "MISSION_COUNT", lambda m: m.get_srcSystem() == UAV)
OUT["mission_count"] = None if mc is None else mc.count

M.param_set_send(UAV, 1, b"MIS_TAKEOFF_ALT", 3.0, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
pv = pump(time.time() + 2, "PARAM_VALUE", lambda m: m.get_srcSystem() == UAV and m.param_id == "MIS_TAKEOFF_ALT")
if pv is None or abs(pv.param_value - 3.0) > 1e-6:
    fail("PARAM_SET MIS_TAKEOFF_ALT")
if command(UAV, 400, 1) != 0:
    fail("arm refused")
OUT["steps"].append("armed")
nan = float("nan")
if command(UAV, 22, 0, 0, 0, nan, nan, nan, nan) != 0:
    fail("takeoff refused")
hold = 50593792
m = pump(time.time() + 8, "HEARTBEAT", lambda m: m.get_srcSystem() == UAV and m.custom_mode == hold and m.base_mode
         & 128)
gp = pump(time.time() + 1, "GLOBAL_POSITION_INT", lambda m: m.get_srcSystem() == UAV)
if m is None or gp is None or abs(gp.relative_alt - 3000) > 200:
    fail(f"takeoff did not end in HOLD at 3 m (alt {None if gp is None else gp.relative_alt})")
OUT["steps"].append("took off")


def setpoints(seconds: float) -> None:
    t_end = time.time() + seconds
    while time.time() < t_end:
        M.set_position_target_local_ned_send(0, UAV, 1, 1, 3527, 0, 0, 0, 2.0, 0, 0, 0, 0, 0, 0, 0)
        pump(time.time() + 0.05)


setpoints(0.3)
lp0 = pump(time.time() + 1, "LOCAL_POSITION_NED", lambda m: m.get_srcSystem() == UAV)
M.command_long_send(UAV, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)
ack = pump(time.time() + 2, "COMMAND_ACK", lambda m: m.get_srcSystem() == UAV and m.command == 176)
if ack is None or ack.result != 0:
    fail("OFFBOARD refused")
setpoints(2.0)
lp1 = pump(time.time() + 1, "LOCAL_POSITION_NED", lambda m: m.get_srcSystem() == UAV)
hb = pump(time.time() + 1.5, "HEARTBEAT", lambda m: m.get_srcSystem() == UAV)
OUT["offboard_north_m"] = lp1.x - lp0.x
OUT["offboard_vx"] = lp1.vx
OUT["mode_in_offboard"] = hb.custom_mode
OUT["steps"].append("offboard")
other = UAV % N + 1
if command(other, 176, 1, 4, 3) != 0:
    fail("HOLD refused")
OUT["steps"].append("hold other")
OUT["ok"] = math.isfinite(OUT["offboard_north_m"])
print(json.dumps(OUT), flush=True)
