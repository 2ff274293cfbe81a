"""The offboard's selective decoder (offboard.link.MavCodec.decode / FastDecoder): the types it decodes come
out exactly as pymavlink's robust parser gives them (every attribute, the frame bytes); the rest are counted,
not decoded; anything it cannot walk (MAVLink 1, signed, garbage) still goes through pymavlink."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from offboard.link import DECODED_IDS, MavCodec


def _vehicle(sysid: int = 1) -> mavlink.MAVLink:
    return mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)


def _sample_frames(v: mavlink.MAVLink) -> list[bytes]:
    cov = [0.1 * i for i in range(21)]
    msgs = [
        v.heartbeat_encode(2, 12, 129, 0x06000000, 4),
        v.attitude_encode(123456, 0.1, -0.2, 3.0, 0.01, -0.02, 0.0),
        v.local_position_ned_encode(99, 1.0, -2.0, -1.5, 0.0, 0.25, 0.0),  # zeros: MAVLink 2 truncation
        v.odometry_encode(123456789, 1, 8, 1.0, 2.0, -3.0, [1.0, 0.0, 0.0, 0.0], 0.1, 0.2, 0.3, 0.0, 0.0, 0.0,
                          cov, cov, 3, 0, 50),  # fmt: skip
        v.sim_state_encode(1.0, 0.0, 0.0, 0.1, 0.2, 0.3, 0.0, 0.0, 9.8, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                           0.0, 0.0, 0.0, 0.0),  # fmt: skip
        v.timesync_encode(0, 4_000_000_000),
        v.command_ack_encode(511, 0),
        v.statustext_encode(6, b"Takeoff detected"),
        v.param_value_encode(b"SIM_THRUST_MAX", 12.9, 9, 300, 7),
        v.extended_sys_state_encode(0, 2),
    ]
    return [m.pack(v) for m in msgs]


def _reference(data: bytes) -> list[mavlink.MAVLink_message]:
    p = mavlink.MAVLink(None)
    p.robust_parsing = True
    return [m for m in p.parse_buffer(data) or [] if not isinstance(m, mavlink.MAVLink_bad_data)]


def _same(a: mavlink.MAVLink_message, b: mavlink.MAVLink_message) -> None:
    assert type(a) is type(b)
    assert bytes(a.get_msgbuf()) == bytes(b.get_msgbuf())
    da, db = dict(vars(a)), dict(vars(b))
    ha, hb = vars(da.pop("_header")), vars(db.pop("_header"))
    assert ha == hb
    for k in set(da) | set(db):
        va, vb = da[k], db[k]
        if isinstance(va, float) and math.isnan(va):
            assert isinstance(vb, float) and math.isnan(vb), k
        else:
            assert va == vb and type(va) is type(vb), k


def test_decoded_types_equal_pymavlinks_field_for_field_and_byte_for_byte():
    v = _vehicle(3)
    frames = _sample_frames(v)
    assert {mavlink.MAVLink(None).decode(bytearray(f)).get_msgId() for f in frames} == set(DECODED_IDS)
    datagram = b"".join(frames)
    codec = MavCodec(decode_ids=DECODED_IDS)
    got = codec.decode(datagram)
    ref = _reference(datagram)
    assert len(got) == len(ref) == len(frames)
    for a, b in zip(got, ref, strict=True):
        _same(a, b)
    assert codec.stats.gaps == 0 and codec.stats.parse_errors == 0


def test_other_types_are_counted_not_decoded_and_sequence_gaps_still_seen():
    v = _vehicle()
    other = v.sys_status_encode(0, 0, 0, 500, 12000, -1, 90, 0, 0, 0, 0, 0, 0).pack(v)
    v.seq = 5  # two messages lost
    att = v.attitude_encode(1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(v)
    codec = MavCodec(decode_ids=DECODED_IDS)
    out = codec.decode(other + att)
    assert [m.get_type() for m in out] == ["ATTITUDE"]
    assert codec.stats.in_by_type == {"SYS_STATUS": 1, "ATTITUDE": 1}
    assert codec.stats.gaps == 4


def test_bad_crc_truncation_and_mavlink1_fall_back_or_are_counted():
    v = _vehicle()
    good = v.attitude_encode(7, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0).pack(v)
    bad = bytearray(good)
    bad[12] ^= 0x55
    codec = MavCodec(decode_ids=DECODED_IDS)
    assert codec.decode(bytes(bad)) == []
    assert codec.stats.parse_errors == 1
    assert codec.decode(good + good[:-3]) and codec.stats.truncated == 1
    v1 = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    frame1 = v1.attitude_encode(9, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0).pack(v1, force_mavlink1=True)
    out = codec.decode(good + frame1)  # a v2 frame, then the robust parser for the v1 one
    assert [m.time_boot_ms for m in out] == [7, 9]
    _same(out[1], _reference(frame1)[0])
