"""The offboard process's asyncio runtime: it moves datagrams and time for the sans-IO core, nothing else.

:class:`OffboardRuntime` opens the UDP socket (:class:`offboard.link.UdpLink`), hands every datagram to
:meth:`offboard.core.OffboardCore.receive_datagram` with the event loop's clock, calls
:meth:`~offboard.core.OffboardCore.handle_timer` when the core's next timer is due, and sends what the core
returns. Every decision (who the vehicle is, the connect phase, lockstep, the flight, the watchdog) is the
core's. SIGINT / SIGTERM ask the core to land first (a second one exits at once).

Waiting for a timer: in lockstep (the vehicle's TIMESYNC ticks drive the flight) and before each real-time
tick the loop polls instead of sleeping (:meth:`OffboardRuntime._wait_until`): waking a sleeping process costs
~100 us on a VM and asyncio's sleep wakes up to 1 ms late (epoll's millisecond timeout). Measured on a 2-core
VM, 250 Hz, three 20 s flights each (docs/performance.md): polling gave p99 0.53-0.63 ms and 0.02-0.07 %
missed deadlines, sleeping 0.67-1.1 ms and 0.10-0.54 %. ``spin_s`` = x sleeps until x before each deadline and
polls from there (0: sleeps all the way, the least CPU).

Before every timer the loop lets the socket deliver what waits in it (:meth:`OffboardRuntime._drain`): a tick
that is already due does not wait, so without it a loop running behind (ticks late back to back, on a loaded
machine) read nothing, the estimate's prediction horizon grew with the inputs queued since the last
measurement, each tick cost more (12 ms median at 250 Hz against 0.5 ms), and the link looked down for
seconds although the vehicle sent all along (the clean real-time flight of tests/integration/test_lossy_link.py
exited 4 under load).
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
import signal
from collections.abc import Iterator

from offboard.core import OffboardCore, RunOptions, RunOutcome
from offboard.link import Addr, UdpLink

logger = logging.getLogger(__name__)


class OffboardRuntime:
    """One run of the offboard process (module docstring)."""

    def __init__(self, options: RunOptions) -> None:
        self.opt = options
        self.core = OffboardCore(options)
        self.link = UdpLink(options.endpoint, self._on_datagram)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._wake = asyncio.Event()
        self._received = 0  # datagrams delivered so far (:meth:`_drain`)

    def _on_datagram(self, data: bytes, addr: Addr, t_wall: float) -> None:
        self._received += 1
        self.core.receive_datagram(data, addr, t_wall)
        self._transmit()
        if self.core.finished:
            self._wake.set()

    def _transmit(self) -> None:
        for data, addr in self.core.datagrams_to_send():
            self.link.send(data, addr)

    def _on_signal(self, sig: int) -> None:
        self.core.request_land(signal.Signals(sig).name)
        self._transmit()
        self._wake.set()

    async def _wait_until(self, deadline_s: float) -> None:
        """Until the loop's clock reaches deadline_s: poll (lockstep, and the last ``spin_s`` before a real-time
        tick) or sleep; return early when a datagram or a signal ended the run."""
        loop = asyncio.get_running_loop()
        core = self.core
        if core.polling:
            while loop.time() < deadline_s and not core.finished:
                await asyncio.sleep(0)
            return
        period = 1.0 / self.opt.rate_hz
        spin = period if self.opt.spin_s is None else min(max(0.0, self.opt.spin_s), period)
        if core.lockstep or core.session is None or core.finished:
            spin = 0.0  # connecting: timers of tens of ms, no deadline to keep
        delay = deadline_s - loop.time() - spin
        if delay > 0:
            self._wake.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(delay):  # (wait_for would wrap the wait in a task of its own every tick)
                    await self._wake.wait()
        while loop.time() < deadline_s and not core.finished:
            await asyncio.sleep(0)

    async def _drain(self, most: int = 1000) -> None:
        """Yield to the event loop until a pass delivers no datagram (asyncio reads one per socket per pass), at
        most ``most`` passes: what arrived is handled before the next timer, however late that timer is."""
        for _ in range(most):
            before = self._received
            await asyncio.sleep(0)
            if self._received == before or self.core.finished:
                return

    async def run(self) -> RunOutcome:
        """Run the whole flight; never raises for vehicle-side failures (they become exit codes)."""
        await self.link.open()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, self._on_signal, sig)
        try:
            core = self.core
            core.handle_timer(loop.time())
            self._transmit()
            while not core.finished:
                await self._wait_until(core.next_timer_s())
                await self._drain()
                core.handle_timer(loop.time())
                self._transmit()
        finally:
            for sig in (signal.SIGINT, signal.SIGTERM):
                with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                    loop.remove_signal_handler(sig)
            self.link.close()
        out = self.core.outcome()
        out.codec.stats.send_errors += self.link.send_errors
        return out


@contextlib.contextmanager
def control_loop_gc() -> Iterator[None]:
    """The cyclic garbage collector tuned for a control loop (restored on exit).

    Everything allocated so far is frozen out of collection, young collections run every 20,000 net
    allocations instead of 700, and full collections (tens of ms once the scorer holds a flight's samples) are
    deferred to the end; reference counting still frees all acyclic garbage at once.
    """
    old = gc.get_threshold()
    gc.collect()
    gc.freeze()
    gc.set_threshold(20000, 50, 100000)
    try:
        yield
    finally:
        gc.set_threshold(*old)
        gc.unfreeze()


def run(options: RunOptions) -> RunOutcome:
    """Run a flight in a fresh event loop, with the garbage collector tuned for it (:func:`control_loop_gc`)."""
    with control_loop_gc():
        return asyncio.run(OffboardRuntime(options).run())
