"""A second estimator for comparison: the same filter with an unscented prediction (``--estimator ukf``).

:class:`QuadUkf` is :class:`offboard.ekf.QuadEkf` with one thing changed: the predict step. Instead of the
design model's step and its Jacobian (``P = F P F^T + Q``), filterpy's scaled sigma points
(:class:`filterpy.kalman.MerweScaledSigmaPoints`, 2n + 1 = 25 points) go through the same nonlinear discrete step
(:func:`offboard.ekf_model.discrete_step`), and the prior is their weighted mean and covariance
(:func:`filterpy.kalman.unscented_transform`) plus the same process noise Q. Everything else is shared, so the
comparison is of the prediction alone: the measurements (position, velocity, Euler angles, body rates) are
linear in the state (H selects states), for which the unscented update IS the Kalman update, so the update,
the chi-square gate, the covariance repair and cap, the input model and the statistics are QuadEkf's.

Angles: the sigma points' roll and yaw are averaged as residuals about the propagated central point (wrapped to
[-pi, pi)), so a cloud straddling +-pi averages to the right angle. Cost: 25 model steps per predict instead of
one step with its Jacobian (``quad-bench``-style cycle times are in the comparison table, docs/results.md).
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, unscented_transform
from numpy.typing import ArrayLike, NDArray

from offboard.config import DesignModel, OffboardConfig
from offboard.ekf import QuadEkf, _Step
from offboard.ekf_guards import wrap_state_angles
from offboard.ekf_model import N_STATES, PITCH, ROLL, YAW, propagate_mean
from offboard.estimation import EkfEstimator

FloatArray = NDArray[np.float64]

#: the sigma points' spread (Merwe's alpha, beta, kappa): alpha 0.5 keeps the points within the design model's
#: near-linear range for the filter's covariances (a few cm, a few degrees) and every weight finite and modest
SIGMA_ALPHA, SIGMA_BETA, SIGMA_KAPPA = 0.5, 2.0, 0.0
_ANGLES = (ROLL, PITCH, YAW)


def _residual(a: FloatArray, b: FloatArray) -> FloatArray:
    """a - b for states (..., 12), with the Euler angles' differences wrapped to [-pi, pi)."""
    d = np.subtract(a, b)
    d[..., _ANGLES] = (d[..., _ANGLES] + math.pi) % (2.0 * math.pi) - math.pi
    return d


class _UnscentedModelFilter:
    """The prior of one step by the unscented transform of the design model's discrete step. It holds ``x``
    (12, 1), ``P`` (12, 12) and ``Q`` (12, 12) as filterpy's filters do, so :class:`QuadEkf` drives it the
    same way (``predict(u=step)``)."""

    def __init__(self, model: DesignModel, max_step_s: float, n_states: int = N_STATES) -> None:
        self.model = model
        self.max_step_s = max_step_s
        self.points = MerweScaledSigmaPoints(n_states, SIGMA_ALPHA, SIGMA_BETA, SIGMA_KAPPA, subtract=_residual)
        self.x = np.zeros((n_states, 1))
        self.P = np.eye(n_states)
        self.Q = np.zeros((n_states, n_states))

    def predict(self, u: _Step) -> None:
        """x, P := the unscented prior after ``u.dt_s`` seconds under ``u.u`` (Q added)."""
        sigmas = self.points.sigma_points(self.x[:, 0], self.P)
        moved = np.array([propagate_mean(s, u.u, u.dt_s, self.model, u.h_z, self.max_step_s, u.accel_ned_m_s2)
                          for s in sigmas])  # fmt: skip
        center = moved[0].copy()

        def mean(points: FloatArray, weights: FloatArray) -> FloatArray:
            return center + weights @ _residual(points, center)

        x, P = unscented_transform(moved, self.points.Wm, self.points.Wc, self.Q, mean_fn=mean,
                                   residual_fn=_residual)  # fmt: skip
        wrap_state_angles(x)
        self.x = x[:, None]
        self.P = 0.5 * (P + P.T)


class QuadUkf(QuadEkf):
    """:class:`offboard.ekf.QuadEkf` with the unscented prediction (module docstring); same arguments."""

    def __init__(self, config: OffboardConfig, x0: ArrayLike | None = None, t0_s: float = 0.0,
                 covariance0: ArrayLike | None = None) -> None:  # fmt: skip
        super().__init__(config, x0, t0_s, covariance0)
        ukf = _UnscentedModelFilter(config.design_model, config.ekf.max_step_s, self.n_states)
        ukf.x, ukf.P = self._kf.x, self._kf.P
        self._kf = ukf  # type: ignore[assignment]


class UkfEstimator(EkfEstimator):
    """``--estimator ukf``: the EKF front-end (what is fused, when, gathered by stamp) on :class:`QuadUkf`."""

    name = "ukf"
    filter_class = QuadUkf
