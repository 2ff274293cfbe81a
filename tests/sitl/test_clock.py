"""Real-time pacing on an injected clock: no wall-clock thresholds, the same answers on a loaded machine."""

import asyncio
import math

import pytest

from sitl.clock import RealTimeClock


class FakeTime:
    """A wall clock that only moves when something sleeps on it."""

    def __init__(self, t: float = 100.0) -> None:
        self.t = t
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.t

    async def sleep(self, s: float) -> None:
        self.sleeps.append(s)
        self.t += s


def _pace(clock: RealTimeClock, targets: list[float]) -> None:
    async def main() -> None:
        for t in targets:
            await clock.wait_until(t)

    asyncio.run(main())


def test_real_time_waits_the_wall_time_of_each_step_at_its_speedup():
    fake = FakeTime()
    clock = RealTimeClock(speedup=20.0, wall=fake, sleep=fake.sleep)
    _pace(clock, [k * 0.02 for k in range(1, 11)])  # 0.2 s simulated at 20x
    assert fake.sleeps == pytest.approx([0.001] * 10)
    assert fake.t - 100.0 == pytest.approx(0.01)
    assert clock.behind_s(0.2) == pytest.approx(0.0)


def test_a_late_simulation_does_not_sleep_and_reports_how_far_behind_it_is():
    fake = FakeTime()
    clock = RealTimeClock(speedup=1.0, wall=fake, sleep=fake.sleep)
    assert clock.delay_s(0.0) == 0.0  # the first call anchors simulated t = 0 at wall 100 s
    fake.t += 0.5  # the simulation took 0.5 s of wall time for nothing
    assert clock.delay_s(0.1) == 0.0
    assert clock.behind_s(0.1) == pytest.approx(0.4)
    assert clock.delay_s(0.7) == pytest.approx(0.2)


def test_reanchor_starts_pacing_afresh_from_a_simulated_time():
    fake = FakeTime()
    clock = RealTimeClock(speedup=2.0, wall=fake, sleep=fake.sleep)
    clock.delay_s(0.0)
    fake.t += 10.0  # e.g. a lockstep peer drove time meanwhile
    clock.reanchor(3.0)
    assert clock.target_sim_s() == pytest.approx(3.0)
    assert clock.delay_s(4.0) == pytest.approx(0.5)


def test_free_running_never_sleeps_longer_than_zero():
    fake = FakeTime()
    clock = RealTimeClock(speedup=math.inf, wall=fake, sleep=fake.sleep)
    _pace(clock, [1.0, 2.0, 1000.0])
    assert fake.sleeps == [0.0, 0.0, 0.0] and clock.behind_s(1000.0) == 0.0


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan])
def test_real_time_clock_refuses_bad_speedup(bad):
    with pytest.raises(ValueError, match="speedup"):
        RealTimeClock(bad)
