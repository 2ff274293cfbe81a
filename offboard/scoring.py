"""Scoring of a flight: the ONLY place the vehicle's ground truth goes.

:class:`Scorer` receives the truth messages (ODOMETRY with estimator_type MOCAP: float32 local position +
quaternion, stamped time_usec; SIM_STATE's attitude as a fallback when no ODOMETRY comes) and, one way, the
reference and the estimate of each control tick. Nothing reads back from it during the flight: the estimator
and the controller never see the truth. After the flight, :meth:`Scorer.summary` gives

* ``tracking_rmse``: truth vs reference over the tracking window,
* ``estimate_rmse``: estimate vs truth over the same window (estimate and truth paired by stamp),

each as {x, y, z (m), roll, pitch, yaw (rad)}. :class:`ControlStats` and :class:`LoopTiming` accumulate the
control effort and cycle times (no truth there either).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from offboard.frames import quat_to_euler
from offboard.nlqt import invert_thrust_attitude
from offboard.reference import Trajectory

FloatArray = NDArray[np.float64]
AXES = ("x", "y", "z", "roll", "pitch", "yaw")


def rmse_by_axis(err: ArrayLike) -> dict[str, float | None]:
    """RMSE per column of an (N, 6) error array [x, y, z, roll, pitch, yaw]; the yaw column is wrapped to
    [-pi, pi) first. None for every axis when N = 0."""
    e = np.asarray(err, dtype=float).reshape(-1, 6)
    if e.shape[0] == 0:
        return dict.fromkeys(AXES)
    e = e.copy()
    e[:, 3:6] = (e[:, 3:6] + math.pi) % (2.0 * math.pi) - math.pi
    r = np.sqrt(np.mean(e * e, axis=0))
    return {k: float(v) for k, v in zip(AXES, r, strict=True)}


def pair_by_stamp(t_a: ArrayLike, t_b: ArrayLike, tol_s: float) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Indices (ia, ib) pairing each time of ``t_a`` with the nearest time of ``t_b`` (sorted), kept when
    |t_a - t_b| <= tol_s."""
    a = np.asarray(t_a, dtype=float)
    b = np.asarray(t_b, dtype=float)
    if a.size == 0 or b.size == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    j = np.clip(np.searchsorted(b, a), 1, b.size - 1) if b.size > 1 else np.zeros(a.size, dtype=np.int64)
    if b.size > 1:
        j = np.where(np.abs(b[j - 1] - a) <= np.abs(b[j] - a), j - 1, j)
    keep = np.abs(b[j] - a) <= tol_s
    return np.nonzero(keep)[0].astype(np.int64), j[keep].astype(np.int64)


def percentile(values: list[float] | FloatArray, q: float) -> float | None:
    """The q-th percentile (0..100) or None for no values."""
    v = np.asarray(values, dtype=float)
    return float(np.percentile(v, q)) if v.size else None


def reference_attitude(acc_ned_m_s2: ArrayLike, yaw_rad: float, gravity_m_s2: float) -> tuple[float, float, float]:
    """[roll, pitch, yaw] (rad) the reference implies: the exact inversion of its acceleration (no limits)."""
    inv = invert_thrust_attitude([float(v) for v in acc_ned_m_s2], yaw_rad, 1.0, gravity_m_s2)
    return inv.phi_rad, inv.theta_rad, yaw_rad


def reference_rows(reference: Trajectory | None, t: ArrayLike, gravity_m_s2: float) -> FloatArray:
    """Reference rows (N, 6) [x, y, z, roll, pitch, yaw] at times t (N,): position and yaw of the reference,
    roll and pitch those its acceleration implies (:func:`reference_attitude`); zeros without a reference."""
    t = np.asarray(t, dtype=float)
    rows = np.zeros((len(t), 6))
    if reference is None:
        return rows
    flat = reference.sample_flat_outputs(t)
    rows[:, 0:3] = flat[0, :, 0:3]
    for i in range(len(t)):
        rows[i, 3:6] = reference_attitude(flat[2, i, 0:3], float(flat[0, i, 3]), gravity_m_s2)
    return rows


def _truth_row(raw: list[float]) -> list[float]:
    """[x, y, z, roll, pitch, yaw] of a stored ODOMETRY row [x, y, z, qw, qx, qy, qz]."""
    return [*raw[:3], *quat_to_euler(raw[3:]).tolist()]


@dataclass
class Scorer:
    """Collects truth (only here), the reference and the estimate; scores after the flight."""

    pair_tolerance_s: float = 0.0025
    truth_source: str = "none"
    _truth_t: list[float] = field(default_factory=list)
    _truth: list[list[float]] = field(default_factory=list)  # [x, y, z, qw, qx, qy, qz] (converted when scored)
    _ss_t: list[float] = field(default_factory=list)
    _ss: list[list[float]] = field(default_factory=list)
    _est_t: list[float] = field(default_factory=list)
    _est: list[list[float]] = field(default_factory=list)
    _ref_t: list[float] = field(default_factory=list)
    _ref: list[list[float]] = field(default_factory=list)
    _wind_t: list[float] = field(default_factory=list)
    _wind: list[list[float]] = field(default_factory=list)
    rejected_truth: int = 0

    # ------------------------------------------------------------------ inputs
    def add_odometry(self, t_s: float, pos_ned_m: ArrayLike, quat_wxyz: ArrayLike) -> None:
        """Truth from ODOMETRY (local NED position, body->NED quaternion). Kept as received (checked: finite, a
        non-zero quaternion); the attitude is converted to Euler angles when read (once a tick is ~6 us)."""
        try:
            x, y, z = (float(v) for v in pos_ned_m)
            qw, qx, qy, qz = (float(v) for v in quat_wxyz)
        except (ValueError, TypeError):
            self.rejected_truth += 1
            return
        n2 = qw * qw + qx * qx + qy * qy + qz * qz
        if not (math.isfinite(t_s) and math.isfinite(x + y + z + n2) and n2 > 0.0):
            self.rejected_truth += 1
            return
        row = [x, y, z, qw, qx, qy, qz]
        if self._truth_t and t_s <= self._truth_t[-1]:
            self.rejected_truth += 1
            return
        self._truth_t.append(float(t_s))
        self._truth.append(row)

    def add_wind(self, t_s: float, wind_ned_m_s: ArrayLike) -> None:
        """The true wind at the vehicle from WIND_COV (NED, m/s), kept for the flight's summary."""
        w = np.asarray(wind_ned_m_s, dtype=float).reshape(3).tolist()
        if math.isfinite(t_s) and all(map(math.isfinite, w)):
            self._wind_t.append(float(t_s))
            self._wind.append(w)

    def add_sim_state(self, t_s: float, euler_rad: ArrayLike) -> None:
        """Truth attitude from SIM_STATE (no usable mm position there), stamped by the caller's vehicle time."""
        e = np.asarray(euler_rad, dtype=float).reshape(3).tolist()
        if not (math.isfinite(t_s) and all(map(math.isfinite, e))) or (self._ss_t and t_s <= self._ss_t[-1]):
            self.rejected_truth += 1
            return
        self._ss_t.append(float(t_s))
        self._ss.append(e)

    def add_tick(self, t_s: float, reference_row: ArrayLike, estimate_row: ArrayLike | None) -> None:
        """One control tick: reference [x, y, z, roll_d, pitch_d, yaw] and the estimate (same layout)."""
        self._ref_t.append(float(t_s))
        self._ref.append([float(v) for v in reference_row])
        if estimate_row is not None:
            self._est_t.append(float(t_s))
            self._est.append([float(v) for v in estimate_row])

    @property
    def n_truth(self) -> int:
        """Truth samples collected (ODOMETRY)."""
        return len(self._truth_t)

    def latest_truth(self) -> tuple[float, list[float]] | None:
        """The newest ODOMETRY truth sample (t_s, [x, y, z, roll, pitch, yaw]), or None: O(1), for live views."""
        if not self._truth_t:
            return None
        return self._truth_t[-1], _truth_row(self._truth[-1])

    # ------------------------------------------------------------------ results
    def truth_arrays(self) -> tuple[FloatArray, FloatArray]:
        """(t (N,), truth (N, 6)); ODOMETRY if any came, else SIM_STATE attitude with NaN position."""
        if self._truth_t:
            return np.asarray(self._truth_t), np.array([_truth_row(r) for r in self._truth]).reshape(-1, 6)
        if self._ss_t:
            arr = np.full((len(self._ss_t), 6), math.nan)
            arr[:, 3:6] = np.asarray(self._ss)
            return np.asarray(self._ss_t), arr
        return np.zeros(0), np.zeros((0, 6))

    def summary(self, reference_fn, t_start_s: float, t_end_s: float) -> dict:
        """Scores over [t_start_s, t_end_s].

        Args:
            reference_fn: t (N,) -> reference rows (N, 6) [x, y, z, roll, pitch, yaw]; roll/pitch of the
                reference are 0 (a position reference; docs/paper.md Table 2 scores the attitude about level).
        """
        t, truth = self.truth_arrays()
        win = (t >= t_start_s - 1e-9) & (t <= t_end_s + 1e-9)
        tt, tr = t[win], truth[win]
        ref = reference_fn(tt) if tt.size else np.zeros((0, 6))
        tracking = rmse_by_axis(tr - ref)
        est_t = np.asarray(self._est_t)
        est = np.asarray(self._est).reshape(-1, 6)
        ew = (est_t >= t_start_s - 1e-9) & (est_t <= t_end_s + 1e-9)
        ia, ib = pair_by_stamp(est_t[ew], tt, self.pair_tolerance_s)
        estimate = rmse_by_axis(est[ew][ia] - tr[ib]) if ia.size else dict.fromkeys(AXES)
        source = "ODOMETRY" if self._truth_t else ("SIM_STATE (attitude only)" if self._ss_t else "none")
        wt = np.asarray(self._wind_t)
        wind = np.asarray(self._wind).reshape(-1, 3)[(wt >= t_start_s - 1e-9) & (wt <= t_end_s + 1e-9)]
        return {
            # the true wind over the window (WIND_COV; None when the vehicle sent none): mean and std per axis
            "wind_ned_m_s": ({"mean": wind.mean(axis=0).tolist(), "std": wind.std(axis=0).tolist(),
                              "samples": int(len(wind))} if len(wind) else None),
            "tracking_rmse": {k: (None if v is None or math.isnan(v) else v) for k, v in tracking.items()},
            "estimate_rmse": {k: (None if v is None or math.isnan(v) else v) for k, v in estimate.items()},
            "max_abs_error_m": (
                [float(v) for v in np.max(np.abs(tr[:, :3] - ref[:, :3]), axis=0)] if tt.size else None
            ),
            "truth_source": source,
            "truth_samples": int(tt.size),
            "paired_estimate_samples": int(ia.size),
            "rejected_truth": self.rejected_truth,
        }


@dataclass
class ControlStats:
    """Control effort and saturation over the tracking window (commands only)."""

    ticks: int = 0
    saturated: int = 0
    clamped_output: int = 0
    tilt_clamped: int = 0
    fallback: int = 0
    _thrust: list[float] = field(default_factory=list)
    _torque: list[list[float]] = field(default_factory=list)

    def add(self, thrust_n: float, torque_frd_n_m: ArrayLike, saturated: bool, clamped_output: bool,
            tilt_clamped: bool, fallback: bool) -> None:  # fmt: skip
        """One tracking-phase command."""
        self.ticks += 1
        self.saturated += int(saturated)
        self.clamped_output += int(clamped_output)
        self.tilt_clamped += int(tilt_clamped)
        self.fallback += int(fallback)
        self._thrust.append(float(thrust_n))
        self._torque.append([float(v) for v in np.ravel(torque_frd_n_m)[:3]])

    def summary(self, dt_s: float) -> dict:
        """Effort: mean / RMS thrust (N), RMS torques (N m), integral of squared torque (N^2 m^2 s)."""
        if not self._thrust:
            return {"ticks": 0, "saturated": self.saturated, "clamped_output": self.clamped_output,
                    "tilt_clamped": self.tilt_clamped, "fallback": self.fallback}  # fmt: skip
        th = np.asarray(self._thrust)
        tq = np.asarray(self._torque)
        return {
            "ticks": self.ticks,
            "thrust_mean_n": float(th.mean()),
            "thrust_rms_n": float(np.sqrt(np.mean(th * th))),
            "torque_rms_n_m": [float(v) for v in np.sqrt(np.mean(tq * tq, axis=0))],
            "torque_sq_integral_n2_m2_s": float(np.sum(tq * tq) * dt_s),
            "saturated": self.saturated,
            "clamped_output": self.clamped_output,
            "tilt_clamped": self.tilt_clamped,
            "fallback": self.fallback,
        }


@dataclass
class LoopTiming:
    """Cycle times (us) of the control loop and missed deadlines."""

    period_s: float
    cycles_us: list[float] = field(default_factory=list)
    late_wakeups: int = 0
    overruns: int = 0
    max_lateness_us: float = 0.0

    def add(self, cycle_s: float, lateness_s: float = 0.0) -> None:
        """One cycle: compute time, and how late it started after its deadline (real-time mode), s."""
        self.cycles_us.append(cycle_s * 1e6)
        if cycle_s > self.period_s:
            self.overruns += 1
        if lateness_s > self.period_s:
            self.late_wakeups += 1
        self.max_lateness_us = max(self.max_lateness_us, lateness_s * 1e6)

    @property
    def missed_deadlines(self) -> int:
        """Cycles that overran their period or started more than one period late."""
        return self.overruns + self.late_wakeups

    def summary(self) -> dict:
        """p50 / p99 / max cycle time (us), counts."""
        n = len(self.cycles_us)
        return {
            "cycles": n,
            "period_us": self.period_s * 1e6,
            "cycle_p50_us": percentile(self.cycles_us, 50),
            "cycle_p99_us": percentile(self.cycles_us, 99),
            "cycle_max_us": max(self.cycles_us) if n else None,
            "missed_deadlines": self.missed_deadlines,
            "missed_fraction": (self.missed_deadlines / n) if n else None,
            "overruns": self.overruns,
            "late_wakeups": self.late_wakeups,
            "max_lateness_us": self.max_lateness_us,
        }
