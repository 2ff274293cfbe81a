"""EKF: analytic Jacobian, consistency (NEES/NIS), robustness to bad measurements."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.stats import chi2

from offboard.config import load_config
from offboard.ekf import QuadEkf, discrete_step, process_derivative, process_jacobian

CFG = load_config()
DM = CFG.design_model
HOVER_U = np.array([DM.mass_kg * DM.gravity_m_s2, 0.0, 0.0, 0.0])


def _random_state(rng: np.random.Generator) -> np.ndarray:
    x = rng.normal(size=12)
    x[6:8] = rng.uniform(-0.8, 0.8, size=2)
    x[8] = rng.uniform(-math.pi, math.pi)
    return x


def test_analytic_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = _random_state(rng)
        u = np.array([rng.uniform(1, 12), *rng.normal(scale=0.1, size=3)])
        h_z = rng.normal(scale=1e-3)
        A = process_jacobian(x, u, DM, h_z)
        A_fd = np.zeros((12, 12))
        eps = 1e-6
        for j in range(12):
            dx = np.zeros(12)
            dx[j] = eps
            A_fd[:, j] = (process_derivative(x + dx, u, DM, h_z) - process_derivative(x - dx, u, DM, h_z)) / (
                2 * eps
            )
        np.testing.assert_allclose(A, A_fd, rtol=1e-6, atol=1e-6)


def test_discrete_transition_is_the_jacobian_of_the_discrete_step() -> None:
    rng = np.random.default_rng(1)
    x = _random_state(rng)
    u = np.array([6.0, 0.01, -0.02, 0.005])
    for dt in (0.004, 0.013):  # one and several Euler sub-steps
        _, F = discrete_step(x, u, dt, DM, 0.0, CFG.ekf.max_step_s)
        F_fd = np.zeros((12, 12))
        eps = 1e-6
        for j in range(12):
            dx = np.zeros(12)
            dx[j] = eps
            xp, _ = discrete_step(x + dx, u, dt, DM, 0.0, CFG.ekf.max_step_s)
            xm, _ = discrete_step(x - dx, u, dt, DM, 0.0, CFG.ekf.max_step_s)
            F_fd[:, j] = (xp - xm) / (2 * eps)
        np.testing.assert_allclose(F, F_fd, rtol=1e-6, atol=1e-8)


def _simulate_consistency(seed: int, steps: int = 400, dt: float = 0.004):
    """Truth = the filter's own discrete model + process noise drawn from its Q; measurements + R noise."""
    rng = np.random.default_rng(seed)
    x_true = np.zeros(12)
    x_true[2] = -1.0
    P0 = np.diag(
        [CFG.ekf.init_pos_std_m**2] * 3
        + [CFG.ekf.init_vel_std_m_s**2] * 3
        + [CFG.ekf.init_angle_std_rad**2] * 3
        + [CFG.ekf.init_rate_std_rad_s**2] * 3
    )
    x0 = x_true + rng.multivariate_normal(np.zeros(12), P0 * 0.01)  # initial error well inside P0
    ekf = QuadEkf(CFG, x0=x0)
    ekf._kf.covariance = P0 * 0.01
    Qd = ekf._process_noise(dt)
    Lq = np.linalg.cholesky(Qd + 1e-18 * np.eye(12))
    sp, sa = math.sqrt(CFG.ekf.pos_meas_var_m2), math.sqrt(CFG.ekf.angle_meas_var_rad2)
    nees = []
    for k in range(1, steps + 1):
        t = k * dt
        # gentle attitude-holding input so the trajectory stays near hover
        u = HOVER_U + np.array([0.0, *(-0.05 * x_true[6:9] - 0.01 * x_true[9:12])])
        ekf.predict_to(t, u)
        x_true, _ = discrete_step(x_true, u, dt, DM, 0.0, CFG.ekf.max_step_s)
        x_true = x_true + Lq @ rng.standard_normal(12)
        ekf.update_position(t, x_true[0:3] + sp * rng.standard_normal(3))
        ekf.update_attitude(t, x_true[6:9] + sa * rng.standard_normal(3))
        e = ekf.x - x_true
        e[8] = (e[8] + math.pi) % (2 * math.pi) - math.pi
        nees.append(float(e @ np.linalg.solve(ekf.covariance, e)))
    return ekf, np.asarray(nees)


def test_nees_and_nis_are_chi_square_consistent() -> None:
    ekf, nees = _simulate_consistency(seed=3)
    n = nees.size - 50  # skip the first 50 steps (initial transient)
    mean_nees = nees[50:].mean()
    lo, hi = chi2.ppf([0.0005, 0.9995], 12 * n) / n
    # consecutive NEES samples are correlated; widen the interval by a factor accordingly
    assert 0.5 * lo < mean_nees < 1.5 * hi, (mean_nees, lo, hi)
    for kind in ("position", "attitude"):
        k = ekf.stats.accepted[kind]
        lo, hi = chi2.ppf([0.0005, 0.9995], 3 * k) / k
        assert lo < ekf.stats.nis_mean(kind) < hi, (kind, ekf.stats.nis_mean(kind), lo, hi)
    assert ekf.stats.gated <= 3  # 99.9 % gate on 800 good measurements


def test_filterpy_update_path_matches_fast_path() -> None:
    rng = np.random.default_rng(5)
    a, b = QuadEkf(CFG), QuadEkf(CFG, use_filterpy_update=True)
    for k in range(1, 50):
        t = k * 0.004
        pos, eul = rng.normal(scale=0.05, size=3), rng.normal(scale=0.05, size=3)
        for f in (a, b):
            f.predict_to(t, HOVER_U)
            f.update_position(t, pos)
            f.update_attitude(t, eul)
    np.testing.assert_allclose(a.x, b.x, atol=1e-10)
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-6, atol=1e-12)


def test_gate_nis_is_the_innovation_chi_square() -> None:
    """The NIS the gate uses and records (y^T adj(S) y / det S, no inverse formed) equals y^T S^-1 y solved by
    numpy, S = P_block + R, for random covariances, every block, and wrapped attitude residuals."""
    rng = np.random.default_rng(11)
    for trial in range(200):
        ekf = QuadEkf(CFG, x0=_random_state(rng))
        A = rng.normal(size=(12, 12)) * rng.uniform(1e-3, 0.3)
        ekf._kf.P = A @ A.T + 1e-6 * np.eye(12)
        kind = ("position", "velocity", "attitude", "rate")[trial % 4]
        i0 = {"position": 0, "velocity": 3, "attitude": 6, "rate": 9}[kind]
        z = (ekf.x[i0:i0 + 3] + rng.normal(scale=0.5, size=3)).tolist()
        y = np.array(z) - ekf.x[i0:i0 + 3]
        if kind == "attitude":
            z[2] += 2.0 * math.pi * rng.integers(-1, 2)  # a residual the gate must wrap (y is the wrapped one)
        S = ekf.covariance[i0:i0 + 3, i0:i0 + 3] + np.diag(ekf.measurement_variances[kind])
        nis = float(y @ np.linalg.solve(S, y))
        assert math.isclose(ekf._innovation(kind, z)[1], nis, rel_tol=1e-9)
        before = ekf.stats.nis_sum[kind]
        if ekf._gate(kind, z):
            assert math.isclose(ekf.stats.nis_sum[kind] - before, nis, rel_tol=1e-9)
        else:
            assert nis > ekf._gate_value


def test_joint_update_with_a_non_pd_innovation_covariance_is_repaired() -> None:
    """Each 3x3 block of P passes its gate, but P (so S = P + R) is indefinite through its cross terms: the
    Cholesky solve of the joint update fails, and the guard restores the state and re-opens P (counted)."""
    ekf = QuadEkf(CFG, x0=np.zeros(12))
    P = 1e-3 * np.eye(12)
    P[0, 6] = P[6, 0] = 1.0  # position x and roll "correlated" beyond what any covariance can be
    ekf._kf.P = P
    x_before = ekf.x
    assert ekf.update_position(0.0, [0.01, 0.0, 0.0], [0.0, 0.0, 0.0])
    assert ekf.update_attitude(0.0, [0.01, 0.0, 0.0], [0.0, 0.0, 0.0])
    x_after = ekf.x  # (reading the state applies the joint update)
    assert ekf.stats.covariance_repairs == 1
    np.testing.assert_array_equal(x_after, x_before)
    P_after = ekf.covariance
    assert np.all(np.isfinite(P_after)) and np.all(np.diag(P_after) > 0.0)


def test_survives_nan_duplicate_out_of_order_and_outliers() -> None:
    ekf = QuadEkf(CFG, x0=np.r_[0, 0, -1, np.zeros(9)])
    rng = np.random.default_rng(7)
    t = 0.0
    for k in range(1, 300):
        t = k * 0.004
        ekf.predict_to(t, HOVER_U)
        assert ekf.update_position(t, np.array([0, 0, -1.0]) + 0.01 * rng.standard_normal(3))
        ekf.update_attitude(t, 0.01 * rng.standard_normal(3))
    s = ekf.stats
    assert not ekf.update_position(t + 0.004, [math.nan, 0, -1])
    assert not ekf.update_attitude(t + 0.004, [0, math.inf, 0])
    assert not ekf.predict_to(math.nan, HOVER_U)
    assert s.non_finite == 2
    assert ekf.update_position(t + 0.004, [0, 0, -1])
    assert not ekf.update_position(t + 0.004, [0, 0, -1])  # duplicate stamp
    assert s.duplicate == 1
    assert not ekf.update_attitude(t - 0.1, [0, 0, 0])  # older than the filter time
    assert s.out_of_order == 1
    assert not ekf.update_position(t + 0.008, [50.0, 0, -1])  # 50 m jump: gated
    assert s.gated == 1
    assert not ekf.update_attitude(t + 0.008, [0, 0, 0, 0])  # wrong shape counted as bad input
    # yaw wraps: a measurement near +pi with the state near -pi is a small residual, accepted
    ekf2 = QuadEkf(CFG, x0=np.r_[np.zeros(8), -math.pi + 0.01, np.zeros(3)])
    assert ekf2.update_attitude(0.004, [0.0, 0.0, math.pi - 0.01])
    assert abs(abs(ekf2.x[8]) - math.pi) < 0.05
    for f in (ekf, ekf2):
        assert np.all(np.isfinite(f.x)) and np.all(np.isfinite(f.covariance))
        assert np.all(np.linalg.eigvalsh(f.covariance) > 0)
        np.testing.assert_allclose(f.covariance, f.covariance.T)
    np.testing.assert_allclose(ekf.x[0:3], [0, 0, -1], atol=0.05)


def test_persistent_jump_is_eventually_accepted() -> None:
    ekf = QuadEkf(CFG, x0=np.r_[0, 0, -1, np.zeros(9)])
    for k in range(1, 200):
        ekf.predict_to(k * 0.004, HOVER_U)
        ekf.update_position(k * 0.004, [0, 0, -1])
    accepted = [ekf.update_position(0.8 + k * 0.004, [5.0, 0, -1]) for k in range(1, 120)]
    assert not accepted[0] and any(accepted)
    assert abs(ekf.x[0] - 5.0) < 0.5


# ------------------------------------------------------------------ velocity / rate fusion (issue 5, task 1a)
def _simulate_full(seed: int, steps: int = 500, dt: float = 0.004, fuse: bool = True):
    """As _simulate_consistency, but LOCAL_POSITION_NED velocity and ATTITUDE rates are measured and fused
    too (when ``fuse``); R of every block from the config. Returns (ekf, NEES samples, position errors)."""
    rng = np.random.default_rng(seed)
    e = CFG.ekf
    x_true = np.zeros(12)
    x_true[2] = -1.0
    P0 = np.diag([e.init_pos_std_m**2] * 3 + [e.init_vel_std_m_s**2] * 3 + [e.init_angle_std_rad**2] * 3
                 + [e.init_rate_std_rad_s**2] * 3) * 0.01  # fmt: skip
    ekf = QuadEkf(CFG, x0=x_true + rng.multivariate_normal(np.zeros(12), P0))
    ekf._kf.P = P0.copy()
    Lq = np.linalg.cholesky(ekf._process_noise(dt) + 1e-18 * np.eye(12))
    sd = {k: math.sqrt(v) for k, v in (("p", e.pos_meas_var_m2), ("v", e.vel_meas_var_m2_s2),
                                      ("a", e.angle_meas_var_rad2), ("r", e.rate_meas_var_rad2_s2))}  # fmt: skip
    nees, pos_err = [], []
    for k in range(1, steps + 1):
        t = k * dt
        u = HOVER_U + np.array([0.0, *(-0.05 * x_true[6:9] - 0.01 * x_true[9:12])])
        ekf.predict_to(t, u)
        x_true, _ = discrete_step(x_true, u, dt, DM, 0.0, e.max_step_s)
        x_true = x_true + Lq @ rng.standard_normal(12)
        n = rng.standard_normal(12)
        vel = x_true[3:6] + sd["v"] * n[3:6] if fuse else None
        rates = x_true[9:12] + sd["r"] * n[9:12] if fuse else None
        ekf.update_position(t, x_true[0:3] + sd["p"] * n[0:3], vel)
        ekf.update_attitude(t, x_true[6:9] + sd["a"] * n[6:9], rates)
        err = ekf.x - x_true
        err[8] = (err[8] + math.pi) % (2 * math.pi) - math.pi
        nees.append(float(err @ np.linalg.solve(ekf.covariance, err)))
        pos_err.append(err[0:3])
    return ekf, np.asarray(nees), np.asarray(pos_err)


def test_fuses_velocity_and_rates_with_chi_square_consistent_nees_and_nis() -> None:
    ekf, nees, pos_err = _simulate_full(seed=11)
    n = nees.size - 50
    lo, hi = chi2.ppf([0.0005, 0.9995], 12 * n) / n
    assert 0.5 * lo < nees[50:].mean() < 1.5 * hi, (nees[50:].mean(), lo, hi)
    for kind in ("position", "velocity", "attitude", "rate"):
        k = ekf.stats.accepted[kind]
        assert k >= 490, (kind, k)  # every block really fused
        lo, hi = chi2.ppf([0.0005, 0.9995], 3 * k) / k
        assert lo < ekf.stats.nis_mean(kind) < hi, (kind, ekf.stats.nis_mean(kind), lo, hi)
    # fusing the velocity makes the position estimate better than position-only fusion on the same data
    _, _, pos_err_paper = _simulate_full(seed=11, fuse=False)
    assert np.sqrt(np.mean(pos_err[100:] ** 2)) < 0.7 * np.sqrt(np.mean(pos_err_paper[100:] ** 2))


def test_velocity_and_rate_blocks_match_filterpy_update() -> None:
    rng = np.random.default_rng(6)
    a, b = QuadEkf(CFG), QuadEkf(CFG, use_filterpy_update=True)
    for k in range(1, 60):
        t = k * 0.004
        z = rng.normal(scale=0.02, size=12)
        for f in (a, b):
            f.predict_to(t, HOVER_U)
            f.update_position(t, z[0:3], z[3:6])
            f.update_attitude(t, z[6:9], z[9:12])
    assert a.stats.accepted == b.stats.accepted
    np.testing.assert_allclose(a.x, b.x, atol=1e-9)
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-6, atol=1e-12)
    # the first block of a stamp sees the same prior on both paths (later ones: marginal vs conditional NIS)
    assert a.stats.nis_mean("position") == pytest.approx(b.stats.nis_mean("position"), rel=1e-6)


def test_unknown_input_phase_does_not_bias_position() -> None:
    """While the vehicle's own controller flies (input unknown to us), a 2 m/s^2 climb the model does not know
    must not leave a position bias once the velocity is fused (exact measurements, to see the bias alone:
    treating the hover input as known leaves ~0.7 mm after 2 s)."""
    ekf = QuadEkf(CFG, x0=np.r_[0, 0, -1, np.zeros(9)])
    ekf.set_input_model(thrust_known=False, torques_known=False)
    errs = []
    for k in range(1, 500):
        t = k * 0.004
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
        t = k * 0.004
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
