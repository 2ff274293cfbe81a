"""Estimator front-ends of the offboard process: the EKF (``--estimator ekf``) or raw telemetry (``none``).

Both take the vehicle's NOISY telemetry only (LOCAL_POSITION_NED, ATTITUDE; stamped by time_boot_ms, s) and
the commanded input, and give the controller an :class:`offboard.controller.Estimate`. They never see the
ground truth (SIM_STATE / ODOMETRY go to :class:`offboard.scoring.Scorer` only).

``none`` is the paper's "before EKF" case: the latest measurement as it came, velocity and body rates from
the telemetry too (LOCAL_POSITION_NED vx, vy, vz; ATTITUDE rollspeed, pitchspeed, yawspeed). A non-finite,
duplicate or out-of-order sample is dropped (the last good one is held) and counted.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike

from offboard.config import OffboardConfig
from offboard.controller import Estimate
from offboard.ekf import BLOCKS, QuadEkf


@dataclass
class RawStats:
    """What the raw front-end dropped."""

    accepted: dict[str, int] = field(default_factory=lambda: {"position": 0, "attitude": 0})
    non_finite: int = 0
    out_of_order: int = 0
    duplicate: int = 0


class Estimator(Protocol):
    """Measurement sink + estimate source, in vehicle time (s)."""

    name: str
    #: hold measurements this long behind the newest stamp to fuse them in stamp order (s; the runtime sets it
    #: from the link's jitter in real time, 0 in lockstep)
    reorder_lag_s: float

    def on_position(self, t_s: float, pos_ned_m: ArrayLike, vel_ned_m_s: ArrayLike) -> bool:
        """LOCAL_POSITION_NED sample (3,) m, (3,) m/s stamped t_s (s); True if taken (an EKF may still gate it
        when it fuses the stamp)."""
        ...

    def on_attitude(self, t_s: float, euler_rad: ArrayLike, rate_frd_rad_s: ArrayLike) -> bool:
        """ATTITUDE sample [phi, theta, psi] rad, [p, q, r] rad/s stamped t_s (s); True if taken."""
        ...

    def ready(self) -> bool:
        """True once an estimate can be given."""
        ...

    def estimate(self, t_s: float) -> Estimate:
        """The estimate at vehicle time t_s (the EKF predicts to it)."""
        ...

    def set_input(self, t_s: float, u: ArrayLike, thrust_known: bool = True, torques_known: bool = True) -> None:
        """The input [U1 N, U2, U3, U4 N m] applied from t_s on (the EKF's process model); a part the vehicle
        makes itself (its own controller) is flagged unknown."""
        ...

    def stats_dict(self) -> dict:
        """Counters for the report."""
        ...


def _finite(*vecs: ArrayLike) -> bool:
    try:
        return all(math.isfinite(float(x)) for v in vecs for x in np.ravel(v))
    except (TypeError, ValueError):
        return False


class RawEstimator:
    """``--estimator none``: the latest good measurement, held (module docstring)."""

    name = "none"
    reorder_lag_s = 0.0  # (the latest sample is used as it comes)

    def __init__(self) -> None:
        self._pos: tuple[float, np.ndarray, np.ndarray] | None = None
        self._att: tuple[float, np.ndarray, np.ndarray] | None = None
        self.stats = RawStats()

    def _accept(self, kind: str, last: tuple | None, t_s: float, a: ArrayLike, b: ArrayLike) -> tuple | None:
        if not (_finite(a, b) and math.isfinite(t_s)):
            self.stats.non_finite += 1
            return None
        if last is not None:
            if t_s == last[0]:
                self.stats.duplicate += 1
                return None
            if t_s < last[0]:
                self.stats.out_of_order += 1
                return None
        self.stats.accepted[kind] += 1
        return (float(t_s), np.asarray(a, dtype=float).reshape(3).copy(), np.asarray(b, dtype=float).reshape(3).copy())

    def on_position(self, t_s: float, pos_ned_m: ArrayLike, vel_ned_m_s: ArrayLike) -> bool:
        new = self._accept("position", self._pos, t_s, pos_ned_m, vel_ned_m_s)
        if new is not None:
            self._pos = new
        return new is not None

    def on_attitude(self, t_s: float, euler_rad: ArrayLike, rate_frd_rad_s: ArrayLike) -> bool:
        new = self._accept("attitude", self._att, t_s, euler_rad, rate_frd_rad_s)
        if new is not None:
            self._att = new
        return new is not None

    def ready(self) -> bool:
        return self._pos is not None and self._att is not None

    def estimate(self, t_s: float) -> Estimate:
        assert self._pos is not None and self._att is not None
        return Estimate(self._pos[1].copy(), self._pos[2].copy(), self._att[1].copy(), self._att[2].copy())

    def set_input(self, t_s: float, u: ArrayLike, thrust_known: bool = True, torques_known: bool = True) -> None:
        return

    def stats_dict(self) -> dict:
        s = self.stats
        return {"accepted": dict(s.accepted), "non_finite": s.non_finite, "out_of_order": s.out_of_order,
                "duplicate": s.duplicate}  # fmt: skip


#: the longest the controller's estimate is propagated ahead of the filter (s); a longer silence (a link outage)
#: moves the filter itself on, with its covariance growing, and the samples still in flight then come too late.
#: 0.3 s: a process that stalled (a loaded machine) still finds the datagrams queued meanwhile a place, and the
#: propagation over the inputs of an outage stays bounded (75 at 250 Hz)
MAX_HORIZON_S = 0.3
#: the longest the front-end holds measurements back to put them in stamp order (s; :attr:`EkfEstimator.reorder_lag_s`)
MAX_REORDER_LAG_S = 0.03
#: the reorder lag as a fraction of the delay spread the link shows (:attr:`offboard.vehicle_clock.VehicleClock.
#: jitter_s`). Holding samples for the whole spread puts every overtaken sample back in order, but the filter
#: then runs that much further behind, and the estimate is propagated over more inputs whose arrival time at the
#: vehicle is itself uncertain. Half the spread drops the samples overtaken by more than that (counted ``late``)
#: and tracks better: 40 seeded flights through 20 % loss and 20 +- 10 ms each way (docs/results.md, "The reorder
#: lag") gave median 0.752 mm and worst 0.928 mm with half, 0.845 / 0.998 mm with the whole spread, 0.818 / 1.0 mm
#: with none.
REORDER_LAG_FRACTION = 0.5


class EkfEstimator:
    """``--estimator ekf``: :class:`offboard.ekf.QuadEkf`, initialised from the first position + attitude.

    Position and angles are always fused (the paper's measurements); the telemetry's velocity and body rates
    too when the config says so ([ekf] fuse_velocity, fuse_rates; both default on) or ``fuse_velocity`` /
    ``fuse_rates`` override it. Until the EKF starts, samples are kept to initialise it (position, velocity,
    angles, rates).

    Time: every measurement is fused at its own stamp (time_boot_ms, vehicle s), whenever it arrives, and the
    controller gets the estimate at the time it asks for (the vehicle's "now"):

    * the measurements of one stamp (LOCAL_POSITION_NED and ATTITUDE carry the same time_boot_ms) are gathered
      and fused in ONE :meth:`offboard.ekf.QuadEkf.update`, in stamp order, once they are older than the newest
      stamp by :attr:`reorder_lag_s` (0 in lockstep: when the next stamp arrives or the estimate is asked for;
      over a jittery link the runtime sets it to half the delay spread it sees, :data:`REORDER_LAG_FRACTION`,
      so samples overtaken in flight by less than that still find their place). A sample older than the filter
      (its slot already fused) is dropped and counted (``late``), a repeated one (same stamp and block) too
      (``duplicate``);
    * the filter stays at its newest fused stamp; :meth:`estimate` at a later time propagates the mean from
      there with the inputs given since (:meth:`offboard.ekf.QuadEkf.mean_at`), and :meth:`set_input` for a
      later time is held until the filter gets there, so the filter applies each input from the time it was
      given. The filter is kept within :data:`MAX_HORIZON_S` of the time asked for: a longer silence (a link
      outage) moves the filter itself on.
    """

    name = "ekf"
    #: the filter it runs (:class:`offboard.ukf.UkfEstimator` runs the unscented one)
    filter_class: type[QuadEkf] = QuadEkf

    def __init__(
        self,
        config: OffboardConfig,
        fuse_rates: bool | None = None,
        fuse_velocity: bool | None = None,
    ) -> None:
        self._cfg = config
        self._ekf: QuadEkf | None = None
        self._first_pos: tuple[float, np.ndarray, np.ndarray | None] | None = None
        self._first_att: tuple[float, np.ndarray, np.ndarray | None] | None = None
        self._fuse_rates = config.ekf.fuse_rates if fuse_rates is None else bool(fuse_rates)
        self._fuse_vel = config.ekf.fuse_velocity if fuse_velocity is None else bool(fuse_velocity)
        self._pre_non_finite = 0
        self._input_known = (False, False)  # until told: the vehicle's own controller flies
        #: from the control tick that commands an input to the vehicle applying it (s; [ekf] input_delay_s)
        self._input_delay_s = config.ekf.input_delay_s
        self._pending: dict[float, dict[str, ArrayLike]] = {}  # stamp -> blocks, not fused yet
        self._newest = -math.inf  # newest stamp gathered
        # (t it acts from, u, known flags), after the filter time
        self._inputs: list[tuple[float, ArrayLike, bool, bool]] = []
        #: hold measurements this long behind the newest stamp before fusing them in order (s; 0: lockstep)
        self.reorder_lag_s = 0.0
        self._late = 0  # samples older than the filter: dropped
        self._duplicate = 0  # a stamp and block gathered twice
        self._horizon_moves = 0  # times the filter was moved on through a gap (MAX_HORIZON_S)
        self._ff: tuple[float, np.ndarray] | None = None  # (t, the low-passed disturbance feedforward)

    @property
    def ekf(self) -> QuadEkf | None:
        """The filter (None before initialisation)."""
        return self._ekf

    def _maybe_start(self) -> None:
        if self._ekf is not None or self._first_pos is None or self._first_att is None:
            return
        t0 = max(self._first_pos[0], self._first_att[0])
        x0 = np.zeros(12)
        x0[0:3] = self._first_pos[1]
        x0[6:9] = self._first_att[1]
        if self._fuse_vel and self._first_pos[2] is not None:
            x0[3:6] = self._first_pos[2]
        if self._fuse_rates and self._first_att[2] is not None:
            x0[9:12] = self._first_att[2]
        self._ekf = self.filter_class(self._cfg, x0=x0, t0_s=t0)
        self._ekf.set_input_model(*self._input_known)

    def _gather(self, t_s: float, blocks: dict[str, ArrayLike]) -> bool:
        assert self._ekf is not None
        if not t_s >= self._ekf.t_s:  # its slot is fused already (or nan)
            self._late += 1
            return False
        gathered = self._pending.setdefault(t_s, {})
        if not gathered.keys().isdisjoint(blocks):
            self._duplicate += 1
            return False
        gathered.update(blocks)
        if t_s > self._newest:
            self._newest = t_s
            self._release(t_s - self.reorder_lag_s, inclusive=False)
        return True

    def _release(self, until_s: float, inclusive: bool = True) -> None:
        """Fuse the gathered stamps up to ``until_s`` (or before it), in stamp order."""
        if not self._pending:
            return
        ekf = self._ekf
        assert ekf is not None
        for stamp in sorted(self._pending):
            if stamp > until_s or (stamp == until_s and not inclusive):
                break
            blocks = self._pending.pop(stamp)
            self._advance(stamp)
            ekf.update(stamp, blocks)

    def _advance(self, t_s: float) -> None:
        """Move the filter to t_s applying the held inputs from their times."""
        ekf = self._ekf
        assert ekf is not None
        while self._inputs and self._inputs[0][0] <= t_s:
            t_i, u, thrust_known, torques_known = self._inputs.pop(0)
            ekf.predict_to(t_i)  # the old input up to t_i
            ekf.set_input_model(thrust_known, torques_known)
            ekf.predict_to(t_i, u)
        ekf.predict_to(t_s)

    def on_position(self, t_s: float, pos_ned_m: ArrayLike, vel_ned_m_s: ArrayLike) -> bool:
        if self._ekf is None:
            if not (_finite(pos_ned_m) and math.isfinite(t_s)):
                self._pre_non_finite += 1
                return False
            vel = _vec3(vel_ned_m_s)
            self._first_pos = (float(t_s), np.asarray(pos_ned_m, dtype=float).reshape(3).copy(), vel)
            self._maybe_start()
            return True
        return self._gather(t_s, {"position": pos_ned_m, "velocity": vel_ned_m_s} if self._fuse_vel
                            else {"position": pos_ned_m})  # fmt: skip

    def on_attitude(self, t_s: float, euler_rad: ArrayLike, rate_frd_rad_s: ArrayLike) -> bool:
        if self._ekf is None:
            if not (_finite(euler_rad) and math.isfinite(t_s)):
                self._pre_non_finite += 1
                return False
            rates = _vec3(rate_frd_rad_s)
            self._first_att = (float(t_s), np.asarray(euler_rad, dtype=float).reshape(3).copy(), rates)
            self._maybe_start()
            return True
        return self._gather(t_s, {"attitude": euler_rad, "rate": rate_frd_rad_s} if self._fuse_rates
                            else {"attitude": euler_rad})  # fmt: skip

    def ready(self) -> bool:
        return self._ekf is not None

    def _catch_up(self, t_s: float) -> None:
        """Fuse what the reorder lag allows; keep the filter within :data:`MAX_HORIZON_S` of t_s (a silence moves
        it on, its covariance growing; samples in flight older than that then come too late)."""
        ekf = self._ekf
        assert ekf is not None
        self._release(self._newest - self.reorder_lag_s)
        if t_s - ekf.t_s > MAX_HORIZON_S:  # no data for a while (or the reorder lag is behind): keep the horizon
            self._horizon_moves += 1
            self._release(t_s - MAX_HORIZON_S)
            self._advance(t_s - MAX_HORIZON_S)

    def estimate(self, t_s: float) -> Estimate:
        ekf = self._ekf
        assert ekf is not None
        self._catch_up(t_s)
        if t_s <= ekf.t_s:  # (the filter is there already: it never goes back in time)
            e = ekf.estimate()
            d = e.disturbance_ned_m_s2
            return e if d is None else e._replace(disturbance_ned_m_s2=self._smooth(t_s, d))
        x = ekf.mean_at(t_s, [(t, u) for t, u, _, _ in self._inputs])
        return Estimate(x[0:3], x[3:6], x[6:9], x[9:12], self._smooth(t_s, ekf.feedforward(x)))

    def _smooth(self, t_s: float, d: np.ndarray | None) -> np.ndarray | None:
        """The disturbance feedforward (3, NED, m/s^2) through a first-order low-pass of [ekf]
        disturbance_feedforward_tau_s (restarted at a step back in time; while the vehicle's own controller flies
        the held value passes straight through, so our commands start from it)."""
        tau = self._cfg.ekf.disturbance_feedforward_tau_s
        if d is None or tau <= 0.0:
            return d
        prev = self._ff
        if prev is None or not t_s > prev[0] or not self._input_known[0]:
            self._ff = (t_s, d)
            return d
        out = prev[1] + (1.0 - math.exp(-(t_s - prev[0]) / tau)) * (d - prev[1])
        self._ff = (t_s, out)
        return out

    def set_input(self, t_s: float, u: ArrayLike, thrust_known: bool = True, torques_known: bool = True) -> None:
        """The input commanded at tick t_s (s): it acts from t_s + [ekf] input_delay_s (the vehicle's own timing)."""
        self._input_known = (bool(thrust_known), bool(torques_known))
        ekf = self._ekf
        if ekf is None:
            return
        self._catch_up(t_s)
        t_act = t_s + self._input_delay_s
        if t_act > ekf.t_s:  # the filter gets there with the measurements (or the horizon)
            self._inputs.append((float(t_act), u, *self._input_known))
            return
        if t_act != ekf.t_s:
            ekf.predict_to(t_act)  # the old input up to then (nothing, for an instant already passed)
        ekf.set_input_model(*self._input_known)
        ekf.predict_to(max(t_act, ekf.t_s), u)

    def set_disturbance(self, accel_ned_m_s2: tuple[float, float, float] | None) -> None:
        """An estimated unmodelled acceleration (NED, m/s^2; None: none) the process model adds from now on
        (:attr:`offboard.ekf.QuadEkf.external_accel_ned_m_s2`). A filter with its own disturbance states ignores
        it (they estimate the same acceleration: adding it would count it twice)."""
        if self._ekf is not None and self._ekf.disturbance_ned_m_s2 is None:
            self._ekf.external_accel_ned_m_s2 = accel_ned_m_s2

    def stats_dict(self) -> dict:
        if self._ekf is None:
            return {"started": False, "non_finite": self._pre_non_finite}
        s = self._ekf.stats
        return {
            "started": True,
            "accepted": dict(s.accepted),
            "out_of_order": s.out_of_order + self._late,
            "late": self._late,
            "duplicate": s.duplicate + self._duplicate,
            "non_finite": s.non_finite + self._pre_non_finite,
            "gated": s.gated,
            "gated_by": dict(s.gated_by),
            "covariance_repairs": s.covariance_repairs,
            "covariance_capped": s.covariance_capped,
            "horizon_moves": self._horizon_moves,
            "reorder_lag_s": self.reorder_lag_s,
            "fused": {"position": True, "velocity": self._fuse_vel, "attitude": True, "rate": self._fuse_rates},
            "measurement_var": self._ekf.measurement_variances,
            "nis_mean": {k: _nan_to_none(s.nis_mean(k)) for k in BLOCKS},
            # the disturbance states' estimate at the end (NED, m/s^2; None without them)
            "disturbance_ned_m_s2": None if (d := self._ekf.disturbance_ned_m_s2) is None else d.tolist(),
        }


def _vec3(v: ArrayLike) -> np.ndarray | None:
    """A finite (3,) copy of v, or None."""
    return np.asarray(v, dtype=float).reshape(3).copy() if _finite(v) and np.size(v) == 3 else None


def _nan_to_none(x: float) -> float | None:
    return None if not math.isfinite(x) else float(x)


def _ukf(config: OffboardConfig) -> Estimator:
    from offboard.ukf import UkfEstimator  # (it builds on this module)

    return UkfEstimator(config)


#: name -> factory(config) of the estimators ``--estimator`` can select. Add an entry to offer a new one by name.
ESTIMATORS: dict[str, Callable[[OffboardConfig], Estimator]] = {
    "ekf": EkfEstimator,
    "ukf": _ukf,
    "none": lambda config: RawEstimator(),
}


def make_estimator(name: str, config: OffboardConfig) -> Estimator:
    """The estimator registered as ``name`` (:data:`ESTIMATORS`: 'ekf', 'ukf' or 'none')."""
    factory = ESTIMATORS.get(name)
    if factory is None:
        raise ValueError(f"unknown estimator {name!r}: choose one of {', '.join(ESTIMATORS)}")
    return factory(config)
