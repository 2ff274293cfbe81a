"""The EKF's guards: chi-square gating of measurements, covariance repair and variance cap, angle wrapping.

None of these changes the filter's equations; each keeps bad data or rounding from breaking it:

* :class:`ChiSquareGate`: a 3-vector measurement block is used only if its normalised innovation squared
  (NIS, ``y^T S^-1 y`` with ``S = H P H^T + R``, chi-square with 3 degrees of freedom for a consistent filter)
  is below the ``gate_probability`` quantile. After :data:`MAX_CONSECUTIVE_GATED` rejections in a row of one
  block the filter is told to re-open that block's covariance, so a real jump (a re-positioned vehicle) is
  eventually accepted.
* :class:`CovarianceGuard`: after every predict and update, a non-finite state or a covariance with a
  non-positive or non-finite variance is repaired (the state before the step restored, the covariance
  re-opened by its initial value); every variance is capped at :data:`VARIANCE_CAP_FACTOR` x its initial value
  by scaling rows and columns together (``P -> D P D``, D diagonal <= 1: symmetric positive definite stays so),
  where the eigenvalues are also floored (:func:`condition`). A state driven far by a wrong input model (pitch
  through 90 deg, where the Euler kinematics are singular) would otherwise grow P to ~1e13 and lose positive
  definiteness to rounding.
* :func:`solve_spd`: the Cholesky solve of the update's innovation covariance, which also finds a broken one;
  :func:`nis`, the gate's statistic, finds one by Sylvester's test.
* :func:`wrap_state_angles` and :func:`innovation`: roll and yaw (states and residuals) in [-pi, pi).
"""

from __future__ import annotations

import logging
import math
import operator
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray
from scipy.linalg.lapack import dposv
from scipy.stats import chi2

from offboard.ekf_model import ROLL, YAW
from offboard.frames import wrap_pi

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)

#: consecutive gated measurements of one block after which the filter re-opens the covariance of its states
MAX_CONSECUTIVE_GATED = 50
#: no variance may exceed this multiple of its initial value (P is scaled back symmetrically)
VARIANCE_CAP_FACTOR = 100.0
#: where the cap acts, P's eigenvalues are floored at this fraction of its largest variance (see condition)
EIGEN_FLOOR_REL = 1e-9


def wrap_state_angles(x: FloatArray) -> None:
    """Roll and yaw of a state (12,) or (12, 1) wrapped to [-pi, pi) in place (pitch stays in its range)."""
    for i in (ROLL, YAW):
        angle = x.item(i)  # (by flat index, for either shape; a Python float: compared without numpy scalars)
        if not -math.pi <= angle < math.pi:
            x.reshape(-1)[i] = wrap_pi(angle)


def innovation(z: list[float], predicted: list[float], angles: bool) -> list[float]:
    """Residual z - h(x) of one 3-vector block; for Euler angles roll and yaw are wrapped."""
    y = [z[0] - predicted[0], z[1] - predicted[1], z[2] - predicted[2]]
    if angles:
        y[0], y[2] = wrap_pi(y[0]), wrap_pi(y[2])
    return y


def solve_spd(S: FloatArray, B: FloatArray) -> FloatArray | None:
    """``S^-1 B`` for a symmetric positive definite S (n, n) and B (n, k), by Cholesky (LAPACK ``dposv``, scipy's
    wrapper); None when S is not positive definite (a broken covariance: what it would give must not be used).
    An innovation covariance ``H P H^T + R`` is SPD whenever P is a covariance, so the Cholesky solve is the
    textbook one for it, and it tests that for free."""
    _, X, info = dposv(S, B)
    return X if info == 0 else None


def nis(y: list[float], p_upper: Sequence[float], r: list[float]) -> float:
    """Normalised innovation squared ``y^T S^-1 y`` of a 3-vector residual y with ``S = P_block + diag(r)`` (its
    block of the covariance and the measurement variances); inf when S is not positive definite (a broken
    covariance: the block must not be used). ``p_upper``: the block's upper triangle by rows, ``(P00, P01, P02,
    P11, P12, P22)`` (S is symmetric; :func:`upper_triangle` gives their places in P).

    The one fast path of the gate (docs/performance.md): S^-1 is written through its adjugate, ``y^T adj(S) y /
    det(S)`` on plain floats, instead of a LAPACK Cholesky solve per block (four per control tick, each mostly
    call overhead). It buys 10.4 % of ``offboard_cycle_us`` (``python -m offboard.bench_cycle``; in-process A/B,
    10 interleaved rounds of 3000 cycles: median ratio 0.896 with it to without). For a symmetric S, det(S) > 0
    with a positive leading entry and 2x2 minor is Sylvester's test of positive definiteness.
    """
    a, b, c, e, f, i = p_upper
    a, e, i = a + r[0], e + r[1], i + r[2]
    c00, c01, c02 = e * i - f * f, c * f - b * i, b * f - c * e  # the adjugate's first row (symmetric)
    det = a * c00 + b * c01 + c * c02
    if not (a > 0.0 and a * e - b * b > 0.0 and det > 0.0):
        return math.inf
    y0, y1, y2 = y
    return (c00 * y0 * y0 + (a * i - c * c) * y1 * y1 + (a * e - b * b) * y2 * y2
            + 2.0 * (c01 * y0 * y1 + c02 * y0 * y2 + (b * c - a * f) * y1 * y2)) / det  # fmt: skip


def upper_triangle(i0: int, n: int) -> tuple[int, ...]:
    """Flat indices into an (n, n) row-major array of the upper triangle of its 3x3 diagonal block at (i0, i0),
    in :func:`nis`'s order (P00, P01, P02, P11, P12, P22)."""
    return tuple((i0 + i) * n + i0 + j for i in range(3) for j in range(i, 3))


class GateVerdict(NamedTuple):
    """:meth:`ChiSquareGate.check`'s answer: use the block? re-open its covariance?"""

    accepted: bool
    reopen: bool


#: the three verdicts (built once: the gate answers four times a control tick)
_ACCEPT, _REJECT, _REJECT_REOPEN = GateVerdict(True, False), GateVerdict(False, False), GateVerdict(False, True)


class ChiSquareGate:
    """Chi-square gate on 3-vector NIS values, with a per-block count of consecutive rejections.

    Args:
        probability: probability of accepting a measurement of a consistent filter (e.g. 0.999).
        blocks: the block names.
    """

    def __init__(self, probability: float, blocks: tuple[str, ...]) -> None:
        self.threshold = float(chi2.ppf(probability, 3))
        self._consecutive = dict.fromkeys(blocks, 0)

    def check(self, block: str, nis_value: float) -> GateVerdict:
        """Verdict for one NIS of ``block``; the MAX_CONSECUTIVE_GATED-th rejection in a row asks to re-open."""
        if nis_value <= self.threshold:
            self._consecutive[block] = 0
            return _ACCEPT
        self._consecutive[block] += 1
        if self._consecutive[block] >= MAX_CONSECUTIVE_GATED:
            logger.warning("EKF: %d consecutive %s measurements gated; re-opening covariance",
                           MAX_CONSECUTIVE_GATED, block)  # fmt: skip
            self._consecutive[block] = 0
            return _REJECT_REOPEN
        return _REJECT


def condition(P: FloatArray) -> FloatArray:
    """P (12, 12) symmetrised with its eigenvalues floored at EIGEN_FLOOR_REL x its largest variance.

    Used only where the variance cap acts (the filter is in a degenerate regime, e.g. pitch at +-90 deg where
    the Euler kinematics are singular): there P gets condition numbers ~1e16 and rounding makes it indefinite.
    """
    P = 0.5 * (P + P.T)
    lam, V = np.linalg.eigh(P)
    floor = EIGEN_FLOOR_REL * float(P.diagonal().max())
    if lam.min() >= floor:
        return P
    P = (V * np.maximum(lam, floor)) @ V.T
    return 0.5 * (P + P.T)


class GuardResult(NamedTuple):
    """:meth:`CovarianceGuard.check`'s answer: the state and covariance to keep, and what was done."""

    x: FloatArray
    P: FloatArray
    repaired: bool
    capped: bool


class CovarianceGuard:
    """Repair and cap of the filter's state and covariance (module docstring).

    Args:
        P0: the initial covariance (12, 12): the repair re-opens P by it, the cap is a multiple of its diagonal.
    """

    def __init__(self, P0: FloatArray) -> None:
        self._P0 = P0.copy()
        self._cap = (VARIANCE_CAP_FACTOR * P0.diagonal()).tolist()
        self._cap_min = min(self._cap)

    def check(self, x: FloatArray, P: FloatArray, x_prev: FloatArray, P_prev: FloatArray) -> GuardResult | None:
        """What to keep after a step (x, P), given the state and covariance before it (x_prev, P_prev): None when
        (x, P) are sound and within the cap (kept as they are), else the repaired or capped :class:`GuardResult`."""
        d = P.diagonal().tolist()
        # a non-finite entry of F P F^T + Q or of an update reaches the diagonal too (an inf in a row of F gives
        # F_ik^2 P_kk there), so the diagonal stands for all of P; a non-finite x makes its sum non-finite
        if not (math.isfinite(sum(x.ravel().tolist())) and math.isfinite(sum(d)) and min(d) > 0.0):
            return self.repair(x_prev, P_prev)
        cap = self._cap
        if max(d) > self._cap_min and any(map(operator.gt, d, cap)):
            sc = np.array([min(1.0, math.sqrt(ci / di)) for di, ci in zip(d, cap, strict=True)])
            return GuardResult(x, condition(P * np.outer(sc, sc)), False, True)
        return None

    def repair(self, x_prev: FloatArray, P_prev: FloatArray) -> GuardResult:
        """Drop a broken step: the state before it, the covariance before it re-opened by the initial one."""
        logger.warning("EKF: non-finite or non-PSD result repaired (state restored, covariance re-opened)")
        return GuardResult(x_prev, 0.5 * (P_prev + P_prev.T) + self._P0, True, False)
