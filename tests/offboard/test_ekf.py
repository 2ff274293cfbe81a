"""EKF: the model's Jacobian, an independent Kalman filter, chi-square consistency that can fail, the guards."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.stats import chi2

from offboard.config import load_config
from offboard.ekf import QuadEkf
from offboard.ekf_guards import nis, upper_triangle
from offboard.ekf_model import augmented_step, derivative, discrete_step, jacobian, propagate_mean

CFG = load_config()
DM = CFG.design_model
E = CFG.ekf
HOVER_U = np.array([DM.mass_kg * DM.gravity_m_s2, 0.0, 0.0, 0.0])
DT = 0.004


def _random_state(rng: np.random.Generator) -> np.ndarray:
    x = rng.normal(size=12)
    x[6:8] = rng.uniform(-0.8, 0.8, size=2)
    x[8] = rng.uniform(-math.pi, math.pi)
    return x


@pytest.mark.parametrize("drag", [(0.0, 0.0), (0.1, 0.3)])
def test_analytic_jacobian_matches_finite_differences(drag) -> None:
    dm = dataclasses.replace(DM, drag_xy_n_s_m=drag[0], drag_z_n_s_m=drag[1])
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = _random_state(rng)
        u = np.array([rng.uniform(1, 12), *rng.normal(scale=0.1, size=3)])
        h_z = rng.normal(scale=1e-3)
        A = jacobian(x, u, h_z, dm)
        A_fd = np.zeros((12, 12))
        eps = 1e-6
        for j in range(12):
            dx = np.zeros(12)
            dx[j] = eps
            A_fd[:, j] = (derivative(x + dx, u, h_z, dm) - derivative(x - dx, u, h_z, dm)) / (2 * eps)
        np.testing.assert_allclose(A, A_fd, rtol=1e-6, atol=1e-6)


def test_discrete_transition_is_the_jacobian_of_the_discrete_step() -> None:
    rng = np.random.default_rng(1)
    x = _random_state(rng)
    u = np.array([6.0, 0.01, -0.02, 0.005])
    for dt in (0.004, 0.013):  # one and several sub-steps
        _, F = discrete_step(x, u, dt, DM, 0.0, E.max_step_s)
        F_fd = np.zeros((12, 12))
        eps = 1e-6
        for j in range(12):
            dx = np.zeros(12)
            dx[j] = eps
            xp, _ = discrete_step(x + dx, u, dt, DM, 0.0, E.max_step_s)
            xm, _ = discrete_step(x - dx, u, dt, DM, 0.0, E.max_step_s)
            F_fd[:, j] = (xp - xm) / (2 * eps)
        np.testing.assert_allclose(F, F_fd, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("n_states", [12, 15])
def test_the_mean_alone_is_the_filter_step_without_its_jacobian(n_states) -> None:
    """propagate_mean (the prediction ahead of the filter, the UKF's sigma points) gives the same numbers as the
    filter's own step, whose F it does not build: 12 states and 15 (the disturbance states), one and several
    sub-steps, with a known acceleration."""
    rng = np.random.default_rng(2)
    for dt in (0.004, 0.013, 0.0201):
        x = np.concatenate([_random_state(rng), rng.normal(scale=0.5, size=n_states - 12)])
        u = [rng.uniform(3, 9), *rng.normal(scale=0.05, size=3)]
        for accel in (None, (0.1, -0.2, 0.05)):
            x_next, F = augmented_step(x, u, dt, DM, 2e-4, E.max_step_s, accel)
            assert F.shape == (n_states, n_states)
            np.testing.assert_array_equal(propagate_mean(x, u, dt, DM, 2e-4, E.max_step_s, accel), x_next)


# ------------------------------------------------------------------ an independent linear Kalman filter
class TextbookKalman:
    """The linear Kalman filter written from the textbook equations (no project code): 6 states [p (3), v (3)],
    x+ = F x + G a, P+ = F P F^T + Q; K = P H^T (H P H^T + R)^-1, x += K (z - H x), P = (I - K H) P (I - K H)^T
    + K R K^T."""

    def __init__(self, x0: np.ndarray, P0: np.ndarray, q: float, r: np.ndarray, dt: float, acc: np.ndarray) -> None:
        I3 = np.eye(3)
        self.F = np.block([[I3, dt * I3], [np.zeros((3, 3)), I3]])
        self.Gu = np.concatenate([0.5 * dt * dt * acc, dt * acc])  # the known acceleration's effect
        # white acceleration held over the step: Q = q [[dt^3/4, dt^2/2], [dt^2/2, dt]] per axis
        self.Q = q * np.block([[dt**3 / 4 * I3, dt**2 / 2 * I3], [dt**2 / 2 * I3, dt * I3]])
        self.x, self.P, self.R = x0.copy(), P0.copy(), np.diag(r)

    def predict(self) -> None:
        self.x = self.F @ self.x + self.Gu
        self.P = self.F @ self.P @ self.F.T + self.Q

    def update(self, z: np.ndarray) -> None:
        H = np.eye(6)[: len(z)]
        S = H @ self.P @ H.T + self.R[: len(z), : len(z)]
        K = self.P @ H.T @ np.linalg.inv(S)
        self.x = self.x + K @ (z - H @ self.x)
        IKH = np.eye(6) - K @ H
        self.P = IKH @ self.P @ IKH.T + K @ self.R[: len(z), : len(z)] @ K.T


def _free_fall_case(seed: int, steps: int, fuse_velocity: bool, scale: float = 1.0):
    """The linear case: zero thrust and torque (free fall), so [p, v] obey p' = v, v' = g e3 exactly and are
    decoupled from the attitude; the truth is simulated here with the white-acceleration model. Returns (EKF,
    textbook filter, truth [p, v] per step). ``scale`` multiplies the EKF's Q and R (and P0): its P is then
    ``scale`` x the true error covariance (mis-scaled filters for the consistency check)."""
    rng = np.random.default_rng(seed)
    g = np.array([0.0, 0.0, DM.gravity_m_s2])
    r = np.array([E.pos_meas_var_m2] * 3 + [E.vel_meas_var_m2_s2] * 3)
    q = E.accel_noise_psd_m2_s3
    P0 = np.diag([E.init_pos_std_m**2] * 3 + [E.init_vel_std_m_s**2] * 3) * 0.01
    truth = np.concatenate([[0.0, 0.0, -10.0], rng.normal(size=3)])
    x0 = truth + rng.multivariate_normal(np.zeros(6), P0)
    cfg = dataclasses.replace(CFG, ekf=dataclasses.replace(  # (the gate off: this checks the equations)
        E, pos_meas_var_m2=scale * r[0], vel_meas_var_m2_s2=scale * r[3], accel_noise_psd_m2_s3=scale * q,
        gate_probability=1.0))
    P0_12 = np.diag([*(scale * P0.diagonal()), *np.full(6, 1e-4)])
    ekf = QuadEkf(cfg, x0=np.concatenate([x0, np.zeros(6)]), covariance0=P0_12)
    kf = TextbookKalman(x0, P0, q, r, DT, g)
    truths = []
    for k in range(1, steps + 1):
        t = k * DT
        a = math.sqrt(q / DT) * rng.standard_normal(3)  # the white acceleration, held over the step
        truth = kf.F @ truth + kf.Gu + np.concatenate([0.5 * DT * DT * a, DT * a])
        z = truth + np.sqrt(r) * rng.standard_normal(6)
        ekf.predict_to(t, [0.0, 0.0, 0.0, 0.0])
        blocks = {"position": z[0:3], "attitude": np.zeros(3), "rate": np.zeros(3)}
        if fuse_velocity:
            blocks["velocity"] = z[3:6]
        used = ekf.update(t, blocks)
        assert all(used.values()), used
        kf.predict()
        kf.update(z if fuse_velocity else z[0:3])
        truths.append(truth)
    return ekf, kf, np.asarray(truths)


@pytest.mark.parametrize("fuse_velocity", [True, False])
def test_equals_an_independent_linear_kalman_filter_on_a_linear_case(fuse_velocity) -> None:
    """Free fall is linear in [p, v]: the EKF's estimate and covariance of those states are the textbook
    filter's (written in this test from the equations), step after step."""
    ekf, kf, _ = _free_fall_case(seed=2, steps=200, fuse_velocity=fuse_velocity)
    np.testing.assert_allclose(ekf.x[0:6], kf.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ekf.covariance[0:6, 0:6], kf.P, rtol=1e-7, atol=1e-12)
    assert np.all(ekf.covariance[0:6, 6:12] == 0.0)  # the attitude stays decoupled


def _nees_mean(scale: float, runs: int = 150, steps: int = 30) -> float:
    """Mean NEES of [p, v] at the last step over independent Monte Carlo runs of the linear case."""
    nees = []
    for seed in range(runs):
        ekf, _, truth = _free_fall_case(seed=100 + seed, steps=steps, fuse_velocity=True, scale=scale)
        e = ekf.x[0:6] - truth[-1]
        nees.append(float(e @ np.linalg.solve(ekf.covariance[0:6, 0:6], e)))
    return float(np.mean(nees))


def _consistent(mean_nees: float, runs: int = 150, dof: int = 6) -> bool:
    """The two-sided 99 % chi-square interval of the mean NEES of ``runs`` independent runs."""
    lo, hi = chi2.ppf([0.005, 0.995], dof * runs) / runs
    return bool(lo <= mean_nees <= hi)


def test_nees_chi_square_bound_passes_the_filter_and_fails_a_mis_scaled_one() -> None:
    """Independent runs (the last step's NEES of each): the filter's mean NEES lies in the chi-square interval;
    the same filter told a 30 % too small (over-confident) or too large (under-confident) noise does not."""
    assert _consistent(_nees_mean(1.0)), _nees_mean(1.0)
    over, under = _nees_mean(0.7), _nees_mean(1.3)
    assert not _consistent(over), over
    assert not _consistent(under), under


def test_update_equals_filterpys_joseph_update() -> None:
    """On the same prior, one update (all four blocks) equals filterpy's ExtendedKalmanFilter.update (Joseph
    form), an independent implementation of the same equations."""
    rng = np.random.default_rng(5)
    for _ in range(20):
        x0 = _random_state(rng) * 0.1
        A = rng.normal(size=(12, 12)) * 0.05
        P0 = A @ A.T + 1e-3 * np.eye(12)
        ekf = QuadEkf(CFG, x0=x0, covariance0=P0)
        z = x0 + rng.normal(scale=0.02, size=12)
        assert all(ekf.update(0.0, {"position": z[0:3], "velocity": z[3:6], "attitude": z[6:9],
                                    "rate": z[9:12]}).values())  # fmt: skip
        ref = ExtendedKalmanFilter(dim_x=12, dim_z=12)
        ref.x, ref.P = x0[:, None].copy(), P0.copy()
        r = [E.pos_meas_var_m2] * 3 + [E.vel_meas_var_m2_s2] * 3 + [E.angle_meas_var_rad2] * 3 + \
            [E.rate_meas_var_rad2_s2] * 3  # fmt: skip
        ref.update(z[:, None], HJacobian=lambda _x: np.eye(12), Hx=lambda x: x, R=np.diag(r))
        np.testing.assert_allclose(ekf.x, ref.x[:, 0], atol=1e-12)
        np.testing.assert_allclose(ekf.covariance, ref.P, rtol=1e-9, atol=1e-14)


def test_nis_is_the_innovation_chi_square() -> None:
    """The gate's NIS (y^T S^-1 y through the adjugate, S = P_block + diag(r)) against numpy's solve, for random
    covariances; an S that is not positive definite (even one with a positive determinant) gives inf."""
    rng = np.random.default_rng(11)
    for _ in range(500):
        A = rng.normal(size=(3, 3)) * rng.uniform(1e-3, 0.3)
        P_block, r = A @ A.T, rng.uniform(1e-6, 1e-2, 3)
        y = rng.normal(scale=0.5, size=3)
        expect = float(y @ np.linalg.solve(P_block + np.diag(r), y))
        upper = P_block.take(upper_triangle(0, 3)).tolist()
        assert upper == [P_block[0, 0], P_block[0, 1], P_block[0, 2], P_block[1, 1], P_block[1, 2], P_block[2, 2]]
        assert math.isclose(nis(y.tolist(), upper, r.tolist()), expect, rel_tol=1e-9)
    y = [1.0, 0.0, 0.0]
    assert nis(y, [1.0, 0.0, 0.0, -1.0, 0.0, 1.0], [0.0, 0.0, 0.0]) == math.inf
    assert nis(y, [-1.0, 0.0, 0.0, -1.0, 0.0, 1.0], [0.0, 0.0, 0.0]) == math.inf  # det > 0


def test_yaw_residuals_are_wrapped() -> None:
    """A measurement near +pi with the state near -pi is a small residual: accepted, and the state stays wrapped."""
    ekf = QuadEkf(CFG, x0=np.r_[np.zeros(8), -math.pi + 0.01, np.zeros(3)])
    assert ekf.update_attitude(0.004, [0.0, 0.0, math.pi - 0.01])
    assert abs(abs(ekf.x[8]) - math.pi) < 0.05 and -math.pi <= ekf.x[8] < math.pi


def test_joint_update_with_a_non_pd_innovation_covariance_is_repaired() -> None:
    """Each 3x3 block of P passes its gate, but P (so S = P + R) is indefinite through its cross terms: the
    update's solve gives nonsense, and the guard restores the state and re-opens P (counted)."""
    P = 1e-3 * np.eye(12)
    P[0, 6] = P[6, 0] = 1.0  # position x and roll "correlated" beyond what any covariance can be
    ekf = QuadEkf(CFG, x0=np.zeros(12), covariance0=P)
    x_before = ekf.x
    used = ekf.update(0.0, {"position": [0.01, 0.0, 0.0], "velocity": [0.0, 0.0, 0.0],
                            "attitude": [0.01, 0.0, 0.0], "rate": [0.0, 0.0, 0.0]})  # fmt: skip
    assert all(used.values())
    assert ekf.stats.covariance_repairs == 1
    np.testing.assert_array_equal(ekf.x, x_before)
    P_after = ekf.covariance
    assert np.all(np.isfinite(P_after)) and np.all(np.diag(P_after) > 0.0)


def test_reading_the_filter_changes_nothing() -> None:
    ekf = QuadEkf(CFG, x0=np.r_[0, 0, -1, np.zeros(9)])
    ekf.update(0.004, {"position": [0.01, 0.0, -1.0], "attitude": [0.0, 0.01, 0.0]})
    x, P, est = ekf.x, ekf.covariance, ekf.estimate()
    for _ in range(3):
        np.testing.assert_array_equal(ekf.x, x)
        np.testing.assert_array_equal(ekf.covariance, P)
        np.testing.assert_array_equal(ekf.estimate().pos_ned_m, est.pos_ned_m)
    assert ekf.t_s == 0.004


def test_survives_nan_duplicate_out_of_order_and_outliers() -> None:
    ekf = QuadEkf(CFG, x0=np.r_[0, 0, -1, np.zeros(9)])
    rng = np.random.default_rng(7)
    t = 0.0
    for k in range(1, 300):
        t = k * DT
        ekf.predict_to(t, HOVER_U)
        assert ekf.update_position(t, np.array([0, 0, -1.0]) + 0.01 * rng.standard_normal(3))
        ekf.update_attitude(t, 0.01 * rng.standard_normal(3))
    s = ekf.stats
    assert not ekf.update_position(t + DT, [math.nan, 0, -1])
    assert not ekf.update_attitude(t + DT, [0, math.inf, 0])
    assert not ekf.predict_to(math.nan, HOVER_U)
    assert s.non_finite == 2
    assert ekf.update_position(t + DT, [0, 0, -1])
    assert not ekf.update_position(t + DT, [0, 0, -1])  # duplicate stamp
    assert s.duplicate == 1
    assert not ekf.update_attitude(t - 0.1, [0, 0, 0])  # older than the filter time
    assert s.out_of_order == 1
    assert not ekf.update_position(t + 2 * DT, [50.0, 0, -1])  # 50 m jump: gated
    assert s.gated == 1
    assert not ekf.update_attitude(t + 2 * DT, [0, 0, 0, 0])  # wrong shape counted as bad input
    assert not any(ekf.update(t + 3 * DT, {"altitude": [0, 0, 0]}).values())  # unknown block: bad input
    assert np.all(np.isfinite(ekf.x)) and np.all(np.isfinite(ekf.covariance))
    assert np.all(np.linalg.eigvalsh(ekf.covariance) > 0)
    np.testing.assert_allclose(ekf.covariance, ekf.covariance.T)
    np.testing.assert_allclose(ekf.x[0:3], [0, 0, -1], atol=0.05)


def test_persistent_jump_is_eventually_accepted() -> None:
    ekf = QuadEkf(CFG, x0=np.r_[0, 0, -1, np.zeros(9)])
    for k in range(1, 200):
        ekf.predict_to(k * DT, HOVER_U)
        ekf.update_position(k * DT, [0, 0, -1])
    accepted = [ekf.update_position(0.8 + k * DT, [5.0, 0, -1]) for k in range(1, 120)]
    assert not accepted[0] and any(accepted)
    assert abs(ekf.x[0] - 5.0) < 0.5


# ------------------------------------------------------------------ the nonlinear filter near hover
def _rk4_truth(x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """The plant integrated here by RK4 (not the filter's second-order Taylor step)."""
    k1 = derivative(x, u, 0.0, DM)
    k2 = derivative(x + 0.5 * dt * k1, u, 0.0, DM)
    k3 = derivative(x + 0.5 * dt * k2, u, 0.0, DM)
    k4 = derivative(x + dt * k3, u, 0.0, DM)
    return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


#: the matched model's densities (the packaged angular one, 30 rad^2/s^3, lets the rates follow the gyro on a
#: mismatched plant; a truth driven by it spins far from hover within the run)
HOVER_CFG = dataclasses.replace(CFG, ekf=dataclasses.replace(E, ang_accel_noise_psd_rad2_s3=0.01))


def _hover_run(seed: int, steps: int, fuse: bool):
    """Near hover with a gentle attitude-holding input: truth by RK4 plus white (angular) accelerations held over
    each step (HOVER_CFG's densities), measurements with the configured R. Returns (ekf, final error, position
    errors)."""
    E = HOVER_CFG.ekf
    rng = np.random.default_rng(seed)
    x_true = np.zeros(12)
    x_true[2] = -1.0
    P0 = np.diag([E.init_pos_std_m**2] * 3 + [E.init_vel_std_m_s**2] * 3 + [E.init_angle_std_rad**2] * 3
                 + [E.init_rate_std_rad_s**2] * 3) * 0.01  # fmt: skip
    ekf = QuadEkf(HOVER_CFG, x0=x_true + rng.multivariate_normal(np.zeros(12), P0), covariance0=P0)
    sd = np.sqrt([E.pos_meas_var_m2] * 3 + [E.vel_meas_var_m2_s2] * 3 + [E.angle_meas_var_rad2] * 3
                 + [E.rate_meas_var_rad2_s2] * 3)  # fmt: skip
    qa, qw = math.sqrt(E.accel_noise_psd_m2_s3 / DT), math.sqrt(E.ang_accel_noise_psd_rad2_s3 / DT)
    pos_err = []
    for k in range(1, steps + 1):
        t = k * DT
        u = HOVER_U + np.array([0.0, *(-0.05 * x_true[6:9] - 0.01 * x_true[9:12])])
        ekf.predict_to(t, u)
        x_true = _rk4_truth(x_true, u, DT)
        a = np.concatenate([qa * rng.standard_normal(3), qw * rng.standard_normal(3)])
        x_true[0:3] += 0.5 * DT * DT * a[0:3]
        x_true[3:6] += DT * a[0:3]
        x_true[6:9] += 0.5 * DT * DT * a[3:6]
        x_true[9:12] += DT * a[3:6]
        z = x_true + sd * rng.standard_normal(12)
        ekf.update_position(t, z[0:3], z[3:6] if fuse else None)
        ekf.update_attitude(t, z[6:9], z[9:12] if fuse else None)
        pos_err.append(ekf.x[0:3] - x_true[0:3])
    err = ekf.x - x_true
    err[8] = (err[8] + math.pi) % (2 * math.pi) - math.pi
    return ekf, err, np.asarray(pos_err)


def test_near_hover_the_12_state_filter_is_chi_square_consistent() -> None:
    """Independent runs of the nonlinear filter on an RK4 truth: the mean NEES of all 12 states at the last step
    lies in the 99 % chi-square interval, and the mean NIS of every block in its own."""
    runs = 60
    nees, nis = [], {k: [] for k in ("position", "velocity", "attitude", "rate")}
    for seed in range(runs):
        ekf, err, _ = _hover_run(seed=500 + seed, steps=60, fuse=True)
        nees.append(float(err @ np.linalg.solve(ekf.covariance, err)))
        for kind in nis:
            nis[kind].append(ekf.stats.nis_mean(kind))
            assert ekf.stats.accepted[kind] >= 59, (kind, ekf.stats.accepted)
    assert _consistent(float(np.mean(nees)), runs=runs, dof=12), np.mean(nees)
    n_updates = runs * 60
    lo, hi = chi2.ppf([0.0005, 0.9995], 3 * n_updates) / n_updates
    for kind, values in nis.items():
        assert lo < np.mean(values) < hi, (kind, np.mean(values), lo, hi)


def test_fusing_velocity_and_rates_makes_position_better() -> None:
    _, _, with_vel = _hover_run(seed=11, steps=500, fuse=True)
    _, _, paper = _hover_run(seed=11, steps=500, fuse=False)
    assert np.sqrt(np.mean(with_vel[100:] ** 2)) < 0.7 * np.sqrt(np.mean(paper[100:] ** 2))


def test_unknown_input_phase_does_not_bias_position() -> None:
    """While the vehicle's own controller flies (input unknown to us), a 2 m/s^2 climb the model does not know
    must not leave a position bias once the velocity is fused (exact measurements, to see the bias alone:
    treating the hover input as known leaves ~0.7 mm after 2 s)."""
    ekf = QuadEkf(CFG, x0=np.r_[0, 0, -1, np.zeros(9)])
    ekf.set_input_model(thrust_known=False, torques_known=False)
    errs = []
    for k in range(1, 500):
        t = k * DT
        z, vz = -1.0 - 0.5 * 2.0 * t * t, -2.0 * t  # accelerating up at 2 m/s^2
        ekf.predict_to(t, HOVER_U)
        ekf.update_position(t, [0.0, 0.0, z], [0.0, 0.0, vz])
        ekf.update_attitude(t, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
        errs.append(ekf.x[2] - z)
    assert abs(np.mean(errs[-100:])) < 1e-4, np.mean(errs[-100:])
    assert ekf.stats.gated == 0 and ekf.stats.covariance_repairs == 0


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), thrust_scale=st.floats(0.0, 3.0), torque_scale=st.floats(0.0, 5.0),
       fuse=st.booleans())  # fmt: skip
# found by hypothesis: free fall with random torques drives pitch through -90 deg, where P reached a condition
# number of ~1e16 and rounding made it indefinite (fixed by conditioning P where the variance cap acts)
@example(seed=18789048, thrust_scale=0.0, torque_scale=1.305742552472189, fuse=False)
def test_covariance_stays_symmetric_pd_under_a_bad_input_model(seed, thrust_scale, torque_scale, fuse) -> None:
    """The filter is fed an input unrelated to the motion (random thrust up to 3x hover, torques up to 5 N m,
    i.e. angular accelerations ~800 rad/s^2 the plant never has), measurements of a different motion with
    outliers; P must stay symmetric positive definite with no repair, the state finite."""
    rng = np.random.default_rng(seed)
    ekf = QuadEkf(CFG, x0=np.r_[0, 0, -1, np.zeros(9)])
    for k in range(1, 150):
        t = k * DT
        u = np.array([thrust_scale * HOVER_U[0] * rng.uniform(0, 1), *(torque_scale * rng.uniform(-1, 1, 3))])
        ekf.predict_to(t, u)
        z = rng.normal(scale=0.3, size=12)
        if k % 17 == 0:
            z *= 100.0  # outliers
        ekf.update_position(t, z[0:3], z[3:6] if fuse else None)
        ekf.update_attitude(t, z[6:9], z[9:12] if fuse else None)
        P = ekf.covariance
        np.testing.assert_allclose(P, P.T, rtol=0, atol=1e-12 * max(1.0, float(np.abs(P).max())))
        np.linalg.cholesky(P)  # raises if not positive definite
        assert np.all(np.isfinite(ekf.x))
    assert ekf.stats.covariance_repairs == 0


def test_each_predict_adds_the_process_noise_of_its_own_length_and_input_model() -> None:
    """Every step gets the Q of ITS length and input model (a stale Q, e.g. from a cache keyed on too little,
    would fail here), against F P F^T + Q built from the model and process_noise."""
    ekf = QuadEkf(CFG, x0=np.r_[0.0, 1.0, -2.0, 0.1, 0.0, 0.0, 0.05, -0.03, 0.2, 0.0, 0.0, 0.0])
    t = 0.0
    for dt, known in ((DT, True), (DT, True), (DT, False), (DT / 2, False), (DT, True), (3 * DT, True)):
        ekf.set_input_model(known, known)
        x, P = ekf.x, ekf.covariance
        _, F = discrete_step(x, HOVER_U, dt, DM, 0.0, E.max_step_s)
        t += dt
        assert ekf.predict_to(t)
        expected = F @ P @ F.T + ekf.process_noise(dt)
        np.testing.assert_allclose(ekf.covariance, expected, rtol=1e-12, atol=1e-18)
    assert not np.allclose(ekf.process_noise(DT), (ekf.set_input_model(False, False), ekf.process_noise(DT))[1])
