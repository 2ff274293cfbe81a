"""Attitude LQT, rotor mixing/spin table, frames, and the controller contract / fail-safe behaviour."""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from offboard.config import load_config
from offboard.controller import Command, Controller, Estimate, NlqtController
from offboard.frames import (
    body_rates_to_euler_rates,
    euler_rates_to_body_rates,
    euler_to_quat,
    quat_to_euler,
    quat_to_rotation,
    rotation_body_to_ned,
    wrap_pi,
)
from offboard.lqt import (
    SPIN_DIRECTION,
    AttitudeLqt,
    Mixer,
    _max_scale,
    body_angular_acceleration,
    mixing_matrix,
    rotor_momentum_z,
)
from offboard.trajectories import make_trajectory

CFG = load_config()
DM = CFG.design_model
MIXER = Mixer(DM)


def test_attitude_gains_match_the_closed_form_example() -> None:
    att = AttitudeLqt(CFG)  # defaults: wn = 30 rad/s roll/pitch
    np.testing.assert_allclose(att.k_angle_n_m_rad[:2], 5.6, rtol=2e-3)
    np.testing.assert_allclose(att.k_rate_n_m_s_rad[:2], 0.264, rtol=2e-3)
    wn = np.sqrt(att.k_angle_n_m_rad / np.array(DM.inertia_kg_m2))
    np.testing.assert_allclose(wn[:2], 30.0, rtol=2e-3)
    zeta = att.k_rate_n_m_s_rad / (2 * np.array(DM.inertia_kg_m2) * wn)
    np.testing.assert_allclose(zeta, 2**-0.5, rtol=1e-9)


def test_mixing_signs_from_the_spin_table() -> None:
    M = mixing_matrix(DM.arm_length_m, DM.thrust_coeff_n_s2, DM.drag_coeff_n_m_s2)
    b, d, arm = DM.thrust_coeff_n_s2, DM.drag_coeff_n_m_s2, DM.arm_length_m
    np.testing.assert_allclose(M[1], arm * b * np.array([0, -1, 0, 1]))  # U2 = l b (w4^2 - w2^2)
    np.testing.assert_allclose(M[2], arm * b * np.array([1, 0, -1, 0]))  # U3 = l b (w1^2 - w3^2)
    np.testing.assert_allclose(M[3], d * np.array([-1, 1, -1, 1]))  # U4 = d (w2^2 + w4^2 - w1^2 - w3^2)
    assert SPIN_DIRECTION == (1, -1, 1, -1)
    # +U2 gives +p', +U3 gives +q', +U4 gives +r' (and the left / front / CCW rotors speed up)
    hover = DM.mass_kg * DM.gravity_m_s2
    for axis in range(3):
        tau = np.zeros(3)
        tau[axis] = 0.01
        om, sat = MIXER.rotor_speeds(hover, tau)
        assert not sat
        wrench = M @ np.square(om)
        np.testing.assert_allclose(wrench, [hover, *tau], atol=1e-12)
        assert body_angular_acceleration(np.zeros(3), wrench[1:], 0.0, DM.inertia_kg_m2)[axis] > 0
    om, _ = MIXER.rotor_speeds(hover, np.array([0, 0, 0.01]))
    assert rotor_momentum_z(om, 1.0) < 0  # yawing right by speeding up the CCW (-z) rotors
    _, sat = MIXER.rotor_speeds(4 * hover, np.zeros(3))
    assert sat


def test_wrench_momentum_is_the_momentum_of_the_clamped_rotor_speeds() -> None:
    """The EKF's one-pass h_z of a wrench equals rotor_momentum of rotor_speeds, inside and beyond the rotor
    limits (where both clamp), and follows the spin table's sign (a yaw torque speeds up the CCW rotors)."""
    rng = np.random.default_rng(3)
    hover = DM.mass_kg * DM.gravity_m_s2
    for thrust in (hover, 0.1 * hover, 3.0 * hover, -1.0):
        for _ in range(50):
            tau = rng.normal(scale=0.3, size=3).tolist()
            assert MIXER.wrench_momentum(thrust, tau) == MIXER.rotor_momentum(MIXER.rotor_speeds(thrust, tau)[0])
    assert MIXER.wrench_momentum(hover, [0.0, 0.0, 0.01]) < 0.0 < MIXER.wrench_momentum(hover, [0.0, 0.0, -0.01])


def test_gyroscopic_sign_convention() -> None:
    """w x (0, 0, h_z): p' = -q h_z/Ixx, q' = +p h_z/Iyy (Euler's equation, FRD)."""
    a = body_angular_acceleration(np.array([0.0, 1.0, 0.0]), np.zeros(3), 0.1, (1.0, 1.0, 2.0))
    np.testing.assert_allclose(a, [-0.1, 0, 0])
    a = body_angular_acceleration(np.array([1.0, 0.0, 0.0]), np.zeros(3), 0.1, (1.0, 1.0, 2.0))
    np.testing.assert_allclose(a, [0, 0.1, 0])


def _attitude_tracking_error(ff: bool, dt: float) -> float:
    """Max |angle error| (rad) after 0.5 s of tracking a 0.3/-0.2/0.5 rad, 1.5 Hz attitude reference: own RK4
    of Euler's equations + exact kinematics, the torque computed every dt and held over it."""
    cfg = load_config()
    cfg = dataclasses.replace(cfg, attitude_lqt=dataclasses.replace(cfg.attitude_lqt, feedforward_accel=ff,
                                                                    feedforward_gyro=ff))  # fmt: skip
    att = AttitudeLqt(cfg)
    w = 2 * math.pi * 1.5
    amp = np.array([0.3, -0.2, 0.5])

    def refs(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return amp * np.sin(w * t), amp * w * np.cos(w * t), -amp * w * w * np.sin(w * t)

    def f(x: np.ndarray, tau: tuple[float, float, float]) -> np.ndarray:
        return np.concatenate([body_rates_to_euler_rates(x[:3], x[3:]),
                               body_angular_acceleration(x[3:], tau, 0.0, DM.inertia_kg_m2)])  # fmt: skip

    e0, d0, _ = refs(0.0)
    x = np.concatenate([e0, euler_rates_to_body_rates(e0, d0)])
    errs = []
    for k in range(int(round(2.0 / dt))):
        t = k * dt
        tau = att.torque(x[:3], x[3:], *refs(t)).torque_frd_n_m
        k1 = f(x, tau)
        k2 = f(x + dt / 2 * k1, tau)
        k3 = f(x + dt / 2 * k2, tau)
        k4 = f(x + dt * k3, tau)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if t >= 0.5:
            errs.append(np.abs(x[:3] - refs(t + dt)[0]).max())
    return float(np.max(errs))


def test_attitude_lqt_tracks_a_moving_attitude_with_feedforward() -> None:
    """With the feedforwards (I w'_d, w x (I w + h)) the closed-loop error obeys I e'' + K2 e' + K1 e = 0, so
    what is left is the zero-order hold's: the torque held over dt while the reference moves, an O(dt) error.
    What the controller guarantees, and what is asserted: with dt = 0.5 ms the error stays below 2e-3 rad;
    halving the hold halves it (it is the hold's, not a steady-state error); without the feedforwards the error
    is more than 5 times larger (it no longer vanishes as dt -> 0)."""
    with_ff, half_dt, without = (_attitude_tracking_error(True, 5e-4), _attitude_tracking_error(True, 2.5e-4),
                                 _attitude_tracking_error(False, 5e-4))  # fmt: skip
    logging.getLogger(__name__).info("attitude tracking max error: ff %.2e rad (%.2e at dt/2), no ff %.2e rad",
                                     with_ff, half_dt, without)  # fmt: skip
    assert with_ff < 2e-3, with_ff
    assert 0.4 * with_ff < half_dt < 0.6 * with_ff, (with_ff, half_dt)
    assert without > 5 * with_ff, (without, with_ff)


def test_yaw_error_is_wrapped() -> None:
    att = AttitudeLqt(CFG)
    z = np.zeros(3)
    tau = att.torque(np.array([0, 0, -math.pi + 0.1]), z, np.array([0, 0, math.pi - 0.1]), z, z).torque_frd_n_m
    assert tau[2] < 0 and abs(tau[2]) < att.k_angle_n_m_rad[2] * 0.21


@settings(max_examples=100, deadline=None)
@given(st.floats(-3, 3), st.floats(-1.5, 1.5), st.floats(-3.2, 3.2))
def test_frames_round_trip(phi: float, theta: float, psi: float) -> None:
    e = np.array([phi, theta, psi])
    q = euler_to_quat(e)
    assert math.isclose(np.linalg.norm(q), 1.0) and q[0] >= 0
    np.testing.assert_allclose(quat_to_rotation(q), rotation_body_to_ned(e), atol=1e-12)
    np.testing.assert_allclose(rotation_body_to_ned(quat_to_euler(q)), rotation_body_to_ned(e), atol=1e-9)
    R = rotation_body_to_ned(e)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    rates = np.array([0.3, -0.2, 0.7])
    if abs(math.cos(theta)) > 1e-3:
        np.testing.assert_allclose(
            euler_rates_to_body_rates(e, body_rates_to_euler_rates(e, rates)), rates, atol=1e-9
        )
    assert -math.pi <= wrap_pi(psi + 4 * math.pi) < math.pi


def test_controller_contract_and_fallback() -> None:
    ctrl = NlqtController(CFG)
    assert isinstance(ctrl, Controller)
    traj = make_trajectory("S2")
    r = traj.sample(0.0)
    est = Estimate(r.pos_ned_m, r.vel_ned_m_s, np.zeros(3), np.zeros(3))
    cmd = ctrl.update(0.0, est, traj)
    assert isinstance(cmd, Command) and not cmd.fallback
    assert cmd.torque_frd_n_m.shape == (3,) and cmd.attitude_d_wxyz.shape == (4,) and len(cmd.u) == 4
    assert math.isclose(np.linalg.norm(cmd.attitude_d_wxyz), 1.0)
    np.testing.assert_allclose(quat_to_euler(cmd.attitude_d_wxyz), cmd.euler_d_rad, atol=1e-12)
    assert 0 < cmd.thrust_n <= DM.thrust_max_n
    # a circle needs a tilt towards the centre: x acceleration -r w^2 at t = 0 -> nose up (theta > 0)
    assert cmd.euler_d_rad[1] > 0.05
    bad = Estimate(np.array([math.nan, 0, 0]), np.zeros(3), np.zeros(3), np.zeros(3))
    cmd = ctrl.update(0.004, bad, traj)
    assert cmd.fallback and math.isclose(cmd.thrust_n, DM.mass_kg * DM.gravity_m_s2)
    assert np.all(cmd.torque_frd_n_m == 0)
    cmd = ctrl.update(math.nan, est, traj)
    assert cmd.fallback
    cmd = ctrl.update(10.0, est, traj)  # 10 s gap: dt clamped
    assert math.isclose(cmd.dt_s, CFG.controller.dt_max_s) and not cmd.fallback
    far = Estimate(r.pos_ned_m + np.array([30.0, 0, 0]), np.zeros(3), np.zeros(3), np.zeros(3))
    cmd = ctrl.update(10.004, far, traj)
    assert cmd.tilt_clamped and abs(cmd.euler_d_rad[1]) <= math.radians(CFG.nlqt.tilt_max_deg) + 1e-9
    assert np.all(np.isfinite(cmd.u))


# ------------------------------------------------------------------ saturation keeps the collective thrust
@settings(max_examples=60, deadline=None)
@given(
    thrust=st.floats(0.3, 1.3),  # fraction of the largest collective thrust
    torque=st.tuples(*[st.floats(-3.0, 3.0)] * 3),  # N m: far beyond what the rotors can make
)
def test_desaturation_holds_collective_thrust_and_keeps_the_torque_direction(thrust, torque) -> None:
    mix = mixing_matrix(DM.arm_length_m, DM.thrust_coeff_n_s2, DM.drag_coeff_n_m_s2)
    u1 = thrust * DM.thrust_max_n
    w = MIXER.desaturate(u1, torque)
    om = np.sqrt(w.rotor_speed_sq)
    assert np.all(om >= DM.rotor_speed_min_rad_s - 1e-9) and np.all(om <= DM.rotor_speed_max_rad_s + 1e-9)
    assert w.thrust_n == pytest.approx(min(u1, DM.thrust_max_n))  # U1 untouched (only clamped to what 4 rotors make)
    made = mix @ (om * om)  # what the rotors really produce
    assert made[0] == pytest.approx(w.thrust_n, rel=1e-9)
    np.testing.assert_allclose(made[1:], w.torque_frd_n_m, atol=1e-9)
    rp, rp_d = np.array(torque[:2]), np.array(w.torque_frd_n_m[:2])
    if np.linalg.norm(rp) > 0:  # roll/pitch scaled by one factor in [0, 1]: direction kept
        k = float(np.dot(rp_d, rp) / np.dot(rp, rp))
        assert -1e-9 <= k <= 1 + 1e-9
        np.testing.assert_allclose(rp_d, k * rp, atol=1e-9)
    # the plain per-rotor clamping changes U1 for the same request when it saturates
    _, sat_plain = MIXER.rotor_speeds(u1, torque)
    if sat_plain and w.thrust_n == u1:
        assert w.saturated


@settings(max_examples=150, deadline=None)
@given(
    thrust=st.floats(0.05, 1.3),
    torque=st.tuples(*[st.floats(-0.3, 0.3)] * 2, st.floats(-0.05, 0.05)),  # N m: fitting and saturating
)
def test_desaturation_is_the_two_stage_scaling(thrust, torque) -> None:
    """Roll/pitch scaled by the largest factor that keeps every rotor inside, then yaw with the room left
    (written out here from the inverse mixing matrix); a wrench that fits (roll/pitch alone and all of it) comes
    out unchanged."""
    inv_rows = np.linalg.inv(mixing_matrix(DM.arm_length_m, DM.thrust_coeff_n_s2, DM.drag_coeff_n_m_s2)).tolist()
    lo, hi = DM.rotor_speed_min_rad_s**2, DM.rotor_speed_max_rad_s**2
    w = MIXER.desaturate(thrust * DM.thrust_max_n, torque)
    t1, t2, t3 = torque
    base = [row[0] * w.thrust_n for row in inv_rows]
    d_rp = [row[1] * t1 + row[2] * t2 for row in inv_rows]
    s_rp = _max_scale(base, d_rp, lo, hi)
    base = [b + s_rp * d for b, d in zip(base, d_rp, strict=True)]
    d_y = [row[3] * t3 for row in inv_rows]
    s_y = _max_scale(base, d_y, lo, hi)
    np.testing.assert_allclose(w.torque_frd_n_m, [s_rp * t1, s_rp * t2, s_y * t3], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(w.rotor_speed_sq, [min(max(b + s_y * d, lo), hi) for b, d in
                                                  zip(base, d_y, strict=True)], rtol=1e-12)  # fmt: skip
    share = [row[0] * w.thrust_n for row in inv_rows]
    rp_fits = all(lo <= b + row[1] * t1 + row[2] * t2 <= hi for b, row in zip(share, inv_rows, strict=True))
    all_fit = all(lo <= b + row[1] * t1 + row[2] * t2 + row[3] * t3 <= hi for b, row in zip(share, inv_rows,
                                                                                             strict=True))  # fmt: skip
    if rp_fits and all_fit:  # (roll/pitch has priority: it is checked on its own first)
        assert w.torque_frd_n_m == pytest.approx(torque, abs=0) and s_rp == s_y == 1.0


def test_controller_saturation_keeps_nlqt_thrust_under_noisy_attitude() -> None:
    """Raw noisy angles (sigma 95 mrad) saturate the torques; the commanded U1 must stay the NLQT's, where
    per-rotor clamping raised it (the vehicle climbed away with --estimator none)."""
    ctl = NlqtController(CFG)
    traj = make_trajectory("circle")
    rng = np.random.default_rng(4)
    n_sat, excess = 0, []
    for k in range(400):
        t = k * 0.004
        r = traj.sample(t)
        est = Estimate(r.pos_ned_m.copy(), r.vel_ned_m_s.copy(), rng.normal(scale=0.095, size=3), np.zeros(3))
        cmd = ctl.update(t, est, traj)
        nl = ctl._nlqt.step(t, est.pos_ned_m, est.vel_ned_m_s, est.euler_rad, traj)
        n_sat += cmd.saturated
        excess.append(cmd.thrust_n - min(nl.thrust_n, DM.thrust_max_n))
    assert n_sat > 100  # the case really saturates
    np.testing.assert_allclose(excess, 0.0, atol=1e-9)
