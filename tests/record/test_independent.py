"""Second parse paths: small-mcap (independent Python MCAP reader), protobuf decoded from the file's own
FileDescriptorSets (mcap-protobuf-support), JSON payloads validated against their JSON Schemas, and the
official TypeScript reader (@mcap/core) when its node_modules are installed."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import jsonschema
import numpy as np
import orjson
import pytest
import small_mcap
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from cosim.record import types as rt

NODE_DIR = Path(__file__).with_name("node")


def test_small_mcap_reads_the_same_file(run60):
    path, ticks = run60
    with open(path, "rb") as f:
        summary = small_mcap.get_summary(f)
        assert summary is not None and summary.statistics is not None
        f.seek(0)
        records = list(small_mcap.stream_reader(f, validate_crc=True))
    msgs = [r for r in records if isinstance(r, small_mcap.Message)]
    assert len(msgs) == summary.statistics.message_count
    topic_of = {c.id: c.topic for c in summary.channels.values()}
    counts: dict[str, int] = {}
    for m in msgs:
        counts[topic_of[m.channel_id]] = counts.get(topic_of[m.channel_id], 0) + 1
        assert m.publish_time == m.log_time
    assert all(counts[t] == len(ticks) for t in rt.TICK_TOPICS)
    assert any(isinstance(r, small_mcap.Footer) for r in records)
    assert [r.name for r in records if isinstance(r, small_mcap.Attachment)][0] == rt.STATIC_ATTACHMENT
    with open(path, "rb") as f:
        via_mcap = [(m.channel_id, m.log_time, m.data) for _s, _c, m in make_reader(f).iter_messages(
            log_time_order=False)]
    assert via_mcap == [(m.channel_id, m.log_time, bytes(m.data)) for m in msgs]


def test_protobuf_from_embedded_descriptors_and_json_schemas(run60):
    path, ticks = run60
    factory = DecoderFactory()
    decoders, validators, seen = {}, {}, {}
    nonfinite = 0
    with open(path, "rb") as f:
        r = make_reader(f)
        for schema, ch, msg in r.iter_messages():
            if ch.id not in decoders and ch.id not in validators:
                if schema.encoding == "protobuf":
                    decoders[ch.id] = factory.decoder_for(ch.message_encoding, schema)
                else:
                    js = json.loads(schema.data)
                    jsonschema.Draft202012Validator.check_schema(js)
                    validators[ch.id] = jsonschema.Draft202012Validator(js)
            if ch.id in validators:
                d = orjson.loads(msg.data)
                seen[ch.topic] = seen.get(ch.topic, 0) + 1
                if seen[ch.topic] <= 20 or "nonfinite" in d:  # a sample + every message with NaN/inf
                    validators[ch.id].validate(d)  # raises on a violation
                    nonfinite += "nonfinite" in d
                continue
            obj = decoders[ch.id](msg.data)
            step = round(msg.log_time / 1e9)
            if ch.topic == rt.TF:
                got = np.array([[x.translation.x, x.translation.y, x.translation.z] for x in obj.transforms])
                assert np.array_equal(got, ticks[step].uav_pos)
            elif ch.topic == rt.PD_POINTS:
                arr = np.frombuffer(obj.data, dtype=[("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("id", "<u4")])
                assert np.array_equal(arr["x"], ticks[step].pd_xyz[:, 0])
                assert np.array_equal(arr["id"], ticks[step].pd_ids)
                assert [f.name for f in obj.fields] == ["x", "y", "z", "id"]
    assert len(validators) == 5  # UavState, RadioLinks, RlStep, 2 x MavlinkFrame
    assert nonfinite >= 1  # a RadioLinks message with -inf SINR carried its "nonfinite" member
    assert len(decoders) >= 7


def test_json_schema_rejects_a_broken_message():
    from cosim.record import schemas

    v = jsonschema.Draft202012Validator(schemas.UAV_STATE)
    good = {"timestamp": {"sec": 1, "nsec": 0}, "t_s": 1.0, "step": 1, "pos_m": [[0, 0, 1]], "vel_mps": [[0, 0, 0]],
            "battery_frac": [1.0], "energy_j": [0.0], "mode": ["OFFBOARD"]}
    v.validate(good)
    with pytest.raises(jsonschema.ValidationError):
        v.validate({**good, "mode": [3]})
    with pytest.raises(jsonschema.ValidationError):
        v.validate({k: good[k] for k in good if k != "pos_m"})


def _node_ready() -> bool:
    return shutil.which("node") is not None and (NODE_DIR / "node_modules" / "@mcap" / "core").is_dir()


@pytest.mark.skipif(not _node_ready(), reason="node or tests/record/node/node_modules absent "
                                              "(npm ci --prefix tests/record/node)")
def test_official_typescript_reader(run60, tmp_path):
    path, ticks = run60
    n = sum(c for c in _counts(path).values())
    schemas = ["foxglove.SceneUpdate", "foxglove.FrameTransforms", "foxglove.PointCloud", "foxglove.LocationFixes",
               "cosim.UavState", "cosim.RadioLinks", "cosim.RlStep", "cosim.MavlinkFrame"]
    res = subprocess.run(["node", str(NODE_DIR / "check_mcap.mjs"), str(path), str(n), *schemas],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stdout + res.stderr
    out = json.loads(res.stdout)
    assert out["ok"] and out["messages"] == n
    assert out["first_tf"]["child"] == "uav_0" and out["first_tf"]["x"] == ticks[0].uav_pos[0, 0]
    assert all(out["per_topic"][t] == len(ticks) for t in rt.TICK_TOPICS)
    # the same reader refuses a truncated file, and fails a wrong expectation
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    bad = subprocess.run(["node", str(NODE_DIR / "check_mcap.mjs"), str(cut)], capture_output=True, timeout=60)
    assert bad.returncode != 0
    wrong = subprocess.run(["node", str(NODE_DIR / "check_mcap.mjs"), str(path), str(n + 1)], capture_output=True,
                           timeout=60)
    assert wrong.returncode == 1


def _counts(path):
    with open(path, "rb") as f:
        return make_reader(f).get_summary().statistics.channel_message_counts
