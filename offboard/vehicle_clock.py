"""The vehicle's clock as the offboard sees it in real time (:class:`VehicleClock`): its "now" from the
measurements' own stamps and arrival times, the link's jitter, and the setpoints' lead from TIMESYNC round
trips. Pure: wall times are arguments. The offboard core (:mod:`offboard.core`) ticks on it in real time; the
EKF front-end (:class:`offboard.estimation.EkfEstimator`) waits its jitter.
"""

from __future__ import annotations

import math
import statistics
from collections import deque


class VehicleClock:
    """The vehicle's clock as the offboard sees it in real time, from the measurements' own stamps.

    The vehicle's clock runs at a rate r of the wall clock (1 in real time; less when a loaded vehicle falls
    behind its pacing; its ``--speedup``), r estimated from the samples of the last ``rate_window_s`` (first and
    last, a sample kept every 50 ms). A sample stamped s that arrived at wall time a says the vehicle's time at
    wall time w is at least ``s + r (w - a)``; the largest of these over the samples of the last ``window_s`` is
    the least delayed sample's, so :meth:`now` is the vehicle's time less the link's smallest delay (which one-way
    stamps cannot see: ~0.1 ms on loopback, 10 ms through ``quad-netem --delay 20 --jitter 10``).
    :attr:`jitter_s` (the spread of ``s - r a`` over the window, vehicle s) is how far samples overtake each other
    in flight; the EKF front-end waits half of it to put them back in order
    (:attr:`offboard.estimation.EkfEstimator.reorder_lag_s`, :data:`offboard.estimation.REORDER_LAG_FRACTION`).

    A setpoint sent now takes effect at the vehicle :attr:`uplink_s` later: half the median round trip of the
    runtime's TIMESYNC probes (:meth:`on_round_trip`; a symmetric link assumed). The real-time control tick
    runs at the time its setpoint applies (:meth:`tick_time`): ``now(wall)`` plus :attr:`lead_s`, the uplink
    and the downlink's smallest delay, which :meth:`now` cannot see (half the round trip less half the
    jitter). Without the lead the NLQT went unstable behind 20 +- 10 ms each way
    (tests/offboard_process/test_offproc_lossy.py); with the uplink alone it was still 20 ms early behind a
    steady 20 ms each way, and the real vehicle's S2 diverged (3-D RMSE 632 mm in memory against 0.37 mm
    clean; tests/offboard_process/test_offproc_rt_vehicle.py).

    Args:
        window_s: wall seconds of samples :meth:`now` and :attr:`jitter_s` consider.
        rate_window_s: wall seconds over which the rate is measured.
    """

    RATE_SAMPLE_S = 0.05
    #: round trips remembered (the median of these: about 10 s of probes on a clean link, 16 s through 20 % loss
    #: each way; 31 let the lead wander +-5 ms behind 20 +- 10 ms and 2 of 40 seeded lossy S2 flights wobble past
    #: 3x their clean error, 101 none: ``python -m tools.netem_memory --seeds 0-39``), and the largest lead (s)
    ROUND_TRIPS = 101
    MAX_UPLINK_S = 0.2

    def __init__(self, window_s: float = 0.25, rate_window_s: float = 2.0) -> None:
        self.window_s, self.rate_window_s = window_s, rate_window_s
        self._recent: deque[tuple[float, float]] = deque()  # (arrival wall s, stamp vehicle s)
        self._rate: deque[tuple[float, float]] = deque()  # the same, one per RATE_SAMPLE_S
        self._rtts: deque[float] = deque(maxlen=self.ROUND_TRIPS)
        self._rtt_median_s = 0.0  # of _rtts (updated as each one comes)

    def reset(self) -> None:
        """Forget every sample (the vehicle restarted: its clock began again)."""
        self._recent.clear()
        self._rate.clear()
        self._rtts.clear()

    def on_round_trip(self, rtt_s: float) -> None:
        """A TIMESYNC probe came back after ``rtt_s`` wall seconds."""
        if math.isfinite(rtt_s) and rtt_s >= 0.0:
            self._rtts.append(rtt_s)
            self._rtt_median_s = statistics.median(self._rtts)

    @property
    def uplink_s(self) -> float:
        """Half the median round trip (s, at most MAX_UPLINK_S; 0 before any)."""
        if not self._rtts:
            return 0.0
        return min(self.MAX_UPLINK_S, 0.5 * self._rtt_median_s)

    @property
    def lead_s(self) -> float:
        """From :meth:`now` to when a setpoint sent now applies (s): the uplink plus the downlink's smallest delay,
        ``median round trip - jitter / 2`` on a symmetric link, at least :attr:`uplink_s` (0 before any)."""
        if not self._rtts:
            return 0.0
        return min(2.0 * self.MAX_UPLINK_S, max(self.uplink_s, self._rtt_median_s - 0.5 * self.jitter_s))

    def tick_time(self, wall_s: float) -> float | None:
        """The vehicle time (s) at which a setpoint sent at ``wall_s`` takes effect (None before any sample)."""
        now = self.now(wall_s)
        return None if now is None else now + self.lead_s

    def on_sample(self, stamp_s: float, arrival_wall_s: float) -> None:
        """A measurement stamped ``stamp_s`` (vehicle s) arrived at ``arrival_wall_s`` (wall s)."""
        if not (math.isfinite(stamp_s) and math.isfinite(arrival_wall_s)):
            return
        self._recent.append((arrival_wall_s, stamp_s))
        while self._recent[0][0] < arrival_wall_s - self.window_s:
            self._recent.popleft()
        if not self._rate or arrival_wall_s - self._rate[-1][0] >= self.RATE_SAMPLE_S:
            self._rate.append((arrival_wall_s, stamp_s))
            while self._rate[0][0] < arrival_wall_s - self.rate_window_s:
                self._rate.popleft()

    @property
    def rate(self) -> float:
        """Vehicle seconds per wall second (1 until half a rate window of samples has come)."""
        if len(self._rate) < 2:
            return 1.0
        (a0, s0), (a1, s1) = self._rate[0], self._rate[-1]
        if a1 - a0 < 0.5 * self.rate_window_s:
            return 1.0
        return min(100.0, max(0.01, (s1 - s0) / (a1 - a0)))

    def now(self, wall_s: float) -> float | None:
        """The vehicle time (s) at wall time ``wall_s`` (None before any sample)."""
        if not self._recent:
            return None
        r = self.rate
        return max(s + r * (wall_s - a) for a, s in self._recent)

    @property
    def jitter_s(self) -> float:
        """The spread of the link's delay over the window, vehicle s (0 before any sample)."""
        if not self._recent:
            return 0.0
        r = self.rate
        v = [s - r * a for a, s in self._recent]
        return max(v) - min(v)
