"""The plant: equilibria, signs, conservation laws, convergence order, ground contact, lag, drag."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from sitl.airframe import load_airframe
from sitl.dynamics import Quadrotor, euler_from_quat, ned_to_body, quat_from_euler

PAPER = load_airframe("paper")
REAL = load_airframe("realistic")
G = 9.81


def hovering(af=PAPER, **kw) -> Quadrotor:
    wh = af.hover_speed_rad_s
    quad = Quadrotor(af, pos_ned_m=(0.0, 0.0, -5.0), rotor_speed_rad_s=(wh,) * 4, **kw)
    quad.command_speeds((wh,) * 4)
    return quad


def test_hover_equilibrium_holds_10_s_within_1e6_m():
    quad = hovering()
    quad.run(10.0)
    assert quad.t_s == pytest.approx(10.0)
    err = math.dist(quad.x[0:3], (0.0, 0.0, -5.0))
    assert err < 1e-6
    assert not quad.on_ground


def test_free_fall_accelerates_at_g():
    quad = Quadrotor(PAPER, pos_ned_m=(0.0, 0.0, -100.0), ground=False)
    quad.run(2.0)
    assert quad.x[5] == pytest.approx(G * 2.0, rel=1e-9)
    assert quad.x[2] == pytest.approx(-100.0 + 0.5 * G * 4.0, rel=1e-9)
    assert quad.accel_ned_m_s2[2] == pytest.approx(G)


@pytest.mark.parametrize(("axis", "u"), [(0, (0.05, 0, 0)), (1, (0, 0.05, 0)), (2, (0, 0, 0.005))])
def test_positive_torques_give_positive_angular_acceleration(axis, u):
    quad = hovering()
    w = quad.mixer.inverse(PAPER.body.mass_kg * G, *u).speeds_rad_s
    quad.command_speeds(w)
    quad.step()
    rates = quad.x[10:13]
    assert rates[axis] > 0
    for other in {0, 1, 2} - {axis}:
        assert abs(rates[other]) < 1e-6 * rates[axis]  # round-off only


def test_yaw_is_decoupled_when_ixx_equals_iyy():
    # Roll and pitch rates present: with Ixx = Iyy, (Ixx - Iyy) p q = 0 so rdot depends on U4 only.
    quad = hovering(rate_frd_rad_s=(1.0, -0.7, 0.0))
    quad.run(0.5)
    assert abs(quad.x[12]) < 1e-12
    u4 = 0.002
    quad2 = hovering()
    quad2.command_speeds(quad2.mixer.inverse(PAPER.body.mass_kg * G, 0, 0, u4).speeds_rad_s)
    quad2.run(0.2)
    assert quad2.x[12] == pytest.approx(u4 / PAPER.body.izz_kg_m2 * 0.2, rel=1e-9)
    assert abs(quad2.x[10]) < 1e-12 and abs(quad2.x[11]) < 1e-12


def _maneuver(dt, t_end=1.0):
    quad = hovering(dt_s=dt, ground=False, rate_frd_rad_s=(0.5, -0.3, 0.2), vel_ned_m_s=(1.0, 0.5, -0.2))
    quad.command_speeds((900.0, 650.0, 700.0, 820.0))
    quad.run(t_end)
    return np.array(quad.x)


def test_rk4_converges_at_fourth_order_against_solve_ivp():
    quad = hovering(ground=False, rate_frd_rad_s=(0.5, -0.3, 0.2), vel_ned_m_s=(1.0, 0.5, -0.2))
    wrench = quad.wrench((900.0, 650.0, 700.0, 820.0))
    x0 = np.array(quad.x)
    ref = solve_ivp(lambda t, x: quad.derivative(x, wrench), (0.0, 1.0), x0, method="DOP853",
                    rtol=1e-13, atol=1e-13).y[:, -1]
    errs = [np.linalg.norm((_maneuver(dt) - ref)[:10]) for dt in (0.02, 0.01, 0.005)]
    orders = [math.log2(errs[i] / errs[i + 1]) for i in range(2)]
    assert all(3.6 < o < 4.4 for o in orders), (errs, orders)


def test_zero_torque_conserves_rotational_energy_and_angular_momentum():
    quad = hovering(ground=False, rate_frd_rad_s=(1.0, 2.0, 0.5))
    inertia = np.diag([PAPER.body.ixx_kg_m2, PAPER.body.iyy_kg_m2, PAPER.body.izz_kg_m2])

    def invariants():
        w = np.array(quad.x[10:13])
        qw, qx, qy, qz = quad.x[6:10]
        rot = np.array([
            [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)],
            [2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)],
            [2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)],
        ])
        return 0.5 * w @ inertia @ w, rot @ inertia @ w

    e0, l0 = invariants()
    quad.run(5.0)
    e1, l1 = invariants()
    assert e1 == pytest.approx(e0, rel=1e-9)
    assert np.allclose(l1, l0, rtol=0, atol=1e-9 * np.linalg.norm(l0))
    assert not np.allclose(quad.x[10:13], (1.0, 2.0, 0.5))  # it really tumbled


def test_euler_angle_kinematics_agree_with_quaternion_integration():
    quad = hovering(ground=False, rate_frd_rad_s=(0.4, -0.6, 0.3), quat_wxyz=quat_from_euler(0.2, -0.1, 0.5))
    b = PAPER.body

    def euler_model(t, s):
        phi, th, psi, p, q, r = s
        return [
            p + (q * math.sin(phi) + r * math.cos(phi)) * math.tan(th),
            q * math.cos(phi) - r * math.sin(phi),
            (q * math.sin(phi) + r * math.cos(phi)) / math.cos(th),
            (b.iyy_kg_m2 - b.izz_kg_m2) / b.ixx_kg_m2 * q * r,
            (b.izz_kg_m2 - b.ixx_kg_m2) / b.iyy_kg_m2 * p * r,
            (b.ixx_kg_m2 - b.iyy_kg_m2) / b.izz_kg_m2 * p * q,
        ]

    sol = solve_ivp(euler_model, (0.0, 2.0), [0.2, -0.1, 0.5, 0.4, -0.6, 0.3], rtol=1e-12, atol=1e-12)
    quad.run(2.0)
    assert np.allclose(quad.euler_rad(), sol.y[:3, -1], atol=1e-8)
    assert np.allclose(quad.x[10:13], sol.y[3:, -1], atol=1e-8)


def test_quaternion_euler_round_trip():
    rng = np.random.default_rng(1)
    for _ in range(200):
        e = (rng.uniform(-3, 3), rng.uniform(-1.5, 1.5), rng.uniform(-3, 3))
        assert np.allclose(euler_from_quat(quat_from_euler(*e)), e, atol=1e-9)


def test_rests_on_ground_at_zero_thrust_and_below_weight():
    quad = Quadrotor(PAPER)
    quad.run(2.0)
    assert quad.on_ground and quad.x[2] == 0.0 and quad.x[5] == 0.0
    below = PAPER.hover_speed_rad_s * 0.99
    quad.command_speeds((below,) * 4)
    quad.run(2.0)
    assert quad.on_ground and quad.x[2] == 0.0


def test_takes_off_only_above_weight_and_lands_again():
    quad = Quadrotor(PAPER)
    quad.command_speeds((PAPER.hover_speed_rad_s * 1.05,) * 4)
    quad.run(1.0)
    assert not quad.on_ground and quad.x[2] < -0.1
    quad.command_speeds((PAPER.hover_speed_rad_s * 0.9,) * 4)
    quad.run(5.0)
    assert quad.on_ground and quad.x[2] == 0.0 and quad.x[5] == 0.0


def test_falls_onto_ground_and_does_not_pass_through():
    quad = Quadrotor(PAPER, pos_ned_m=(0.0, 0.0, -2.0))
    quad.run(3.0)
    assert quad.on_ground and quad.x[2] == 0.0


def test_motor_lag_is_first_order_with_the_configured_time_constant():
    quad = Quadrotor(REAL, pos_ned_m=(0, 0, -10), ground=False, rotor_speed_rad_s=(500.0,) * 4)
    quad.command_speeds((1000.0,) * 4)
    quad.run(REAL.rotor.time_constant_s)
    assert quad.rotor_speed_rad_s[0] == pytest.approx(500 + 500 * (1 - math.exp(-1)), rel=1e-9)


def test_linear_drag_decays_horizontal_speed_at_c_over_m():
    quad = hovering(REAL, vel_ned_m_s=(2.0, 0.0, 0.0), ground=False)
    quad.run(1.0)
    c = REAL.drag.linear_n_s_m[0]
    assert quad.x[3] == pytest.approx(2.0 * math.exp(-c / REAL.body.mass_kg), rel=1e-6)


def test_gyroscopic_term_follows_the_spin_table():
    # Rotors 2 and 4 (anticlockwise) faster: h_z = Jr sum(s_i Om_i) < 0. With q > 0 the gyroscopic torque
    # on roll is -q h_z > 0; on pitch p h_z < 0 for p > 0.
    af = dataclasses.replace(PAPER, rotor=dataclasses.replace(PAPER.rotor, inertia_kg_m2=1e-4))
    quad = Quadrotor(af, ground=False)
    wrench = quad.wrench((700.0, 800.0, 700.0, 800.0))
    assert wrench[4] == pytest.approx(1e-4 * (700 + 700 - 800 - 800))
    xdot_q = quad.derivative([0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0.0, 1.0, 0.0], wrench)
    xdot_p = quad.derivative([0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 1.0, 0.0, 0.0], wrench)
    assert xdot_q[10] > 0 and xdot_p[11] < 0


def test_specific_force_in_hover_is_minus_g_along_body_z():
    quad = hovering()
    quad.step()
    f = quad.specific_force_frd_m_s2()
    assert f == pytest.approx((0.0, 0.0, -G), abs=1e-9)


def test_bad_dt_is_refused():
    with pytest.raises(ValueError, match="dt_s"):
        Quadrotor(PAPER, dt_s=0.0)


def test_thrust_is_exactly_the_wrenchs_first_element():
    quad = Quadrotor(load_airframe("realistic"))
    rng = np.random.default_rng(4)
    for speeds in rng.uniform(0.0, 2000.0, size=(500, 4)).tolist():
        assert quad.thrust(speeds) == quad.wrench(speeds)[0]


def test_true_state_views_are_those_of_its_own_state():
    quad = Quadrotor(REAL, pos_ned_m=(0.0, 0.0, -5.0), quat_wxyz=quat_from_euler(0.1, -0.2, 0.3),
                     rate_frd_rad_s=(0.5, -0.3, 0.2), vel_ned_m_s=(1.0, -2.0, 0.5))
    for _ in range(5):
        quad.step()
        ts = quad.true_state()
        s = ts.state
        assert s == quad.snapshot() and s.quat_wxyz == tuple(quad.x[6:10])
        assert ts.euler_rad == euler_from_quat(s.quat_wxyz)
        assert ts.vel_frd_m_s == ned_to_body(s.quat_wxyz, s.vel_ned_m_s)
        an, ae, ad = s.accel_ned_m_s2
        assert ts.specific_force_frd_m_s2 == ned_to_body(s.quat_wxyz, (an, ae, ad - REAL.body.gravity_m_s2))
    quad.x[6:10] = [1.0, -0.0, 0.0, -0.0]  # written in place, equal values of another sign: seen at once
    assert math.copysign(1.0, quad.true_state().euler_rad[0]) == -1.0


def test_rotor_commands_are_clamped_and_a_non_number_is_the_minimum():
    """Commands above the limit are the limit; NaN, +inf and -inf are the lowest speed (on the realistic airframe,
    whose lowest speed is its ESC idle, not 0); stopping the rotors commands the lowest speed."""
    af = load_airframe("realistic")
    lo, hi = af.rotor.speed_min_rad_s, af.rotor.speed_max_rad_s
    assert lo > 0.0
    quad = Quadrotor(af)
    quad.command_speeds((hi * 2, math.nan, math.inf, -math.inf))
    assert quad.rotor_cmd_rad_s == [hi, lo, lo, lo]
    quad.command_speeds((lo * 0.5, 0.5 * (lo + hi), hi, -1.0))
    assert quad.rotor_cmd_rad_s == [lo, 0.5 * (lo + hi), hi, lo]
    quad.stop_rotors()
    assert quad.rotor_cmd_rad_s == [lo] * 4
    quad.stop_rotors()  # already stopped: the same command
    assert quad.rotor_cmd_rad_s == [lo] * 4
