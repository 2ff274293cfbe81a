"""Clocks: real time with a speedup, and lockstep with its real-time fallback (fake wall clock)."""

import asyncio

import pytest

from sitl.clock import LockstepClock, RealTimeClock


class FakeWall:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_real_time_clock_paces_with_speedup():
    async def main():
        clock = RealTimeClock(speedup=20.0)
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        for k in range(1, 11):
            await clock.wait_until(k * 0.02)  # 0.2 s simulated
        return loop.time() - t0

    wall = asyncio.run(main())
    assert 0.0095 <= wall < 0.2  # 0.2 s simulated at 20x is 10 ms of wall time


def test_real_time_clock_refuses_bad_speedup():
    with pytest.raises(ValueError):
        RealTimeClock(0.0)


def test_lockstep_waits_for_grants_and_falls_back_to_real_time():
    async def main():
        clock = LockstepClock(fallback_after_s=0.2)
        clock.grant(0.0)
        task = asyncio.create_task(clock.wait_until(0.004))
        await asyncio.sleep(0.05)
        assert not task.done()  # no grant yet: simulated time does not advance
        clock.grant(0.004)
        await asyncio.wait_for(task, 0.1)
        # No more grants: after fallback_after_s it paces in real time.
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        await asyncio.wait_for(clock.wait_until(0.3), 2.0)
        assert loop.time() - t0 >= 0.2
        assert not clock.peer_active

    asyncio.run(main())


def test_lockstep_holds_at_start_for_a_first_grant_then_falls_back():
    async def main():
        loop = asyncio.get_running_loop()
        clock = LockstepClock(fallback_after_s=0.2, initial_wait_s=0.3)
        t0 = loop.time()
        await asyncio.wait_for(clock.wait_until(0.004), 2.0)  # nobody grants: holds 0.3 s, then real time
        assert loop.time() - t0 >= 0.3
        assert clock.in_fallback
        clock.grant(0.008)  # a peer turns up: it drives the clock again
        await asyncio.wait_for(clock.wait_until(0.008), 0.1)
        task = asyncio.create_task(clock.wait_until(0.012))
        await asyncio.sleep(0.05)
        assert not task.done() and not clock.in_fallback
        clock.grant(0.012)
        await asyncio.wait_for(task, 0.1)

    asyncio.run(main())
