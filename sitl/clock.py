"""Real-time pacing: where simulated time meets wall time when no lockstep peer drives it.

The simulation loop asks ``await clock.wait_until(t_sim_s)`` before it advances to ``t_sim_s``;
:class:`RealTimeClock` paces simulated time against the wall clock, optionally ``speedup`` times faster
(``speedup = inf`` runs as fast as the CPU allows). The pacing itself is pure (:meth:`RealTimeClock.delay_s`);
``wall`` (a ``() -> float`` in seconds) and ``sleep`` (an ``async (s) -> None``) are injected, so tests run it
on a fake clock. Lockstep time is :class:`sitl.mav.lockstep.Lockstep`'s.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Awaitable, Callable


class RealTimeClock:
    """Real time (``speedup = 1``), faster than real time, or free-running (``speedup = inf``).

    Simulated time starts at ``start_sim_s`` when the clock is first waited on (or re-anchored).

    Args:
        speedup: simulated seconds per wall second, > 0.
        wall: wall-clock source (s).
        start_sim_s: simulated time at the anchor (s).
        sleep: ``await sleep(s)``.
    """

    def __init__(self, speedup: float = 1.0, wall: Callable[[], float] = time.monotonic, start_sim_s: float = 0.0,
                 sleep: Callable[[float], Awaitable[None]] = asyncio.sleep) -> None:
        if not speedup > 0:
            raise ValueError(f"speedup must be > 0, got {speedup!r}")
        self.speedup = speedup
        self.wall = wall
        self.sleep = sleep
        self._wall0: float | None = None
        self._sim0 = start_sim_s

    def reanchor(self, t_sim_s: float) -> None:
        """Start pacing afresh from ``t_sim_s`` now (after a pause, or a switch from lockstep)."""
        self._wall0 = self.wall()
        self._sim0 = t_sim_s

    def target_sim_s(self) -> float:
        """The simulated time that corresponds to now."""
        if self._wall0 is None:
            return self._sim0
        return self._sim0 + (self.wall() - self._wall0) * self.speedup

    def delay_s(self, t_sim_s: float) -> float:
        """Wall seconds until simulated time ``t_sim_s`` is due (0: now or late); the first call anchors."""
        if self._wall0 is None:
            self.reanchor(self._sim0)
        if math.isinf(self.speedup):
            return 0.0
        return max(0.0, (t_sim_s - self._sim0) / self.speedup - (self.wall() - self._wall0))  # type: ignore[operator]

    async def wait_until(self, t_sim_s: float) -> None:
        """Return once the simulation may advance to ``t_sim_s``."""
        await self.sleep(self.delay_s(t_sim_s))

    def behind_s(self, t_sim_s: float) -> float:
        """How far (simulated s) the simulation at ``t_sim_s`` lags where it should be (<= 0: on time)."""
        if math.isinf(self.speedup) or self._wall0 is None:
            return 0.0
        return self.target_sim_s() - t_sim_s
