"""What the offboard's loop measures about itself (no ground truth here): the control effort and saturation over
the tracking window (:class:`ControlStats`), and the control loop's cycle times and missed deadlines in constant
memory (:class:`LoopTiming`, over a :class:`CycleHistogram`). Running sums, so an hour's flight holds the same
memory as a minute's; the report (:mod:`offboard.report`) reads their summaries."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike


@dataclass
class ControlStats:
    """Control effort and saturation over the tracking window (commands only): running sums."""

    ticks: int = 0
    saturated: int = 0
    clamped_output: int = 0
    tilt_clamped: int = 0
    fallback: int = 0
    _thrust_sum: float = 0.0
    _thrust_sq: float = 0.0
    _torque_sq: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])

    def add(self, thrust_n: float, torque_frd_n_m: ArrayLike, saturated: bool, clamped_output: bool,
            tilt_clamped: bool, fallback: bool) -> None:  # fmt: skip
        """One tracking-phase command."""
        self.ticks += 1
        self.saturated += int(saturated)
        self.clamped_output += int(clamped_output)
        self.tilt_clamped += int(tilt_clamped)
        self.fallback += int(fallback)
        th = float(thrust_n)
        self._thrust_sum += th
        self._thrust_sq += th * th
        self._torque_sq = [s + float(v) * float(v) for s, v in zip(self._torque_sq, np.ravel(torque_frd_n_m)[:3],
                                                                    strict=True)]  # fmt: skip

    def summary(self, dt_s: float) -> dict:
        """Effort: mean / RMS thrust (N), RMS torques (N m), integral of squared torque (N^2 m^2 s)."""
        if not self.ticks:
            return {"ticks": 0, "saturated": self.saturated, "clamped_output": self.clamped_output,
                    "tilt_clamped": self.tilt_clamped, "fallback": self.fallback}  # fmt: skip
        n = self.ticks
        return {
            "ticks": n,
            "thrust_mean_n": self._thrust_sum / n,
            "thrust_rms_n": math.sqrt(self._thrust_sq / n),
            "torque_rms_n_m": [math.sqrt(s / n) for s in self._torque_sq],
            "torque_sq_integral_n2_m2_s": sum(self._torque_sq) * dt_s,
            "saturated": self.saturated,
            "clamped_output": self.clamped_output,
            "tilt_clamped": self.tilt_clamped,
            "fallback": self.fallback,
        }


#: the cycle-time histogram: bins 2 % wide from 0.1 us to ~100 s (a percentile is good to 2 %)
_HIST_RATIO = 1.02
_HIST_MIN_US = 0.1
_HIST_BINS = int(math.log(1e9) / math.log(_HIST_RATIO)) + 2
#: vehicle seconds of cycles per entry of :attr:`LoopTiming.windows` (one minute)
WINDOW_S = 60.0
#: vehicle seconds of deadlines :attr:`LoopTiming.recent_missed_fraction` looks back over
OVERLOAD_WINDOW_S = 2.0


class CycleHistogram:
    """Counts of cycle times (us) in log-spaced bins; percentiles to the bin's 2 %."""

    def __init__(self) -> None:
        self.counts = np.zeros(_HIST_BINS, dtype=np.int64)
        self.n = 0

    @staticmethod
    def _bin(us: float) -> int:
        if not us > _HIST_MIN_US:
            return 0
        return min(_HIST_BINS - 1, 1 + int(math.log(us / _HIST_MIN_US) / math.log(_HIST_RATIO)))

    def add(self, us: float) -> None:
        self.counts[self._bin(us)] += 1
        self.n += 1

    def percentile(self, q: float) -> float | None:
        """The q-th percentile (0..100), the geometric middle of its bin; None before any cycle."""
        if self.n == 0:
            return None
        k = int(np.searchsorted(np.cumsum(self.counts), max(1.0, q / 100.0 * self.n)))
        if k == 0:
            return _HIST_MIN_US
        return _HIST_MIN_US * _HIST_RATIO ** (k - 0.5)


@dataclass
class LoopTiming:
    """Cycle times of the control loop and missed deadlines, in constant memory: a histogram of every cycle
    (:class:`CycleHistogram`), the last :data:`RECENT` cycles (us, for live views), one summary per
    :data:`WINDOW_S` of cycles (:attr:`windows`: p50 / p99 / max us, missed; a drift shows there), and the
    missed fraction of the last :data:`OVERLOAD_WINDOW_S` of deadlines (:attr:`recent_missed_fraction`, the
    overload guard's).

    A deadline is missed when its cycle overran the period, started more than a period late, or never ran:
    a real-time loop that wakes late runs only the newest due tick and skips the older ones (:meth:`skip`),
    since setpoints computed for moments already past would only queue behind it.
    """

    RECENT = 250
    period_s: float
    late_wakeups: int = 0
    overruns: int = 0
    skipped: int = 0
    max_lateness_us: float = 0.0
    cycle_max_us: float = 0.0
    recent_us: deque = field(default_factory=lambda: deque(maxlen=LoopTiming.RECENT))
    windows: list[dict] = field(default_factory=list)
    _hist: CycleHistogram = field(default_factory=CycleHistogram)
    _win: CycleHistogram = field(default_factory=CycleHistogram)
    _missed_cycles: int = 0
    _win_missed: int = 0
    _win_max_us: float = 0.0
    _recent_missed: deque = field(default_factory=deque)  # 0/1 per deadline, the last OVERLOAD_WINDOW_S
    _recent_missed_sum: int = 0

    def add(self, cycle_s: float, lateness_s: float = 0.0) -> None:
        """One cycle: compute time, and how late it started after its deadline (real-time mode), s."""
        us = cycle_s * 1e6
        self._hist.add(us)
        self._win.add(us)
        self.recent_us.append(us)
        self.cycle_max_us = max(self.cycle_max_us, us)
        self._win_max_us = max(self._win_max_us, us)
        missed = 0
        if cycle_s > self.period_s:
            self.overruns += 1
            missed = 1
        if lateness_s > self.period_s:
            self.late_wakeups += 1
            missed = 1
        self._missed_cycles += missed
        self._win_missed += missed
        self._remember(missed, 1)
        self.max_lateness_us = max(self.max_lateness_us, lateness_s * 1e6)
        if self._win.n >= max(1, round(WINDOW_S / self.period_s)):
            self.windows.append({"cycles": self._win.n, "cycle_p50_us": self._win.percentile(50),
                                 "cycle_p99_us": self._win.percentile(99), "cycle_max_us": self._win_max_us,
                                 "missed_deadlines": self._win_missed})  # fmt: skip
            self._win, self._win_missed, self._win_max_us = CycleHistogram(), 0, 0.0

    def skip(self, n: int) -> None:
        """``n`` deadlines passed without a cycle (the loop woke too late and runs only the newest)."""
        if n > 0:
            self.skipped += n
            self._win_missed += n
            self._remember(1, n)

    def _remember(self, missed: int, n: int) -> None:
        keep = max(1, round(OVERLOAD_WINDOW_S / self.period_s))
        for _ in range(min(n, keep)):
            self._recent_missed.append(missed)
            self._recent_missed_sum += missed
            if len(self._recent_missed) > keep:
                self._recent_missed_sum -= self._recent_missed.popleft()

    @property
    def recent_missed_fraction(self) -> float:
        """Missed deadlines over the last :data:`OVERLOAD_WINDOW_S` (0 until that many deadlines have passed)."""
        if len(self._recent_missed) < max(1, round(OVERLOAD_WINDOW_S / self.period_s)):
            return 0.0
        return self._recent_missed_sum / len(self._recent_missed)

    @property
    def cycles(self) -> int:
        """Cycles so far."""
        return self._hist.n

    @property
    def deadlines(self) -> int:
        """Deadlines so far: the cycles run and the ones skipped."""
        return self._hist.n + self.skipped

    @property
    def missed_deadlines(self) -> int:
        """Deadlines missed: cycles that overran their period or started more than one period late (each
        counted once), and deadlines skipped."""
        return self._missed_cycles + self.skipped

    def summary(self) -> dict:
        """p50 / p99 / max cycle time (us; percentiles to 2 %), counts, and the per-window summaries."""
        n = self.cycles
        return {
            "cycles": n,
            "period_us": self.period_s * 1e6,
            "cycle_p50_us": self._hist.percentile(50),
            "cycle_p99_us": self._hist.percentile(99),
            "cycle_max_us": self.cycle_max_us if n else None,
            "deadlines": self.deadlines,
            "missed_deadlines": self.missed_deadlines,
            "missed_fraction": (self.missed_deadlines / self.deadlines) if self.deadlines else None,
            "overruns": self.overruns,
            "late_wakeups": self.late_wakeups,
            "skipped_deadlines": self.skipped,
            "max_lateness_us": self.max_lateness_us,
            "windows": list(self.windows),
        }
