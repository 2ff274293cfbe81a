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
    (pos(0b110111111000 | 0b001), "used or ignored as a whole"),
    (pos(0b111111111111), "force setpoints"),
    (pos(0b110111111111), "ignores everything"),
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
