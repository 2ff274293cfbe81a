"""The offboard's MAVLink 2 signing (offboard.link.MavCodec with a key, offboard.signing): what it sends verifies
with pymavlink's own signing; unsigned, wrongly signed and replayed vehicle frames are ignored and counted; bad
keys are refused with a message that never holds the key."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from offboard import cli
from offboard.link import MavCodec
from offboard.signing import SigningKeyError, read_key

KEY = bytes(range(7, 39))


def _vehicle(key: bytes | None) -> mavlink.MAVLink:
    v = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    if key is not None:
        v.signing.secret_key, v.signing.sign_outgoing = key, True
        v.signing.link_id, v.signing.timestamp = 1, int((time.time() - 1420070400) * 1e5)
    return v


def _hb(v: mavlink.MAVLink) -> bytes:
    return v.heartbeat_encode(2, 12, 1, 0, 3, 3).pack(v)


def test_what_the_offboard_sends_is_signed_and_verifies_with_the_key() -> None:
    codec = MavCodec(sysid=1, signing_key=KEY)
    data = codec.encode([codec.mav.heartbeat_encode(18, 8, 0, 0, 4, 3), codec.mav.timesync_encode(5, 7)])
    rx = mavlink.MAVLink(None)
    rx.signing.secret_key = KEY
    msgs = rx.parse_buffer(data)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "TIMESYNC"] and all(m._signed for m in msgs)
    rx_wrong = mavlink.MAVLink(None)
    rx_wrong.signing.secret_key = bytes(32)
    rx_wrong.robust_parsing = True
    assert all(isinstance(m, mavlink.MAVLink_bad_data) for m in rx_wrong.parse_buffer(data))


def test_unsigned_wrong_key_and_replayed_telemetry_is_ignored_and_counted() -> None:
    codec = MavCodec(signing_key=KEY)
    good = _vehicle(KEY)
    first = _hb(good)
    assert len(codec.decode(first).messages) == 1
    for data in (_hb(_vehicle(None)), _hb(_vehicle(bytes(32))), first):  # unsigned, wrong key, replay
        got = codec.decode(data)
        assert got.messages == [] and got.bad_frames == 0
    assert len(codec.decode(_hb(good)).messages) == 1  # the vehicle's next frame still passes
    assert codec.stats.signing_refused == 3 and codec.stats.as_dict()["signing_refused"] == 3
    assert codec.stats.parse_errors == 0


def test_without_a_key_signed_frames_are_accepted() -> None:
    codec = MavCodec()
    assert len(codec.decode(_hb(_vehicle(KEY))).messages) == 1


def test_bad_keys_are_usage_errors_without_the_key(tmp_path: Path) -> None:
    (tmp_path / "k").write_bytes(KEY)
    assert read_key(None, tmp_path / "k") == KEY == read_key(KEY.hex(), None)
    short = KEY.hex()[:-4]
    with pytest.raises(SigningKeyError, match="64 hex digits") as err:
        read_key(short, None)
    assert short[:12] not in str(err.value)
    args = cli.build_parser().parse_args(["--signing-key", short])
    with pytest.raises(cli.UsageError) as uerr:
        cli.build_options(args)
    assert short[:12] not in str(uerr.value) and uerr.value.__cause__ is None
    options, settings = cli.build_options(cli.build_parser().parse_args(["--signing-key", KEY.hex()]))
    assert options.signing_key == KEY and settings["signing"] is True
    assert KEY.hex() not in repr(options) and str(KEY) not in repr(options)
