"""The offboard's codec (offboard.link.MavCodec, pymavlink's parser and encoder): every type the offboard reads
comes out of a multi-frame datagram; bad frames are counted and dropped without losing the good ones;
MAVLink 1 frames and sequence gaps are handled."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from offboard.link import MavCodec


def _vehicle(sysid: int = 1) -> mavlink.MAVLink:
    return mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)


def _sample_messages(v: mavlink.MAVLink) -> list[mavlink.MAVLink_message]:
    cov = [0.1 * i for i in range(21)]
    return [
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


def test_a_datagram_of_every_type_the_offboard_reads_decodes_field_for_field():
    v = _vehicle(3)
    sent = _sample_messages(v)
    data = b"".join(m.pack(v) for m in sent)
    codec = MavCodec()
    got = codec.decode(data)
    assert got.bad_frames == 0 and len(got.messages) == len(sent)
    for a, b in zip(got.messages, sent, strict=True):
        assert a.get_type() == b.get_type() and a.get_srcSystem() == 3
        assert bytes(a.get_msgbuf()) == bytes(b.get_msgbuf())
    assert got.messages[7].text == "Takeoff detected" and got.messages[8].param_id == "SIM_THRUST_MAX"
    assert codec.stats.gaps == 0 and codec.stats.parse_errors == 0


def test_a_bad_frame_is_counted_and_the_good_ones_around_it_kept():
    v = _vehicle()
    a = v.attitude_encode(7, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0).pack(v)
    bad = bytearray(v.attitude_encode(8, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0).pack(v))
    bad[12] ^= 0x55
    c = v.attitude_encode(9, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0).pack(v)
    codec = MavCodec()
    got = codec.decode(a + bytes(bad) + c)
    assert [m.time_boot_ms for m in got.messages] == [7, 9]
    assert got.bad_frames == 1 and codec.stats.parse_errors == 1
    assert codec.decode(a + c[:-3]).bad_frames == 1 and codec.stats.truncated == 1  # unfinished: dropped


def test_mavlink1_frames_and_sequence_gaps():
    v = _vehicle()
    other = v.sys_status_encode(0, 0, 0, 500, 12000, -1, 90, 0, 0, 0, 0, 0, 0).pack(v)
    v.seq = 5  # four messages lost
    att = v.attitude_encode(1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(v)
    v1 = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    frame1 = v1.attitude_encode(9, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0).pack(v1, force_mavlink1=True)
    codec = MavCodec()
    out = codec.decode(other + att).messages
    assert [m.get_type() for m in out] == ["SYS_STATUS", "ATTITUDE"]
    assert codec.stats.gaps == 4
    assert [m.time_boot_ms for m in codec.decode(frame1).messages] == [9]
