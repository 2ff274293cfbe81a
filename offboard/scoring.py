"""Scoring of a flight: the ONLY place the vehicle's ground truth goes. Streaming: a flight of any length
holds the same memory.

:class:`Scorer` receives the truth messages (ODOMETRY with estimator_type MOCAP: float32 local position +
quaternion, stamped time_usec; SIM_STATE's attitude as a fallback while no ODOMETRY comes) and, one way, the
estimate of each control tick. Nothing reads back from it during the flight: the estimator and the controller
never see the truth. Once the flight plan is known (:meth:`Scorer.set_window`) the samples are scored as they
come, a chunk at a time (:data:`CHUNK` truth samples, vectorised), and forgotten, so an hour's flight holds the
same memory as a minute's; :meth:`Scorer.summary` gives

* ``tracking_rmse``: truth vs reference over the tracking window,
* ``estimate_rmse``: estimate vs truth over the same window (each estimate paired with the nearest truth stamp
  within ``pair_tolerance_s``),

each as {x, y, z (m), roll, pitch, yaw (rad)}, from running sums of squares (:class:`RunningRmse`). The
per-sample rows (t, reference, truth, estimate paired by stamp, from the plan's start) go to ``rows_sink`` as
they are scored (the ``--csv`` writer, :class:`offboard.report.CsvSampleWriter`). The control effort and the loop's
cycle times (no truth there either) are :mod:`offboard.loop_stats`'s.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from offboard.frames import quat_to_euler
from offboard.nlqt import invert_thrust_attitude
from offboard.reference import Trajectory

FloatArray = NDArray[np.float64]
AXES = ("x", "y", "z", "roll", "pitch", "yaw")
#: truth samples scored together (one vectorised reference evaluation; 1 s at 250 Hz)
CHUNK = 250
#: pending samples of one stream beyond which they are scored without waiting for the other stream
MAX_PENDING = 8 * CHUNK
RowsSink = Callable[[list[list[float]]], None]


def _wrap_angles(e: FloatArray) -> FloatArray:
    """A copy of an (N, 6) error array with the angle columns wrapped to [-pi, pi)."""
    e = np.array(e, dtype=float).reshape(-1, 6)
    e[:, 3:6] = (e[:, 3:6] + math.pi) % (2.0 * math.pi) - math.pi
    return e


def rmse_by_axis(err: ArrayLike) -> dict[str, float | None]:
    """RMSE per column of an (N, 6) error array [x, y, z, roll, pitch, yaw]; the angle columns are wrapped to
    [-pi, pi) first. None for every axis when N = 0."""
    r = RunningRmse()
    r.add(err)
    return r.result()


@dataclass
class RunningRmse:
    """RMSE per axis of (N, 6) error rows added in any number of batches: a count and six sums of squares."""

    n: int = 0
    sum_sq: list[float] = field(default_factory=lambda: [0.0] * 6)

    def add(self, err: ArrayLike) -> None:
        """Add error rows (N, 6) [x, y, z, roll, pitch, yaw] (angles wrapped here)."""
        e = _wrap_angles(err)
        if e.shape[0]:
            self.n += e.shape[0]
            self.sum_sq = [a + float(b) for a, b in zip(self.sum_sq, np.sum(e * e, axis=0), strict=True)]

    def result(self) -> dict[str, float | None]:
        """{axis: RMSE} (None for every axis before any row)."""
        if self.n == 0:
            return dict.fromkeys(AXES)
        return {k: math.sqrt(s / self.n) for k, s in zip(AXES, self.sum_sq, strict=True)}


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


def _truth_rows(raw: FloatArray) -> FloatArray:
    """:func:`_truth_row` of (N, 7) rows at once: (N, 6) (ZYX Euler angles as :func:`offboard.frames.quat_to_euler`
    gives them)."""
    q = raw[:, 3:7] / np.linalg.norm(raw[:, 3:7], axis=1)[:, None]
    w, x, y, z = q.T
    out = np.empty((raw.shape[0], 6))
    out[:, 0:3] = raw[:, 0:3]
    out[:, 3] = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    out[:, 4] = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    out[:, 5] = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return out


@dataclass(frozen=True)
class ScoreWindow:
    """What to score: ``reference_fn`` t (N,) -> reference rows (N, 6) [x, y, z, roll, pitch, yaw]; rows go to
    the sink from ``rows_from_s``; the RMSEs cover [start_s, end_s] (vehicle s)."""

    reference_fn: Callable[[FloatArray], FloatArray]
    rows_from_s: float
    start_s: float
    end_s: float


class Scorer:
    """Takes truth (only here) and the estimate; scores them as they come (module docstring).

    Args:
        pair_tolerance_s: the largest stamp difference of a paired estimate and truth sample, s.
        rows_sink: called with each batch of scored rows [t, ref (6), truth (6), est (6)] (NaN: no estimate
            within the tolerance), in time order; None: no rows kept anywhere.
    """

    def __init__(self, pair_tolerance_s: float = 0.0025, rows_sink: RowsSink | None = None) -> None:
        self.pair_tolerance_s = pair_tolerance_s
        self.rows_sink = rows_sink
        self.rejected_truth = 0
        self.late_samples = 0  # arrived after their time had been scored (only past MAX_PENDING)
        self.n_truth = 0  # ODOMETRY samples taken (the whole flight)
        self._source = "none"  # 'ODOMETRY' once one came, else 'SIM_STATE' once one came
        self._latest: tuple[float, list[float]] | None = None  # newest truth (t, [x, y, z, qw, qx, qy, qz])
        self._last_ss_t = -math.inf
        self._window: ScoreWindow | None = None
        self._truth_t: list[float] = []  # pending and context rows: ODOMETRY's [x, y, z, qw, qx, qy, qz] or
        # SIM_STATE's [nan, nan, nan, roll, pitch, yaw]
        self._truth: list[list[float]] = []
        self._est_t: list[float] = []
        self._est: list[list[float]] = []
        self._done_s = -math.inf  # every sample up to here has been scored
        self._tracking = RunningRmse()
        self._estimate = RunningRmse()
        self._max_abs_m: list[float] | None = None
        self._truth_in_window = 0
        self._n_context = 0  # rows of _truth_t already scored (kept for the pairing of later estimates)
        self._wind_n = 0  # WIND_COV samples in the window, their sum and sum of squares (NED, m/s)
        self._wind_sum = np.zeros(3)
        self._wind_sq = np.zeros(3)

    # ------------------------------------------------------------------ inputs
    def set_window(self, window: ScoreWindow) -> None:
        """Start scoring (the plan is known); samples before ``window.rows_from_s`` are not kept."""
        self._window = window

    def add_odometry(self, t_s: float, pos_ned_m: ArrayLike, quat_wxyz: ArrayLike) -> None:
        """Truth from ODOMETRY (local NED position, body->NED quaternion); checked: finite, a non-zero
        quaternion, a stamp after the last one."""
        try:
            x, y, z = (float(v) for v in pos_ned_m)
            qw, qx, qy, qz = (float(v) for v in quat_wxyz)
        except (ValueError, TypeError):
            self.rejected_truth += 1
            return
        n2 = qw * qw + qx * qx + qy * qy + qz * qz
        latest_t = self._latest[0] if self._latest is not None else -math.inf
        if not (math.isfinite(t_s) and math.isfinite(x + y + z + n2) and n2 > 0.0) or t_s <= latest_t:
            self.rejected_truth += 1
            return
        raw = [x, y, z, qw, qx, qy, qz]
        self._latest = (float(t_s), raw)
        self.n_truth += 1
        if self._source != "ODOMETRY":  # the SIM_STATE fallback ends: start again with the better truth
            self._source = "ODOMETRY"
            self._restart_scores()
        self._add_truth(float(t_s), raw)

    def add_wind(self, t_s: float, wind_ned_m_s: ArrayLike) -> None:
        """The true wind at the vehicle from WIND_COV (NED, m/s): running mean and deviation over the window."""
        w = np.asarray(wind_ned_m_s, dtype=float).reshape(3)
        win = self._window
        if win is None or not (math.isfinite(t_s) and np.all(np.isfinite(w))):
            return
        if win.start_s - 1e-9 <= t_s <= win.end_s + 1e-9:
            self._wind_n += 1
            self._wind_sum += w
            self._wind_sq += w * w

    def add_sim_state(self, t_s: float, euler_rad: ArrayLike) -> None:
        """Truth attitude from SIM_STATE (no usable mm position there), stamped by the caller's vehicle time;
        used only while no ODOMETRY has come."""
        e = np.asarray(euler_rad, dtype=float).reshape(3).tolist()
        if not (math.isfinite(t_s) and all(map(math.isfinite, e))) or t_s <= self._last_ss_t:
            self.rejected_truth += 1
            return
        self._last_ss_t = float(t_s)
        if self._source == "ODOMETRY":
            return
        self._source = "SIM_STATE"
        self._add_truth(float(t_s), [math.nan, math.nan, math.nan, *e])

    def add_tick(self, t_s: float, reference_row: ArrayLike | None, estimate_row: ArrayLike | None) -> None:
        """One control tick's estimate [x, y, z, roll, pitch, yaw] (the reference is the window's function)."""
        if estimate_row is None or self._window is None:
            return
        if t_s <= self._done_s:
            self.late_samples += 1
            return
        self._est_t.append(float(t_s))
        self._est.append([float(v) for v in estimate_row])
        if len(self._est_t) > MAX_PENDING:
            self._score(self._est_t[-1] - 2 * self.pair_tolerance_s)

    def _add_truth(self, t_s: float, row: list[float] | None) -> None:
        w = self._window
        if w is None or row is None or t_s < w.rows_from_s:
            return
        if t_s <= self._done_s:
            self.late_samples += 1
            return
        self._truth_t.append(t_s)
        self._truth.append(row)
        if len(self._truth_t) - self._n_context >= CHUNK:
            horizon = min(self._truth_t[-1], self._est_t[-1] if self._est_t else -math.inf)
            if len(self._truth_t) > MAX_PENDING:
                horizon = self._truth_t[-1]
            self._score(horizon - 2 * self.pair_tolerance_s)

    def _restart_scores(self) -> None:
        self._truth_t, self._truth, self._done_s, self._n_context = [], [], -math.inf, 0
        self._tracking, self._estimate, self._max_abs_m, self._truth_in_window = RunningRmse(), RunningRmse(), None, 0

    # ------------------------------------------------------------------ scoring a chunk
    def _score(self, horizon_s: float) -> None:
        """Score every sample after the last horizon up to ``horizon_s``; keep the ones a later pairing needs."""
        w = self._window
        if w is None or horizon_s <= self._done_s:
            return
        tol = self.pair_tolerance_s
        tt = np.asarray(self._truth_t)
        raw = np.asarray(self._truth, dtype=float)
        truth = _truth_rows(raw.reshape(-1, 7)) if self._source == "ODOMETRY" else raw.reshape(-1, 6)
        et = np.asarray(self._est_t)
        est = np.asarray(self._est, dtype=float).reshape(-1, 6)
        new_t = (tt > self._done_s) & (tt <= horizon_s)
        in_win_t = (tt >= w.start_s - 1e-9) & (tt <= w.end_s + 1e-9)
        t_new = tt[new_t]
        if t_new.size:
            ref = np.asarray(w.reference_fn(t_new), dtype=float).reshape(-1, 6)
            tr = truth[new_t]
            win = in_win_t[new_t]
            if win.any():
                err = tr[win] - ref[win]
                self._tracking.add(err)
                m = np.max(np.abs(err[:, :3]), axis=0).tolist()
                self._max_abs_m = m if self._max_abs_m is None else [max(a, b) for a, b in zip(self._max_abs_m, m,
                                                                                               strict=True)]
                self._truth_in_window += int(win.sum())
            if self.rows_sink is not None:
                est_rows = np.full((t_new.size, 6), math.nan)
                ia, ib = pair_by_stamp(t_new, et, tol)
                est_rows[ia] = est[ib]
                self.rows_sink(np.column_stack([t_new, ref, tr, est_rows]).tolist())
        new_e = (et > self._done_s) & (et <= horizon_s)
        in_win_e = (et >= w.start_s - 1e-9) & (et <= w.end_s + 1e-9)
        sel = new_e & in_win_e
        if sel.any() and in_win_t.any():
            ia, ib = pair_by_stamp(et[sel], tt[in_win_t], tol)
            if ia.size:
                self._estimate.add(est[sel][ia] - truth[in_win_t][ib])
        self._done_s = horizon_s
        keep_from = horizon_s - 2 * tol
        kt, ke = int(np.searchsorted(tt, keep_from)), int(np.searchsorted(et, keep_from))
        self._truth_t, self._truth = self._truth_t[kt:], self._truth[kt:]
        self._est_t, self._est = self._est_t[ke:], self._est[ke:]
        self._n_context = int(np.searchsorted(tt[kt:], horizon_s, side="right"))

    def flush(self) -> None:
        """Score everything still pending (the flight is over; idempotent)."""
        if self._truth_t or self._est_t:
            self._score(math.inf)

    # ------------------------------------------------------------------ results
    @property
    def truth_source(self) -> str:
        """'ODOMETRY', 'SIM_STATE' or 'none'."""
        return self._source

    def latest_truth(self) -> tuple[float, list[float]] | None:
        """The newest ODOMETRY truth sample (t_s, [x, y, z, roll, pitch, yaw]), or None: O(1), for live views."""
        if self._latest is None:
            return None
        return self._latest[0], _truth_row(self._latest[1])

    def summary(self) -> dict:
        """Scores over the window so far (everything pending is scored first: call it once the flight is over)."""
        self.flush()
        source = {"ODOMETRY": "ODOMETRY", "SIM_STATE": "SIM_STATE (attitude only)"}.get(self._source, "none")
        clean = lambda r: {k: (None if v is None or math.isnan(v) else v) for k, v in r.items()}  # noqa: E731
        n = self._wind_n
        wind = None
        if n:
            mean = self._wind_sum / n
            std = np.sqrt(np.maximum(self._wind_sq / n - mean * mean, 0.0))
            wind = {"mean": mean.tolist(), "std": std.tolist(), "samples": n}
        return {
            # the true wind over the window (WIND_COV; None when the vehicle sent none): mean and std per axis
            "wind_ned_m_s": wind,
            "tracking_rmse": clean(self._tracking.result()),
            "estimate_rmse": clean(self._estimate.result()),
            "max_abs_error_m": self._max_abs_m,
            "truth_source": source,
            "truth_samples": self._truth_in_window,
            "paired_estimate_samples": self._estimate.n,
            "rejected_truth": self.rejected_truth,
            "late_samples": self.late_samples,
        }
