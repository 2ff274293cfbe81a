"""12-state EKF for the quadrotor on filterpy's ExtendedKalmanFilter (paper's last section, PAPER.md "EKF").

State ``x = [pos_ned_m (3), vel_ned_m_s (3), phi, theta, psi (rad), p, q, r (rad/s, FRD)]``.
Process model = the plant equations driven by the commanded ``u = [U1 (N), U2, U3, U4 (N m)]``:

* ``m a = [0, 0, m g] + R(phi, theta, psi) [0, 0, -U1]`` (NED, full nonlinear, PAPER.md "Plant");
* exact ZYX Euler kinematics (not the paper's small-angle phi' = p);
* Euler's equations with the rotor momentum h_z (offboard.lqt docstring; h_z from the inverse mixing of u).

Discretised by explicit Euler sub-steps of at most ``max_step_s``; the transition Jacobian is the exact
Jacobian of that discrete map, ``F = prod (I + h A(x_k))`` with the ANALYTIC continuous Jacobian A at the
current estimate (not "around the equilibrium" as the paper says). Process noise: white acceleration and white
angular acceleration (per-axis [pos, vel] and [angle, rate] blocks ``q [[h^3/3, h^2/2], [h^2/2, h]]``).

Measurements are fused one after the other as they arrive, each stamped (s, from time_boot_ms):
position (+ velocity) from LOCAL_POSITION_NED, Euler angles (+ body rates) from ATTITUDE. Stamps older than
the
filter time, duplicated stamps, non-finite values and chi-square-gated outliers are dropped and counted in
:attr:`QuadEkf.stats`. The yaw residual is wrapped. z is always passed to filterpy as an (m, 1) column.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from numpy.typing import ArrayLike, NDArray
from scipy.stats import chi2

from offboard.config import DesignModel, OffboardConfig
from offboard.controller import Estimate
from offboard.frames import wrap_pi
from offboard.lqt import mixing_matrix, rotor_momentum_z, rotor_speeds_from_wrench

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)

N_STATES = 12
_DIAG = np.diag_indices(N_STATES)
#: consecutive gated measurements of one kind after which the filter re-opens the covariance of those states
MAX_CONSECUTIVE_GATED = 50


def process_derivative(x: FloatArray, u: FloatArray, model: DesignModel, h_z: float = 0.0) -> FloatArray:
    """Continuous-time xdot (12,) of the design model for state x (12,) and input u = [U1, U2, U3, U4]."""
    phi, th, psi, p, q, r = (float(v) for v in x[6:12])
    u1, u2, u3, u4 = (float(v) for v in u)
    ixx, iyy, izz = model.ixx_kg_m2, model.iyy_kg_m2, model.izz_kg_m2
    cf, sf, ct, st, cp, sp = (
        math.cos(phi),
        math.sin(phi),
        math.cos(th),
        math.sin(th),
        math.cos(psi),
        math.sin(psi),
    )
    ct = math.copysign(max(abs(ct), 1e-6), ct)
    k = u1 / model.mass_kg
    w = q * sf + r * cf
    xd = np.empty(N_STATES)
    xd[0:3] = x[3:6]
    xd[3] = -(cp * st * cf + sp * sf) * k
    xd[4] = -(sp * st * cf - cp * sf) * k
    xd[5] = model.gravity_m_s2 - ct * cf * k
    xd[6] = p + w * st / ct
    xd[7] = q * cf - r * sf
    xd[8] = w / ct
    xd[9] = ((iyy - izz) * q * r - q * h_z + u2) / ixx
    xd[10] = ((izz - ixx) * p * r + p * h_z + u3) / iyy
    xd[11] = ((ixx - iyy) * p * q + u4) / izz
    return xd


def process_jacobian(x: FloatArray, u: FloatArray, model: DesignModel, h_z: float = 0.0) -> FloatArray:
    """Analytic d(xdot)/dx (12, 12) of :func:`process_derivative` at (x, u)."""
    phi, th, psi, p, q, r = (float(v) for v in x[6:12])
    ixx, iyy, izz = model.ixx_kg_m2, model.iyy_kg_m2, model.izz_kg_m2
    cf, sf, ct, st, cp, sp = (
        math.cos(phi),
        math.sin(phi),
        math.cos(th),
        math.sin(th),
        math.cos(psi),
        math.sin(psi),
    )
    ct = math.copysign(max(abs(ct), 1e-6), ct)
    k = float(u[0]) / model.mass_kg
    A = np.zeros((N_STATES, N_STATES))
    A[0, 3] = A[1, 4] = A[2, 5] = 1.0
    # d(-k R e3)/d(phi, theta, psi)
    A[3, 6] = -k * (-cp * st * sf + sp * cf)
    A[3, 7] = -k * (cp * ct * cf)
    A[3, 8] = -k * (-sp * st * cf + cp * sf)
    A[4, 6] = -k * (-sp * st * sf - cp * cf)
    A[4, 7] = -k * (sp * ct * cf)
    A[4, 8] = -k * (cp * st * cf + sp * sf)
    A[5, 6] = k * ct * sf
    A[5, 7] = k * st * cf
    w = q * sf + r * cf
    wphi = q * cf - r * sf  # dw/dphi
    tt = st / ct
    A[6, 6] = wphi * tt
    A[6, 7] = w / (ct * ct)
    A[6, 9], A[6, 10], A[6, 11] = 1.0, sf * tt, cf * tt
    A[7, 6] = -q * sf - r * cf
    A[7, 10], A[7, 11] = cf, -sf
    A[8, 6] = wphi / ct
    A[8, 7] = w * st / (ct * ct)
    A[8, 10], A[8, 11] = sf / ct, cf / ct
    A[9, 10] = ((iyy - izz) * r - h_z) / ixx
    A[9, 11] = (iyy - izz) * q / ixx
    A[10, 9] = ((izz - ixx) * r + h_z) / iyy
    A[10, 11] = (izz - ixx) * p / iyy
    A[11, 9] = (ixx - iyy) * q / izz
    A[11, 10] = (ixx - iyy) * p / izz
    return A


def discrete_step(
    x: FloatArray, u: FloatArray, dt_s: float, model: DesignModel, h_z: float = 0.0, max_step_s: float = 0.005
) -> tuple[FloatArray, FloatArray]:
    """Propagate x (12,) by dt_s with Euler sub-steps; returns (x_next (12,), F (12, 12) = d x_next / d x)."""
    n = max(1, math.ceil(dt_s / max_step_s - 1e-9))
    h = dt_s / n
    x = np.asarray(x, dtype=float)
    F = None
    for _ in range(n):
        Fk = process_jacobian(x, u, model, h_z)
        Fk *= h
        Fk[_DIAG] += 1.0
        x = x + h * process_derivative(x, u, model, h_z)
        F = Fk if F is None else Fk @ F
    return x, F


def _inv3(S: FloatArray) -> FloatArray:
    """Inverse of a 3x3 matrix by cofactors (faster than numpy.linalg.inv at this size); nan if singular."""
    (a, b, c), (d, e, f), (g, h, i) = S.tolist()
    A, B, C = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * A + b * B + c * C
    if det == 0.0:
        return np.full((3, 3), math.nan)
    r = 1.0 / det
    return np.array(
        [
            [A * r, (c * h - b * i) * r, (b * f - c * e) * r],
            [B * r, (a * i - c * g) * r, (c * d - a * f) * r],
            [C * r, (b * g - a * h) * r, (a * e - b * d) * r],
        ]
    )


@dataclass
class EkfStats:
    """Counters of everything the filter dropped or repaired."""

    accepted: dict[str, int] = field(default_factory=lambda: {"position": 0, "attitude": 0})
    out_of_order: int = 0
    duplicate: int = 0
    non_finite: int = 0
    gated: int = 0
    covariance_repairs: int = 0
    nis_sum: dict[str, float] = field(default_factory=lambda: {"position": 0.0, "attitude": 0.0})

    def nis_mean(self, kind: str) -> float:
        """Running mean NIS of accepted measurements of ``kind`` ('position' or 'attitude'); nan if none."""
        n = self.accepted[kind]
        return self.nis_sum[kind] / n if n else math.nan


class _Filter(ExtendedKalmanFilter):
    """filterpy EKF whose prior mean is the nonlinear discrete step (F set in the same call)."""

    step_fn = None  # set per instance: (x, u) -> (x_next, F)

    def predict_x(self, u: FloatArray = 0) -> None:  # type: ignore[override]
        x_next, F = self.step_fn(self.x[:, 0], u)
        self.x = x_next[:, None]
        self.F = F


class QuadEkf:
    """The EKF core (pure: time is an argument, no I/O).

    Args:
        config: offboard configuration ([design_model], [ekf]).
        x0: initial state (12,); default hover at the origin.
        t0_s: filter time of x0, s.
        use_filterpy_update: fuse through ``ExtendedKalmanFilter.update`` (Joseph form, slower) instead of the
            equivalent selection-matrix fast path (same gain; covariance in the simple form, then
            symmetrised).
            Prediction always goes through filterpy's ``predict`` with the nonlinear ``predict_x``.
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
        self._kf.step_fn = self._step
        self._kf.x = (
            np.zeros((N_STATES, 1)) if x0 is None else np.asarray(x0, dtype=float).reshape(N_STATES, 1)
        )
        std = [e.init_pos_std_m] * 3 + [e.init_vel_std_m_s] * 3 + [e.init_angle_std_rad] * 3
        self._P0 = np.diag(np.square(std + [e.init_rate_std_rad_s] * 3))
        self._kf.P = self._P0.copy()
        self._t = float(t0_s)
        self._dt_step = 0.0
        self._u = np.array([self._dm.mass_kg * self._dm.gravity_m_s2, 0.0, 0.0, 0.0])
        self._h_z = 0.0
        self._inv_mix = np.linalg.inv(
            mixing_matrix(self._dm.arm_length_m, self._dm.thrust_coeff_n_s2, self._dm.drag_coeff_n_m_s2)
        )
        self._last_stamp = {"position": -math.inf, "attitude": -math.inf}
        self._consecutive_gated = {"position": 0, "attitude": 0}
        self._gate = {m: float(chi2.ppf(e.gate_probability, m)) for m in (3, 6)}
        self._Qcache: tuple[float, FloatArray] = (-1.0, np.zeros((N_STATES, N_STATES)))
        self._R_pos = np.diag([e.pos_meas_var_m2] * 3)
        self._R_att = np.diag([e.angle_meas_var_rad2] * 3)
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
        return self._kf.x[:, 0].copy()

    @property
    def covariance(self) -> FloatArray:
        """State covariance (12, 12) (copy)."""
        return self._kf.P.copy()

    def estimate(self) -> Estimate:
        """Current estimate as the controller's :class:`Estimate`."""
        x = self._kf.x[:, 0]
        return Estimate(x[0:3].copy(), x[3:6].copy(), x[6:9].copy(), x[9:12].copy())

    # ------------------------------------------------------------------------------------------- predict
    def _step(self, x: FloatArray, u: FloatArray) -> tuple[FloatArray, FloatArray]:
        return discrete_step(x, u, self._dt_step, self._dm, self._h_z, self._cfg.max_step_s)

    def _process_noise(self, dt: float) -> FloatArray:
        if self._Qcache[0] == dt:
            return self._Qcache[1]
        Q = np.zeros((N_STATES, N_STATES))
        blk = np.array([[dt**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, dt]])
        for i in range(3):
            Q[np.ix_([i, i + 3], [i, i + 3])] = self._cfg.accel_noise_psd_m2_s3 * blk
            Q[np.ix_([i + 6, i + 9], [i + 6, i + 9])] = self._cfg.ang_accel_noise_psd_rad2_s3 * blk
        self._Qcache = (dt, Q)
        return Q

    def predict_to(self, t_s: float, u: ArrayLike | None = None) -> bool:
        """Propagate to time t_s (s) with the commanded input u = [U1 N, U2, U3, U4 N m] (held from now on).

        A non-finite u is ignored (the previous u is kept). Returns False if t_s is older than the filter
        time.
        """
        if u is not None:
            ua = np.asarray(u, dtype=float)
            if ua.shape == (4,) and all(map(math.isfinite, ua.tolist())):
                self._u = ua.copy()
                om, _ = rotor_speeds_from_wrench(ua[0], ua[1:], self._dm, self._inv_mix)
                self._h_z = rotor_momentum_z(om, self._dm.rotor_inertia_kg_m2)
            else:
                self.stats.non_finite += 1
        if not math.isfinite(t_s) or t_s < self._t:
            return False
        dt = t_s - self._t
        if dt == 0.0:
            return True
        x_prev, P_prev = self._kf.x, self._kf.P  # predict rebinds both, no copy needed
        self._dt_step = dt
        self._kf.Q = self._process_noise(dt)
        self._kf.predict(self._u)
        self._t = float(t_s)
        self._kf.x[8, 0] = wrap_pi(float(self._kf.x[8, 0]))
        self._guard(x_prev, P_prev)
        return True

    # -------------------------------------------------------------------------------------------- update
    def update_position(self, t_s: float, pos_ned_m: ArrayLike, vel_ned_m_s: ArrayLike | None = None) -> bool:
        """Fuse LOCAL_POSITION_NED: position (3,) m [+ velocity (3,) m/s] stamped t_s (s).

        Returns True if accepted; False if dropped (stale, duplicate, non-finite or gated; see :attr:`stats`).
        """
        e = self._cfg
        if vel_ned_m_s is None:
            return self._update("position", t_s, pos_ned_m, 0, self._R_pos, None)
        z = np.concatenate([np.ravel(pos_ned_m), np.ravel(vel_ned_m_s)]).astype(float)
        return self._update(
            "position", t_s, z, 0, np.diag([e.pos_meas_var_m2] * 3 + [e.vel_meas_var_m2_s2] * 3), None
        )

    def update_attitude(
        self, t_s: float, euler_rad: ArrayLike, rate_frd_rad_s: ArrayLike | None = None
    ) -> bool:
        """Fuse ATTITUDE: [phi, theta, psi] (3,) rad [+ body rates (3,) rad/s] stamped t_s (s).

        Returns True if accepted; False if dropped (stale, duplicate, non-finite or gated; see :attr:`stats`).
        """
        e = self._cfg
        if rate_frd_rad_s is None:
            return self._update("attitude", t_s, euler_rad, 6, self._R_att, 2)
        z = np.concatenate([np.ravel(euler_rad), np.ravel(rate_frd_rad_s)]).astype(float)
        R = np.diag([e.angle_meas_var_rad2] * 3 + [e.rate_meas_var_rad2_s2] * 3)
        return self._update("attitude", t_s, z, 6, R, 2)

    def _update(
        self, kind: str, t_s: float, z_in: ArrayLike, i0: int, R: FloatArray, yaw_row: int | None
    ) -> bool:
        """Sequential update of the contiguous states i0 .. i0+m-1 (H is a selection matrix)."""
        z = np.asarray(z_in, dtype=float).reshape(-1)
        m = R.shape[0]
        if z.shape != (m,) or not (math.isfinite(t_s) and all(map(math.isfinite, z.tolist()))):
            self.stats.non_finite += 1
            return False
        if t_s < self._t:
            self.stats.out_of_order += 1
            return False
        if t_s == self._last_stamp[kind]:
            self.stats.duplicate += 1
            return False
        self._last_stamp[kind] = t_s
        self.predict_to(t_s)
        sl = slice(i0, i0 + m)
        kf = self._kf
        y = z - kf.x[sl, 0]
        if yaw_row is not None:
            y[yaw_row] = (y[yaw_row] + math.pi) % (2.0 * math.pi) - math.pi
        S = kf.P[sl, sl] + R
        Si = _inv3(S) if m == 3 else np.linalg.inv(S)
        nis = float(y @ Si @ y)
        if not nis <= self._gate[m]:
            self.stats.gated += 1
            self._consecutive_gated[kind] += 1
            if self._consecutive_gated[kind] >= MAX_CONSECUTIVE_GATED:
                logger.warning("EKF: %d consecutive %s measurements gated; re-opening covariance", m, kind)
                kf.P[sl, sl] += self._P0[sl, sl]
                self._consecutive_gated[kind] = 0
            return False
        self._consecutive_gated[kind] = 0
        self.stats.accepted[kind] += 1
        self.stats.nis_sum[kind] += nis
        x_prev, P_prev = kf.x.copy(), kf.P.copy()
        if self._use_filterpy_update:
            H = np.zeros((m, N_STATES))
            H[np.arange(m), np.arange(i0, i0 + m)] = 1.0
            kf.update(
                z[:, None],  # (m, 1) column: a flat z would broadcast silently
                HJacobian=lambda _x: H,
                Hx=lambda xx: xx[sl],
                R=R,
                residual=lambda _z, _hx: y[:, None],
            )
        else:
            PHt = kf.P[:, sl]
            K = PHt @ Si
            kf.x += (K @ y)[:, None]
            kf.P = kf.P - K @ PHt.T
        kf.x[8, 0] = (kf.x[8, 0] + math.pi) % (2.0 * math.pi) - math.pi
        self._guard(x_prev, P_prev)
        return True

    def _guard(self, x_prev: FloatArray, P_prev: FloatArray) -> None:
        """Keep x finite and P symmetric positive-definite; repair (and count) otherwise."""
        kf = self._kf
        P = kf.P
        P = 0.5 * (P + P.T)
        if not (math.isfinite(float(P.sum()) + float(kf.x.sum())) and min(P.diagonal().tolist()) > 0.0):
            self.stats.covariance_repairs += 1
            logger.warning(
                "EKF: non-finite or non-PSD result repaired (state restored, covariance re-opened)"
            )
            kf.x = x_prev
            P = 0.5 * (P_prev + P_prev.T) + self._P0
        kf.P = P
