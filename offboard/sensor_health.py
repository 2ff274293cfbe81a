"""The measurements' health, pure: a sensor is *lost* when no new measurement came for a while, *stuck* when its
values repeat exactly while their time stamps move on.

The estimator fuses whatever arrives; this watch tells the flight that what arrives can no longer be trusted,
so it stops flying on it (:meth:`offboard.session.FlightSession` lands: the vehicle's own AUTO.LAND takes over,
flying on its own estimate). A real sensor's noise, and a moving vehicle's motion, change at least one value of
every sample: six identical float32 values (position and velocity, or attitude and rates) with a non-zero
velocity (rate) for :data:`STUCK_AFTER_S` do not happen but by a fault. Values frozen at exact rest (all three
velocities, or rates, exactly 0) cannot be told from a still, noise-free vehicle and are not judged stuck (a
noise-free hover converges until its float32 velocities underflow to 0). Only samples after
:meth:`SensorHealth.restart` (the climb-out) count.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

logger = logging.getLogger(__name__)

#: no new sample for this long (s of vehicle time): the sensor is lost (100+ samples at the vehicle's 250 Hz)
LOST_AFTER_S = 0.5
#: the same values for this long (s): the sensor is stuck
STUCK_AFTER_S = 1.0


@dataclass
class _Channel:
    """One measurement stream's last sample and since when its values have not changed."""

    name: str
    last_t_s: float = -math.inf
    values: tuple[float, ...] = ()
    same_since_s: float = math.nan
    fault: str = ""


class SensorHealth:
    """The health of the position (LOCAL_POSITION_NED) and attitude (ATTITUDE) streams.

    Args:
        lost_after_s: see :data:`LOST_AFTER_S`.
        stuck_after_s: see :data:`STUCK_AFTER_S`.
    """

    def __init__(self, lost_after_s: float = LOST_AFTER_S, stuck_after_s: float = STUCK_AFTER_S) -> None:
        self.lost_after_s = lost_after_s
        self.stuck_after_s = stuck_after_s
        self.channels = {"position": _Channel("position"), "attitude": _Channel("attitude")}

    def on_sample(self, name: str, t_s: float, values: Sequence[float]) -> None:
        """A sample of stream ``name`` stamped ``t_s`` (vehicle s); an older or repeated stamp is not new."""
        ch = self.channels[name]
        if not t_s > ch.last_t_s:
            return
        vals = tuple(values)
        if vals != ch.values or math.isnan(ch.same_since_s) or not any(vals[3:]):
            ch.same_since_s = t_s  # changed (or at exact rest: not judged)
        ch.values = vals
        ch.last_t_s = t_s

    def check(self, t_s: float) -> str:
        """Why the measurements cannot be trusted at vehicle time ``t_s`` ('' while they can). A fault, once
        found, stays (the flight has stopped using the stream)."""
        for ch in self.channels.values():
            if ch.fault:
                continue
            if t_s - ch.last_t_s > self.lost_after_s:
                ch.fault = f"{ch.name} measurements lost (none for {t_s - ch.last_t_s:.1f} s)"
            elif ch.last_t_s - ch.same_since_s >= self.stuck_after_s:
                ch.fault = (f"{ch.name} measurements stuck (the same values for "
                            f"{ch.last_t_s - ch.same_since_s:.1f} s)")
            if ch.fault:
                logger.error("sensor fault: %s", ch.fault)
                return ch.fault
        return ""

    def restart(self, t_s: float) -> None:
        """Judge from ``t_s`` on (entering the airborne phases: nothing before counts)."""
        for ch in self.channels.values():
            ch.last_t_s = max(ch.last_t_s, t_s) if ch.last_t_s > -math.inf else t_s
            ch.same_since_s = t_s
            ch.fault = ""
