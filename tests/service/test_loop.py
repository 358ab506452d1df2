"""The co-simulation service end to end: policy -> MAVLink -> vehicles -> env, recorded to MCAP."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cosim.loop import CoSimulation, RunConfig, verify_log
from cosim.record import iter_ticks, open_log
from tests.conftest import assert_same_record, write_tiny_scenario

PER_TICK = ("/tf", "/uav/gps", "/scene/uavs", "/scene/links", "/pedestrians/points", "/uav/state", "/radio/links",
            "/rl/step")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return write_tiny_scenario(tmp_path_factory.mktemp("svc") / "tiny")


def _run(tiny, out, ticks=25, seed=3, **kw):
    cfg = RunConfig(scenario=str(tiny), seed=seed, ticks=ticks, mavlink_udp=False, out=out, **kw)
    with CoSimulation(cfg) as sim:
        return sim.run()


def test_recorded_run_is_complete_and_verifies(tiny, tmp_path):
    out = tmp_path / "a.mcap"
    summary = _run(tiny, out)
    log = open_log(out)
    n = summary.ticks
    assert n == log.ticks and n > 5
    for t in log.topics:
        assert t.schema and t.schema_encoding in ("protobuf", "jsonschema"), t.topic  # every topic has a schema
    counts = {t.topic: t.count for t in log.topics}
    for topic in PER_TICK:
        assert counts[topic] == n, topic
    assert counts["/mavlink/to_uav"] >= n * 2  # a setpoint and a power split per UAV and tick, at least
    ticks = list(iter_ticks(out))
    t = np.array([k.t_s for k in ticks])
    assert np.all(np.diff(t) > 0) and len(ticks) == n
    meta = log.metadata["cosim.run"]
    assert meta["seed"] == "3" and meta["scenario"] == "tiny" and meta["policy_spec"] == "direct"
    assert verify_log(out).ok


def test_same_seed_same_payloads(tiny, tmp_path):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    _run(tiny, a)
    _run(tiny, b)
    ta, tb = list(iter_ticks(a)), list(iter_ticks(b))
    assert len(ta) == len(tb) and all(x.equals(y) for x, y in zip(ta, tb, strict=True))
    from cosim.record import LogReader

    with LogReader(a) as ra, LogReader(b) as rb:
        fa = [(f.t_s, f.direction, f.raw) for f in ra.mavlink()]
        fb = [(f.t_s, f.direction, f.raw) for f in rb.mavlink()]
    assert fa == fb and len(fa) > 0
    c = tmp_path / "c.mcap"
    _run(tiny, c, seed=4)
    assert not all(x.equals(y) for x, y in zip(ta, iter_ticks(c), strict=False))


def _start_paced_run(tiny, out: Path) -> subprocess.Popen:
    """`cosim run` at 20x real time in a subprocess; returns once its log has some ticks in it."""
    cmd = [sys.executable, "-m", "cosim", "run", "--scenario", str(tiny), "--realtime", "20", "--no-mavlink-udp",
           "--policy", "direct", "--out", str(out), "--quiet"]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (out.exists() and out.stat().st_size > 20000):
        time.sleep(0.2)
    return p


def test_sigkill_leaves_a_recoverable_file(tiny, tmp_path):
    out = tmp_path / "k.mcap"
    p = _start_paced_run(tiny, out)
    time.sleep(1.5)  # past a flush interval
    p.send_signal(signal.SIGKILL)
    p.wait(timeout=10)
    assert out.exists()
    r = subprocess.run([sys.executable, "-m", "cosim", "record", "recover", str(out), "-o", str(tmp_path / "r.mcap")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode in (0, 3), r.stderr
    ticks = list(iter_ticks(tmp_path / "r.mcap"))
    assert len(ticks) >= 10
    assert [k.step for k in ticks] == list(range(len(ticks)))


def test_sigterm_finishes_the_file(tiny, tmp_path):
    out = tmp_path / "t.mcap"
    p = _start_paced_run(tiny, out)
    p.send_signal(signal.SIGTERM)
    p.wait(timeout=20)
    log = open_log(out)  # a finished file: no recovery needed
    assert log.ticks > 0


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_ground_station_sees_vehicles_and_takes_one_over(tiny, tmp_path):
    port = _free_udp_port()
    gcs = subprocess.Popen([sys.executable, str(Path(__file__).with_name("gcs_script.py")), str(port), "2"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           env={**os.environ, "PYTHONUNBUFFERED": "1"})
    out = tmp_path / "g.mcap"
    cfg = RunConfig(scenario=str(tiny), seed=3, ticks=36, realtime=4.0, out=out,
                    endpoints=(f"gcs=udpout:127.0.0.1:{port}",))
    try:
        with CoSimulation(cfg) as sim:
            sim.run()
        report, err = gcs.communicate(timeout=40)
    finally:
        gcs.kill()
    assert report.strip(), err
    rep = json.loads(report.strip().splitlines()[-1])
    assert rep["seen"] == [1, 2]
    assert rep["ack"] == 0  # MAV_RESULT_ACCEPTED: OFFBOARD under the GCS's own setpoints
    ticks = {round(k.t_s * 1000): k for k in iter_ticks(out)}
    from cosim.world.geo import GeoFrame

    frame = GeoFrame(52.5, 13.4)
    start = next(iter(ticks.values()))
    for sid, (t_ms, lat, lon, _alt) in rep["pos"].items():
        x, y = frame.to_local(lon, lat)
        k = ticks.get(t_ms)
        # telemetry of tick t carries the state recorded at t; before the first tick, the start position
        ref = k.uav_pos[int(sid) - 1] if k is not None else start.uav_pos[int(sid) - 1] - start.uav_vel[int(sid) - 1]
        assert np.hypot(float(x) - ref[0], float(y) - ref[1]) < 0.2, (sid, t_ms)
    vel = np.array([k.uav_vel[1] for k in ticks.values()])
    gcs_ticks = np.all(np.abs(vel - [0.0, 3.0, 0.0]) < 1e-6, axis=1)  # north 3 m/s = ENU (0, 3, 0)
    assert gcs_ticks.sum() >= 3
    vel0 = np.array([k.uav_vel[0] for k in ticks.values()])
    assert np.abs(vel0[gcs_ticks]).max() > 1.0  # the policy kept flying UAV 0 meanwhile
    rep = verify_log(out)  # the outside commands are not in the re-simulation: it diverges where they began
    assert not rep.ok and rep.first_mismatch is not None and 0 < rep.first_mismatch <= min(
        k.step for k, g in zip(ticks.values(), gcs_ticks, strict=True) if g)


def test_foxglove_live_serves_the_recorded_topics(tiny, tmp_path):
    import struct

    from websockets.sync.client import connect

    cfg = RunConfig(scenario=str(tiny), seed=3, ticks=30, mavlink_udp=False, out=tmp_path / "f.mcap", foxglove_port=0)
    with CoSimulation(cfg) as sim:
        url = f"ws://127.0.0.1:{sim.live.port}"
        with connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=10) as ws:
            channels: dict[str, dict] = {}
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline and len(channels) < len(sim.recorder.channel_specs()):
                msg = json.loads(ws.recv(timeout=5))
                if msg.get("op") == "advertise":
                    channels.update({c["topic"]: c for c in msg["channels"]})
            assert set(channels) == set(sim.recorder.channel_specs())
            tf = channels["/tf"]
            assert tf["schemaName"] == "foxglove.FrameTransforms" and tf["encoding"] == "protobuf"
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": channels["/tf"]["id"]}]}))
            time.sleep(0.3)
            for _ in range(5):
                sim.step()
            got = []
            while len(got) < 3:
                frame = ws.recv(timeout=5)
                if isinstance(frame, bytes) and frame[0] == 0x01:  # message data: op, sub id, log time, payload
                    sub, log_ns = struct.unpack_from("<IQ", frame, 1)
                    got.append((sub, log_ns))
    assert all(s == 7 for s, _ in got)
    assert [t for _, t in got] == sorted(t for _, t in got) and got[0][1] > 0  # simulated time, in order


def test_a_trained_checkpoint_flies_and_verifies(tiny, tmp_path):
    ckpt = Path(__file__).resolve().parents[2] / "checkpoints" / "pan-eac.pt"
    if not ckpt.is_file():
        pytest.skip("no shipped checkpoint")
    out = tmp_path / "p.mcap"
    summary = _run(tiny, out, ticks=8, policy=str(ckpt))
    assert summary.ticks == 8
    meta = open_log(out).metadata["cosim.run"]
    assert meta["policy"] == "pan-eac" and len(meta["policy_sha256"]) == 64
    acts = np.array([k.action for k in iter_ticks(out)])
    assert acts.shape == (8, 2, 8) and np.all(np.abs(acts) <= 1) and acts.std() > 0
    assert verify_log(out).ok  # deterministic actor: the re-simulation matches step for step


def test_the_loop_records_its_tick_records(tiny, tmp_path):
    """What the loop writes is its record of each tick (``last_record``, built by ``tick_record``), read back field
    for field and byte for byte, over episodes of other pedestrian counts and UAVs finishing."""
    seen: dict[Path, list] = {}
    with CoSimulation(RunConfig(scenario=str(tiny), seed=3, mavlink_udp=False, out=tmp_path / "e3.mcap")) as sim:
        assert sim.last_record is None
        for seed in (3, 5, 8):  # (the episodes' pedestrian counts differ)
            out = tmp_path / f"e{seed}.mcap"
            if seed != 3:
                sim.new_episode(seed, out)
            seen[out] = []
            more = True
            while more:
                more = sim.step()
                seen[out].append(sim.last_record)
    records = [r for recs in seen.values() for r in recs]
    counts = {len(r.pd_ids) for r in records}
    modes = {tuple(r.uav_mode.tolist()) for r in records}
    assert len(counts) > 1 and len(modes) > 1, (counts, modes)
    for out, recs in seen.items():
        back = list(iter_ticks(out))
        assert len(back) == len(recs) > 5
        for got, want in zip(back, recs, strict=True):
            assert_same_record(got, want)
