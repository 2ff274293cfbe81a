"""The fast telemetry packer is byte-identical to pymavlink's encoder."""

import math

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


def test_array_messages_are_refused():
    try:
        FastFrame(mavlink.MAVLink_odometry_message)
    except ValueError as exc:
        assert "array" in str(exc)
    else:
        raise AssertionError("expected ValueError")
    assert math.isfinite(1.0)
