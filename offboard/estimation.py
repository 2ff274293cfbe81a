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
from collections import deque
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


class EkfEstimator:
    """``--estimator ekf``: :class:`offboard.ekf.QuadEkf`, initialised from the first position + attitude.

    Position and angles are always fused (the paper's measurements); the telemetry's velocity and body rates
    too when the config says so ([ekf] fuse_velocity, fuse_rates; both default on) or ``fuse_velocity`` /
    ``fuse_rates`` override it. Until the EKF starts, samples are kept to initialise it (position, velocity,
    angles, rates).

    The measurements of one stamp (LOCAL_POSITION_NED and ATTITUDE carry the same time_boot_ms) are gathered
    and fused in one :meth:`offboard.ekf.QuadEkf.update` when the next stamp arrives or when the estimate or
    the input is asked for (:meth:`estimate`, :meth:`set_input`): one joint update per control tick.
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
        self._stamp = math.nan  # of the gathered measurements
        self._gathered: dict[str, ArrayLike] = {}
        self._stale = 0  # samples older than the filter (or the gathered stamp): dropped at once
        self._input_delay_s = config.ekf.input_delay_s
        # commanded inputs not yet applied by the vehicle: (t_s it acts from, u, (thrust known, torques known))
        self._pending: deque[tuple[float, list[float], tuple[bool, bool]]] = deque()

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
        if not t_s >= max(self._ekf.t_s, self._stamp if self._gathered else -math.inf):  # stale (or nan)
            self._stale += 1
            return False
        if t_s != self._stamp or not self._gathered.keys().isdisjoint(blocks):
            self._fuse_gathered()
        self._stamp = t_s
        self._gathered.update(blocks)
        return True

    def _fuse_gathered(self) -> None:
        if self._gathered and self._ekf is not None:
            self._apply_inputs(self._stamp)
            self._ekf.update(self._stamp, self._gathered)
        self._gathered = {}

    def _apply_inputs(self, t_s: float) -> None:
        """Hand the filter, in order, every commanded input that acts by t_s (s): the filter propagates with the
        previous input up to the instant each one acts ([ekf] input_delay_s after the tick that commanded it),
        then with it."""
        ekf = self._ekf
        assert ekf is not None
        while self._pending and self._pending[0][0] <= t_s:
            t_act, u, known = self._pending.popleft()
            ekf.predict_to(t_act)  # (False, and nothing done, for an instant already passed: it acts from now)
            ekf.set_input_model(*known)
            ekf.predict_to(max(t_act, ekf.t_s), u)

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

    def estimate(self, t_s: float) -> Estimate:
        assert self._ekf is not None
        self._fuse_gathered()
        self._apply_inputs(t_s)
        self._ekf.predict_to(t_s)
        return self._ekf.estimate()

    def set_input(self, t_s: float, u: ArrayLike, thrust_known: bool = True, torques_known: bool = True) -> None:
        self._input_known = (bool(thrust_known), bool(torques_known))
        if self._ekf is not None:
            self._fuse_gathered()
            self._pending.append((t_s + self._input_delay_s, list(np.ravel(u)), self._input_known))
            self._apply_inputs(t_s)

    def set_disturbance(self, accel_ned_m_s2: tuple[float, float, float] | None) -> None:
        """An estimated unmodelled acceleration (NED, m/s^2; None: none) the process model adds from now on
        (:attr:`offboard.ekf.QuadEkf.external_accel_ned_m_s2`)."""
        if self._ekf is not None:
            self._ekf.external_accel_ned_m_s2 = accel_ned_m_s2

    def stats_dict(self) -> dict:
        if self._ekf is None:
            return {"started": False, "non_finite": self._pre_non_finite}
        s = self._ekf.stats
        return {
            "started": True,
            "accepted": dict(s.accepted),
            "out_of_order": s.out_of_order + self._stale,
            "duplicate": s.duplicate,
            "non_finite": s.non_finite + self._pre_non_finite,
            "gated": s.gated,
            "gated_by": dict(s.gated_by),
            "covariance_repairs": s.covariance_repairs,
            "covariance_capped": s.covariance_capped,
            "fused": {"position": True, "velocity": self._fuse_vel, "attitude": True, "rate": self._fuse_rates},
            "measurement_var": self._ekf.measurement_variances,
            "nis_mean": {k: _nan_to_none(s.nis_mean(k)) for k in BLOCKS},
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
