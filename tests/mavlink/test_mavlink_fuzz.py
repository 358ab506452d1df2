"""Hostile inbound MAVLink: random bytes, corrupted frames, wrong targets, unsigned or badly signed frames.

Nothing may raise, and nothing that is not a valid frame for one of our vehicles may change a vehicle.
Datagrams are fed through ``Fleet.feed_datagram``, the path every received UDP datagram takes; a few
also go through a real socket.
"""

from __future__ import annotations

import hashlib
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mavlink_helpers import HOME3, Client, Clock, make_fleet
from pymavlink.dialects.v20 import common as mavlink2

from cosim.mavlink import Fleet, LinkStats, Mode, Signing
from cosim.mavlink.px4 import PARAMS, TUNNEL_POWER_SPLIT
from cosim.mavlink.transport import MAX_FRAMES_PER_DATAGRAM, Parser

SETTINGS = settings(max_examples=250, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
DROP_KEYS = ("malformed", "bad_crc", "truncated", "unknown", "unsigned", "bad_signature", "overflow", "wrong_target")
KEY = hashlib.sha256(b"fleet-pass").digest()


def snapshot(f: Fleet) -> tuple:
    c = f.commands()
    return (tuple(v.snapshot() for v in f.vehicles), c.vel_enu.tobytes(), c.power_split.tobytes())


def drops(f: Fleet, link: str = "gcs") -> int:
    s = f.stats[link]
    return sum(s[k] for k in DROP_KEYS)


def engaged_fleet(signing: Signing | None = None) -> tuple[Fleet, Clock]:
    clock = Clock()
    f = make_fleet(3, clock=clock, n_power=3, signing=signing)
    link = f.policy_link()
    f.publish_state(0.0, HOME3 + [0, 0, 10], np.zeros((3, 3)), np.ones(3))
    assert link.engage().all()
    link.send_actions(np.ones((3, 3)), np.full((3, 3), 1 / 3))
    f.poll()
    return f, clock


@pytest.fixture(scope="module")
def fleet():
    f, _ = engaged_fleet()
    yield f
    f.close()


def state_changing_frames(enc: mavlink2.MAVLink, sysid: int = 1, compid: int = 1) -> list[bytes]:
    """Valid frames that would change vehicle ``sysid`` if they were accepted."""
    msgs = [
        mavlink2.MAVLink_command_long_message(sysid, compid, 400, 0, 0, 21196, 0, 0, 0, 0, 0),  # force disarm
        mavlink2.MAVLink_command_long_message(sysid, compid, 21, 0, 0, 0, 0, 0, 0, 0, 0),  # land
        mavlink2.MAVLink_command_long_message(sysid, compid, 176, 0, 1, 4, 3, 0, 0, 0, 0),  # hold
        mavlink2.MAVLink_command_long_message(sysid, compid, 22, 0, 0, 0, 0, 0, 0, 0, 700.0),  # takeoff
        mavlink2.MAVLink_command_long_message(sysid, compid, 511, 0, 33, -1, 0, 0, 0, 0, 0),  # stop a stream
        mavlink2.MAVLink_command_int_message(sysid, compid, 6, 192, 0, 0, -1, 0, 0, 0, 404170000, -37030000, 20),
        mavlink2.MAVLink_set_position_target_local_ned_message(0, sysid, compid, 1, 3527, 0, 0, 0, 9, 9, 9, 0, 0,
                                                               0, 0, 0),
        mavlink2.MAVLink_param_set_message(sysid, compid, b"COM_OF_LOSS_T", 7.0, 9),
    ]
    out = []
    for m in msgs:
        out.append(m.pack(enc))
        enc.seq = (enc.seq + 1) & 0xFF
    out.append(mavlink2.MAVLink_set_mode_message(sysid, 1, Mode.LAND.custom_mode).pack(enc))
    return out


GCS_ENC = mavlink2.MAVLink(None, 255, 190)
BASE = state_changing_frames(GCS_ENC)


@SETTINGS
@given(st.one_of(
    st.binary(max_size=300),
    st.builds(lambda head, rest: head + rest,
              st.sampled_from([b"\xfd", b"\xfe", b"\xfd\x09\x00\x00", b"\xfd\x21\x01\x00", b"\xfe\x21"]),
              st.binary(max_size=80)),
))
def test_random_bytes_change_nothing(fleet: Fleet, data: bytes) -> None:
    def accepted() -> tuple[int, int]:
        return fleet.stats["gcs"]["rx_frames"], fleet.stats["policy"]["rx_frames"]

    before, frames = snapshot(fleet), accepted()
    fleet.feed_datagram("gcs", data, None)
    fleet.feed_datagram("policy", data, None)
    fleet.poll()
    assert accepted() == frames  # (random bytes forming a valid frame would show up here)
    assert snapshot(fleet) == before


@SETTINGS
@given(st.sampled_from(range(len(BASE))), st.sampled_from(["flip", "truncate", "prefix"]), st.data())
def test_corrupted_frames_are_dropped_and_counted(fleet: Fleet, which: int, how: str, data: st.DataObject) -> None:
    frame = bytearray(BASE[which])
    if how == "flip":
        i = data.draw(st.integers(0, len(frame) - 1))
        frame[i] ^= data.draw(st.integers(1, 255))
    elif how == "truncate":
        frame = frame[:data.draw(st.integers(1, len(frame) - 1))]
    else:
        junk = data.draw(st.binary(min_size=1, max_size=40).filter(lambda b: b[0] not in (0xFD, 0xFE)))
        frame = bytearray(junk) + frame[:data.draw(st.integers(1, len(frame) - 1))]
    before, dropped = snapshot(fleet), drops(fleet)
    fleet.feed_datagram("gcs", bytes(frame), None)
    fleet.poll()
    assert snapshot(fleet) == before
    assert drops(fleet) > dropped


@SETTINGS
@given(st.integers(0, 255), st.integers(0, 255), st.sampled_from(range(len(BASE))))
def test_wrong_targets_change_nothing(fleet: Fleet, sysid: int, compid: int, which: int) -> None:
    if which == len(BASE) - 1 and sysid in (1, 2, 3):
        sysid += 100  # SET_MODE has no target component
    if sysid in (1, 2, 3) and compid in (0, 1):
        compid = 2 + compid  # a valid vehicle but another component
    enc = mavlink2.MAVLink(None, 255, 190)
    frame = state_changing_frames(enc, sysid, compid)[which]
    before, wrong = snapshot(fleet), fleet.stats["gcs"]["wrong_target"]
    fleet.feed_datagram("gcs", frame, None)
    fleet.poll()
    assert snapshot(fleet) == before
    assert fleet.stats["gcs"]["wrong_target"] == wrong + 1


def stream_parse(data: bytes) -> tuple[list[bytes], LinkStats]:
    """What pymavlink's byte-wise stream parser (robust_parsing) makes of one datagram, counted by kind as
    ``Parser.parse`` counts: its frames and its drops."""
    mav, stats, out = mavlink2.MAVLink(None, 0, 0), LinkStats(), []
    mav.robust_parsing = True
    try:
        msg, n = mav.parse_char(data), 0
        while msg is not None:
            n += 1
            if n > MAX_FRAMES_PER_DATAGRAM:
                stats.overflow += 1
                break
            if isinstance(msg, mavlink2.MAVLink_bad_data):
                if str(msg.reason).startswith("invalid MAVLink CRC"):
                    stats.bad_crc += 1
                else:
                    stats.malformed += 1
            elif isinstance(msg, mavlink2.MAVLink_unknown):
                stats.unknown += 1
            else:
                out.append(bytes(msg.get_msgbuf()))
            msg = mav.parse_char(b"")
        else:
            if mav.buf_len() > 0:
                stats.truncated += 1
    except Exception:  # noqa: BLE001
        stats.malformed += 1
    return out, stats


_PIECES = [*BASE, b"\xfd", b"\xfe", b"\x00\x01", bytes(GCS_ENC.heartbeat_encode(6, 8, 0, 0, 4).pack(GCS_ENC)),
           mavlink2.MAVLink_command_long_message(1, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0).pack(GCS_ENC, force_mavlink1=True),
           bytes.fromhex("fd0900000a01017f7f7f0000000000000000000000"),  # an unknown message id
           bytes.fromhex("fd0902000a01017f7f7f0000000000000000000000")]  # an unknown incompat flag


@SETTINGS
@given(st.lists(st.one_of(st.sampled_from(_PIECES), st.binary(max_size=40),
                          st.sampled_from(_PIECES).map(lambda b: b[:len(b) // 2])), max_size=80))
def test_parser_counts_as_pymavlinks_stream_parser(pieces: list[bytes]) -> None:
    """Cutting a datagram into frames and decoding each with pymavlink gives the frames and the drop counters
    that pymavlink's byte-wise parser gives."""
    data = b"".join(pieces)
    stats = LinkStats()
    got = [bytes(m.get_msgbuf()) for m in Parser(None).parse(data, stats)]
    want, want_stats = stream_parse(data)
    assert got == want
    assert stats == want_stats


floats = st.floats(width=32, allow_nan=True, allow_infinity=True)
int32 = st.integers(-(2**31), 2**31 - 1)
commands = st.sampled_from([400, 22, 21, 20, 176, 192, 511, 510, 512, 520, 519, 410, 0, 65535])


def _messages(sysid: int) -> st.SearchStrategy:
    pid = st.sampled_from([p.name.encode() for p in PARAMS] + [b"", b"X" * 16, b"\xff\xfe"])
    return st.one_of(
        st.builds(lambda c, p: mavlink2.MAVLink_command_long_message(sysid, 1, c, 0, *p), commands,
                  st.lists(floats, min_size=7, max_size=7)),
        st.builds(lambda c, fr, p, x, y, z: mavlink2.MAVLink_command_int_message(sysid, 1, fr, c, 0, 0, *p, x, y, z),
                  commands, st.integers(0, 21), st.lists(floats, min_size=4, max_size=4), int32, int32, floats),
        st.builds(lambda mask, fr, v: mavlink2.MAVLink_set_position_target_local_ned_message(0, sysid, 1, fr, mask, *v),
                  st.integers(0, 65535) | st.sampled_from([3527, 2503, 1479, 2552, 3576]), st.integers(0, 21),
                  st.lists(floats, min_size=11, max_size=11)),
        st.builds(lambda b, c: mavlink2.MAVLink_set_mode_message(sysid, b, c), st.integers(0, 255),
                  st.integers(0, 2**32 - 1) | st.sampled_from([393216, 50593792, 100925440, 84148224])),
        st.builds(lambda i, v, t: mavlink2.MAVLink_param_set_message(sysid, 1, i, v, t), pid, floats,
                  st.integers(0, 255)),
        st.builds(lambda i, ix: mavlink2.MAVLink_param_request_read_message(sysid, 1, i, ix), pid,
                  st.integers(-32768, 32767)),
        st.builds(lambda ty, n, p: mavlink2.MAVLink_tunnel_message(sysid, 1, ty, n, list(p.ljust(128, b"\0"))),
                  st.sampled_from([TUNNEL_POWER_SPLIT, 0, 32768]), st.integers(0, 255), st.binary(max_size=128)),
        st.builds(lambda p: mavlink2.MAVLink_file_transfer_protocol_message(0, sysid, 1, list(p.ljust(251, b"\0"))),
                  st.binary(max_size=251)),
        st.builds(lambda c, t: mavlink2.MAVLink_mission_count_message(sysid, 1, c, t), st.integers(0, 65535),
                  st.integers(0, 255)),
        st.builds(lambda a, b: mavlink2.MAVLink_timesync_message(a, b), st.integers(-(2**63), 2**63 - 1),
                  st.integers(-(2**63), 2**63 - 1)),
    )


@settings(SETTINGS, max_examples=120)
@given(st.lists(st.tuples(st.sampled_from(["gcs", "policy"]), st.integers(1, 3), st.data()), min_size=1, max_size=6))
def test_valid_frames_with_random_fields_never_break_the_vehicles(steps: list) -> None:
    """Any valid message with any field values (NaN, inf, extremes): no exception, finite commands."""
    f, clock = _robust()
    enc = {"gcs": mavlink2.MAVLink(None, 255, 190), "policy": mavlink2.MAVLink(None, 190, 191)}
    for link, sysid, data in steps:
        msg = data.draw(_messages(sysid))
        f.feed_datagram(link, msg.pack(enc[link]), None)
        clock.advance(0.05)
        f.publish_state(f.t_sim_s + 0.05, f.state.pos + f.commands().vel_enu * 0.05, f.state.vel, np.ones(3))
        f.poll()
        c = f.commands()
        assert np.all(np.isfinite(c.vel_enu)) and np.all(np.isfinite(c.power_split))
        assert np.all(np.abs(c.vel_enu) < 1e6)


_ROBUST: list[tuple[Fleet, Clock]] = []


def _robust() -> tuple[Fleet, Clock]:
    if not _ROBUST:
        _ROBUST.append(engaged_fleet())
    return _ROBUST[0]


def teardown_module() -> None:
    for f, _ in _ROBUST:
        f.close()


# ------------------------------------------------------------------ signing
@pytest.fixture(scope="module")
def signed():
    f, clock = engaged_fleet(Signing(KEY))
    yield f, clock
    f.close()


def _signed_enc(key: bytes, sysid: int = 255, link_id: int = 3) -> mavlink2.MAVLink:
    enc = mavlink2.MAVLink(None, sysid, 190)
    enc.signing.secret_key = key
    enc.signing.sign_outgoing = True
    enc.signing.link_id = link_id
    enc.signing.timestamp = int((time.time() - 1420070400) * 100_000)
    return enc


@SETTINGS
@given(st.sampled_from(range(len(BASE))), st.sampled_from(["unsigned", "wrong_key", "mavlink1", "bad_sig"]))
def test_signing_refuses_unsigned_and_wrongly_signed(signed, which: int, how: str) -> None:
    f, _ = signed
    if how == "unsigned":
        frame, counter = BASE[which], "unsigned"
    elif how == "wrong_key":
        frame, counter = state_changing_frames(_signed_enc(hashlib.sha256(b"other").digest()))[which], "bad_signature"
    elif how == "bad_sig":
        good = bytearray(state_changing_frames(_signed_enc(KEY, sysid=254))[which])
        good[-1] ^= 0x55  # last signature byte
        frame, counter = bytes(good), "bad_signature"
    else:
        enc = mavlink2.MAVLink(None, 255, 190)
        frame = mavlink2.MAVLink_command_long_message(1, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0).pack(enc, force_mavlink1=True)
        counter = "unsigned"
    before, n = snapshot(f), f.stats["gcs"][counter]
    f.feed_datagram("gcs", frame, None)
    f.poll()
    assert snapshot(f) == before
    assert f.stats["gcs"][counter] == n + 1


def test_signing_accepts_the_key_and_refuses_replays(signed) -> None:
    f, clock = signed
    ok = Client(f, sysid=250, key=KEY)
    plain = Client(f, sysid=251)
    try:
        frames = f.stats["gcs"]["rx_frames"]
        plain.exchange(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))  # HEARTBEAT may be unsigned
        assert f.stats["gcs"]["rx_frames"] == frames + 1
        assert plain.command(2, 21) is None  # unsigned LAND: no ACK
        assert f.commands().mode[1] == "OFFBOARD"
        frame = ok.pack(mavlink2.MAVLink_command_long_message(2, 1, 176, 0, 1, 4, 3, 0, 0, 0, 0))
        ok.send_raw(frame)
        replies = ok.exchange()
        acks = [m for m in replies if m.get_type() == "COMMAND_ACK"]
        assert acks and acks[-1].result == mavlink2.MAV_RESULT_ACCEPTED and acks[-1].target_system == 250
        assert all(m.get_header().incompat_flags & 1 for m in replies)  # our replies are signed too
        assert f.commands().mode[1] == "AUTO.LOITER"
        n = f.stats["gcs"]["bad_signature"]
        ok.send_raw(frame)  # replayed: same timestamp
        assert not [m for m in ok.exchange() if m.get_type() == "COMMAND_ACK"]
        assert f.stats["gcs"]["bad_signature"] == n + 1
    finally:
        ok.close()
        plain.close()


def test_hostile_datagrams_over_a_real_socket() -> None:
    f, _ = engaged_fleet()
    c = Client(f)
    try:
        before = snapshot(f)
        rng = np.random.default_rng(3)
        for _ in range(200):
            c.send_raw(rng.bytes(int(rng.integers(0, 300))))
        c.send_raw(b"")
        c.send_raw(b"\xfd" * 2000)
        c.send_raw(BASE[0][:-1])
        for _ in range(5):
            f.poll()
        assert snapshot(f) == before
        st_ = f.stats["gcs"]
        assert st_["rx_datagrams"] == 203 and st_["rx_frames"] == 0
        assert c.command(1, 31999) == mavlink2.MAV_RESULT_UNSUPPORTED  # still serving
    finally:
        c.close()
        f.close()
