"""The whole offboard flight's reference, in vehicle time: hold, smooth transfer, the trajectory, a smooth stop.

The vehicle takes off (its own AUTO.TAKEOFF) and hovers at ``p0``. The companion computer switches to
OFFBOARD and flies, all through one controller and one reference so the LQT feedforward previews every join:

    [t0, t_a)    hold p0 (yaw0)                     hold_s
    [t_a, t_b)   transfer: 7th-order polynomial from rest at p0 to the trajectory's start state
                 (position, velocity, acceleration, jerk and yaw all continuous)
    [t_b, t_c]   the reference trajectory, shifted: ref(t - t_b)   (the TRACKING phase, scored)
    (t_c, t_d]   stop: 7th-order polynomial from the trajectory's end state to rest
    after t_d    hold the stop point

:class:`FlightPlan` implements the :class:`offboard.trajectories.Trajectory` protocol on absolute vehicle time
(s), so the NLQT previews across segment boundaries. NED metres, yaw rad.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from offboard.frames import wrap_pi
from offboard.reference import HarmonicForm, Reference, Trajectory, constant_form, reference_from_flat

FloatArray = NDArray[np.float64]

_FACT = np.array([1.0, 1.0, 2.0, 6.0])


def septic_coefficients(start: FloatArray, end: FloatArray, duration_s: float) -> FloatArray:
    """Coefficients c (8, k) of p(s) = sum c_i s^i, s in [0, T], matching [p, p', p'', p'''] at both ends.

    Args:
        start, end: (4, k) derivative orders 0..3 (rows) of k outputs (columns) at s = 0 and s = T.
        duration_s: T > 0, s.
    """
    T = float(duration_s)
    if not (math.isfinite(T) and T > 0.0):
        raise ValueError(f"duration_s must be > 0, got {duration_s!r}")
    M = np.zeros((8, 8))
    for d in range(4):
        M[d, d] = math.factorial(d)
        for i in range(d, 8):
            M[4 + d, i] = math.factorial(i) / math.factorial(i - d) * T ** (i - d)
    rhs = np.vstack([np.asarray(start, dtype=float), np.asarray(end, dtype=float)])
    return np.linalg.solve(M, rhs)


_POW = np.arange(8)
# _DERIV[d, i, j] = j!/(j-d)! if i == j - d: row i of power s^i in the d-th derivative of sum c_j s^j
_DERIV = np.zeros((4, 8, 8))
for _d in range(4):
    for _j in range(_d, 8):
        _DERIV[_d, _j - _d, _j] = math.factorial(_j) / math.factorial(_j - _d)


def eval_poly(c: FloatArray, s: FloatArray) -> FloatArray:
    """Derivatives 0..3 of the polynomial(s) c (8, k) at s (N,): array (4, N, k).

    One Vandermonde matrix and one batched product: ``out[d] = V (D_d c)`` with V = [s^0 .. s^7].
    """
    s = np.asarray(s, dtype=float).reshape(-1)
    V = s[:, None] ** _POW  # (N, 8)
    return V[None, :, :] @ (_DERIV @ np.asarray(c, dtype=float))  # (4, N, k)


@dataclass(frozen=True)
class Segment:
    """A polynomial piece on [t_start_s, t_start_s + duration_s] (absolute time, s), 4 outputs."""

    t_start_s: float
    duration_s: float
    coeffs: FloatArray  # (8, 4)

    def flat(self, t: FloatArray) -> FloatArray:
        """(4, N, 4) flat outputs at absolute times t (clamped into the segment)."""
        s = np.clip(np.asarray(t, dtype=float) - self.t_start_s, 0.0, self.duration_s)
        return eval_poly(self.coeffs, s)

    def max_norms(self, n: int = 200) -> tuple[float, float]:
        """Largest horizontal-and-vertical speed (m/s) and acceleration (m/s^2) along the segment."""
        d = self.flat(self.t_start_s + np.linspace(0.0, self.duration_s, n))
        return float(np.max(np.linalg.norm(d[1, :, :3], axis=1))), float(
            np.max(np.linalg.norm(d[2, :, :3], axis=1))
        )


def _state_of(traj: Trajectory, t_s: float) -> FloatArray:
    """(4, 4) flat outputs of a trajectory at one time."""
    return traj.sample_flat_outputs(np.array([t_s]))[:, 0, :]


def _fit(start: FloatArray, end: FloatArray, t0: float, v_max: float, a_max: float, t_min: float) -> Segment:
    """Shortest duration (from t_min in 0.25 s steps, at most 60 s) whose speed/acceleration stay in limits."""
    T = t_min
    while True:
        seg = Segment(t0, T, septic_coefficients(start, end, T))
        v, a = seg.max_norms()
        if (v <= v_max and a <= a_max) or T >= 60.0:
            return seg
        T += 0.25


def with_duration(traj: Trajectory, duration_s: float) -> Trajectory:
    """The trajectory lengthened/shortened to ``duration_s`` where it is a parametric (dataclass) reference;
    a CSV trajectory keeps its own length (it holds its last point afterwards)."""
    if dataclasses.is_dataclass(traj) and any(f.name == "duration_s" for f in dataclasses.fields(traj)):
        try:
            return dataclasses.replace(traj, duration_s=float(duration_s))
        except (TypeError, ValueError):
            return traj
    return traj


class FlightPlan:
    """Hold -> transfer -> track -> stop, on absolute vehicle time (module docstring).

    Args:
        trajectory: the reference to track (its own time starts at 0).
        t0_s: plan start (vehicle time, s), when the vehicle is hovering at ``p0_ned_m``.
        p0_ned_m: (3,) hover point, NED m. yaw0_rad: hover yaw, rad.
        track_duration_s: how long to track the trajectory, s.
        hold_s: hold before the transfer, s.
        v_max_m_s, a_max_m_s2: speed / acceleration limits of the transfer and stop (raised to 1.2x the
            trajectory's own end-point values when those are larger).
        t_min_transfer_s: shortest transfer/stop, s.
    """

    def __init__(
        self,
        trajectory: Trajectory,
        t0_s: float,
        p0_ned_m: ArrayLike,
        yaw0_rad: float,
        track_duration_s: float,
        hold_s: float = 0.5,
        v_max_m_s: float = 1.5,
        a_max_m_s2: float = 2.0,
        t_min_transfer_s: float = 2.0,
    ) -> None:
        self.trajectory = trajectory
        self.t0_s = float(t0_s)
        self.p0_ned_m = np.asarray(p0_ned_m, dtype=float).reshape(3)
        self.yaw0_rad = float(yaw0_rad)
        self.hold_s = float(hold_s)
        track = float(track_duration_s)
        start = _state_of(trajectory, 0.0)
        end = _state_of(trajectory, track)
        rest = np.zeros((4, 4))
        rest[0, :3] = self.p0_ned_m
        rest[0, 3] = self.yaw0_rad
        start = start.copy()
        start[0, 3] = self.yaw0_rad + wrap_pi(start[0, 3] - self.yaw0_rad)  # shortest way round
        v_lim = max(v_max_m_s, 1.2 * float(np.linalg.norm(start[1, :3])))
        a_lim = max(a_max_m_s2, 1.2 * float(np.linalg.norm(start[2, :3])))
        t_a = self.t0_s + self.hold_s
        self.transfer = _fit(rest, start, t_a, v_lim, a_lim, t_min_transfer_s)
        self.t_track_start_s = t_a + self.transfer.duration_s
        self.t_track_end_s = self.t_track_start_s + track
        self._yaw_offset = start[0, 3] - _state_of(trajectory, 0.0)[0, 3]
        end = end.copy()
        end[0, 3] += self._yaw_offset
        v_end = end[1, :3]
        stop = np.zeros((4, 4))
        v_lim = max(v_max_m_s, 1.2 * float(np.linalg.norm(v_end)))
        a_lim = max(a_max_m_s2, 1.2 * float(np.linalg.norm(end[2, :3])))
        t_stop = max(t_min_transfer_s, 2.0 * float(np.linalg.norm(v_end)) / max(a_max_m_s2, 1e-3))
        stop[0, :3] = end[0, :3] + 0.5 * v_end * t_stop  # stopping distance of a smooth deceleration
        stop[0, 3] = end[0, 3]
        self.stop = _fit(end, stop, self.t_track_end_s, v_lim, a_lim, t_stop)
        self.t_end_s = self.t_track_end_s + self.stop.duration_s
        self.stop_point_ned_m = stop[0, :3].copy()
        # the closed forms (offboard.trajectories.HarmonicForm) of the two holds: p0 at rest before the transfer,
        # and after the stop the stop polynomial's end (where Segment.flat clamps it: the same values)
        self._hold_form = constant_form(self.p0_ned_m, self.yaw0_rad)
        end = eval_poly(self.stop.coeffs, np.array([self.stop.duration_s]))[:, 0, :]
        self._done_form = HarmonicForm(0.0, end)
        self._track_form: tuple[HarmonicForm, HarmonicForm] | None = None  # (the trajectory's, shifted to the plan)

    @property
    def duration_s(self) -> float:
        """Absolute end time of the plan (vehicle time, s): after it, the stop point is held."""
        return self.t_end_s

    def phase_at(self, t_s: float) -> str:
        """'hold', 'transfer', 'track', 'stop' or 'done' at vehicle time t_s."""
        if t_s < self.transfer.t_start_s:
            return "hold"
        if t_s < self.t_track_start_s:
            return "transfer"
        if t_s <= self.t_track_end_s:
            return "track"
        if t_s <= self.t_end_s:
            return "stop"
        return "done"

    def sample_flat_outputs(self, t_s: ArrayLike) -> FloatArray:
        """Flat outputs (4, N, 4) at absolute times t_s (N,)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        if not t.size:
            return np.zeros((4, 0, 4))
        tl = t.ravel().tolist()
        lo, hi = min(tl), max(tl)
        # fast paths: every time in one segment (the NLQT's horizon almost always is)
        if self.t_track_start_s <= lo and hi <= self.t_track_end_s:
            return self._track_flat(t)
        if self.transfer.t_start_s <= lo and hi < self.t_track_start_s:
            return self.transfer.flat(t)
        if lo > self.t_track_end_s:
            return self.stop.flat(t)
        out = np.zeros((4, t.size, 4))
        hold = t < self.transfer.t_start_s
        if hold.any():
            out[0, hold, :3] = self.p0_ned_m
            out[0, hold, 3] = self.yaw0_rad
        for mask, fn in (
            ((t >= self.transfer.t_start_s) & (t < self.t_track_start_s), self.transfer.flat),
            ((t >= self.t_track_start_s) & (t <= self.t_track_end_s), self._track_flat),
            (t > self.t_track_end_s, self.stop.flat),
        ):
            if mask.any():
                out[:, mask, :] = fn(t[mask])
        return out

    def closed_form(self, t_lo_s: float, t_hi_s: float) -> HarmonicForm | None:
        """The plan in closed form on [t_lo_s, t_hi_s] where it has one: a hold (before the transfer, after the
        stop) or the tracked trajectory's own form (shifted to the tracking phase, yaw offset applied); None on
        the transfer and stop polynomials and across joins. Each test is the one :meth:`sample_flat_outputs`
        makes for the same times, so the two never disagree on where a segment ends."""
        if t_hi_s < self.transfer.t_start_s:
            return self._hold_form if t_lo_s == t_lo_s else None  # (not for nan)
        stop = self.stop
        if t_lo_s > self.t_track_end_s and t_lo_s - stop.t_start_s >= stop.duration_s and t_hi_s < math.inf:
            return self._done_form
        ts = self.t_track_start_s
        if not (ts <= t_lo_s and t_hi_s <= self.t_track_end_s):
            return None
        inner = self.trajectory.closed_form(t_lo_s - ts, t_hi_s - ts)
        if inner is None:
            return None
        if self._track_form is None or not (self._track_form[0] is inner or self._track_form[0] == inner):
            self._track_form = (inner, inner.shifted(ts + inner.t0_s, self._yaw_offset))
        return self._track_form[1]

    def _track_flat(self, t: FloatArray) -> FloatArray:
        d = self.trajectory.sample_flat_outputs(t - self.t_track_start_s)
        if self._yaw_offset != 0.0:
            d[0, :, 3] += self._yaw_offset
        return d

    def sample(self, t_s: float) -> Reference:
        """Reference at absolute time t_s (s)."""
        d = self.sample_flat_outputs(np.array([t_s]))[:, 0, :]
        d[0, 3] = wrap_pi(float(d[0, 3]))
        return reference_from_flat(t_s, d)

    def describe(self) -> dict:
        """Segment times for the report (vehicle time, s)."""
        return {
            "t0_s": self.t0_s,
            "transfer_start_s": self.transfer.t_start_s,
            "transfer_duration_s": self.transfer.duration_s,
            "track_start_s": self.t_track_start_s,
            "track_end_s": self.t_track_end_s,
            "stop_duration_s": self.stop.duration_s,
            "p0_ned_m": self.p0_ned_m.tolist(),
            "stop_point_ned_m": self.stop_point_ned_m.tolist(),
        }


class HoldReference:
    """Hold one point (the reference before OFFBOARD is confirmed); Trajectory protocol, time-invariant."""

    def __init__(self, pos_ned_m: ArrayLike, yaw_rad: float) -> None:
        self.pos_ned_m = np.asarray(pos_ned_m, dtype=float).reshape(3)
        self.yaw_rad = float(yaw_rad)
        self.duration_s = math.inf
        self._form = constant_form(self.pos_ned_m, self.yaw_rad)

    def closed_form(self, t_lo_s: float, t_hi_s: float) -> HarmonicForm | None:
        """The held point as a (constant) closed form, at all finite times >= 0."""
        return self._form if t_lo_s >= 0.0 and t_hi_s < math.inf else None

    def sample_flat_outputs(self, t_s: ArrayLike) -> FloatArray:
        """(4, N, 4): the point, zero derivatives."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        out = np.zeros((4, t.size, 4))
        out[0, :, :3] = self.pos_ned_m
        out[0, :, 3] = self.yaw_rad
        return out

    def sample(self, t_s: float) -> Reference:
        """Reference at t_s."""
        return reference_from_flat(t_s, self.sample_flat_outputs(np.array([t_s]))[:, 0, :])
