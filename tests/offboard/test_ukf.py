"""The unscented estimator (offboard/ukf.py) against the EKF and against Monte Carlo.

* Near-linear (hover, a small covariance): the UKF's prior equals the EKF's to first order.
* Strongly nonlinear (large tilt uncertainty under thrust): the mean of 5,000 states drawn from the prior and
  pushed through the same model step is the reference; the UKF's predicted mean is nearer to it than the EKF's
  (which is the model step of the mean), and so are its horizontal variances.
"""

from __future__ import annotations

import numpy as np

from offboard.config import load_config
from offboard.ekf import QuadEkf
from offboard.ekf_model import discrete_step
from offboard.estimation import ESTIMATORS, make_estimator
from offboard.ukf import QuadUkf, UkfEstimator


def _pair(x0: np.ndarray, P0: np.ndarray) -> tuple[QuadEkf, QuadUkf]:
    cfg = load_config()
    return QuadEkf(cfg, x0=x0, covariance0=P0), QuadUkf(cfg, x0=x0, covariance0=P0)


def _hover_u() -> list[float]:
    dm = load_config().design_model
    return [dm.mass_kg * dm.gravity_m_s2, 0.0, 0.0, 0.0]


def test_near_linear_the_ukf_prior_is_the_ekfs() -> None:
    x0 = np.zeros(12)
    x0[2] = -1.0
    P0 = np.diag([1e-6] * 12)
    ekf, ukf = _pair(x0, P0)
    for f in (ekf, ukf):
        f.predict_to(0.004, _hover_u())
    assert np.allclose(ukf.x, ekf.x, atol=1e-7)  # (the second-order term: g dt var(tilt) = 4e-8 m/s on vd)
    assert np.allclose(ukf.covariance, ekf.covariance, rtol=1e-4, atol=1e-15)


def test_far_from_linear_the_ukf_is_nearer_to_monte_carlo_than_the_ekf() -> None:
    cfg = load_config()
    dm = cfg.design_model
    x0 = np.zeros(12)
    x0[2] = -1.0
    std = np.array([0.01] * 3 + [0.05] * 3 + [0.35, 0.35, 0.1] + [0.5] * 3)  # tilt ~20 deg, spinning
    P0 = np.diag(std**2)
    u = [1.3 * dm.mass_kg * dm.gravity_m_s2, 0.0, 0.0, 0.0]
    dt = 0.1
    ekf, ukf = _pair(x0, P0)
    for f in (ekf, ukf):
        f.set_input_model(True, True)
        f.predict_to(dt, u)
    q = ekf.process_noise(dt)
    rng = np.random.default_rng(7)
    samples = rng.multivariate_normal(x0, P0, size=5000)
    moved = np.array([discrete_step(s, u, dt, dm, 0.0, cfg.ekf.max_step_s)[0] for s in samples])
    mc_mean = moved.mean(axis=0)
    mc_cov = np.cov(moved.T) + q
    pos_vel = slice(0, 6)  # where the tilt's nonlinearity shows: the thrust's direction
    err_ekf = np.linalg.norm(ekf.x[pos_vel] - mc_mean[pos_vel])
    err_ukf = np.linalg.norm(ukf.x[pos_vel] - mc_mean[pos_vel])
    assert err_ukf < 0.5 * err_ekf, (err_ukf, err_ekf)
    horizontal = [0, 1, 3, 4]  # pn, pe, vn, ve: the tilt spreads them (to first order too)
    var_err_ekf = np.abs(np.diag(ekf.covariance)[horizontal] / np.diag(mc_cov)[horizontal] - 1.0)
    var_err_ukf = np.abs(np.diag(ukf.covariance)[horizontal] / np.diag(mc_cov)[horizontal] - 1.0)
    assert np.all(var_err_ukf < var_err_ekf) and np.all(var_err_ukf < 0.15), (var_err_ukf, var_err_ekf)


def test_ukf_is_registered() -> None:
    """(tests/offboard/test_extending.py checks the estimator contract for every registered estimator.)"""
    assert "ukf" in ESTIMATORS
    est = make_estimator("ukf", load_config())
    assert isinstance(est, UkfEstimator) and est.name == "ukf"
