"""Closed loop: the real plant (1 kHz RK4) with the cascade at 250 Hz, flight tasks, land detector."""

import math

import numpy as np
import pytest
from scipy import signal

from sitl.airframe import load_airframe
from sitl.control.cascade import AttitudeSetpoint, Cascade, Setpoint
from sitl.control.flight_tasks import HoldTask, LandTask, PositionTask, RtlTask, TakeoffTask, VelocityTask
from sitl.control.land_detector import LandDetector, LandedState
from sitl.control.params import ControlParams
from sitl.control.sim import ClosedLoop
from sitl.dynamics import Quadrotor, euler_from_quat, quat_from_euler

DT = 0.004
PAPER = load_airframe("paper")
REAL = load_airframe("realistic")


def hovering(af, pos=(0.0, 0.0, -2.0), params=None):
    plant = Quadrotor(af, pos_ned_m=pos, rotor_speed_rad_s=(af.hover_speed_rad_s,) * 4)
    prm = params or ControlParams.for_airframe(af)
    return ClosedLoop(plant, Cascade(af, prm)), prm


@pytest.mark.parametrize("af", [PAPER, REAL], ids=["paper", "realistic"])
def test_takeoff_to_2_5_m_then_hold_within_0_1_m_for_5_s(af):
    prm = ControlParams.for_airframe(af)
    loop = ClosedLoop(Quadrotor(af), Cascade(af, prm))
    task = {"t": TakeoffTask(prm, loop.plant.snapshot()), "done": None}

    def source(t, st):
        out = task["t"].update(DT, st)
        if out.done and isinstance(task["t"], TakeoffTask):
            task["done"] = t
            task["t"] = HoldTask(prm, st, task["t"].target_ned_m)
        return out.setpoint

    samples = loop.run(4.5, source)
    assert task["done"] is not None and task["done"] < 4.5
    samples += loop.run(5.0, source)
    hold = [s for s in samples if s.t_s >= task["done"]]
    assert hold[-1].t_s - hold[0].t_s >= 5.0 - 2 * DT
    err = max(math.dist(s.state.pos_ned_m, (0.0, 0.0, -2.5)) for s in hold)
    assert err < 0.1
    assert min(s.state.pos_ned_m[2] for s in samples) > -2.5 - 0.05  # no climb overshoot over 5 cm


OVERSHOOT_M = 0.05  # the flight tasks' promise (and the takeoff test's): no overshoot beyond 5 cm


@pytest.mark.parametrize("af", [PAPER, REAL], ids=["paper", "realistic"])
def test_square_2_m_at_2_m_altitude_each_corner_within_0_1_m_without_overshoot(af):
    loop, prm = hovering(af)
    start = (0.0, 0.0, -2.0)
    for corner in [(2.0, 0.0, -2.0), (2.0, 2.0, -2.0), (0.0, 2.0, -2.0), (0.0, 0.0, -2.0)]:
        task = PositionTask(prm, loop.plant.snapshot(), corner, yaw_rad=0.0)
        samples = loop.run(3.0, lambda t, st, task=task: task.update(DT, st).setpoint)
        assert math.dist(samples[-1].state.pos_ned_m, corner) < 0.1
        # How far past the corner, along the leg: the shaped reference never (its filter's impulse response is
        # positive, flight_tasks.Shaper), the vehicle by no more than OVERSHOOT_M.
        leg = [c - a for c, a in zip(corner, start, strict=True)]
        n = math.hypot(*leg)

        def past(p, leg=leg, n=n, corner=corner):
            return sum((pi - ci) * li / n for pi, ci, li in zip(p, corner, leg, strict=True))

        assert max(past(s.out.pos_sp_ned_m) for s in samples) <= 1e-9
        assert max(past(s.state.pos_ned_m) for s in samples) < OVERSHOOT_M
        start = corner


def test_velocity_setpoint_tracked_within_5_percent():
    loop, prm = hovering(REAL)
    task = VelocityTask(prm, loop.plant.snapshot(), (1.5, -0.5, 0.0), yaw_rad=0.0)
    samples = loop.run(6.0, lambda t, st: task.update(DT, st).setpoint)
    v = [s.state.vel_ned_m_s for s in samples[-125:]]  # last 0.5 s
    mean = [sum(c) / len(c) for c in zip(*v, strict=True)]
    ref = math.hypot(1.5, 0.5)
    assert math.dist(mean, (1.5, -0.5, 0.0)) < 0.05 * ref


@pytest.mark.parametrize("af", [PAPER, REAL], ids=["paper", "realistic"])
def test_attitude_setpoint_10_deg_roll_reached(af):
    loop, _ = hovering(af, pos=(0.0, 0.0, -50.0))
    q = quat_from_euler(math.radians(10.0), 0.0, 0.0)
    hover = af.body.mass_kg * 9.81 / af.max_thrust_n
    samples = loop.run(0.8, lambda t, st: AttitudeSetpoint(hover, quat_wxyz=q))
    rolls = [math.degrees(euler_from_quat(s.state.quat_wxyz)[0]) for s in samples]
    assert abs(rolls[-1] - 10.0) < 0.3
    assert max(rolls) < 10.0 * 1.08
    assert samples[-1].out.mode == "attitude"


def test_an_attitude_setpoints_yaw_rate_is_a_feedforward_as_in_px4():
    """PX4 reads SET_ATTITUDE_TARGET's body yaw rate beside a quaternion as a yaw-speed feedforward
    (``yaw_sp_move_rate``). A heading turning at 0.5 rad/s is followed with the attitude P loop's lag without it
    (about rate / MC_YAW_P, scaled by the yaw weight), and with almost none with it."""
    rate = 0.5
    hover = REAL.body.mass_kg * 9.81 / REAL.max_thrust_n
    lag = {}
    for ff in (math.nan, rate):
        loop, _ = hovering(REAL, pos=(0.0, 0.0, -50.0))
        samples = loop.run(2.0, lambda t, st, ff=ff: AttitudeSetpoint(
            hover, quat_wxyz=quat_from_euler(0.0, 0.0, rate * t), rate_frd_rad_s=(math.nan, math.nan, ff)))
        last = samples[-1]
        err = rate * last.t_s - euler_from_quat(last.state.quat_wxyz)[2]
        lag[ff == ff] = math.atan2(math.sin(err), math.cos(err))
    assert lag[False] > 0.05  # without the feedforward the heading trails by the P loop's lag
    assert abs(lag[True]) < 0.25 * lag[False]


def test_body_rate_setpoint_tracked():
    loop, _ = hovering(REAL, pos=(0.0, 0.0, -50.0))
    samples = loop.run(0.6, lambda t, st: AttitudeSetpoint(0.4, rate_frd_rad_s=(0.0, 0.0, 1.0)))
    assert samples[-1].state.rate_frd_rad_s[2] == pytest.approx(1.0, abs=0.06)
    samples = loop.run(0.4, lambda t, st: AttitudeSetpoint(0.4, rate_frd_rad_s=(0.5, 0.0, 0.0)))
    assert samples[-1].state.rate_frd_rad_s[0] == pytest.approx(0.5, abs=0.03)


def _land(loop, prm, task, duration):
    det = LandDetector(prm, landed=False)
    states = []

    def source(t, st):
        return task.update(DT, st, det.state is not LandedState.IN_AIR).setpoint

    def landed(t, st, out):
        thr = out.thrust_norm_sp if out is not None else 0.4
        states.append((t, det.update(t, st.vel_ned_m_s, thr, st.rate_frd_rad_s, True, st.on_ground)))
        return det.landed

    return loop.run(duration, source, landed), states


def test_land_from_3_m_detector_says_landed_without_bounce():
    loop, prm = hovering(PAPER, pos=(0.5, -0.5, -3.0))
    samples, states = _land(loop, prm, LandTask(prm, loop.plant.snapshot()), 10.0)
    touch = next(i for i, s in enumerate(samples) if s.state.on_ground)
    assert all(s.state.on_ground for s in samples[touch:])  # no bounce
    t_landed = next(t for t, st in states if st is LandedState.LANDED)
    assert t_landed - samples[touch].t_s < 2.5
    assert math.dist(samples[-1].state.pos_ned_m[:2], (0.5, -0.5)) < 0.05
    assert max(s.state.vel_ned_m_s[2] for s in samples) < 0.7 + 0.1


def test_rtl_returns_home_and_lands():
    prm = ControlParams.for_airframe(PAPER, {"RTL_RETURN_ALT": 4.0, "RTL_DESCEND_ALT": 3.0,
                                             "MPC_XY_CRUISE": 3.0})
    loop, _ = hovering(PAPER, pos=(6.0, 3.0, -2.0), params=prm)
    task = RtlTask(prm, loop.plant.snapshot(), home_ned_m=(0.0, 0.0, 0.0))
    samples, states = _land(loop, prm, task, 22.0)
    assert min(s.state.pos_ned_m[2] for s in samples) < -3.9  # climbed to the return altitude
    assert states[-1][1] is LandedState.LANDED
    assert math.dist(samples[-1].state.pos_ned_m, (0.0, 0.0, 0.0)) < 0.1


def _velocity_step_overshoot(kp: float, ki: float, kd: float, lag_s: float, d_lowpass_hz: float) -> float:
    """Peak overshoot (fraction) of the velocity loop's response to a velocity step, from its linear model alone:
    ``a = kp e + ki int(e) - kd lowpass(dv/dt)`` (position.py's law, no feedforward), acting on ``dv/dt = a``
    through a first-order lag of ``lag_s`` (the tilt following its setpoint; 0 for the vertical axis)."""
    tau_f = 1.0 / (2.0 * math.pi * d_lowpass_hz)
    plant_den = [lag_s, 1.0, 0.0] if lag_s > 0 else [1.0, 0.0]  # v = a / (s (lag s + 1))
    pi_num, pi_den, d_num, d_den = [kp, ki], [1.0, 0.0], [kd, 0.0], [tau_f, 1.0]
    mul, add = np.polymul, np.polyadd
    num = mul(pi_num, d_den)
    den = add(add(mul(mul(plant_den, pi_den), d_den), num), mul(d_num, pi_den))
    _, y = signal.step((num, den), T=np.linspace(0.0, 10.0, 10001))
    return float(y.max() - 1.0)


@pytest.mark.parametrize("axis", ["horizontal", "vertical"])
def test_far_step_respects_the_speed_limit_and_overshoots_it_as_the_velocity_loop_predicts(axis):
    """A raw 110 m (or 28 m climb) position step, no flight task: the velocity setpoint saturates at the limit at
    once, so the vehicle's speed is the velocity loop's step response; its overshoot is the linear loop's."""
    prm = ControlParams.for_airframe(PAPER, {"MPC_XY_VEL_MAX": 3.0, "MPC_Z_VEL_MAX_UP": 1.0,
                                             "MPC_TILTMAX_AIR": 30.0})
    loop, _ = hovering(PAPER, params=prm)
    target = (100.0, 50.0, -2.0) if axis == "horizontal" else (0.0, 0.0, -30.0)
    samples = loop.run(6.0, lambda t, st: Setpoint(pos_ned_m=target, yaw_rad=0.0))
    if axis == "horizontal":
        limit = prm.mpc_xy_vel_max
        speed = [math.hypot(*s.state.vel_ned_m_s[:2]) for s in samples]
        assert max(math.hypot(*s.out.vel_sp_ned_m_s[:2]) for s in samples) <= limit + 1e-9
        gains = (prm.mpc_xy_vel_p_acc, prm.mpc_xy_vel_i_acc, prm.mpc_xy_vel_d_acc, 1.0 / prm.mc_roll_p)
    else:
        limit = prm.mpc_z_vel_max_up
        speed = [-s.state.vel_ned_m_s[2] for s in samples]
        assert max(-s.out.vel_sp_ned_m_s[2] for s in samples) <= limit + 1e-9
        gains = (prm.mpc_z_vel_p_acc, prm.mpc_z_vel_i_acc, prm.mpc_z_vel_d_acc, 0.0)
    predicted = _velocity_step_overshoot(*gains, prm.mpc_veld_lp)
    assert 0.02 < predicted < 0.2  # the model predicts a real overshoot for these gains
    assert max(speed) / limit - 1.0 == pytest.approx(predicted, abs=0.015)
    tilts = [math.degrees(math.acos(1 - 2 * (s.out.q_sp_wxyz[1] ** 2 + s.out.q_sp_wxyz[2] ** 2))) for s in samples]
    assert max(tilts) <= prm.mpc_tiltmax_air + 1e-6  # the tilt setpoint respects MPC_TILTMAX_AIR


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_setpoints_and_state_do_not_raise_and_keep_level(bad):
    loop, prm = hovering(PAPER)
    ctl = loop.controller
    loop.run(0.4, lambda t, st: Setpoint(pos_ned_m=(0.0, 0.0, -2.0)))
    bad_sps = [Setpoint(pos_ned_m=(bad, bad, bad), vel_ned_m_s=(bad, bad, bad), acc_ned_m_s2=(bad,) * 3),
               AttitudeSetpoint(bad, quat_wxyz=(bad,) * 4),
               AttitudeSetpoint(0.4, rate_frd_rad_s=(bad, 0.0, 0.0))]
    for sp in bad_sps:
        samples = loop.run(0.5, lambda t, st, sp=sp: sp)
        phi, theta, _ = euler_from_quat(samples[-1].state.quat_wxyz)
        assert abs(phi) < 0.05 and abs(theta) < 0.05
    st = loop.plant.snapshot()
    for field in ("pos_ned_m", "vel_ned_m_s", "quat_wxyz", "rate_frd_rad_s"):
        n = len(getattr(st, field))
        broken = st._replace(**{field: (bad,) * n})
        out = ctl.update(DT, broken, Setpoint(pos_ned_m=(0.0, 0.0, -2.0)))
        assert out.failsafe and all(math.isfinite(w) for w in out.rotor_speed_cmd_rad_s)
    out = ctl.update(bad, st, Setpoint(pos_ned_m=(0.0, 0.0, -2.0)))
    assert all(math.isfinite(w) for w in out.rotor_speed_cmd_rad_s)
    # a broken position estimate levels the vehicle at hover thrust
    loop2, _ = hovering(PAPER)
    broken_src = lambda t, st: Setpoint(pos_ned_m=(0.0, 0.0, -2.0))  # noqa: E731
    loop2.run(0.2, broken_src)
    for _ in range(100):
        s = loop2.plant.snapshot()
        s = s._replace(pos_ned_m=(bad,) * 3)
        out = loop2.controller.update(DT, s, Setpoint(pos_ned_m=(0.0, 0.0, -2.0)))
        loop2.plant.command_speeds(out.rotor_speed_cmd_rad_s)
        loop2.plant.run(DT)
    phi, theta, _ = euler_from_quat(loop2.plant.snapshot().quat_wxyz)
    assert abs(phi) < 0.02 and abs(theta) < 0.02 and out.mode == "failsafe"
