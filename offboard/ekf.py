"""12-state EKF of the quadrotor on filterpy's ExtendedKalmanFilter (the paper's last section, docs/paper.md
"EKF").

The model (state, input, equations, Jacobian, discretisation) is :mod:`offboard.ekf_model`; the gate, the
covariance repair and cap and the angle wrapping are :mod:`offboard.ekf_guards`. This module is the filter:

* **predict** (:meth:`QuadEkf.predict_to`): filterpy's ``predict`` with the design model's nonlinear discrete
  step as the prior mean and its exact Jacobian as F (``P = F P F^T + Q``). Process noise: white acceleration
  and white angular acceleration held over each step (per axis ``q [[h^3/4, h^2/2], [h^2/2, h]]`` on
  [position, velocity] and [angle, rate], the "discrete white noise acceleration" model), with one density
  pair while the commanded input is what the vehicle applies and a larger pair while it is not
  (:meth:`QuadEkf.set_input_model`). With the design model's ``motor_time_constant_s`` > 0 the commanded input
  reaches the plant through a first-order lag; the filter propagates with the lagged input's mean over each
  step. With ``[ekf] disturbance_accel_psd_m2_s5`` > 0 the state has 3 more entries, an unmodelled NED
  acceleration (wind, a wrong mass) as a random walk (:func:`offboard.ekf_model.augmented_step`), which the
  NLQT cancels (:meth:`QuadEkf.feedforward`). :meth:`QuadEkf.predict_to` and :meth:`QuadEkf.mean_at` share
  one propagation step. (About 450 lines, over the 400-line guide: the filter's predict, update and its
  bookkeeping read best together; the model and the guards are their own modules.)
* **update** (:meth:`QuadEkf.update`): the 3-vector blocks measured at one stamp (time_boot_ms of
  LOCAL_POSITION_NED: position [+ velocity]; of ATTITUDE: Euler angles [+ body rates]; the estimator front-end
  gathers the two messages of a stamp). Each block is gated on its own innovation covariance; the accepted
  blocks are fused in ONE update (:meth:`QuadEkf._fuse`, H selecting the measured states). Stamps older than
  the filter time, a repeated stamp and non-finite values are dropped and counted (:class:`EkfStats`).

Reading the filter (:attr:`QuadEkf.x`, :attr:`QuadEkf.covariance`, :meth:`QuadEkf.estimate`) never changes it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from numpy.typing import ArrayLike, NDArray

from offboard.config import DesignModel, OffboardConfig
from offboard.controller import Estimate
from offboard.ekf_guards import (
    ChiSquareGate,
    CovarianceGuard,
    GuardResult,
    innovation,
    nis,
    solve_spd,
    upper_triangle,
    wrap_state_angles,
)
from offboard.ekf_model import (
    DIST,
    N_DISTURBANCE,
    N_STATES,
    augmented_step,
    disturbance_feedforward,
    lagged_input,
    propagate_mean,
    tilt_balance,
)
from offboard.lqt import Mixer

FloatArray = NDArray[np.float64]

#: the 3-vector measurement blocks: name -> first state index (H selects states i0 .. i0+2)
BLOCKS = {"position": 0, "velocity": 3, "attitude": 6, "rate": 9}
BLOCK_STATES = {k: np.arange(i0, i0 + 3) for k, i0 in BLOCKS.items()}


@dataclass
class EkfStats:
    """Counters of everything the filter dropped or repaired. ``accepted`` / ``nis_sum`` / ``gated_by`` are per
    3-vector block ('position', 'velocity', 'attitude' (angles), 'rate')."""

    accepted: dict[str, int] = field(default_factory=lambda: dict.fromkeys(BLOCKS, 0))
    out_of_order: int = 0
    duplicate: int = 0
    non_finite: int = 0
    gated: int = 0
    gated_by: dict[str, int] = field(default_factory=lambda: dict.fromkeys(BLOCKS, 0))
    covariance_repairs: int = 0
    covariance_capped: int = 0
    nis_sum: dict[str, float] = field(default_factory=lambda: dict.fromkeys(BLOCKS, 0.0))

    def nis_mean(self, kind: str) -> float:
        """Running mean NIS (3 dof) of accepted measurements of block ``kind``; nan if none."""
        n = self.accepted[kind]
        return self.nis_sum[kind] / n if n else math.nan


class _Step(NamedTuple):
    """What one predict integrates: dt_s (s), the (lag-averaged) input u (4), the rotor momentum h_z, a known
    additive acceleration (NED, m/s^2; None: none)."""

    dt_s: float
    u: list[float]
    h_z: float
    accel_ned_m_s2: tuple[float, float, float] | None = None


class _DesignModelFilter(ExtendedKalmanFilter):
    """filterpy's EKF whose prior mean is the design model's nonlinear discrete step (F computed with it)."""

    def __init__(self, model: DesignModel, max_step_s: float, n_states: int = N_STATES) -> None:
        super().__init__(dim_x=n_states, dim_z=3)
        self.model = model
        self.max_step_s = max_step_s

    def predict_x(self, u: _Step) -> None:  # type: ignore[override]
        x_next, self.F = augmented_step(self.x[:, 0], u.u, u.dt_s, self.model, u.h_z, self.max_step_s,
                                        u.accel_ned_m_s2)  # fmt: skip
        wrap_state_angles(x_next)
        self.x = x_next[:, None]


def _floats4(v: ArrayLike) -> list[float] | None:
    """A finite 4-vector (an input U1..U4) as floats, else None."""
    try:
        a, b, c, d = v.tolist() if isinstance(v, np.ndarray) else v
        out = [float(a), float(b), float(c), float(d)]
    except (TypeError, ValueError):  # (not four numbers)
        return None
    return out if math.isfinite(out[0] + out[1] + out[2] + out[3]) else None


def _floats3(v: ArrayLike) -> list[float] | None:
    """A finite 3-vector as floats, else None."""
    try:
        a, b, c = v.tolist() if isinstance(v, np.ndarray) else v
        out = [float(a), float(b), float(c)]
    except (TypeError, ValueError):  # (not three numbers)
        return None
    return out if math.isfinite(out[0] + out[1] + out[2]) else None


class QuadEkf:
    """The EKF core (pure: time is an argument, no I/O). Module docstring.

    Args:
        config: offboard configuration ([design_model], [ekf]).
        x0: initial state (12,); default hover at the origin.
        t0_s: filter time of x0, s.
        covariance0: initial covariance (12, 12); default diagonal from the [ekf] init_*_std (which the guards'
            repair and variance cap always use).
    """

    def __init__(self, config: OffboardConfig, x0: ArrayLike | None = None, t0_s: float = 0.0,
                 covariance0: ArrayLike | None = None) -> None:  # fmt: skip
        dm, e = config.design_model, config.ekf
        self._dm, self._cfg = dm, e
        #: 12, or 15 with the disturbance states ([ekf] disturbance_accel_psd_m2_s5 > 0; offboard.ekf_model.DIST)
        self.n_states = n = N_STATES + (N_DISTURBANCE if e.disturbance_accel_psd_m2_s5 > 0.0 else 0)
        self._kf = _DesignModelFilter(dm, e.max_step_s, n)
        x = np.zeros(n)
        if x0 is not None:
            x0a = np.asarray(x0, dtype=float).reshape(-1)
            x[:x0a.size] = x0a  # (a 12-state x0: the disturbance starts at 0)
        self._kf.x = x[:, None]
        std = [e.init_pos_std_m] * 3 + [e.init_vel_std_m_s] * 3 + [e.init_angle_std_rad] * 3 + \
            [e.init_rate_std_rad_s] * 3 + [e.init_disturbance_std_m_s2] * (n - N_STATES)  # fmt: skip
        P0 = np.diag(np.square(std))
        self._P0 = P0
        self._kf.P = P0.copy() if covariance0 is None else np.array(covariance0, dtype=float).reshape(n, n)
        self._gate = ChiSquareGate(e.gate_probability, tuple(BLOCKS))
        self._guard = CovarianceGuard(P0)
        self._R = {
            "position": [e.pos_meas_var_m2] * 3,
            "velocity": [e.vel_meas_var_m2_s2] * 3,
            "attitude": [e.angle_meas_var_rad2] * 3,
            "rate": [e.rate_meas_var_rad2_s2] * 3,
        }
        self._R_full = np.diag([v for k in BLOCKS for v in self._R[k]])
        self._R_column = self._R_full.diagonal()[:, None].copy()  # (12, 1): R's diagonal, to scale rows by
        #: where the four blocks' upper triangles (nis's six entries each, in BLOCKS order) are in the flat P: one
        #: gather per update instead of a slice and a list per block
        self._upper = np.array([upper_triangle(i0, n) for i0 in BLOCKS.values()]).reshape(-1)
        self._t = float(t0_s)
        hover = [dm.mass_kg * dm.gravity_m_s2, 0.0, 0.0, 0.0]
        self._u = list(hover)  # commanded
        self._u_lagged = list(hover)  # after the modelled motor lag
        self._h_z = 0.0
        self._mixer = Mixer(dm)
        self._thrust_known = True
        self._torques_known = True
        self._q_parts = {(tk, qk): self._noise_parts(tk, qk) for tk in (True, False) for qk in (True, False)}
        self._last_stamp = dict.fromkeys(BLOCKS, -math.inf)
        self.stats = EkfStats()
        #: a known additive acceleration (NED, m/s^2) the prediction adds (the NLQT's disturbance estimate,
        #: :mod:`offboard.disturbance`); None: none
        self.external_accel_ned_m_s2: tuple[float, float, float] | None = None

    # ----------------------------------------------------------------------------------------------- state
    @property
    def t_s(self) -> float:
        """Filter time, s."""
        return self._t

    @property
    def x(self) -> FloatArray:
        """State estimate (n_states,) (a copy)."""
        return self._kf.x[:, 0].copy()

    @property
    def covariance(self) -> FloatArray:
        """State covariance (n_states, n_states) (a copy)."""
        return self._kf.P.copy()

    @property
    def disturbance_ned_m_s2(self) -> FloatArray | None:
        """The disturbance states' estimate (3,) (NED, m/s^2; a copy), None without them."""
        return self._kf.x[DIST, 0].copy() if self.n_states > N_STATES else None

    @property
    def measurement_variances(self) -> dict[str, list[float]]:
        """The diagonal R of each block (a copy)."""
        return {k: list(v) for k, v in self._R.items()}

    def estimate(self) -> Estimate:
        """The current estimate as the controller's :class:`Estimate` (one copy of x; the four vectors view it)."""
        x = self._kf.x[:, 0].copy()
        return Estimate(x[0:3], x[3:6], x[6:9], x[9:12], None if self.n_states == N_STATES else self.feedforward(x))

    def feedforward(self, x: FloatArray) -> FloatArray | None:
        """For a state x (n_states,): what the NLQT cancels, the disturbance states plus the model's drag (3, NED,
        m/s^2; :func:`offboard.ekf_model.disturbance_feedforward`); None without the disturbance states."""
        return None if self.n_states == N_STATES else np.array(disturbance_feedforward(x, self._dm))

    # ------------------------------------------------------------------------------------------- predict
    def set_input_model(self, thrust_known: bool = True, torques_known: bool = True) -> None:
        """Whether the commanded U1 / U2..U4 given to :meth:`predict_to` are what the vehicle applies.

        An unknown part (the vehicle's own controller flies: take-off, hold, ``--controller px4``; or its own
        attitude loop makes the torques: ``--output attitude``) is propagated as given (hover thrust / zero
        torque) but with the [ekf] ``*_unknown_input`` noise densities instead of the model-mismatch ones, so
        that the fused velocity / rates carry the motion and position / angles follow them (no bias injected
        by a wrong input model).
        """
        self._thrust_known, self._torques_known = bool(thrust_known), bool(torques_known)

    def process_noise(self, dt_s: float) -> FloatArray:
        """Q (12, 12) of one step of dt_s: per axis q [[h^3/4, h^2/2], [h^2/2, h]] on [position, velocity] and
        [angle, rate] (rank one: a fused velocity / rate corrects position / angle by the same acceleration). Q is
        linear in the three powers of dt: ``dt^3/4 M11 + dt^2/2 M12 + dt M22``, the M's (the noise densities at
        their places) fixed by the input model (:meth:`set_input_model`); the sum is one product with the M's
        stacked as rows (3, 144)."""
        parts = self._q_parts[(self._thrust_known, self._torques_known)]
        return np.dot((dt_s**3 / 4.0, dt_s**2 / 2.0, dt_s), parts).reshape(self.n_states, self.n_states)

    def _noise_parts(self, thrust_known: bool, torques_known: bool) -> FloatArray:
        """The M11, M12, M22 of :meth:`process_noise` for one input model, as the rows of a (3, 144) array."""
        e = self._cfg
        qa = e.accel_noise_psd_m2_s3 if thrust_known else e.accel_noise_psd_unknown_input_m2_s3
        qw = e.ang_accel_noise_psd_rad2_s3 if torques_known else e.ang_accel_noise_psd_unknown_input_rad2_s3
        n = self.n_states
        m11, m12, m22 = np.zeros((3, n, n))
        for i, q in ((0, qa), (1, qa), (2, qa), (6, qw), (7, qw), (8, qw)):
            m11[i, i], m12[i, i + 3], m12[i + 3, i], m22[i + 3, i + 3] = q, q, q, q
        for i in range(N_STATES, n):  # the disturbance states: a random walk
            m22[i, i] = e.disturbance_accel_psd_m2_s5
        return np.stack([m11, m12, m22]).reshape(3, n * n)

    def _set_input(self, u: ArrayLike) -> None:
        """Hold a new commanded input (a non-finite one is counted and ignored); h_z from its rotor speeds."""
        ul = _floats4(u)
        if ul is None:
            self.stats.non_finite += 1
            return
        if ul != self._u:
            self._u = ul
            if self._dm.rotor_inertia_kg_m2 != 0.0:
                self._h_z = self._mixer.wrench_momentum(ul[0], ul[1:])

    def predict_to(self, t_s: float, u: ArrayLike | None = None) -> bool:
        """Propagate to time t_s (s) with the commanded input u = [U1 N, U2, U3, U4 N m] (held from now on).

        A non-finite u is ignored (the previous u is kept). Returns False if t_s is older than the filter time.
        """
        if u is not None:
            self._set_input(u)
        if not t_s >= self._t:  # also False for nan
            return False
        dt = t_s - self._t
        if dt == 0.0:
            return True
        if not math.isfinite(dt):
            return False
        # the lagged input: its mean over the step (integrated), its value at the end (held)
        u_mean, self._u_lagged = lagged_input(self._u, self._u_lagged, dt, self._dm.motor_time_constant_s)
        kf = self._kf
        x_prev, P_prev = kf.x, kf.P  # predict rebinds both: no copies needed
        kf.Q = self.process_noise(dt)
        kf.predict(u=_Step(dt, u_mean, self._h_z, self.external_accel_ned_m_s2))
        if self.n_states > N_STATES and not self._thrust_known:
            self._hold_disturbance()
        self._t = float(t_s)
        self._apply_guard(x_prev, P_prev)
        return True

    def mean_at(self, t_s: float, inputs: Sequence[tuple[float, ArrayLike]] = ()) -> FloatArray:
        """The state mean (12,) propagated from the filter time to t_s (s), the filter left as it is: the
        controller's estimate at "now" while the filter waits at its last measurement (the estimator front-end,
        :class:`offboard.estimation.EkfEstimator`). The input in force, then each (t_i, u_i) of ``inputs``
        (ascending; those after the filter time and at or before t_s) from t_i on, through the modelled motor lag
        as :meth:`predict_to` applies it; a non-finite u_i is skipped. The mean only (no Q, no covariance, no
        guard). At or before the filter time: the filter's mean."""
        x = self._kf.x[:, 0].copy()
        t, u, lagged, h_z = self._t, self._u, self._u_lagged, self._h_z
        tau, accel = self._dm.motor_time_constant_s, self.external_accel_ned_m_s2
        for t_next, u_next in [*((ti, ui) for ti, ui in inputs if self._t < ti <= t_s), (t_s, None)]:
            dt = t_next - t
            if dt > 0.0:  # predict_to's step (the lag, the disturbance, the known acceleration): the mean only
                u_mean, lagged = lagged_input(u, lagged, dt, tau)
                x = propagate_mean(x, u_mean, dt, self._dm, h_z, self._cfg.max_step_s, accel)
                wrap_state_angles(x)
                t = t_next
            ul = None if u_next is None else _floats4(u_next)
            if ul is not None and ul != u:
                u = ul
                if self._dm.rotor_inertia_kg_m2 != 0.0:
                    h_z = self._mixer.wrench_momentum(ul[0], ul[1:])
        return x

    # -------------------------------------------------------------------------------------------- update
    def update(self, t_s: float, measurements: dict[str, ArrayLike]) -> dict[str, bool]:
        """Fuse the 3-vector blocks measured at one stamp t_s (s): ``measurements`` maps block names
        (:data:`BLOCKS`: 'position' m, 'velocity' m/s NED, 'attitude' [phi, theta, psi] rad, 'rate' rad/s FRD)
        to their values. Each block is gated on its own innovation covariance at the stamp, then the accepted
        ones are fused in ONE update (:meth:`_fuse`). Returns, per block, whether it was used.

        Nothing is used (all False) if a name is unknown, any value is not a finite 3-vector, the stamp is older
        than the filter time, or a block was already fused at this stamp (counted in :attr:`stats`).
        """
        st = self.stats
        used = dict.fromkeys(measurements, False)
        blocks = []  # (kind, z) in BLOCKS order
        last = self._last_stamp
        duplicate = False
        for kind in BLOCKS:
            if kind in measurements:
                z = _floats3(measurements[kind])
                if z is None:
                    break
                blocks.append((kind, z))
                duplicate = duplicate or last[kind] == t_s
        if len(blocks) != len(measurements) or not math.isfinite(t_s):
            st.non_finite += 1
            return used
        if t_s < self._t:
            st.out_of_order += 1
            return used
        if duplicate:
            st.duplicate += 1
            return used
        if t_s > self._t:
            self.predict_to(t_s)
        x = self._kf.x[:, 0].tolist()
        upper = self._kf.P.take(self._upper).tolist()  # (6 per block, BLOCKS order)
        accepted = []  # the block names, in BLOCKS order
        residuals: list[float] = []  # their residuals, one list
        for kind, z in blocks:
            last[kind] = t_s
            i0 = BLOCKS[kind]
            y = innovation(z, x[i0:i0 + 3], angles=kind == "attitude")
            value = nis(y, upper[2 * i0:2 * i0 + 6], self._R[kind])
            verdict = self._gate.check(kind, value)
            if verdict.accepted:
                st.accepted[kind] += 1
                st.nis_sum[kind] += value
                used[kind] = True
                accepted.append(kind)
                residuals += y
                continue
            st.gated += 1
            st.gated_by[kind] += 1
            if verdict.reopen:  # (with the disturbance states, a velocity or position locked out re-opens them too)
                reopened = self._kf.P.copy()
                reopened[i0:i0 + 3, i0:i0 + 3] += self._P0[i0:i0 + 3, i0:i0 + 3]
                if self.n_states > N_STATES and i0 < 6:
                    reopened[DIST, DIST] += self._P0[DIST, DIST]
                self._kf.P = reopened
        if accepted:
            self._fuse(accepted, residuals)
        return used

    def update_position(self, t_s: float, pos_ned_m: ArrayLike, vel_ned_m_s: ArrayLike | None = None) -> bool:
        """:meth:`update` with LOCAL_POSITION_NED's position (3,) m [+ velocity (3,) m/s]; True if any block
        was used."""
        m = {"position": pos_ned_m} if vel_ned_m_s is None else {"position": pos_ned_m, "velocity": vel_ned_m_s}
        return any(self.update(t_s, m).values())

    def update_attitude(self, t_s: float, euler_rad: ArrayLike, rate_frd_rad_s: ArrayLike | None = None) -> bool:
        """:meth:`update` with ATTITUDE's Euler angles (3,) rad [+ body rates (3,) rad/s]; True if any block
        was used."""
        m = {"attitude": euler_rad} if rate_frd_rad_s is None else {"attitude": euler_rad, "rate": rate_frd_rad_s}
        return any(self.update(t_s, m).values())

    def _fuse(self, accepted: list[str], residuals: list[float]) -> None:
        """One update with the accepted blocks (their names, in BLOCKS order): H selects their states, R is their
        diagonal variances, y their residuals as the gate computed them (roll and yaw wrapped; one list, in the
        blocks' order). With ``K = P H^T S^-1``, ``S = H P H^T + R`` (solved by Cholesky:
        :func:`offboard.ekf_guards.solve_spd`): ``x += K y`` and ``P = (I - K H) P`` (equal to the Joseph form for
        this optimal K; ``R S^-1 P`` when every state is measured), symmetrised. A non-positive-definite S is a broken
        covariance: the update is dropped and the covariance re-opened (a repair)."""
        kf = self._kf
        x_prev, P = kf.x, kf.P
        y = np.array(residuals)[:, None]
        every_state = len(accepted) == len(BLOCKS) and self.n_states == N_STATES  # H = I
        if every_state:
            HP, S = P, P + self._R_full
        else:
            idx = np.concatenate([BLOCK_STATES[k] for k in accepted])
            HP = P[idx, :]
            S = HP[:, idx] + np.diag([v for k in accepted for v in self._R[k]])
        X = solve_spd(S, HP)  # S^-1 H P, so K = X^T (P and S are symmetric)
        if X is None:
            self._record(self._guard.repair(x_prev, P))
            return
        kf.x = x_prev + X.T @ y
        # with H = I, I - K = I - P S^-1 = R S^-1, so (I - K) P = R X: a row scaling instead of a product
        P_new = X * self._R_column if every_state else P - X.T @ HP
        P_new = P_new + P_new.T  # symmetrised (a new sum: in place, numpy would buffer the overlapping transpose)
        P_new *= 0.5
        kf.P = P_new
        wrap_state_angles(kf.x)
        self._apply_guard(x_prev, P)

    def _hold_disturbance(self) -> None:
        """While the vehicle's own controller flies (thrust unknown) the disturbance states are not the model's
        error under OUR input: they are held, uncorrelated and with their initial variance, at what the current
        tilt balances (:func:`offboard.ekf_model.tilt_balance`: the vehicle's own controller holding against a
        wind leans into it), so that at the hand-over to our commands the NLQT keeps that lean instead of
        levelling the vehicle in one step."""
        kf = self._kf
        x = kf.x[:, 0]
        kf.x[DIST, 0] = tilt_balance(x[:N_STATES], self._dm)
        P = kf.P
        P[DIST, :] = 0.0
        P[:, DIST] = 0.0
        P[DIST, DIST] = self._P0[DIST, DIST]

    def _apply_guard(self, x_prev: FloatArray, P_prev: FloatArray) -> None:
        res = self._guard.check(self._kf.x, self._kf.P, x_prev, P_prev)
        if res is not None:
            self._record(res)

    def _record(self, res: GuardResult) -> None:
        self._kf.x, self._kf.P = res.x, res.P
        if res.repaired or res.capped:
            self.stats.covariance_repairs += res.repaired
            self.stats.covariance_capped += res.capped
