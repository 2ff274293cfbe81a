"""The fast telemetry packer is byte-identical to pymavlink's encoder."""

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from sitl.mav.codec import FastFrame, new_codec

floats = st.floats(-1e6, 1e6, allow_nan=False, width=32)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.lists(floats, min_size=6, max_size=6), st.integers(0, 300))
def test_attitude_and_local_position_frames_match_pymavlink(t_ms, vals, seq):
    for cls, enc in ((mavlink.MAVLink_attitude_message, "attitude_encode"),
                     (mavlink.MAVLink_local_position_ned_message, "local_position_ned_encode")):
        a, b = new_codec(3, 1), new_codec(3, 1)
        a.seq = b.seq = seq % 256
        ours = FastFrame(cls).pack(a, t_ms, *vals)
        theirs = getattr(b, enc)(t_ms, *vals).pack(b)
        assert ours == theirs
        assert a.seq == (seq + 1) % 256
        (decoded,) = new_codec().parse_buffer(ours)
        assert decoded.get_type() == cls.msgname


def test_sim_state_with_zero_tail_matches():
    a, b = new_codec(1, 1), new_codec(1, 1)
    vals = [1.0, 0.0, 0.0, 0.0] + [0.0] * 17 + [0, 0]
    assert FastFrame(mavlink.MAVLink_sim_state_message).pack(a, *vals) == b.sim_state_encode(*vals).pack(b)


def _reference(cls: type, codec: mavlink.MAVLink, values: tuple) -> bytes:
    """pymavlink's own frame of ``values`` with ``codec``'s identity and sequence (which it leaves alone)."""
    ref = mavlink.MAVLink(None, srcSystem=codec.srcSystem, srcComponent=codec.srcComponent)
    ref.seq = codec.seq
    return cls(*values).pack(ref)


def test_array_fields_extensions_and_trailing_zeros_match_pymavlink():
    nan21 = (math.nan,) + (0.0,) * 20
    cases = [
        (mavlink.MAVLink_odometry_message, (123456789, 1, 12, 0.5, -1.0, -2.0, [0.9, 0.1, -0.2, 0.3], 0.1, 0.2, 0.3,
                                            0.01, 0.02, 0.03, nan21, nan21, 0, 6, 100)),
        (mavlink.MAVLink_actuator_output_status_message, (42, 0b1111, [0.5, 0.25, 0.0, 1.0] + [0.0] * 28)),
        (mavlink.MAVLink_actuator_output_status_message, (0, 0, [0.0] * 32)),  # all zero: one byte is kept
        (mavlink.MAVLink_battery_status_message, (0, 1, 1, 32767, [4100] * 4 + [65535] * 6, 150, 20, -1, 80)),
        (mavlink.MAVLink_battery_status_message, (0, 1, 1, 32767, [4100] * 10, 150, 20, -1, 80, 60, 1, (1, 2, 3, 4),
                                                  2, 7)),  # extensions given
        (mavlink.MAVLink_battery_status_message, (0, 1, 1, 32767, [4100] * 10, 150, 20, -1, 80, 60)),  # some of them
        (mavlink.MAVLink_sys_status_message, (1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13)),
        (mavlink.MAVLink_sys_status_message, (1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 0, 16)),
        (mavlink.MAVLink_gps_raw_int_message, (0, 0, 0, 0, 0, 0, 0, 0, 0, 0)),  # all zero, extensions left out
        (mavlink.MAVLink_attitude_quaternion_message, (7, 1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3)),  # default extension
        (mavlink.MAVLink_servo_output_raw_message, (1000, 0, 900, 900, 900, 900, 0, 0, 0, 0)),
        (mavlink.MAVLink_servo_output_raw_message, (1000, 0, *range(1100, 1116))),
        (mavlink.MAVLink_statustext_message, (6, b"hello", 0, 0)),  # a char[] field takes bytes
        (mavlink.MAVLink_heartbeat_message, (2, 12, 29, 3 << 16, 4, 3)),
        (mavlink.MAVLink_timesync_message, (0, 4_000_000)),
    ]
    for seq, (cls, values) in enumerate(cases):
        codec = new_codec(2, 1)
        codec.seq = (250 + seq) % 256
        expected = _reference(cls, codec, values)
        assert FastFrame(cls).pack(codec, *values) == expected, cls.msgname
        assert codec.seq == (251 + seq) % 256
        (decoded,) = new_codec().parse_buffer(expected)
        assert decoded.get_type() == cls.msgname


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from([0.0, 0.0, 1.0, -2.5, 1e-30]), min_size=32, max_size=32), st.integers(0, 2**64 - 1))
def test_trailing_zero_truncation_matches_pymavlink(outputs, t_us):
    cls = mavlink.MAVLink_actuator_output_status_message
    codec = new_codec(1, 1)
    assert FastFrame(cls).pack(codec, t_us, 0, outputs) == _reference(cls, new_codec(1, 1), (t_us, 0, outputs))


def test_wrong_value_count_or_array_length_is_refused():
    frame = FastFrame(mavlink.MAVLink_odometry_message)
    with pytest.raises(TypeError):
        frame.pack(new_codec(), 1, 2, 3)
    with pytest.raises(struct.error):
        FastFrame(mavlink.MAVLink_actuator_output_status_message).pack(new_codec(), 0, 0, [0.0] * 31)
