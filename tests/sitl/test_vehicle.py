"""The vehicle without MAVLink: modes, landing and auto-disarm, pre-arm checks, offboard loss for every
COM_OBL_RC_ACT choice (in the air and on the ground), parameters honoured exactly (0 is a value), RTL's climb."""

from __future__ import annotations

import math

import pytest

from sitl.airframe import load_airframe
from sitl.autopilot import ActuatorTarget, AttitudeTarget, PositionTarget
from sitl.control.cascade import AttitudeSetpoint, Setpoint, TorqueSetpoint
from sitl.control.flight_tasks import RtlTask
from sitl.dynamics import quat_from_euler
from sitl.status import LANDED_ON_GROUND, SEV_CRITICAL
from sitl.vehicle import Mode, Vehicle
from sitl.vehicle_params import make_param_table

NAN3 = (math.nan, math.nan, math.nan)


def _vehicle(**params: float) -> Vehicle:
    af = load_airframe("paper")
    table = make_param_table(af)
    for name, value in params.items():
        table.set(name, value)
    v = Vehicle(af, table)
    table.on_change = v.on_param_change
    return v


def _run(v: Vehicle, seconds: float, until=lambda v: False, each=None) -> bool:
    for _ in range(round(seconds / v.plant.dt_s)):
        if each is not None:
            each(v)
        v.step()
        if until(v):
            return True
    return False


def _airborne(v: Vehicle, alt_m: float = 3.0) -> None:
    assert v.arm().ok and v.takeoff(alt_m).ok
    assert _run(v, 10, lambda v: v.mode == Mode.LOITER)


def _hold_here(v: Vehicle) -> PositionTarget:
    x = v.plant.x
    return PositionTarget(1, (x[0], x[1], x[2]), NAN3, NAN3, math.nan, math.nan)


def _into_offboard(v: Vehicle, target: PositionTarget | AttitudeTarget | None = None) -> float:
    """Stream a setpoint (default: hold here) for 0.3 s, switch to OFFBOARD; the time of the last setpoint."""
    target = target or _hold_here(v)
    _run(v, 0.3, each=lambda v: v.offboard_setpoint(target))
    assert v.set_mode(6, 0).ok and v.mode == Mode.OFFBOARD
    v.offboard_setpoint(target)
    return v.t_s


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
    battery = v.sim.battery
    battery.consumed_mah = v.airframe.battery.capacity_mah * 0.9
    v.sim.battery_reading = battery.update(0.001, 0.0)
    r = v.arm()
    assert not r.ok and "battery" in r.reason
    assert any("Arming denied" in t for _, t in v.statustext)
    s = v.status()
    assert s.prearm_failure == "battery low" and s.battery_low and not s.battery_critical


def test_auto_disarm_when_armed_without_takeoff():
    v = _vehicle()
    assert v.arm().ok
    assert _run(v, 12, lambda v: not v.armed)
    assert math.isclose(v.t_s, v.params["COM_DISARM_PRFLT"], abs_tol=0.1)


def test_only_a_position_target_needs_the_state():
    v = _vehicle()
    v.plant.x[0] = 3.0
    ap = v.autopilot
    ap.set_offboard_target(ActuatorTarget(0.1, 0.0, 0.0, 0.4), None)
    assert isinstance(ap.offboard_sp, TorqueSetpoint)
    ap.set_offboard_target(AttitudeTarget((1.0, 0.0, 0.0, 0.0), NAN3, 0.4), None)
    assert isinstance(ap.offboard_sp, AttitudeSetpoint)
    offset = PositionTarget(7, (1.0, 0.0, 0.0), NAN3, NAN3, math.nan, math.nan)
    with pytest.raises(ValueError, match="state"):
        ap.set_offboard_target(offset, None)
    v.offboard_setpoint(offset)  # the vehicle passes its state: LOCAL_OFFSET_NED resolved from x = 3 m
    assert isinstance(ap.offboard_sp, Setpoint) and ap.offboard_sp.pos_ned_m[0] == 4.0


# ---------------------------------------------------------------------------------------------- offboard loss
@pytest.mark.parametrize(("action", "mode", "name"), [
    (0, Mode.LOITER, "Hold"),  # PX4: Position mode; without RC, Hold
    (1, Mode.LOITER, "Hold"),  # any other choice: Hold
    (3, Mode.RTL, "Return"),
    (4, Mode.LAND, "Land"),
    (5, Mode.LOITER, "Hold"),
])
def test_offboard_loss_in_the_air_takes_the_configured_action_after_the_time_out(action, mode, name):
    v = _vehicle(COM_OBL_RC_ACT=action, COM_OF_LOSS_T=0.6, RTL_RETURN_ALT=4.0)
    _airborne(v)
    t_last = _into_offboard(v)
    loss_t = v.params["COM_OF_LOSS_T"]
    assert not _run(v, loss_t - 0.01, lambda v: v.mode != Mode.OFFBOARD)  # setpoints are still fresh
    assert _run(v, 0.02, lambda v: v.mode != Mode.OFFBOARD)  # one control period later at the most
    assert v.t_s - t_last == pytest.approx(loss_t, abs=0.005)
    assert v.mode == mode and v.counters.failsafes == 1
    assert (SEV_CRITICAL, f"Failsafe: offboard lost {loss_t:.1f} s, switching to {name}") in v.statustext
    assert v.armed and not v.landed
    if mode == Mode.RTL:  # RTL then climbs to RTL_RETURN_ALT (4 m, from 3 m) and returns
        assert isinstance(v.autopilot.task, RtlTask) and v.autopilot.task.return_alt_m == 4.0
    if mode == Mode.LAND:
        assert _run(v, 15, lambda v: not v.armed) and v.plant.on_ground


@pytest.mark.parametrize(("action", "mode"), [(0, Mode.LAND), (3, Mode.RTL), (4, Mode.LAND), (5, Mode.LAND)])
def test_offboard_loss_on_the_ground_lands_unless_told_to_return(action, mode):
    v = _vehicle(COM_OBL_RC_ACT=action)
    assert v.arm().ok
    _into_offboard(v, AttitudeTarget((1.0, 0.0, 0.0, 0.0), NAN3, 0.05))  # offboard on the ground, idling there
    assert _run(v, 1.5, lambda v: v.mode != Mode.OFFBOARD)
    assert v.landed_state == LANDED_ON_GROUND and v.plant.on_ground
    assert v.mode == mode and v.counters.failsafes == 1
    if mode == Mode.LAND:  # and then it disarms where it stands
        assert _run(v, v.params["COM_DISARM_LAND"] + 1.5, lambda v: not v.armed)


def test_a_zero_offboard_time_out_is_honoured_not_replaced():
    v = _vehicle(COM_OF_LOSS_T=0.0)
    _airborne(v)
    t_last = _into_offboard(v)
    assert _run(v, 0.02, lambda v: v.mode != Mode.OFFBOARD)  # the next control tick without a setpoint
    assert v.t_s - t_last < 0.0045 and v.mode == Mode.LOITER


# ---------------------------------------------------------------------------------------------- parameters
def test_a_zero_takeoff_altitude_is_refused_with_a_reason_not_replaced():
    v = _vehicle(MIS_TAKEOFF_ALT=0.0)
    r = v.takeoff(None)
    assert not r.ok and v.mode == Mode.LOITER
    assert any("altitude 0.0 m out of range" in t for _, t in v.statustext)
    v.params.set("MIS_TAKEOFF_ALT", 1.5)
    assert v.takeoff(None).ok and v.arm().ok
    assert _run(v, 10, lambda v: v.mode == Mode.LOITER)
    assert -v.plant.x[2] == pytest.approx(1.5, abs=0.1)


def test_zero_disarm_delays_switch_auto_disarm_off():
    v = _vehicle(COM_DISARM_PRFLT=0.0)
    assert v.arm().ok
    assert not _run(v, 12, lambda v: not v.armed)  # the 10 s default would have disarmed
    v = _vehicle(COM_DISARM_LAND=0.0)
    _airborne(v, 1.0)
    assert v.land().ok
    assert _run(v, 15, lambda v: v.landed)
    assert not _run(v, 5, lambda v: not v.armed)  # the 2 s default would have disarmed


def test_rtl_climbs_to_rtl_return_alt_before_it_returns_home():
    v = _vehicle(RTL_RETURN_ALT=8.0, RTL_DESCEND_ALT=5.0)
    _airborne(v, 3.0)
    assert v.reposition((6.0, 0.0, -3.0), math.nan).ok
    assert _run(v, 15, lambda v: math.dist(v.plant.x[0:3], (6.0, 0.0, -3.0)) < 0.05)
    assert v.return_to_launch().ok
    samples: list[tuple[float, float]] = []
    _run(v, 12, lambda v: math.hypot(v.plant.x[0], v.plant.x[1]) < 0.2,
         each=lambda v: samples.append((math.hypot(v.plant.x[0], v.plant.x[1]), -v.plant.x[2])))
    leaving = [alt for dist, alt in samples if dist > 5.9]  # still where RTL began
    assert max(leaving) > 7.9  # climbed to RTL_RETURN_ALT first ...
    assert max(alt for _, alt in samples) < 8.0 + 0.1  # ... and no higher (not 60 m, not 30)
    returning = [alt for dist, alt in samples if 1.0 < dist < 5.0]
    assert returning and min(returning) > 7.9  # flew home at that altitude


def test_rtl_return_altitude_is_the_declared_parameter_and_autopilot_uses_its_argument():
    v = _vehicle()
    assert v.params["RTL_RETURN_ALT"] == 60.0  # PX4's default, declared
    _airborne(v, 3.0)
    assert v.return_to_launch().ok and v.autopilot.task.return_alt_m == 60.0
    v.autopilot.rtl(v.plant.snapshot(), 12.0)
    assert v.autopilot.task.return_alt_m == 12.0  # not the parameter: the argument
    v.autopilot.rtl(v.plant.snapshot(), 1.0)
    assert v.autopilot.task.return_alt_m == pytest.approx(3.0, abs=0.1)  # already higher: returns where it is
