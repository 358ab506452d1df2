"""A pymavlink ground station (run as a separate process by test_loop.py).

Listens on udpin:127.0.0.1:PORT, waits for the vehicles' heartbeats, reads their positions, then takes
UAV 2 (sysid 2) into its own OFFBOARD control, flying north at 3 m/s. Prints a JSON report on stdout.
"""

import json
import sys
import time

from pymavlink import mavutil

port, n_uav = int(sys.argv[1]), int(sys.argv[2])
deadline = time.monotonic() + 25.0
m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
seen: set[int] = set()
pos: dict[int, list] = {}
while time.monotonic() < deadline and (len(seen) < n_uav or len(pos) < n_uav):
    msg = m.recv_match(type=["HEARTBEAT", "GLOBAL_POSITION_INT"], blocking=True, timeout=0.5)
    if msg is None:
        continue
    sid = msg.get_srcSystem()
    if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1:
        seen.add(sid)
    elif msg.get_type() == "GLOBAL_POSITION_INT" and sid not in pos:
        pos[sid] = [msg.time_boot_ms, msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1e3]


def setpoint() -> None:
    m.mav.set_position_target_local_ned_send(0, 2, 1, mavutil.mavlink.MAV_FRAME_LOCAL_NED, 3527,
                                             0, 0, 0, 3.0, 0.0, 0.0, 0, 0, 0, 0, 0)


ack = None
t_mode = None
t0 = time.monotonic()
while time.monotonic() < min(deadline, t0 + 4.0):
    setpoint()
    if t_mode is None and time.monotonic() - t0 > 0.5:
        m.mav.command_long_send(2, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
        t_mode = time.monotonic()
    msg = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.1)
    if msg is not None and msg.get_srcSystem() == 2 and msg.command == mavutil.mavlink.MAV_CMD_DO_SET_MODE:
        ack = msg.result
print(json.dumps({"seen": sorted(seen), "pos": {str(k): v for k, v in pos.items()}, "ack": ack}))
