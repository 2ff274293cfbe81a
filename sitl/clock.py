"""Clocks: the only place where simulated time meets wall time.

The simulation loop asks ``await clock.wait_until(t_sim_s)`` before it advances to ``t_sim_s``:

* :class:`RealTimeClock` paces simulated time against the wall clock, optionally ``speedup`` times faster
  (``speedup = inf`` runs as fast as the CPU allows).
* :class:`LockstepClock` lets simulated time advance only as far as a peer has granted
  (:meth:`LockstepClock.grant`); while no peer grants for ``fallback_after_s`` of wall time it falls back to
  real-time pacing, so ordinary clients still work against a lockstep vehicle.

``wall`` (a ``() -> float`` in seconds, default :func:`time.monotonic`) is injectable for tests.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from typing import Protocol


class Clock(Protocol):
    """What the simulation loop needs from a clock."""

    async def wait_until(self, t_sim_s: float) -> None:
        """Return once the simulation may advance to ``t_sim_s``."""
        ...

    def behind_s(self, t_sim_s: float) -> float:
        """How far (simulated s) the simulation at ``t_sim_s`` lags where it should be (<= 0: on time)."""
        ...


class RealTimeClock:
    """Real time (``speedup = 1``), faster than real time, or free-running (``speedup = inf``).

    Args:
        speedup: simulated seconds per wall second, > 0.
        wall: wall-clock source (s).
    """

    def __init__(self, speedup: float = 1.0, wall: Callable[[], float] = time.monotonic,
                 start_sim_s: float = 0.0) -> None:
        if not speedup > 0:
            raise ValueError(f"speedup must be > 0, got {speedup!r}")
        self.speedup = speedup
        self.wall = wall
        self._wall0: float | None = None
        self._sim0 = start_sim_s

    def _anchor(self, t_sim_s: float) -> None:
        self._wall0 = self.wall()
        self._sim0 = t_sim_s

    def reanchor(self, t_sim_s: float) -> None:
        """Start pacing afresh from ``t_sim_s`` now (after a pause, or a switch from lockstep)."""
        self._anchor(t_sim_s)

    def target_sim_s(self) -> float:
        """The simulated time that corresponds to now."""
        if self._wall0 is None:
            return self._sim0
        return self._sim0 + (self.wall() - self._wall0) * self.speedup

    async def wait_until(self, t_sim_s: float) -> None:
        if self._wall0 is None:
            self._anchor(self._sim0)  # simulated time starts at 0 (or where reanchor put it) now
        if math.isinf(self.speedup):
            await asyncio.sleep(0)
            return
        delay = (t_sim_s - self._sim0) / self.speedup - (self.wall() - self._wall0)
        await asyncio.sleep(max(0.0, delay))

    def behind_s(self, t_sim_s: float) -> float:
        if math.isinf(self.speedup) or self._wall0 is None:
            return 0.0
        return self.target_sim_s() - t_sim_s


class LockstepClock:
    """Simulated time advances only as far as a peer has granted, with a real-time fallback.

    Before the first grant the clock holds (for at most ``initial_wait_s`` of wall time), so that a run
    whose peer starts a moment later still begins at t = 0 and is repeatable. While no grant has come for
    ``fallback_after_s`` of wall time it paces in real time, so ordinary clients keep working; a new grant
    hands control back to the peer.

    Args:
        fallback_after_s: wall seconds without a grant after which the clock paces in real time.
        initial_wait_s: wall seconds to hold at the start for a first grant.
        wall: wall-clock source (s).
        spin_s: wall seconds to poll for a grant before sleeping on it (0: sleep at once).
    """

    def __init__(self, fallback_after_s: float = 1.0, initial_wait_s: float = 0.0,
                 wall: Callable[[], float] = time.monotonic, spin_s: float = 0.0) -> None:
        self.fallback_after_s = fallback_after_s
        self.spin_s = spin_s
        self.wall = wall
        self.granted_until_s = 0.0
        self._hold_until_wall = wall() + initial_wait_s
        self._last_grant_wall = -math.inf
        self._waiter: asyncio.Future[None] | None = None
        self._rt = RealTimeClock(1.0, wall)
        self._in_fallback = False
        self._last_t = 0.0
        self.grants = 0

    @property
    def peer_active(self) -> bool:
        """True while a lockstep peer has granted time recently."""
        return self.wall() - self._last_grant_wall < self.fallback_after_s

    @property
    def holding(self) -> bool:
        """True while still waiting, at the start, for a first grant."""
        return self.grants == 0 and self.wall() < self._hold_until_wall

    @property
    def in_fallback(self) -> bool:
        """True while pacing in real time for want of a peer."""
        return self._in_fallback

    def grant(self, t_sim_s: float) -> None:
        """A peer allows the simulation to run up to ``t_sim_s`` (monotonic; older grants are ignored)."""
        self.grants += 1
        self._last_grant_wall = self.wall()
        if t_sim_s > self.granted_until_s:
            self.granted_until_s = t_sim_s
        w = self._waiter
        if w is not None and not w.done():
            w.set_result(None)

    async def _wait_grant(self, timeout_s: float) -> None:
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[None] = loop.create_future()
        self._waiter = fut
        timer = loop.call_later(max(1e-3, timeout_s), lambda: fut.done() or fut.set_result(None))
        try:
            await fut
        finally:
            timer.cancel()
            self._waiter = None

    async def wait_until(self, t_sim_s: float) -> None:
        while t_sim_s > self.granted_until_s + 1e-9:
            now = self.wall()
            if self.grants == 0 and now < self._hold_until_wall:
                await self._wait_grant(self._hold_until_wall - now)  # hold at the start for a peer
                continue
            if self.peer_active:
                self._in_fallback = False
                # Poll for the grant for a short while (the event loop still serves every socket) before
                # sleeping on it: waking a sleeping process costs ~100 us on a VM, several times a tick.
                spin_until = now + self.spin_s
                while t_sim_s > self.granted_until_s + 1e-9 and self.wall() < spin_until:
                    await asyncio.sleep(0)
                if t_sim_s > self.granted_until_s + 1e-9:
                    await self._wait_grant(self.fallback_after_s - (self.wall() - self._last_grant_wall))
                continue
            if not self._in_fallback:
                self._in_fallback = True
                self._rt.reanchor(self._last_t)
            await self._rt.wait_until(t_sim_s)
            break
        self._last_t = t_sim_s

    def behind_s(self, t_sim_s: float) -> float:
        return self._rt.behind_s(t_sim_s) if self._in_fallback else 0.0
