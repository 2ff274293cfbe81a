"""The fly view's vehicle behaviours in memory: the orbit's circle, the virtual joystick in POSCTL (stick
velocity, hold on release, centred when the sticks stop), the motor test on the ground only, the reboot."""

from __future__ import annotations

import math

from test_missions import fly
from test_vehicle import _vehicle as vehicle

from sitl.vehicle import Mode


def airborne(alt_m: float = 4.0):
    v = vehicle()
    v.takeoff(alt_m)
    v.arm()
    assert fly(v, 15, until=lambda v: v.mode == Mode.LOITER)
    return v


def test_the_orbit_flies_its_circle_clockwise():
    v = airborne()
    assert v.orbit((10.0, 5.0), 8.0, 3.0, -6.0, 0).ok and v.mode == Mode.ORBIT
    fly(v, 10)
    pts = []
    fly(v, 12, each=lambda v: pts.append(v.plant.snapshot().pos_ned_m))
    r = [math.hypot(n - 10.0, e - 5.0) for n, e, _ in pts]
    assert max(abs(x - 8.0) for x in r) < 0.1 and max(abs(d + 6.0) for *_, d in pts) < 0.05
    a0 = math.atan2(pts[0][1] - 5.0, pts[0][0] - 10.0)
    a1 = math.atan2(pts[100][1] - 5.0, pts[100][0] - 10.0)
    assert math.remainder(a1 - a0, 2 * math.pi) > 0  # north towards east: clockwise from above
    assert not v.orbit((0.0, 0.0), 0.5, 1.0, -5.0, 0).ok  # radius below 1 m refused


def test_the_joystick_flies_posctl_and_holds_when_released_or_lost():
    v = airborne()
    assert v.set_mode(*Mode.POSCTL.value).ok
    fly(v, 3, each=lambda v: v.manual_input(0.5, 0.0, 0.5, 0.0))
    st = v.plant.snapshot()
    assert abs(st.vel_ned_m_s[0] - 5.0) < 0.2 and abs(st.vel_ned_m_s[1]) < 0.1  # heading 0: north, 0.5 x 10 m/s
    fly(v, 6)  # no more MANUAL_CONTROL: centred after COM_RC_LOSS_T, brakes and holds
    a = v.plant.snapshot().pos_ned_m
    fly(v, 1)
    b = v.plant.snapshot().pos_ned_m
    assert math.dist(a, b) < 0.02
    alt0 = -b[2]
    fly(v, 2, each=lambda v: v.manual_input(0.0, 0.0, 1.0, 0.0))  # full throttle: climb at MPC_Z_VEL_MAX_UP
    assert abs(-v.plant.snapshot().vel_ned_m_s[2] - 3.0) < 0.2 and -v.plant.snapshot().pos_ned_m[2] > alt0 + 3


def test_the_motor_test_spins_one_motor_on_the_ground_only_and_the_reboot_keeps_params_and_plans():
    v = vehicle()
    assert v.motor_test(3, 0.3, 1.0).ok
    fly(v, 0.5)
    w = v.plant.rotor_speed_rad_s
    wmax = v.airframe.rotor.speed_max_rad_s
    assert abs(w[2] / wmax - 0.3) < 0.02 and max(w[0], w[1], w[3]) == 0.0 and v.landed
    fly(v, 1.0)
    assert v.plant.rotor_speed_rad_s[2] < 0.05 * wmax
    v.params.set("MPC_XY_CRUISE", 4.0)
    v.takeoff(3.0)
    v.arm()
    assert not v.motor_test(1, 0.2, 1.0).ok and not v.reboot().ok
    fly(v, 10)
    v.reposition((6.0, 0.0, -3.0), math.nan)
    fly(v, 6)
    v.land()
    assert fly(v, 30, until=lambda v: not v.armed)
    t = v.t_s
    assert v.reboot().ok
    st = v.plant.snapshot()
    assert st.pos_ned_m == (0.0, 0.0, 0.0) and v.t_s == t and v.mode == Mode.LOITER and not v.armed
    assert v.params["MPC_XY_CRUISE"] == 4.0 and v.boots == 2
    assert v.arm().ok
