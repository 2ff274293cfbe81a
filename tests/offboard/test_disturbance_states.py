"""The EKF's disturbance states ([ekf] disturbance_accel_psd_m2_s5 > 0, offboard/ekf.py): a constant force the
filter was not told about is recovered (against the force applied, the truth integrated by scipy's RK45, not by
the filter's Taylor step), the augmented transition is the Jacobian of the augmented step, and the held value
while the vehicle's own controller flies is the force its lean holds against."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from offboard.config import load_config
from offboard.ekf import QuadEkf
from offboard.ekf_model import DIST, N_STATES, augmented_step, derivative, tilt_balance

CFG = load_config()
DM = CFG.design_model


def _with_states(psd: float = 0.01):
    return dataclasses.replace(CFG, ekf=dataclasses.replace(CFG.ekf, disturbance_accel_psd_m2_s5=psd))


@pytest.mark.parametrize("force_n", [(0.3, -0.2, 0.4), (-0.5, 0.1, -0.6)])
def test_the_disturbance_states_converge_to_a_constant_force_over_the_mass(force_n: tuple[float, ...]) -> None:
    """Truth: the design model plus an applied constant force F (NED, N), integrated by RK45 under a known,
    varying torque; noisy position, velocity, angle and rate measurements at 250 Hz. The filter's disturbance
    states end at F / m."""
    cfg = _with_states()
    accel = np.array(force_n) / DM.mass_kg
    dt, n = 0.004, 750  # 3 s
    rng = np.random.default_rng(7)

    def u_at(t: float) -> list[float]:
        return [DM.mass_kg * DM.gravity_m_s2, 2e-3 * math.sin(3 * t), 2e-3 * math.cos(2 * t), 0.0]

    def rhs(t: float, x: np.ndarray) -> np.ndarray:
        xd = derivative(x, u_at(t), 0.0, DM)
        xd[3:6] += accel
        return xd

    ekf = QuadEkf(cfg)
    assert ekf.n_states == N_STATES + 3 and ekf.disturbance_ned_m_s2.tolist() == [0.0, 0.0, 0.0]
    x = np.zeros(N_STATES)
    std = {"position": 0.01, "velocity": 0.01, "attitude": 0.01, "rate": 0.01}
    for k in range(1, n + 1):
        t0, t1 = (k - 1) * dt, k * dt
        x = solve_ivp(rhs, (t0, t1), x, method="RK45", rtol=1e-8, atol=1e-10).y[:, -1]
        ekf.predict_to(t0, u_at(t0))
        z = {kind: x[i0:i0 + 3] + std[kind] * rng.standard_normal(3)
             for kind, i0 in (("position", 0), ("velocity", 3), ("attitude", 6), ("rate", 9))}
        ekf.update(t1, z)
    assert ekf.stats.gated == 0
    assert ekf.disturbance_ned_m_s2 == pytest.approx(accel.tolist(), abs=0.03 * np.abs(accel).max())
    assert np.abs(ekf.x[0:3] - x[0:3]).max() < 0.02  # and the position followed the drift it causes


def test_the_augmented_transition_is_the_jacobian_of_the_augmented_step() -> None:
    x = np.array([0.1, -0.2, -1.0, 0.5, -0.3, 0.2, 0.1, -0.15, 0.4, 0.3, -0.2, 0.1, 0.4, -0.3, 0.6])
    u = [6.0, 0.01, -0.02, 0.003]
    dm = dataclasses.replace(DM, drag_xy_n_s_m=0.1, drag_z_n_s_m=0.2)  # the drag carries the disturbance on
    x_next, F = augmented_step(x, u, 0.012, dm, 0.0, 0.005)  # three sub-steps
    assert x_next.shape == (15,) and F.shape == (15, 15)
    assert x_next[DIST].tolist() == x[DIST].tolist()  # a random walk: held over the step
    eps = 1e-6  # central differences, column by column
    for j in range(15):
        dx = np.zeros(15)
        dx[j] = eps
        col = augmented_step(x + dx, u, 0.012, dm, 0.0, 0.005)[0] - augmented_step(x - dx, u, 0.012, dm, 0.0, 0.005)[0]
        assert F[:, j] == pytest.approx(col / (2 * eps), abs=1e-6)


def test_while_the_input_is_unknown_the_states_hold_the_lean_of_a_steady_hover() -> None:
    """A vehicle hovering still, pitched by theta, under its own controller (thrust unknown): the only
    acceleration that lean can balance is g tan(theta) along the nose (NED x for yaw 0), independent of the
    filter (plain trigonometry)."""
    theta = 0.1
    x0 = np.zeros(N_STATES)
    x0[7] = theta
    assert tilt_balance(x0, DM) == pytest.approx([DM.gravity_m_s2 * math.tan(theta), 0.0, 0.0], rel=1e-9)
    ekf = QuadEkf(_with_states(), x0=x0)
    ekf.set_input_model(thrust_known=False, torques_known=False)
    ekf.predict_to(0.004, [DM.mass_kg * DM.gravity_m_s2, 0.0, 0.0, 0.0])
    d = ekf.disturbance_ned_m_s2
    assert d[0] == pytest.approx(DM.gravity_m_s2 * math.tan(theta), rel=1e-3) and abs(d[1]) < 1e-9 and d[2] == 0.0
    P = ekf.covariance
    assert np.all(P[DIST, :N_STATES] == 0.0)  # uncorrelated: it starts afresh when our commands fly
