"""Setpoint validation (pure): every type_mask MAVSDK sends is accepted; bad values and frames are refused."""

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl.autopilot import ActuatorTarget, AttitudeTarget, PositionTarget
from sitl.mav.setpoints import actuator_target, attitude_target, position_target

C = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)


def pos(mask, frame=1, xyz=(1.0, 2.0, -3.0), vel=(0.5, 0.0, 0.0), acc=(0.0, 0.1, 0.0), yaw=0.3, rate=0.1):
    return C.set_position_target_local_ned_encode(0, 1, 1, frame, mask, *xyz, *vel, *acc, yaw, rate)


@pytest.mark.parametrize("mask", [2552, 2503, 2496, 2048, 3135, 1479])
def test_mavsdk_type_masks_are_accepted(mask):
    frame = 8 if mask == 1479 else 1
    t = position_target(pos(mask, frame))
    assert isinstance(t, PositionTarget) and t.frame == frame
    assert math.isnan(t.pos_ned_m[0]) == bool(mask & 0b111)
    assert math.isnan(t.vel_ned_m_s[0]) == bool(mask & 0b111000)


@pytest.mark.parametrize(("msg", "why"), [
    (pos(2552, xyz=(math.nan, 0, 0)), "position not finite"),
    (pos(2552, xyz=(1e9, 0, 0)), "position not finite or beyond"),
    (pos(2552, frame=6), "unsupported frame"),
    (pos(0b0000_0011_1111 | (1 << 9)), "force setpoints"),  # accelerations used with the force bit
    (pos(0b1111_1111_1111), "uses no position, velocity or acceleration"),
    (pos(0b0001_1111_1111), "uses no position, velocity or acceleration"),  # yaw and yaw rate alone: PX4 refuses
])
def test_bad_position_targets_say_why(msg, why):
    r = position_target(msg)
    assert isinstance(r, str) and why in r


def test_attitude_target_is_normalised_and_checked():
    t = attitude_target(C.set_attitude_target_encode(0, 1, 1, 0x07, [1.02, 0, 0, 0], 0, 0, 0, 0.4))
    assert isinstance(t, AttitudeTarget) and t.quat_wxyz == (1.0, 0.0, 0.0, 0.0) and math.isnan(t.rate_frd_rad_s[0])
    assert "not unit" in attitude_target(C.set_attitude_target_encode(0, 1, 1, 0x07, [2, 0, 0, 0], 0, 0, 0, 0.4))
    assert "thrust" in attitude_target(C.set_attitude_target_encode(0, 1, 1, 0x07, [1, 0, 0, 0], 0, 0, 0, 1.5))
    rates = attitude_target(C.set_attitude_target_encode(0, 1, 1, 0x80, [1, 0, 0, 0], 0.1, 0.2, 0.3, 0.5))
    assert isinstance(rates, AttitudeTarget) and rates.rate_frd_rad_s == pytest.approx((0.1, 0.2, 0.3))


def test_actuator_controls_range_and_group():
    ok = actuator_target(C.set_actuator_control_target_encode(0, 0, 1, 1, [0.1, -0.2, 0.05, 0.4, 0, 0, 0, 0]))
    assert isinstance(ok, ActuatorTarget) and ok.thrust == pytest.approx(0.4)
    assert "group" in actuator_target(C.set_actuator_control_target_encode(0, 1, 1, 1, [0] * 8))
    assert "range" in actuator_target(C.set_actuator_control_target_encode(0, 0, 1, 1, [2, 0, 0, 0.5, 0, 0, 0, 0]))
    assert "finite" in actuator_target(C.set_actuator_control_target_encode(0, 0, 1, 1,
                                                                             [math.inf, 0, 0, 0.5, 0, 0, 0, 0]))


@pytest.mark.parametrize(("mask", "pos_set", "vel_set", "acc_set"), [
    (0x0FF8, (1, 1, 1), (0, 0, 0), (0, 0, 0)),  # position only, force bit set (ROS/MAVROS): accelerations ignored
    (0x0DF8, (1, 1, 1), (0, 0, 0), (0, 0, 0)),  # position only, no force bit
    (0x0DC7, (0, 0, 0), (1, 1, 1), (0, 0, 0)),  # velocity only
    (0x0DC0, (1, 1, 1), (1, 1, 1), (0, 0, 0)),  # position + velocity
    (0x0C3F, (0, 0, 0), (0, 0, 0), (1, 1, 1)),  # acceleration only
    (0x0C00, (1, 1, 1), (1, 1, 1), (1, 1, 1)),  # all three
    (0x0DE3, (0, 0, 1), (1, 1, 0), (0, 0, 0)),  # altitude held by position, horizontal velocity (per axis)
])
def test_px4_masks_per_axis(mask, pos_set, vel_set, acc_set):
    t = position_target(pos(mask))
    assert isinstance(t, PositionTarget), t
    for got, want in ((t.pos_ned_m, pos_set), (t.vel_ned_m_s, vel_set), (t.acc_ned_m_s2, acc_set)):
        assert tuple(int(x == x) for x in got) == want
    assert math.isnan(t.yaw_rad) == bool(mask & (1 << 10)) and math.isnan(t.yaw_rate_rad_s) == bool(mask & (1 << 11))


def glob(frame, mask=0x0DF8, lat=47.397742, lon=8.545594, alt=5.0):
    return C.set_position_target_global_int_encode(0, 1, 1, frame, mask, round(lat * 1e7), round(lon * 1e7), alt,
                                                   0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.3, 0.0)


@pytest.mark.parametrize(("frame", "alt", "z"), [(5, 498.0, -10.0), (0, 498.0, -10.0), (6, 3.0, -3.0),
                                                 (3, 3.0, -3.0), (11, 4.0, -4.0), (10, 4.0, -4.0)])
def test_global_int_frames_resolve_about_home(frame, alt, z):
    from sitl.geodesy import EARTH_RADIUS_M, Home
    from sitl.mav.setpoints import global_position_target

    home = Home(47.397742, 8.545594, 488.0)
    dlat = math.degrees(2.0 / EARTH_RADIUS_M)  # 2 m north
    t = global_position_target(glob(frame, lat=home.lat_deg + dlat, alt=alt), home)
    assert isinstance(t, PositionTarget) and t.frame == 1
    assert t.pos_ned_m == pytest.approx((2.0, 0.0, z), abs=0.02)  # lat/lon carry 1e-7 deg (~1 cm)
    assert "invalid coordinate frame 1" in global_position_target(glob(1), home)
    partial = global_position_target(glob(5, mask=0x0DF8 | 0b100), home)  # a position bit set: PX4 drops it all
    assert "uses no position" in partial


def _att(mask, thrust=0.5, body=None):
    msg = C.set_attitude_target_encode(0, 1, 1, mask, [1, 0, 0, 0], 0.1, 0.2, 0.3, thrust)
    if body is None:
        return msg
    import struct

    from pymavlink.generator.mavcrc import x25crc

    msg.pack(C)
    payload = bytes(msg.get_msgbuf()[10:10 + msg.get_msgbuf()[1]]).ljust(39, b"\0") + struct.pack("<3f", *body)
    hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, 0, 255, 190, 82, 0)
    crc = x25crc(hdr[1:] + payload)
    crc.accumulate(bytes([mavlink.mavlink_map[82].crc_extra]))
    parser = mavlink.MAVLink(None)
    return parser.parse_buffer(hdr + payload + struct.pack("<H", crc.crc))[0]


def test_attitude_target_thrust_field_and_thrust_body_extension():
    t = attitude_target(_att(0x07, thrust=0.45))  # attitude, thrust field
    assert isinstance(t, AttitudeTarget) and t.thrust_norm == pytest.approx(0.45)
    tb = attitude_target(_att(0x07 | 32, thrust=0.9, body=(0.0, 0.0, -0.6)))  # bit 5: thrust_body[2], up negative
    assert isinstance(tb, AttitudeTarget) and tb.thrust_norm == pytest.approx(0.6)
    assert "thrust" in attitude_target(_att(0x07 | 32, body=(0.0, 0.0, 0.4)))  # downwards thrust
    assert "thrust ignored" in attitude_target(_att(0x07 | 64))
    both = attitude_target(_att(0x00))
    assert isinstance(both, AttitudeTarget) and both.quat_wxyz[0] == 1.0 and both.rate_frd_rad_s[2] == 0.3
    rates = attitude_target(_att(0x80 | 0b010))  # rates only, pitch rate ignored: held at zero
    assert isinstance(rates, AttitudeTarget) and rates.rate_frd_rad_s == pytest.approx((0.1, 0.0, 0.3))
