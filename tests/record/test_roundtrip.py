"""A recording re-read with the mcap reader: schemas, counts, times, payloads, metadata, exact ticks."""

from __future__ import annotations

import base64

import numpy as np
import orjson
import pytest
from mcap.reader import make_reader

from cosim.record import Recorder, RecorderClosedError, TickRecord
from cosim.record import types as rt
from cosim.record.encode import decode_point_cloud
from cosim.record.reader import LogReader, iter_ticks, open_log
from tests.reference.synthetic_run import synthetic_scene, synthetic_ticks

from .helpers import FRAME, META, SCENARIO_TEXT, record_run

N = 60


def _read_all(path):
    with open(path, "rb") as f:
        r = make_reader(f)
        summary = r.get_summary()
        msgs = [(ch.topic, m.log_time, m.publish_time, m.sequence, m.data) for _s, ch, m in
                r.iter_messages(log_time_order=False)]
        return summary, msgs


def test_every_topic_has_a_schema_and_foxglove_names(run60):
    path, _ = run60
    summary, _ = _read_all(path)
    assert {c.topic for c in summary.channels.values()} == set(rt.ALL_TOPICS)
    for ch in summary.channels.values():
        assert ch.schema_id != 0, ch.topic
        sc = summary.schemas[ch.schema_id]
        assert sc.data, ch.topic
        if ch.message_encoding == "protobuf":
            assert sc.encoding == "protobuf" and sc.name.startswith("foxglove."), ch.topic
        else:
            assert (ch.message_encoding, sc.encoding) == ("json", "jsonschema"), ch.topic
            assert orjson.loads(sc.data)["title"] == sc.name
    names = {summary.schemas[c.schema_id].name: c.topic for c in summary.channels.values()}
    for name in ("foxglove.FrameTransforms", "foxglove.SceneUpdate", "foxglove.PointCloud",
                 "foxglove.LocationFixes", "foxglove.Log"):
        assert name in names


def test_counts_match_ticks_and_times_increase(run60):
    path, ticks = run60
    summary, msgs = _read_all(path)
    counts = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
    for topic in rt.TICK_TOPICS:
        assert counts[topic] == N, topic
    # static scene and GDs: at t = 0, 10, ..., 50 s (static_period_s = 10)
    assert counts[rt.SCENE_STATIC] == 6 and counts[rt.GD_POINTS] == 6
    assert counts[rt.MAVLINK_TO_UAV] == counts[rt.MAVLINK_FROM_UAV] == 4 * N
    assert counts[rt.LOG] == 1
    assert summary.statistics.message_count == len(msgs)
    by_topic: dict[str, list[int]] = {}
    last = -1
    for topic, log_time, publish_time, _seq, _data in msgs:
        assert publish_time == log_time
        assert log_time >= last  # file order is time order
        last = log_time
        by_topic.setdefault(topic, []).append(log_time)
    want = [round(t.t_s * 1e9) for t in ticks]
    for topic in rt.TICK_TOPICS:
        assert by_topic[topic] == want, topic
        assert np.all(np.diff(by_topic[topic]) > 0)
    seqs = [m[3] for m in msgs if m[0] == rt.UAV_STATE]
    assert seqs == list(range(N))


def test_payload_timestamps_equal_log_time(run60):
    path, ticks = run60
    with LogReader(path) as r:
        for msg in r.messages([rt.TF, rt.UAV_STATE, rt.UAV_GPS, rt.PD_POINTS, rt.MAVLINK_FROM_UAV]):
            d = msg.decode()
            if msg.encoding == "json":
                assert d["timestamp"]["sec"] * 10**9 + d["timestamp"]["nsec"] == msg.log_time_ns
                assert round(d["t_s"] * 1e9) == msg.log_time_ns
            else:
                stamps = [x.timestamp for x in getattr(d, "transforms", [])] + \
                         [x.timestamp for x in getattr(d, "fixes", [])]
                if hasattr(d, "point_stride"):
                    stamps = [d.timestamp]
                assert stamps and all(s.seconds * 10**9 + s.nanos == msg.log_time_ns for s in stamps)


def test_ticks_read_back_exactly(run60):
    path, ticks = run60
    back = list(iter_ticks(path))
    assert len(back) == N
    for a, b in zip(ticks, back, strict=True):
        assert a.equals(b), a.step
    # the synthetic run has -inf SINR values (no serving BS): restored, not NaN
    assert any(np.isneginf(t.sinr_ub_db).any() for t in back)
    assert back[7].uav_mode.tolist() == ticks[7].uav_mode.tolist()
    assert back[0].link_mask.dtype == bool and back[0].link_dev.dtype == np.int64


def test_tick_window_inclusive_with_latched_ground_devices(run60):
    path, ticks = run60
    w = list(iter_ticks(path, 13.0, 21.0))
    assert [t.step for t in w] == list(range(13, 22))
    assert np.array_equal(w[0].gd_xyz, ticks[13].gd_xyz)  # GD cloud last written at t = 10 s
    assert list(iter_ticks(path, 100.0, None)) == []


def test_visual_payloads_match_the_ticks(run60):
    path, ticks = run60
    with LogReader(path) as r:
        tf = [m.decode() for m in r.messages([rt.TF])]
        fixes = [m.decode() for m in r.messages([rt.UAV_GPS])]
        pds = [decode_point_cloud(m.data) for m in r.messages([rt.PD_POINTS])]
        links = [m.decode() for m in r.messages([rt.SCENE_LINKS])]
        static = [m.decode() for m in r.messages([rt.SCENE_STATIC])]
        scene = r.static()
    k = 17
    tick = ticks[k]
    for i, x in enumerate(tf[k].transforms):
        assert (x.parent_frame_id, x.child_frame_id) == ("world", f"uav_{i}")
        assert [x.translation.x, x.translation.y, x.translation.z] == tick.uav_pos[i].tolist()
        q = x.rotation
        assert q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w == pytest.approx(1.0)
    lon, lat = FRAME.to_wgs84(tick.uav_pos[:, 0], tick.uav_pos[:, 1])
    assert [f.latitude for f in fixes[k].fixes] == pytest.approx(lat.tolist(), abs=1e-12)
    assert [f.longitude for f in fixes[k].fixes] == pytest.approx(lon.tolist(), abs=1e-12)
    assert [f.altitude for f in fixes[k].fixes] == pytest.approx((tick.uav_pos[:, 2] + 34.0).tolist())
    xyz, ids = pds[k]
    assert np.array_equal(xyz, tick.pd_xyz) and np.array_equal(ids, tick.pd_ids)
    # links: one line from the UAV to each connected GD, one to the serving antenna
    for i, e in enumerate(links[k].entities):
        n_dev = int(tick.link_mask[i].sum())
        n_bs = int(tick.serving_antenna[i] >= 0)
        assert sum(len(ln.points) for ln in e.lines) == 2 * (n_dev + n_bs)
    ents = {e.id: e for e in static[0].entities}
    assert len(ents["buildings"].cubes) == len(scene.building_boxes) == 40
    assert len(ents["base_stations"].arrows) == 3 * len(scene.bs_xyz)
    assert len(ents["destinations"].spheres) == 4


def test_metadata_attachments_frame_and_static(run60):
    path, _ = run60
    with LogReader(path) as r:
        meta = r.metadata()
        for name, rec in META.items():
            assert meta[name] == rec
        assert meta[rt.RECORDING_METADATA]["format"] == rt.FORMAT
        atts = {n: (m, d) for n, m, d in r.attachments()}
        assert atts["scenario.toml"] == ("application/toml", SCENARIO_TEXT)
        fr = r.frame()
        assert (fr.lat0, fr.lon0, fr.alt0_m) == (FRAME.lat0, FRAME.lon0, FRAME.alt0_m)
        st = r.static()
        want = synthetic_scene().normalized()
        for f in ("bs_xyz", "sector_azimuth_deg", "building_boxes", "gd_xyz", "uav_dest", "uav_start"):
            assert np.array_equal(getattr(st, f), getattr(want, f)), f
        frames = list(r.mavlink())
    assert len(frames) == 8 * N
    assert {f.msgid for f in frames if f.direction == "to_uav"} == {84}
    assert {f.msgid for f in frames if f.direction == "from_uav"} == {0}
    assert frames[1].raw[0] == 0xFD and frames[1].sysid == 1


def test_summary(run60):
    path, _ = run60
    s = open_log(path)
    assert s.ticks == N and s.start_s == 0.0 and s.end_s == N - 1
    assert s.compression == "zstd" and s.chunks >= 1
    assert {t.topic: t.count for t in s.topics}[rt.TF] == N
    text = "\n".join(s.lines())
    assert "ticks      60" in text and "foxglove.SceneUpdate" in text and "scenario.toml" in text


def test_mavlink_json_carries_the_frame(run60):
    path, _ = run60
    with LogReader(path) as r:
        msg = next(r.messages([rt.MAVLINK_TO_UAV]))
    d = orjson.loads(msg.data)
    raw = base64.b64decode(d["data"])
    assert d["len"] == len(raw) == 65 and d["msgid"] == 84 and d["sysid"] == 1


def _tick(**over) -> TickRecord:
    t = next(iter(synthetic_ticks(1, synthetic_scene())))
    for k, v in over.items():
        setattr(t, k, v)
    return t


@pytest.mark.parametrize("field,value,match", [
    ("uav_pos", np.zeros((4, 2)), "uav_pos"),
    ("uav_pos", np.zeros(12), "uav_pos"),
    ("link_dev", np.zeros(4, int), "link_dev"),
    ("link_dev", np.full((4, 5), -3), "link_dev"),
    ("serving_antenna", np.array([0, 1, -2, 3]), "serving_antenna"),
    ("uav_vel", np.zeros((3, 3)), "uav_vel"),
    ("link_mask", np.ones((4, 4), bool), "link_capacity_bps|link_mask|power_split"),
    ("pd_ids", np.arange(3), "pd_ids"),
    ("link_dev", np.full((4, 5), 999), "link_dev"),
    ("serving_antenna", np.array([0, 1, 2, 18]), "serving_antenna"),  # 6 sites x 3 sectors
    ("serving_antenna", np.zeros((4, 1), int), "serving_antenna"),
    ("t_s", -1.0, "t_s"),
    ("t_s", float("nan"), "t_s"),
    ("pd_ids", np.arange(50) - 1, "pd_ids"),
    ("pd_ids", np.arange(50) + 2**32, "pd_ids"),
    ("action", np.zeros((4, 2, 2)), "action"),
    ("uav_mode", np.array(["OFFBOARD"] * 3), "uav_mode"),
    ("r", np.zeros(5), "r"),
])
def test_bad_ticks_are_rejected(tmp_path, field, value, match):
    with Recorder(tmp_path / "bad.mcap", frame=FRAME, static=synthetic_scene(), flush_interval_s=None) as rec:
        with pytest.raises(ValueError, match=match):
            rec.write_tick(_tick(**{field: value}))
        assert rec.ticks == 0


def test_time_must_increase_and_closed_recorder_refuses(tmp_path):
    rec = Recorder(tmp_path / "t.mcap", frame=FRAME, static=synthetic_scene(), flush_interval_s=None)
    rec.write_tick(_tick(t_s=5.0))
    with pytest.raises(ValueError, match="does not increase"):
        rec.write_tick(_tick(t_s=5.0))
    with pytest.raises(ValueError, match="direction"):
        rec.write_mavlink(5.0, [("sideways", 1, b"\xfd")])
    rec.close()
    rec.close()  # idempotent
    with pytest.raises(RecorderClosedError):
        rec.write_tick(_tick(t_s=6.0))
    assert open_log(tmp_path / "t.mcap").ticks == 1


@pytest.mark.parametrize("compression", ["lz4", "none"])
def test_other_compressions(tmp_path, compression):
    ticks = record_run(tmp_path / "c.mcap", 5, compression=compression, mavlink=False)
    s = open_log(tmp_path / "c.mcap")
    assert s.compression == compression and s.ticks == 5
    assert all(a.equals(b) for a, b in zip(ticks, iter_ticks(tmp_path / "c.mcap"), strict=True))


def test_varying_pedestrian_count_and_empty_links(tmp_path):
    scene = synthetic_scene()
    ticks = [t.normalized() for t in synthetic_ticks(3, scene)]
    ticks[1].pd_xyz, ticks[1].pd_ids = np.zeros((0, 3)), np.zeros(0, int)
    ticks[2].link_mask[:] = False
    ticks[2].serving_antenna[:] = -1
    with Recorder(tmp_path / "v.mcap", frame=FRAME, static=scene, flush_interval_s=None) as rec:
        for t in ticks:
            rec.write_tick(t)
    back = list(iter_ticks(tmp_path / "v.mcap"))
    assert back[1].pd_xyz.shape == (0, 3) and back[1].pd_ids.shape == (0,)
    assert all(a.equals(b.normalized()) for a, b in zip(back, ticks, strict=True))


def test_ground_devices_written_on_change_even_in_a_reused_array(tmp_path):
    scene = synthetic_scene()
    ticks = list(synthetic_ticks(4, scene))
    gd = np.array(scene.gd_xyz, float)
    path = tmp_path / "gd.mcap"
    with Recorder(path, frame=FRAME, static=scene, flush_interval_s=None) as rec:
        for k, t in enumerate(ticks):
            if k == 2:
                gd[0, 0] += 5.0  # the caller moves a device in place
            t.gd_xyz = gd
            rec.write_tick(t)
    with LogReader(path) as r:
        assert [m.t_s for m in r.messages([rt.GD_POINTS])] == [0.0, 2.0]
    back = list(iter_ticks(path))
    assert back[1].gd_xyz[0, 0] + 5.0 == back[2].gd_xyz[0, 0] == back[3].gd_xyz[0, 0]


def test_recorder_in_a_missing_folder_is_a_user_error(tmp_path):
    from cosim.errors import CosimError

    with pytest.raises(CosimError, match="cannot create the log"):
        Recorder(tmp_path / "no" / "such" / "run.mcap", frame=FRAME, static=synthetic_scene())


def _corner_ticks() -> list[TickRecord]:
    """Ticks at the encoders' corners: no pedestrians, NaN/inf/-0.0/+0.0 values, no links (m = 0), no serving
    antenna, many links, the UAV count and the shapes changing between ticks, times 0 and a few ns."""
    scene = synthetic_scene(n_uav=4, n_gd=20, n_building=10)
    out = [t.normalized() for t in synthetic_ticks(6, scene, n_pd=15, m=5)]
    t = out[1]
    t.uav_pos[0] = [0.0, -0.0, np.nan]
    t.uav_vel[1] = [np.inf, -np.inf, 0.0]
    t.gd_xyz = t.gd_xyz.copy()
    t.gd_xyz[0] = [0.0, -0.0, 0.0]
    t.sinr_ub_db[:] = [np.nan, -5.0, 20.0, -0.0]
    t.uav_battery_frac[:] = [np.nan, 0.125, -np.inf, 0.005]
    out[2].link_mask[:] = False
    out[2].serving_antenna[:] = -1
    out += [t.normalized() for t in synthetic_ticks(3, scene, n_pd=0, m=5, t0_s=6.0)]
    out += [t.normalized() for t in synthetic_ticks(3, scene, n_pd=7, m=0, t0_s=9.0)]
    out += [t.normalized() for t in synthetic_ticks(3, scene, n_pd=30, m=24, t0_s=12.0)]
    small = synthetic_scene(n_uav=2, n_gd=3, n_building=2)
    out += [t.normalized() for t in synthetic_ticks(3, small, t0_s=15.0)]
    out[0].t_s, out[1].t_s = 0.0, 2.5e-9
    return out


@pytest.mark.parametrize("writer", ["inline", "process"])
def test_corner_ticks_read_back_exactly_and_draw_what_they_hold(tmp_path, writer):
    ticks = _corner_ticks()
    path = tmp_path / "corners.mcap"
    with Recorder(path, frame=FRAME, static=synthetic_scene(n_uav=4, n_gd=20, n_building=10),
                  flush_interval_s=None, writer=writer) as rec:
        for tk in ticks:
            rec.write_tick(tk)
    back = list(iter_ticks(path))
    assert len(back) == len(ticks) and all(a.equals(b) for a, b in zip(ticks, back, strict=True))
    with LogReader(path) as r:
        tf = [m.decode() for m in r.messages([rt.TF])]
        links = [m.decode() for m in r.messages([rt.SCENE_LINKS])]
        uavs = [m.decode() for m in r.messages([rt.SCENE_UAVS])]
    for tick, x, ln, u in zip(ticks, tf, links, uavs, strict=True):
        assert np.array_equal([[t.translation.x, t.translation.y, t.translation.z] for t in x.transforms],
                              tick.uav_pos, equal_nan=True)
        for i, e in enumerate(ln.entities):
            n_dev, n_bs = int(tick.link_mask[i].sum()), int(tick.serving_antenna[i] >= 0)
            assert [len(line.points) for line in e.lines] == [2 * n_dev] * bool(n_dev) + [2] * n_bs
        assert [e.texts[0].text.split()[1] for e in u.entities] == tick.uav_mode.tolist()
