"""The vehicle's failsafes and injected failures without MAVLink: two motors off in flight flip the vehicle and
the attitude failure detector disarms it, one motor off brings it down spinning and the crash is detected; the
battery drains through low, critical and emergency with Return then Land; a lost ground station lands the
vehicle (and NAV_DLL_ACT = 0 does nothing); a user's mode change takes over; sensors off, stuck and garbage as
the telemetry sees them; SYS_FAILURE_EN = 0 refuses everything."""

from __future__ import annotations

import math

from test_vehicle import _airborne, _run, _vehicle

from sitl.dynamics import euler_from_quat
from sitl.failure import TYPE_GARBAGE, TYPE_OFF, TYPE_OK, TYPE_STUCK, UNIT_GPS, UNIT_MAVLINK_SIGNAL, UNIT_MOTOR
from sitl.mav.identity import heartbeat
from sitl.mav.telemetry import gps_raw_int, local_position_ned, sys_status
from sitl.status import ACCEPTED, DENIED, UNSUPPORTED
from sitl.vehicle import Mode, Vehicle

GPS_BIT, MOTORS_BIT, BATTERY_BIT = 32, 1 << 15, 1 << 25
MAV_STATE_ACTIVE, MAV_STATE_CRITICAL, MAV_STATE_EMERGENCY = 4, 5, 6


def _said(v: Vehicle, words: str) -> bool:
    return any(words in t for _, t in v.statustext)


def test_injection_is_refused_unless_sys_failure_en():
    v = _vehicle()
    r = v.inject_failure(UNIT_MOTOR, TYPE_OFF, 1)
    assert r.result == DENIED and "SYS_FAILURE_EN" in r.reason and _said(v, "SYS_FAILURE_EN is 0")
    assert not v.failures.any
    v.params.set("SYS_FAILURE_EN", 1)
    assert v.inject_failure(UNIT_MOTOR, 3, 1).result == UNSUPPORTED  # a motor is off or fine, not garbage
    assert v.inject_failure(UNIT_MOTOR, TYPE_OFF, 5).result == DENIED  # no fifth motor
    assert v.inject_failure(7, TYPE_OFF, 0).result == UNSUPPORTED  # no distance sensor here


def test_two_motors_off_in_flight_flip_the_vehicle_and_the_failure_detector_disarms_it():
    v = _vehicle(SYS_FAILURE_EN=1)
    _airborne(v)
    assert heartbeat(v.status()).system_status == MAV_STATE_ACTIVE
    assert v.inject_failure(UNIT_MOTOR, TYPE_OFF, 1).ok and v.inject_failure(UNIT_MOTOR, TYPE_OFF, 2).ok
    assert sys_status(v.status()).onboard_control_sensors_health & MOTORS_BIT == 0
    t0 = v.t_s
    worst = [0.0]

    def tilt(v: Vehicle) -> None:
        roll, pitch, _ = euler_from_quat(v.plant.snapshot().quat_wxyz)
        worst[0] = max(worst[0], abs(roll), abs(pitch))

    assert _run(v, 3.0, lambda v: not v.armed, each=tilt)
    assert math.degrees(worst[0]) > 60.0  # it really flipped past FD_FAIL_R/P ...
    assert v.t_s - t0 < 1.5  # ... and was caught within the trigger time of that
    assert _said(v, "attitude failure") and _said(v, "Flight termination")
    assert all(w == 0.0 for w in v.plant.rotor_cmd_rad_s)


def test_one_motor_off_spins_the_vehicle_down_and_the_crash_is_detected():
    """A plus frame without one rotor gives up yaw (the opposite rotor idles to balance) and comes down spinning
    without flipping; the touchdown at several m/s is the crash that disarms it."""
    v = _vehicle(SYS_FAILURE_EN=1)
    _airborne(v)
    assert v.inject_failure(UNIT_MOTOR, TYPE_OFF, 3).ok
    fastest = [0.0]
    assert _run(v, 4.0, lambda v: not v.armed,
                each=lambda v: fastest.__setitem__(0, max(fastest[0], v.plant.x[5])))
    assert fastest[0] > 2.0 and v.plant.on_ground
    assert _said(v, "crash detected") and _said(v, "Disarmed by failsafe (crash)")


def test_battery_low_critical_emergency_return_then_land():
    v = _vehicle(SIM_BAT_MULT=40.0, BAT_LOW_THR=0.5, BAT_CRIT_THR=0.4, BAT_EMERGEN_THR=0.3, COM_LOW_BAT_ACT=3,
                 RTL_RETURN_ALT=3.0)
    _airborne(v)
    modes: list[tuple[float, Mode, float]] = []

    def watch(v: Vehicle) -> None:
        if not modes or modes[-1][1] != v.mode:
            modes.append((v.t_s, v.mode, v.sim.battery_reading.remaining_frac))

    assert _run(v, 30, lambda v: v.mode == Mode.LAND, each=watch)
    watch(v)
    assert [m for _, m, _ in modes] == [Mode.LOITER, Mode.RTL, Mode.LAND]
    assert 0.39 < modes[1][2] <= 0.4 and 0.29 < modes[2][2] <= 0.3  # at BAT_CRIT_THR, then BAT_EMERGEN_THR
    for words in ("Low battery level, return advised", "Critical battery level, land now: Return",
                  "Emergency battery level, land immediately: Land"):
        assert _said(v, words), words
    s = v.status()
    assert heartbeat(s).system_status == MAV_STATE_EMERGENCY
    ss = sys_status(s)
    assert ss.onboard_control_sensors_health & BATTERY_BIT == 0 and ss.battery_remaining <= 30


def _gcs_flight(nav_dll_act: int) -> Vehicle:
    v = _vehicle(NAV_DLL_ACT=nav_dll_act, COM_DL_LOSS_T=5)
    v.heard_gcs()
    assert v.arm().ok and v.takeoff(1.0).ok  # the ground station's heartbeat comes all along
    assert _run(v, 10, lambda v: v.mode == Mode.LOITER, each=lambda v: v.heard_gcs())
    v.heard_gcs()  # the last heartbeat
    return v


def test_a_lost_ground_station_lands_the_vehicle_after_com_dl_loss_t():
    v = _gcs_flight(3)
    t_last = v.t_s
    assert _run(v, 7, lambda v: v.mode == Mode.LAND)
    assert 5.0 < v.t_s - t_last < 5.1
    assert _said(v, "Connection to ground station lost")
    assert _said(v, "Failsafe: connection to ground station lost, switching to Land")
    assert heartbeat(v.status()).system_status == MAV_STATE_CRITICAL
    v.heard_gcs()  # the link comes back: the landing goes on (cleared on a mode change only)
    assert _said(v, "Data link regained")
    assert not _run(v, 1.0, lambda v: v.mode != Mode.LAND) and v.plant.x[5] > 0.2  # still descending


def test_nav_dll_act_zero_means_no_action():
    v = _gcs_flight(0)
    assert not _run(v, 5.5, lambda v: v.mode != Mode.LOITER)
    assert _said(v, "Connection to ground station lost") and not _said(v, "Failsafe")


def test_a_user_mode_change_takes_over_from_a_failsafe():
    v = _gcs_flight(2)  # Return
    assert _run(v, 7, lambda v: v.mode == Mode.RTL)
    assert v.set_mode(4, 3).ok  # the user asks for Hold: granted, the failsafe only warns now
    assert not _run(v, 1, lambda v: v.mode != Mode.LOITER)
    assert _said(v, "user took over")


def test_sensors_off_stuck_and_garbage_as_the_telemetry_sees_them():
    v = _vehicle(SYS_FAILURE_EN=1)
    _airborne(v)
    p0 = local_position_ned(v.status())
    assert v.inject_failure(UNIT_GPS, TYPE_STUCK, 0).ok
    assert v.reposition((2.0, 0.0, -3.0), math.nan).ok
    _run(v, 2.0)
    stuck = local_position_ned(v.status())
    assert (stuck.x, stuck.y, stuck.z) == (p0.x, p0.y, p0.z) and stuck.time_boot_ms > p0.time_boot_ms
    assert v.plant.x[0] > 1.0  # the vehicle moved; its position reading did not
    assert v.inject_failure(UNIT_GPS, TYPE_GARBAGE, 0).ok
    a, b = local_position_ned(v.status()), local_position_ned(v.status())
    assert a.x != b.x and abs(a.x - v.plant.x[0]) > 1e-3
    assert v.inject_failure(UNIT_GPS, TYPE_OFF, 0).ok
    s = v.status()
    assert local_position_ned(s) is None and gps_raw_int(s).fix_type == 1
    assert sys_status(s).onboard_control_sensors_health & GPS_BIT == 0
    assert v.inject_failure(UNIT_GPS, TYPE_OK, 0).ok
    s = v.status()
    ok = local_position_ned(s)
    assert ok is not None and abs(ok.x - v.plant.x[0]) < 0.01
    assert sys_status(s).onboard_control_sensors_health & GPS_BIT


def test_the_link_cut_starts_at_the_next_control_tick_and_ok_restores_it():
    v = _vehicle(SYS_FAILURE_EN=1)
    assert v.inject_failure(UNIT_MAVLINK_SIGNAL, TYPE_OFF, 0).result == ACCEPTED
    assert v.cut_links == frozenset()  # the command's ACK still goes out
    _run(v, 0.01)
    assert v.cut_links == {"offboard"}
    assert not v.arm().ok  # no arming with a failure in force
    assert v.inject_failure(UNIT_MAVLINK_SIGNAL, TYPE_OK, 0).ok
    _run(v, 0.01)
    assert v.cut_links == frozenset()
