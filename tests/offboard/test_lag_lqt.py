"""The attitude LQT designed on the motor lag (offboard/lqt.py, issue 18).

References independent of the code under test: the closed-form lag-free gains (the limit tau -> 0), the LQR's
return-difference inequality |1 + L(jw)| >= 1 (Kalman), the phase margin of the loop by frequency response (the
plant ``1 / (I s^2)`` behind the 25 ms lag and a 4 ms tick, the controller with its torque-state reconstruction),
and a single-axis plant integrated here (angle, rate, a first-order lagged torque, one tick of delay, a torque
limit) that the real :meth:`AttitudeLqt.torque` closes at 250 Hz, the lag state reconstructed as the controller
does it (offboard.ekf_model.lagged_input).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

import offboard
from offboard.config import load_config
from offboard.controller import Estimate, NlqtController
from offboard.ekf_model import lagged_input
from offboard.lqt import AttitudeLqt, hover_angular_authority, lag_lqt_gain
from offboard.nlqt import lqt_gain_2x2
from offboard.trajectories import make_trajectory

OVERLAY = str(Path(offboard.__file__).parent / "config" / "realistic_disturbance.toml")
TAU = 0.025  # s, the realistic airframe's motor lag
TICK = 0.004  # s, one control tick (250 Hz)


def _phase_margin_deg(k: tuple[float, float, float], inertia: float, lag_s: float, delay_s: float) -> float:
    """Phase margin (deg) at the plant input: ``u = (K1 + K2 s)(-angle) - K3 tau_hat``, tau_hat = u through the
    modelled lag (the controller's reconstruction), so ``C = (K1 + K2 s)(1 + tau s) / (1 + K3 + tau s)``; the plant
    ``e^{-s d} / (I s^2 (1 + tau s))``. With K3 = 0 this is the lag-ignoring loop."""
    k1, k2, k3 = k
    w = np.logspace(0, 4, 200_000)
    s = 1j * w
    c = (k1 + k2 * s) * (1.0 + lag_s * s) / (1.0 + k3 + lag_s * s)
    loop = c * np.exp(-s * delay_s) / (inertia * s**2 * (1.0 + lag_s * s))
    i = int(np.argmin(np.abs(np.abs(loop) - 1.0)))
    pm = 180.0 + math.degrees(float(np.angle(loop[i])))
    return pm - 360.0 if pm > 180.0 else pm  # (-180, 180]: an unstable loop's margin is negative


def _gains(att: AttitudeLqt, axis: int = 0) -> tuple[float, float, float]:
    return float(att.k_angle_n_m_rad[axis]), float(att.k_rate_n_m_s_rad[axis]), float(att.k_torque[axis])


def test_the_lag_gains_tend_to_the_closed_form_lag_free_gains() -> None:
    q, r, inertia = 200.0, 1.0, 6.228e-3
    k1, k2 = lqt_gain_2x2(q, r, 1.0 / inertia)
    g = lag_lqt_gain(q, r, inertia, 1e-6)
    assert g[0] == pytest.approx(k1, rel=1e-6) and g[1] == pytest.approx(k2, rel=1e-3) and abs(g[2]) < 1e-3
    g = lag_lqt_gain(q, r, inertia, TAU)
    assert g[0] == pytest.approx(math.sqrt(q / r), rel=1e-9)  # the angle gain of any LQR with q on the angle only
    assert g[1] > k2 and g[2] > 0.5  # more damping and a torque-state gain: the lag costs phase
    with pytest.raises(ValueError, match="tau > 0"):
        lag_lqt_gain(q, r, inertia, 0.0)


def test_the_lag_gains_satisfy_the_lqr_return_difference_inequality() -> None:
    """An LQR loop with the full state (here: the lag state measured) has |1 + K (jwI - A)^-1 B| >= 1."""
    inertia = 6.228e-3
    k1, k2, k3 = lag_lqt_gain(200.0, 1.0, inertia, TAU)
    s = 1j * np.logspace(-1, 4, 20_000)
    torque = 1.0 / (1.0 + TAU * s)  # per unit u
    loop = k3 * torque + k2 * torque / (inertia * s) + k1 * torque / (inertia * s**2)
    assert np.min(np.abs(1.0 + loop)) >= 1.0 - 1e-9


@pytest.mark.parametrize("inertia_scale", [0.8, 1.0, 1.2])
def test_the_overlays_lag_aware_loop_keeps_its_phase_margin_where_the_lag_ignoring_one_has_none(inertia_scale) -> None:
    """The overlay's attitude weights (q = 200) designed on the 25 ms lag keep >= 25 deg against the lag and one
    tick (the plant's inertia the nominal, the design's off by +-20 %); the same weights with the lag ignored
    (the closed-form 2x2 gains, no torque state) leave a negative margin: this fails if the LQT ignores the lag."""
    cfg = load_config(OVERLAY)
    dm = cfg.design_model
    assert dm.motor_time_constant_s == TAU
    scaled = dataclasses.replace(dm, ixx_kg_m2=dm.ixx_kg_m2 * inertia_scale)
    aware = AttitudeLqt(dataclasses.replace(cfg, design_model=scaled))
    lag_free = dataclasses.replace(scaled, motor_time_constant_s=0.0)
    ignoring = AttitudeLqt(dataclasses.replace(cfg, design_model=lag_free))
    pm_aware = _phase_margin_deg(_gains(aware), dm.ixx_kg_m2, TAU, TICK)
    pm_ignoring = _phase_margin_deg(_gains(ignoring), dm.ixx_kg_m2, TAU, TICK)
    assert pm_aware >= 25.0, pm_aware
    assert pm_ignoring < 0.0, pm_ignoring


def test_the_packaged_weights_gain_phase_margin_from_the_lag_aware_design() -> None:
    """The packaged 30 rad/s weights: about 9 deg with the lag ignored, over 30 deg designed on it."""
    cfg = load_config()
    dm = dataclasses.replace(cfg.design_model, motor_time_constant_s=TAU)
    aware = AttitudeLqt(dataclasses.replace(cfg, design_model=dm))
    ignoring = AttitudeLqt(cfg)
    assert _phase_margin_deg(_gains(ignoring), dm.ixx_kg_m2, TAU, TICK) < 12.0
    assert _phase_margin_deg(_gains(aware), dm.ixx_kg_m2, TAU, TICK) > 30.0


def _roll_step(att: AttitudeLqt, step_rad: float, torque_limit_n_m: float, duration_s: float = 1.5,
               reconstruct: bool = True) -> np.ndarray:
    """Roll angle (rad) per tick of a single-axis plant (inertia Ixx, torque through the 25 ms lag, applied one
    tick late, clamped to +-torque_limit) closed by ``att`` at 250 Hz towards ``step_rad``."""
    ixx = att._ii[0]
    angle = rate = torque = 0.0
    pending = 0.0  # the command the plant applies from the next tick (one tick of delay)
    u_cmd, u_now = [0.0] * 4, [0.0] * 4
    out = []
    sub = 20
    h = TICK / sub
    for _ in range(int(duration_s / TICK)):
        if reconstruct:
            u_now = lagged_input(u_cmd, u_now, TICK, TAU)[1]
        cmd = att.torque((angle, 0.0, 0.0), (rate, 0.0, 0.0), (step_rad, 0.0, 0.0), (0.0,) * 3, (0.0,) * 3, 0.0,
                         u_now[1:] if reconstruct else None)
        applied, pending = pending, max(-torque_limit_n_m, min(torque_limit_n_m, cmd.torque_frd_n_m[0]))
        u_cmd = [0.0, pending, 0.0, 0.0]
        for _ in range(sub):  # the lag on the applied command, exact per substep; then the rigid body
            torque = applied + (torque - applied) * math.exp(-h / TAU)
            rate += h * torque / ixx
            angle += h * rate
        out.append(angle)
    return np.array(out)


def _overlay_lqt(**design) -> AttitudeLqt:
    cfg = load_config(OVERLAY)
    return AttitudeLqt(dataclasses.replace(cfg, design_model=dataclasses.replace(cfg.design_model, **design)))


def test_a_small_roll_step_settles_on_the_lagged_plant_and_diverges_with_the_lag_ignored() -> None:
    roll = _roll_step(_overlay_lqt(), 0.05, 10.0)
    assert abs(roll[-50:] - 0.05).max() < 0.001  # settled within 2 %
    assert roll.max() < 0.05 * 1.3  # overshoot under 30 %
    ignored = _roll_step(_overlay_lqt(motor_time_constant_s=0.0), 0.05, 10.0)
    assert abs(ignored[-50:] - 0.05).max() > 0.05  # the same weights without the lag: unstable


def test_a_large_roll_step_against_the_torque_limit_is_braked() -> None:
    """A 0.5 rad step against the hover torque authority (the realistic hand-over in gusts saturated like this):
    the braking limit of the angle term keeps the overshoot under 20 % (15 % here); the plain linear law overshoots
    about 40 %."""
    att = _overlay_lqt()
    limit = hover_angular_authority(load_config(OVERLAY).design_model)[0] * att._ii[0]  # N m
    braked = _roll_step(att, 0.5, limit)
    assert braked.max() < 0.5 * 1.2 and abs(braked[-50:] - 0.5).max() < 0.01
    linear = _overlay_lqt()
    linear.braking_rad_s2 = (math.inf,) * 3
    assert _roll_step(linear, 0.5, limit).max() > braked.max() + 0.1


def test_without_a_lag_the_torque_state_is_not_used() -> None:
    att = AttitudeLqt(load_config())
    args = ((0.1, -0.05, 0.2), (0.3, 0.1, -0.2), (0.0, 0.0, 0.1), (0.2, 0.0, 0.0), (1.0, -1.0, 0.5), 1e-4)
    assert att.torque(*args) == att.torque(*args, (5.0, 5.0, 5.0))
    assert att.k_torque.tolist() == [0.0, 0.0, 0.0]


def test_the_controller_reconstructs_the_lag_state_from_its_own_commands() -> None:
    """After two steps dt apart the controller's lag state is the first command through e^{-dt/tau}, exactly
    the first-order lag's solution (reference: the closed form, not the code's lagged_input)."""
    cfg = load_config(OVERLAY)
    ctl = NlqtController(cfg)
    traj = make_trajectory("hover")
    est = Estimate(np.array([0.0, 0.0, -1.0]), np.zeros(3), np.array([0.05, -0.02, 0.0]), np.zeros(3))
    first = ctl.update(1.0, est, traj)
    u0 = [first.thrust_n, *first.torque_frd_n_m.tolist()]
    assert ctl._u_now == [0.0] * 4  # nothing commanded before
    ctl.update(1.01, est, traj)
    frac = 1.0 - math.exp(-0.01 / TAU)
    assert ctl._u_now == pytest.approx([c * frac for c in u0], rel=1e-12)
    ctl.reset()
    assert ctl._u_now == [0.0] * 4
