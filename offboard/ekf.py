"""12-state EKF for the quadrotor on filterpy's ExtendedKalmanFilter (paper's last section, PAPER.md "EKF").

State ``x = [pos_ned_m (3), vel_ned_m_s (3), phi, theta, psi (rad), p, q, r (rad/s, FRD)]``.
Process model = the plant equations driven by the commanded ``u = [U1 (N), U2, U3, U4 (N m)]``:

* ``m a = [0, 0, m g] + R(phi, theta, psi) [0, 0, -U1] + F_drag`` (NED, full nonlinear, PAPER.md "Plant");
  ``F_drag = -(c_xy v + (c_z - c_xy) b3 (b3 . v))``, b3 = R e3, is the design model's optional linear body
  drag (0 for the paper airframe);
* exact ZYX Euler kinematics (not the paper's small-angle phi' = p);
* Euler's equations with the rotor momentum h_z (offboard.lqt docstring; h_z from the inverse mixing of u);
* optionally (design model ``motor_time_constant_s`` > 0) the commanded u reaches the plant through a
  first-order lag; the filter propagates with the lagged input's mean over each step.

Discretised by second-order Taylor sub-steps of at most ``max_step_s`` (:func:`_discrete`: Euler plus the
h^2/2 acceleration terms of position and angles); the transition Jacobian is the exact Jacobian of that
discrete map, built from the ANALYTIC continuous Jacobian A at the current estimate (not "around the
equilibrium" as the paper says). Process noise: white acceleration and white
angular acceleration held over each step (per-axis [pos, vel] and [angle, rate] blocks
``q [[h^3/4, h^2/2], [h^2/2, h]]``, rank one: the "discrete white noise acceleration" model), with one
density pair while the commanded input is what the vehicle applies and a larger pair while it is not
(:meth:`QuadEkf.set_input_model`).

Measurements are taken as they arrive, each stamped (s, from time_boot_ms): position and velocity
(LOCAL_POSITION_NED), Euler angles and body rates (ATTITUDE). Which of velocity / rates are fused is the
caller's choice ([ekf] fuse_velocity / fuse_rates; the paper fuses position and angles only). Stamps older than
the filter time, duplicated stamps and non-finite values are dropped; every 3-vector block is chi-square gated
on its own innovation covariance the moment it arrives (so ``update_*`` return at once whether it was used); the
roll and yaw residuals (and states) are wrapped. The accepted blocks of one stamp are then applied together,
before anything reads the state or the filter moves on, as ONE Joseph-form update ``P = (I - K H) P (I - K H)^T
+ K R K^T`` (then symmetrised): with a block-diagonal R this is exactly the sequential 3-vector updates
(``use_filterpy_update`` runs those one by one through ``ExtendedKalmanFilter.update``; a test checks both give
the same x and P), and with all four blocks H = I, so every product is a dense 12x12 one. Reported NIS per block
= the block's own (marginal) innovation against its S, chi-square with 3 dof when the filter is consistent.

Hot path: one predict is a plain-float derivative + analytic Jacobian written into a preallocated F, and
filterpy's ``predict`` (``F P F^T + Q``); one stamp's update is four plain-float 3x3 gates (NIS from the
adjugate, no inverse) and one 12x12 Joseph update solved by Cholesky (LAPACK ``dposv``). Variances are capped at
VARIANCE_CAP_FACTOR x their initial value (see ``_guard``).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from numpy.typing import ArrayLike, NDArray
from scipy.linalg.lapack import dposv as _dposv
from scipy.stats import chi2

from offboard.config import DesignModel, OffboardConfig
from offboard.controller import Estimate
from offboard.lqt import SPIN_DIRECTION, mixing_matrix

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)

N_STATES = 12
_DIAG = np.diag_indices(N_STATES)
_TWO_PI = 2.0 * math.pi
#: consecutive gated measurements of one kind after which the filter re-opens the covariance of those states
MAX_CONSECUTIVE_GATED = 50
#: no variance may exceed this multiple of its initial value (P is scaled back symmetrically: QuadEkf._guard)
VARIANCE_CAP_FACTOR = 100.0
#: where the cap acts, P's eigenvalues are floored at this fraction of its largest variance (see _condition)
EIGEN_FLOOR_REL = 1e-9
#: the 3-vector measurement blocks: name -> first state index (H selects states i0 .. i0+2)
BLOCKS = {"position": 0, "velocity": 3, "attitude": 6, "rate": 9}
_ALL_BLOCKS = (0, 3, 6, 9)

# Non-zero pattern of the continuous Jacobian A (row, col), in the order _model() returns its values.
_A_PATTERN: tuple[tuple[int, int], ...] = (
    (0, 3), (1, 4), (2, 5),
    (3, 3), (3, 4), (3, 5), (4, 3), (4, 4), (4, 5), (5, 3), (5, 4), (5, 5),
    (3, 6), (3, 7), (3, 8), (4, 6), (4, 7), (4, 8), (5, 6), (5, 7), (5, 8),
    (6, 6), (6, 7), (6, 9), (6, 10), (6, 11),
    (7, 6), (7, 10), (7, 11),
    (8, 6), (8, 7), (8, 10), (8, 11),
    (9, 10), (9, 11), (10, 9), (10, 11), (11, 9), (11, 10),
)  # fmt: skip
_A_FLAT = np.array([r * N_STATES + c for r, c in _A_PATTERN])


def _model(
    xs: list[float], u1: float, u2: float, u3: float, u4: float, h_z: float, dm: DesignModel
) -> tuple[list[float], list[float], tuple[float, float, float, float]]:
    """Plain-float core: (xdot (12 floats), A values on :data:`_A_PATTERN`, (sin, cos phi, sin, cos theta))."""
    _, _, _, vx, vy, vz, phi, th, psi, p, q, r = xs
    ixx, iyy, izz, m = dm.ixx_kg_m2, dm.iyy_kg_m2, dm.izz_kg_m2, dm.mass_kg
    cf, sf, ct, st, cp, sp = math.cos(phi), math.sin(phi), math.cos(th), math.sin(th), math.cos(psi), math.sin(psi)
    ct = math.copysign(max(abs(ct), 1e-6), ct)
    k = u1 / m
    # b3 = R e3 (body z axis in NED) and its partial derivatives by phi, theta, psi
    b0, b1, b2 = cp * st * cf + sp * sf, sp * st * cf - cp * sf, ct * cf
    d0f, d1f, d2f = -cp * st * sf + sp * cf, -sp * st * sf - cp * cf, -ct * sf
    d0t, d1t, d2t = cp * ct * cf, sp * ct * cf, -st * cf
    d0p, d1p = -sp * st * cf + cp * sf, cp * st * cf + sp * sf
    ax, ay, az = -k * b0, -k * b1, dm.gravity_m_s2 - k * b2
    a33 = a34 = a35 = a43 = a44 = a45 = a53 = a54 = a55 = 0.0
    e36, e37, e38 = -k * d0f, -k * d0t, -k * d0p
    e46, e47, e48 = -k * d1f, -k * d1t, -k * d1p
    e56, e57 = -k * d2f, -k * d2t
    e58 = 0.0
    cxy, cz = dm.drag_xy_n_s_m / m, dm.drag_z_n_s_m / m
    if cxy != 0.0 or cz != 0.0:
        dc = cz - cxy
        bv = b0 * vx + b1 * vy + b2 * vz
        ax -= cxy * vx + dc * b0 * bv
        ay -= cxy * vy + dc * b1 * bv
        az -= cxy * vz + dc * b2 * bv
        a33, a34, a35 = -cxy - dc * b0 * b0, -dc * b0 * b1, -dc * b0 * b2
        a43, a44, a45 = a34, -cxy - dc * b1 * b1, -dc * b1 * b2
        a53, a54, a55 = a35, a45, -cxy - dc * b2 * b2
        bvf = d0f * vx + d1f * vy + d2f * vz
        bvt = d0t * vx + d1t * vy + d2t * vz
        bvp = d0p * vx + d1p * vy
        e36 -= dc * (d0f * bv + b0 * bvf)
        e37 -= dc * (d0t * bv + b0 * bvt)
        e38 -= dc * (d0p * bv + b0 * bvp)
        e46 -= dc * (d1f * bv + b1 * bvf)
        e47 -= dc * (d1t * bv + b1 * bvt)
        e48 -= dc * (d1p * bv + b1 * bvp)
        e56 -= dc * (d2f * bv + b2 * bvf)
        e57 -= dc * (d2t * bv + b2 * bvt)
        e58 -= dc * (b2 * bvp)
    w = q * sf + r * cf
    wphi = q * cf - r * sf  # dw/dphi
    tt = st / ct
    ict = 1.0 / ct
    xd = [
        vx, vy, vz, ax, ay, az,
        p + w * tt, q * cf - r * sf, w * ict,
        ((iyy - izz) * q * r - q * h_z + u2) / ixx,
        ((izz - ixx) * p * r + p * h_z + u3) / iyy,
        ((ixx - iyy) * p * q + u4) / izz,
    ]  # fmt: skip
    A = [
        1.0, 1.0, 1.0,
        a33, a34, a35, a43, a44, a45, a53, a54, a55,
        e36, e37, e38, e46, e47, e48, e56, e57, e58,
        wphi * tt, w * ict * ict, 1.0, sf * tt, cf * tt,
        -q * sf - r * cf, cf, -sf,
        wphi * ict, w * st * ict * ict, sf * ict, cf * ict,
        ((iyy - izz) * r - h_z) / ixx, (iyy - izz) * q / ixx,
        ((izz - ixx) * r + h_z) / iyy, (izz - ixx) * p / iyy,
        (ixx - iyy) * q / izz, (ixx - iyy) * p / izz,
    ]  # fmt: skip
    return xd, A, (sf, cf, st, ct)


def _f_pattern() -> tuple[tuple[int, int], ...]:
    pat = [(i, 3 + j) for i in range(3) for j in range(6)]  # position rows: h v + h^2/2 a
    pat += [(3 + i, 3 + j) for i in range(3) for j in range(6)]  # velocity rows
    pat += [(6, 6), (6, 7), (7, 6), (8, 6), (8, 7)]  # angle rows, angle columns
    pat += [(6 + i, 9 + j) for i in range(3) for j in range(3)]  # angle rows, rate columns
    pat += [(9, 10), (9, 11), (10, 9), (10, 11), (11, 9), (11, 10)]  # rate rows
    return tuple(pat)


_F_PATTERN = _f_pattern()
_F_FLAT = np.array([r * N_STATES + c for r, c in _F_PATTERN])


def _discrete(
    xs: list[float], u: list[float], h: float, h_z: float, dm: DesignModel
) -> tuple[list[float], list[float]]:
    """One second-order Taylor step of the design model (plain floats): (x_next, F values on _F_PATTERN).

    ``x+ = x + h f(x) + h^2/2 g(x)`` with ``g = [a, 0, W(eta) w', 0]``: position gets the h^2/2 acceleration
    term and the Euler angles the h^2/2 angular-acceleration term (W = the body-rate -> Euler-rate map; the
    dW/dt w part, quadratic in the rates, is left out). Explicit Euler (g = 0) would integrate position from
    the velocity at the start of each step only; with velocity / rates fused that bias (h^2/2 a per step, a few
    mm/s on S2) is the largest error left. F is the exact Jacobian of this map.
    """
    xd, A, (sf, cf, st, ct) = _model(xs, u[0], u[1], u[2], u[3], h_z, dm)
    hh = 0.5 * h * h
    pd, qd, rd = xd[9], xd[10], xd[11]
    tt, ict = st / ct, 1.0 / ct
    # W rows (body rates -> Euler rates) and g_angles = W w'
    w01, w02, w11, w12, w21, w22 = sf * tt, cf * tt, cf, -sf, sf * ict, cf * ict
    wq = qd * sf + rd * cf
    wqf = qd * cf - rd * sf
    g6, g7, g8 = pd + wq * tt, wqf, wq * ict
    # G = dg/dx on the angle/rate blocks
    G66, G67, G76, G86, G87 = wqf * tt, wq * ict * ict, -wq, wqf * ict, wq * st * ict * ict
    a910, a911, a109, a1011, a119, a1110 = A[33], A[34], A[35], A[36], A[37], A[38]
    WA = (
        w01 * a109 + w02 * a119, a910 + w02 * a1110, a911 + w01 * a1011,
        w11 * a109 + w12 * a119, w12 * a1110, w11 * a1011,
        w21 * a109 + w22 * a119, w22 * a1110, w21 * a1011,
    )  # fmt: skip
    # rows 3..5 of A: cols 3, 4, 5 (drag) at A[3:12], cols 6, 7, 8 (attitude) at A[12:21]
    (a33, a34, a35, a43, a44, a45, a53, a54, a55,
     e36, e37, e38, e46, e47, e48, e56, e57, e58) = A[3:21]  # fmt: skip
    vals = [  # position rows: h I (velocity columns) + h^2/2 d a / dx; velocity rows: I + h d a / dx
        h + hh * a33, hh * a34, hh * a35, hh * e36, hh * e37, hh * e38,
        hh * a43, h + hh * a44, hh * a45, hh * e46, hh * e47, hh * e48,
        hh * a53, hh * a54, h + hh * a55, hh * e56, hh * e57, hh * e58,
        1.0 + h * a33, h * a34, h * a35, h * e36, h * e37, h * e38,
        h * a43, 1.0 + h * a44, h * a45, h * e46, h * e47, h * e48,
        h * a53, h * a54, 1.0 + h * a55, h * e56, h * e57, h * e58,
    ]  # fmt: skip
    vals += [
        1.0 + h * A[21] + hh * G66, h * A[22] + hh * G67, h * A[26] + hh * G76,
        h * A[29] + hh * G86, h * A[30] + hh * G87,
        h + hh * WA[0], h * w01 + hh * WA[1], h * w02 + hh * WA[2],
        hh * WA[3], h * w11 + hh * WA[4], h * w12 + hh * WA[5],
        hh * WA[6], h * w21 + hh * WA[7], h * w22 + hh * WA[8],
        h * a910, h * a911, h * a109, h * a1011, h * a119, h * a1110,
    ]  # fmt: skip
    xn = [
        xs[0] + h * xd[0] + hh * xd[3], xs[1] + h * xd[1] + hh * xd[4], xs[2] + h * xd[2] + hh * xd[5],
        xs[3] + h * xd[3], xs[4] + h * xd[4], xs[5] + h * xd[5],
        xs[6] + h * xd[6] + hh * g6, xs[7] + h * xd[7] + hh * g7, xs[8] + h * xd[8] + hh * g8,
        xs[9] + h * pd, xs[10] + h * qd, xs[11] + h * rd,
    ]  # fmt: skip
    return xn, vals


def process_derivative(x: FloatArray, u: FloatArray, model: DesignModel, h_z: float = 0.0) -> FloatArray:
    """Continuous-time xdot (12,) of the design model for state x (12,) and input u = [U1, U2, U3, U4]."""
    xd, _, _ = _model([float(v) for v in x], *(float(v) for v in u), h_z, model)
    return np.array(xd)


def process_jacobian(x: FloatArray, u: FloatArray, model: DesignModel, h_z: float = 0.0) -> FloatArray:
    """Analytic d(xdot)/dx (12, 12) of :func:`process_derivative` at (x, u)."""
    _, a, _ = _model([float(v) for v in x], *(float(v) for v in u), h_z, model)
    A = np.zeros(N_STATES * N_STATES)
    A[_A_FLAT] = a
    return A.reshape(N_STATES, N_STATES)


def discrete_step(
    x: FloatArray, u: FloatArray, dt_s: float, model: DesignModel, h_z: float = 0.0, max_step_s: float = 0.005
) -> tuple[FloatArray, FloatArray]:
    """Propagate x (12,) by dt_s in sub-steps of :func:`_discrete` (at most max_step_s each); returns
    (x_next (12,), F (12, 12) = d x_next / d x)."""
    n = max(1, math.ceil(dt_s / max_step_s - 1e-9))
    h = dt_s / n
    xs = [float(v) for v in x]
    us = [float(v) for v in u]
    F = None
    for _ in range(n):
        xs, vals = _discrete(xs, us, h, h_z, model)
        Fk = np.eye(N_STATES)
        Fk.reshape(-1)[_F_FLAT] = vals
        F = Fk if F is None else Fk @ F
    return np.array(xs), F


try:  # the LAPACK gufunc behind np.linalg.solve, without its ~10 us of argument checks and errstate set-up
    from numpy.linalg import _umath_linalg as _ul

    def _solve(a: FloatArray, b: FloatArray) -> FloatArray:
        """a^-1 b for square a (n, n) and b (n, k): a new array (nan where a is singular)."""
        return _ul.solve(a, b, signature="dd->d")

    _solve(np.eye(2), np.eye(2))
except Exception:  # pragma: no cover - numpy without the private module
    _solve = np.linalg.solve


def _solve_spd(s_buf: FloatArray, b_sym: FloatArray) -> FloatArray:
    """S^-1 B by Cholesky (LAPACK dposv) for symmetric positive definite S = ``s_buf`` (n, n), which is
    overwritten, and SYMMETRIC B (n, n): both are passed as their transposes, the Fortran-ordered views LAPACK
    takes without a copy. Returns a new (n, n) array; all nan if S is not positive definite."""
    _, x, info = _dposv(s_buf.T, b_sym.T, overwrite_a=1)
    return x if info == 0 else np.full(b_sym.shape, math.nan)


def _wrap_angles(x: FloatArray) -> None:
    """Roll and yaw of a state column (12, 1) wrapped to [-pi, pi) in place."""
    phi, psi = float(x[6, 0]), float(x[8, 0])
    if not (-math.pi <= phi < math.pi):
        x[6, 0] = (phi + math.pi) % _TWO_PI - math.pi
    if not (-math.pi <= psi < math.pi):
        x[8, 0] = (psi + math.pi) % _TWO_PI - math.pi


def _condition(P: FloatArray) -> FloatArray:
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


def _kinds() -> dict[str, int]:
    return dict.fromkeys(BLOCKS, 0)


@dataclass
class EkfStats:
    """Counters of everything the filter dropped or repaired. ``accepted`` / ``nis_sum`` / ``gated_by`` are per
    3-vector block ('position', 'velocity', 'attitude' (angles), 'rate')."""

    accepted: dict[str, int] = field(default_factory=_kinds)
    out_of_order: int = 0
    duplicate: int = 0
    non_finite: int = 0
    gated: int = 0
    gated_by: dict[str, int] = field(default_factory=_kinds)
    covariance_repairs: int = 0
    covariance_capped: int = 0
    nis_sum: dict[str, float] = field(default_factory=lambda: dict.fromkeys(BLOCKS, 0.0))

    def nis_mean(self, kind: str) -> float:
        """Running mean NIS (3 dof) of accepted measurements of block ``kind``; nan if none."""
        n = self.accepted[kind]
        return self.nis_sum[kind] / n if n else math.nan


class _Filter(ExtendedKalmanFilter):
    """filterpy EKF whose prior mean is the nonlinear discrete step (F set in the same call)."""

    step_fn = None  # set per instance: (x (12, 1), u) -> None (sets self.x and self.F)

    def predict_x(self, u: FloatArray = 0) -> None:  # type: ignore[override]
        self.step_fn(u)


class QuadEkf:
    """The EKF core (pure: time is an argument, no I/O).

    Args:
        config: offboard configuration ([design_model], [ekf]).
        x0: initial state (12,); default hover at the origin.
        t0_s: filter time of x0, s.
        use_filterpy_update: fuse through ``ExtendedKalmanFilter.update`` (Joseph form too, slower) instead of
            the equivalent hand-written 3-vector path. Prediction always goes through filterpy's ``predict``.
    """

    def __init__(
        self,
        config: OffboardConfig,
        x0: ArrayLike | None = None,
        t0_s: float = 0.0,
        use_filterpy_update: bool = False,
    ) -> None:
        self._dm = config.design_model
        e = config.ekf
        self._cfg = e
        self._kf = _Filter(dim_x=N_STATES, dim_z=3)
        self._kf.step_fn = self._predict_x
        self._kf.x = (
            np.zeros((N_STATES, 1)) if x0 is None else np.asarray(x0, dtype=float).reshape(N_STATES, 1).copy()
        )
        std = [e.init_pos_std_m] * 3 + [e.init_vel_std_m_s] * 3 + [e.init_angle_std_rad] * 3
        self._P0 = np.diag(np.square(std + [e.init_rate_std_rad_s] * 3))
        self._kf.P = self._P0.copy()
        self._var_cap = (VARIANCE_CAP_FACTOR * self._P0.diagonal()).tolist()
        self._var_cap_min = min(self._var_cap)
        self._t = float(t0_s)
        self._dt_step = 0.0
        hover = self._dm.mass_kg * self._dm.gravity_m_s2
        self._u = [hover, 0.0, 0.0, 0.0]  # commanded
        self._u_eff = [hover, 0.0, 0.0, 0.0]  # after the modelled motor lag
        self._tau = self._dm.motor_time_constant_s
        self._h_z = 0.0
        self._inv_mix = np.linalg.inv(
            mixing_matrix(self._dm.arm_length_m, self._dm.thrust_coeff_n_s2, self._dm.drag_coeff_n_m_s2)
        )
        self._inv_mix_rows = self._inv_mix.tolist()
        self._inv_mix_spin = tuple(zip((tuple(r) for r in self._inv_mix_rows), SPIN_DIRECTION, strict=True))
        self._w2_limits = (self._dm.rotor_speed_min_rad_s**2, self._dm.rotor_speed_max_rad_s**2)
        self._F = np.eye(N_STATES)
        self._F_flat = self._F.reshape(-1)  # view: writing it writes F
        self._last_stamp = {"position": -math.inf, "attitude": -math.inf}
        self._consecutive_gated = _kinds()
        self._gate_value = float(chi2.ppf(e.gate_probability, 3))
        self._Qcache: tuple[tuple[float, bool, bool], FloatArray] = ((-1.0, True, True), np.zeros((12, 12)))
        self._Qlast: tuple[float, bool, bool, FloatArray] = (-1.0, True, True, self._Qcache[1])
        self._thrust_known = True
        self._torques_known = True
        self._R = {
            "position": [e.pos_meas_var_m2] * 3,
            "velocity": [e.vel_meas_var_m2_s2] * 3,
            "attitude": [e.angle_meas_var_rad2] * 3,
            "rate": [e.rate_meas_var_rad2_s2] * 3,
        }
        self._R12 = np.array(self._R["position"] + self._R["velocity"] + self._R["attitude"] + self._R["rate"])
        self._R12_diag = np.diag(self._R12)
        self._R12_col = self._R12.reshape(N_STATES, 1).copy()
        self._S_buf = np.empty((N_STATES, N_STATES))
        self._pending: dict[int, list[float]] = {}  # first state index -> innovation (3), at the filter time
        self._sel_cache: dict[tuple[int, ...], tuple[NDArray[np.int64], FloatArray, FloatArray]] = {}
        self._use_filterpy_update = use_filterpy_update
        self.stats = EkfStats()

    # ----------------------------------------------------------------------------------------------- state
    @property
    def t_s(self) -> float:
        """Filter time, s."""
        return self._t

    @property
    def x(self) -> FloatArray:
        """State estimate (12,) (copy)."""
        self._flush()
        return self._kf.x[:, 0].copy()

    @property
    def covariance(self) -> FloatArray:
        """State covariance (12, 12) (copy)."""
        self._flush()
        return self._kf.P.copy()

    @property
    def measurement_variances(self) -> dict[str, list[float]]:
        """The diagonal R of each block (copy)."""
        return {k: list(v) for k, v in self._R.items()}

    def estimate(self) -> Estimate:
        """Current estimate as the controller's :class:`Estimate`."""
        self._flush()
        x = self._kf.x[:, 0].copy()  # one copy; the four vectors are views of it
        return Estimate(x[0:3], x[3:6], x[6:9], x[9:12])

    # ------------------------------------------------------------------------------------------- predict
    def _predict_x(self, _u: object) -> None:
        """filterpy's predict_x: nonlinear Euler step(s) of the mean; F written into the preallocated buffer."""
        kf = self._kf
        dt = self._dt_step
        u = self._u
        if self._tau > 0.0:  # mean over the step of the first-order-lagged input, then the lag's end value
            lam = math.exp(-dt / self._tau)
            f = self._tau / dt * (1.0 - lam)
            ue = self._u_eff
            u = [c + (e - c) * f for c, e in zip(self._u, ue, strict=True)]
            self._u_eff = [c + (e - c) * lam for c, e in zip(self._u, ue, strict=True)]
        n = max(1, math.ceil(dt / self._cfg.max_step_s - 1e-9))
        if n > 1:
            x_next, F = discrete_step(kf.x[:, 0], u, dt, self._dm, self._h_z, self._cfg.max_step_s)
            xn = x_next.tolist()
            kf.F = F
        else:
            xn, vals = _discrete(kf.x[:, 0].tolist(), u, dt, self._h_z, self._dm)
            self._F_flat[_F_FLAT] = vals
            kf.F = self._F
        xn[6] = (xn[6] + math.pi) % _TWO_PI - math.pi  # roll and yaw kept in [-pi, pi)
        xn[8] = (xn[8] + math.pi) % _TWO_PI - math.pi
        self._x_finite = math.isfinite(sum(xn))  # (for the guard that follows)
        kf.x = np.array(xn)[:, None]

    def set_input_model(self, thrust_known: bool = True, torques_known: bool = True) -> None:
        """Whether the commanded U1 / U2..U4 given to :meth:`predict_to` are what the vehicle applies.

        An unknown part (the vehicle's own controller flies: take-off, hold, ``--controller px4``; or its own
        attitude loop makes the torques: ``--output attitude``) is propagated as given (hover thrust / zero
        torque) but with the [ekf] ``*_unknown_input`` noise densities instead of the model-mismatch ones, so
        that the fused velocity / rates carry the motion and position / angles follow them (no bias injected
        by a wrong input model).
        """
        self._thrust_known, self._torques_known = bool(thrust_known), bool(torques_known)

    def _process_noise(self, dt: float) -> FloatArray:
        last = self._Qlast  # (dt, thrust known, torques known, Q): the previous step's, most often this one's
        if dt == last[0] and self._thrust_known is last[1] and self._torques_known is last[2]:
            return last[3]
        key = (round(dt, 9), self._thrust_known, self._torques_known)  # stamps jitter in the last bits
        if self._Qcache[0] != key:
            self._Qcache = (key, self._build_process_noise(dt))
        Q = self._Qcache[1]
        self._Qlast = (dt, self._thrust_known, self._torques_known, Q)
        return Q

    def _build_process_noise(self, dt: float) -> FloatArray:
        e = self._cfg
        qa = e.accel_noise_psd_m2_s3 if self._thrust_known else e.accel_noise_psd_unknown_input_m2_s3
        qw = e.ang_accel_noise_psd_rad2_s3 if self._torques_known else e.ang_accel_noise_psd_unknown_input_rad2_s3
        # piecewise-constant (per step) white acceleration: q/dt [h^2/2, h]^T [h^2/2, h] (rank 1, so a fused
        # velocity / rate corrects position / angle by the same acceleration: the trapezoid rule)
        b11, b12, b22 = dt**3 / 4.0, dt**2 / 2.0, dt
        Q = np.zeros((N_STATES, N_STATES))
        for i, qq in ((0, qa), (1, qa), (2, qa), (6, qw), (7, qw), (8, qw)):
            Q[i, i], Q[i, i + 3], Q[i + 3, i], Q[i + 3, i + 3] = qq * b11, qq * b12, qq * b12, qq * b22
        return Q

    def _rotor_momentum(self, u: list[float]) -> float:
        """h_z of the rotor speeds the input needs (inverse mixing, clamped), plain floats."""
        lo, hi = self._w2_limits
        u0, u1, u2, u3 = u
        h = 0.0
        for (r0, r1, r2, r3), s_i in self._inv_mix_spin:
            w2 = r0 * u0 + r1 * u1 + r2 * u2 + r3 * u3
            h += s_i * math.sqrt(lo if w2 < lo else hi if w2 > hi else w2)
        return self._dm.rotor_inertia_kg_m2 * h

    def predict_to(self, t_s: float, u: ArrayLike | None = None, _guard: bool = True) -> bool:
        """Propagate to time t_s (s) with the commanded input u = [U1 N, U2, U3, U4 N m] (held from now on).

        A non-finite u is ignored (the previous u is kept). Returns False if t_s is older than the filter
        time.
        """
        if u is not None:
            try:
                ul = [float(v) for v in (u.tolist() if isinstance(u, np.ndarray) else u)]
            except (TypeError, ValueError):
                ul = []
            if len(ul) == 4 and math.isfinite(ul[0] + ul[1] + ul[2] + ul[3]):
                if ul != self._u:
                    self._u = ul
                    self._h_z = self._rotor_momentum(ul) if self._dm.rotor_inertia_kg_m2 != 0.0 else 0.0
            else:
                self.stats.non_finite += 1
        if not t_s >= self._t:  # also False for nan
            return False
        dt = t_s - self._t
        if dt == 0.0:
            return True
        if not math.isfinite(dt):
            return False
        self._flush()
        kf = self._kf
        x_prev, P_prev = kf.x, kf.P  # predict rebinds both, no copy needed
        self._dt_step = dt
        kf.Q = self._process_noise(dt)
        kf.predict()
        self._t = float(t_s)
        if _guard:
            self._guard(x_prev, P_prev, self._x_finite)
        return True

    # -------------------------------------------------------------------------------------------- update
    def update_position(self, t_s: float, pos_ned_m: ArrayLike, vel_ned_m_s: ArrayLike | None = None) -> bool:
        """Fuse LOCAL_POSITION_NED: position (3,) m [+ velocity (3,) m/s] stamped t_s (s), sequentially.

        Returns True if accepted (at least one block); False if dropped (stale, duplicate, non-finite or gated;
        see :attr:`stats`).
        """
        return self._update_message("position", "velocity", t_s, pos_ned_m, vel_ned_m_s)

    def update_attitude(
        self, t_s: float, euler_rad: ArrayLike, rate_frd_rad_s: ArrayLike | None = None
    ) -> bool:
        """Fuse ATTITUDE: [phi, theta, psi] (3,) rad [+ body rates (3,) rad/s] stamped t_s (s), sequentially.

        Returns True if accepted (at least one block); False if dropped (stale, duplicate, non-finite or gated;
        see :attr:`stats`).
        """
        return self._update_message("attitude", "rate", t_s, euler_rad, rate_frd_rad_s)

    @staticmethod
    def _floats3(v: ArrayLike) -> list[float] | None:
        try:
            out = [float(a) for a in (v.tolist() if isinstance(v, np.ndarray) else v)]
        except (TypeError, ValueError):
            return None
        if len(out) != 3 or not math.isfinite(out[0] + out[1] + out[2]):
            return None
        return out

    def _update_message(
        self, kind: str, second: str, t_s: float, z1_in: ArrayLike, z2_in: ArrayLike | None
    ) -> bool:
        z1 = self._floats3(z1_in)
        z2 = None if z2_in is None else self._floats3(z2_in)
        if z1 is None or (z2_in is not None and z2 is None) or not math.isfinite(t_s):
            self.stats.non_finite += 1
            return False
        if t_s < self._t:
            self.stats.out_of_order += 1
            return False
        if t_s == self._last_stamp[kind]:
            self.stats.duplicate += 1
            return False
        self._last_stamp[kind] = t_s
        self.predict_to(t_s)  # (applies what is pending from an older stamp first)
        if not self._use_filterpy_update:
            ok = self._gate(kind, z1)
            if z2 is not None:
                ok = self._gate(second, z2) or ok
            return ok
        kf = self._kf
        x_prev, P_prev = kf.x, kf.P  # the block updates rebind both: no copies
        ok = self._block(kind, z1)
        if z2 is not None:
            ok = self._block(second, z2) or ok
        if kf.P is not P_prev:
            P = kf.P
            kf.P = 0.5 * (P + P.T)
            self._guard(x_prev, P_prev)
        return ok

    def _innovation(self, kind: str, z: list[float]) -> tuple[list[float], float]:
        """Innovation y (roll and yaw wrapped) of one 3-vector block at the filter time and its NIS (inf if S
        is singular or not positive); H selects states i0..i0+2, so S = P_block + R (symmetric), and the NIS
        y^T S^-1 y is taken as y^T adj(S) y / det(S), without forming S^-1."""
        kf = self._kf
        i0 = BLOCKS[kind]
        x0, x1, x2 = kf.x[i0:i0 + 3, 0].tolist()
        y = [z[0] - x0, z[1] - x1, z[2] - x2]
        if i0 == 6:  # attitude: roll and yaw residuals wrapped
            y[0] = (y[0] + math.pi) % _TWO_PI - math.pi
            y[2] = (y[2] + math.pi) % _TWO_PI - math.pi
        (a, b, c), (_, e, f), (_, _, i) = kf.P[i0:i0 + 3, i0:i0 + 3].tolist()
        r0, r1, r2 = self._R[kind]
        a += r0
        e += r1
        i += r2
        c00, c01, c02 = e * i - f * f, c * f - b * i, b * f - c * e
        det = a * c00 + b * c01 + c * c02
        if not det > 0.0:  # S is symmetric PD: a non-positive determinant is a broken covariance
            return y, math.inf
        y0, y1, y2 = y
        return y, (c00 * y0 * y0 + (a * i - c * c) * y1 * y1 + (a * e - b * b) * y2 * y2
                   + 2.0 * (c01 * y0 * y1 + c02 * y0 * y2 + (b * c - a * f) * y1 * y2)) / det  # fmt: skip

    def _gated(self, kind: str, nis: float) -> bool:
        """Count a gated block; after MAX_CONSECUTIVE_GATED in a row, re-open that block's covariance so the
        filter can accept the measurements again. True when ``nis`` fails the gate."""
        if nis <= self._gate_value:
            self._consecutive_gated[kind] = 0
            return False
        st = self.stats
        st.gated += 1
        st.gated_by[kind] += 1
        self._consecutive_gated[kind] += 1
        if self._consecutive_gated[kind] >= MAX_CONSECUTIVE_GATED:
            logger.warning("EKF: %d consecutive %s measurements gated; re-opening covariance",
                           MAX_CONSECUTIVE_GATED, kind)  # fmt: skip
            self._flush()
            i0 = BLOCKS[kind]
            P = self._kf.P.copy()
            P[i0:i0 + 3, i0:i0 + 3] += self._P0[i0:i0 + 3, i0:i0 + 3]
            self._kf.P = P
            self._consecutive_gated[kind] = 0
        return True

    def _gate(self, kind: str, z: list[float]) -> bool:
        """Innovation + chi-square gate of one 3-vector block at the filter time; an accepted block is queued
        for :meth:`_flush` (one joint Joseph update of everything measured at this stamp). False if gated."""
        i0 = BLOCKS[kind]
        pend = self._pending
        if pend and i0 in pend:  # (cannot happen: duplicates are dropped) keep the first
            return False
        y, nis = self._innovation(kind, z)
        if self._gated(kind, nis):
            return False
        self.stats.accepted[kind] += 1
        self.stats.nis_sum[kind] += nis
        pend[i0] = y
        return True

    def _flush(self) -> None:
        """Fuse the queued blocks (all measured at the filter time) in one Joseph update,
        ``P = (I - K H) P (I - K H)^T + K R K^T``, H selecting the measured states. With R block diagonal this
        equals the sequential 3-vector updates (the per-block NIS and gates above use each block's own
        innovation covariance); with all four blocks H = I and every product is a dense 12x12 one."""
        pend = self._pending
        if not pend:
            return
        kf = self._kf
        x_prev, P = kf.x, kf.P
        keys = tuple(sorted(pend))
        y = np.array(pend[0] + pend[3] + pend[6] + pend[9] if keys == _ALL_BLOCKS else
                     [v for k in keys for v in pend[k]])[:, None]  # fmt: skip
        pend.clear()
        if keys == _ALL_BLOCKS:
            # H = I: K = P S^-1 (S = P + R), and the Joseph form equals (I - K) P = R S^-1 P (I - K = R S^-1)
            # = (P^-1 + R^-1)^-1; one Cholesky solve X = S^-1 P gives K = X^T and P+ = R X (R diagonal: a row
            # scaling). A non-PD S gives nan, which the guard repairs.
            S = self._S_buf
            np.add(P, self._R12_diag, out=S)
            X = _solve_spd(S, P)
            kf.x = x_prev + X.T @ y
            X *= self._R12_col
            Pn = X
        else:
            idx, r, rd = self._sel_cache.get(keys) or self._selection(keys)
            HP = P[idx, :]  # (m, 12) = H P
            X = _solve(HP[:, idx] + rd, HP)  # S^-1 H P, so K = X^T (P, S symmetric)
            kf.x = x_prev + X.T @ y
            Pn = P - X.T @ HP  # (I - K H) P, = the Joseph form for the optimal K
        if 6 in keys:
            _wrap_angles(kf.x)
        Pn += Pn.T  # symmetrise (numpy buffers the overlapping transpose)
        Pn *= 0.5
        kf.P = Pn
        self._guard(x_prev, P)

    def _selection(self, keys: tuple[int, ...]) -> tuple[NDArray[np.int64], FloatArray, FloatArray]:
        inv = {v: k for k, v in BLOCKS.items()}
        idx = np.array([i for k in keys for i in range(k, k + 3)])
        r = np.array([v for k in keys for v in self._R[inv[k]]])
        self._sel_cache[keys] = (idx, r, np.diag(r))
        return self._sel_cache[keys]

    def _block(self, kind: str, z: list[float]) -> bool:
        """One 3-vector update of states i0..i0+2 (H = selection) through filterpy's
        ``ExtendedKalmanFilter.update`` (Joseph form); the ``use_filterpy_update`` path. False if gated."""
        kf = self._kf
        i0 = BLOCKS[kind]
        sl = slice(i0, i0 + 3)
        y, nis = self._innovation(kind, z)
        if self._gated(kind, nis):
            return False
        self.stats.accepted[kind] += 1
        self.stats.nis_sum[kind] += nis
        H = np.zeros((3, N_STATES))
        H[(0, 1, 2), (i0, i0 + 1, i0 + 2)] = 1.0
        yc = np.array(y)[:, None]
        kf.update(
            np.array(z)[:, None],  # (m, 1) column: a flat z would broadcast silently
            HJacobian=lambda _x: H,
            Hx=lambda xx: xx[sl],
            R=np.diag(self._R[kind]),
            residual=lambda _z, _hx: yc,
        )
        if kind == "attitude":
            _wrap_angles(kf.x)
        return True

    def _guard(self, x_prev: FloatArray, P_prev: FloatArray, x_finite: bool | None = None) -> None:
        """Keep x finite and P's diagonal positive (repair and count otherwise), and every variance below
        :data:`VARIANCE_CAP_FACTOR` x its initial value: a state driven far by a wrong input (e.g. pitch near
        90 deg, where the Euler kinematics are singular) would otherwise grow P to ~1e13 and lose positive
        definiteness to rounding. The cap scales rows and columns together (P -> D P D, D diagonal <= 1), which
        keeps P symmetric positive definite. ``x_finite``: whether x is finite, if the caller already knows
        (None: checked here)."""
        kf = self._kf
        P = kf.P
        d = P.diagonal().tolist()
        if x_finite is None:
            x_finite = math.isfinite(float(kf.x.sum()))
        # (a non-finite entry of F P F^T + Q or of the update's R S^-1 P reaches the diagonal too: an inf in a
        # row of F gives F_ik^2 P_kk there, a singular S a nan solve; so the diagonal stands for all of P)
        if not (x_finite and math.isfinite(sum(d)) and min(d) > 0.0):
            self.stats.covariance_repairs += 1
            logger.warning(
                "EKF: non-finite or non-PSD result repaired (state restored, covariance re-opened)"
            )
            kf.x = x_prev
            kf.P = 0.5 * (P_prev + P_prev.T) + self._P0
            return
        cap = self._var_cap
        if max(d) > self._var_cap_min and any(di > ci for di, ci in zip(d, cap, strict=True)):
            self.stats.covariance_capped += 1
            sc = np.array([min(1.0, math.sqrt(ci / di)) for di, ci in zip(d, cap, strict=True)])
            kf.P = _condition(P * np.outer(sc, sc))
