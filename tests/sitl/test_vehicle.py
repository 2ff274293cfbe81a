"""The vehicle without MAVLink: modes, landing and auto-disarm, pre-arm checks, offboard loss."""

from __future__ import annotations

import math

import pytest

from sitl.airframe import load_airframe
from sitl.autopilot import ActuatorTarget, AttitudeTarget, PositionTarget
from sitl.control.cascade import AttitudeSetpoint, Setpoint, TorqueSetpoint
from sitl.dynamics import quat_from_euler
from sitl.vehicle import Mode, Vehicle
from sitl.vehicle_params import make_param_table


def _vehicle() -> Vehicle:
    af = load_airframe("paper")
    params = make_param_table(af)
    v = Vehicle(af, params)
    params.on_change = v.on_param_change
    return v


def _run(v: Vehicle, seconds: float, until=lambda v: False) -> bool:
    for _ in range(round(seconds / v.plant.dt_s)):
        v.step()
        if until(v):
            return True
    return False


def test_lands_and_disarms_after_a_wild_arrival():
    v = _vehicle()
    assert v.arm().ok and v.takeoff(0.6).ok
    assert _run(v, 10, lambda v: v.mode == Mode.LOITER)
    # Land while flying fast, tilted and turned (as after a badly tracked offboard flight): the vehicle
    # touches down away from where Land was entered, with position and heading errors the loops would
    # fight on the ground. It must still settle, be detected as landed and disarm.
    assert v.land().ok
    v.plant.x[0:6] = [3.0, -2.0, -0.05, 4.0, -2.0, 1.0]  # 3.6 m from where Land holds xy
    v.plant.x[6:10] = list(quat_from_euler(0.2, -0.15, 0.8))
    v.plant.x[10:13] = [1.0, -1.0, 2.0]
    assert _run(v, 20, lambda v: not v.armed), f"still armed, landed_state {v.landed_state}"
    assert v.plant.on_ground and abs(v.plant.x[2]) < 1e-9


def test_prearm_refuses_in_offboard_without_setpoints_and_low_battery():
    v = _vehicle()
    v.mode = Mode.OFFBOARD
    assert not v.arm().ok and "offboard" in v.prearm_failure()
    v.mode = Mode.LOITER
    v.battery.consumed_mah = v.airframe.battery.capacity_mah * 0.9
    v.battery_reading = v.battery.update(0.001, 0.0)
    r = v.arm()
    assert not r.ok and "battery" in r.reason
    assert any("Arming denied" in t for _, t in v.statustext)


def test_auto_disarm_when_armed_without_takeoff():
    v = _vehicle()
    assert v.arm().ok
    assert _run(v, 12, lambda v: not v.armed)
    assert math.isclose(v.t_s, 10.0, abs_tol=0.1)


def test_only_a_position_target_needs_the_state():
    v = _vehicle()
    v.plant.x[0] = 3.0
    ap = v.autopilot
    ap.set_offboard_target(ActuatorTarget(0.1, 0.0, 0.0, 0.4), None)
    assert isinstance(ap.offboard_sp, TorqueSetpoint)
    ap.set_offboard_target(AttitudeTarget((1.0, 0.0, 0.0, 0.0), (math.nan,) * 3, 0.4), None)
    assert isinstance(ap.offboard_sp, AttitudeSetpoint)
    offset = PositionTarget(7, (1.0, 0.0, 0.0), (math.nan,) * 3, (math.nan,) * 3, math.nan, math.nan)
    with pytest.raises(ValueError, match="state"):
        ap.set_offboard_target(offset, None)
    v.offboard_setpoint(offset)  # the vehicle passes its state: LOCAL_OFFSET_NED resolved from x = 3 m
    assert isinstance(ap.offboard_sp, Setpoint) and ap.offboard_sp.pos_ned_m[0] == 4.0
