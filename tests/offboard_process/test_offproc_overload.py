"""A real-time control loop starved of CPU, with the real vehicle and offboard cores in memory
(tools.netem_memory's virtual wall clock; its ``offboard_wakes`` makes the offboard's timers fire late, as a
scheduler that gives it the CPU only now and then would).

A loop that wakes late runs the newest due tick only (the older deadlines are counted missed, not run back to
back), and one that misses more than half of its deadlines over the last two seconds ends the flight by landing
on the vehicle's own controller: in ten-pair fleets starved of CPU (quad-fleet --vehicles 10 on two cores,
2026-12-18) offboards that kept flying behind their deadlines flipped their vehicles (flight termination).
"""

from __future__ import annotations

import math

from offboard.core import OVERLOAD_FRACTION
from tools.netem import Impairment
from tools.netem_memory import fly

FLIGHT = ["--trajectory", "S2", "--duration", "1", "--quiet"]
PERIOD_S = 0.004  # quad-offboard's default 250 Hz


def _starve_after_entry(grid_s: float, after_s: float = 0.5):
    """``offboard_wakes`` and ``on_step`` hooks: timers fire on time until ``after_s`` after the vehicle entered
    OFFBOARD, then only on a ``grid_s`` grid (the next point on it); the hook also records the vehicle's largest
    tilt (rad) and whether it disarmed after arming."""
    seen = {"entry_s": None, "max_tilt": 0.0, "armed": False, "disarmed_after": False}

    def wakes(t: float) -> float:
        if seen["entry_s"] is None or t < seen["entry_s"] + after_s:
            return t
        return max(t, math.ceil(t / grid_s - 1e-9) * grid_s)

    def on_step(v) -> None:
        if seen["entry_s"] is None and v.mode.name == "OFFBOARD":
            seen["entry_s"] = v.t_s  # (real time in memory: the vehicle's clock is the virtual wall clock)
        w, x, y, z = v.sim.truth().state.quat_wxyz
        seen["max_tilt"] = max(seen["max_tilt"], math.acos(max(-1.0, min(1.0, 1 - 2 * (x * x + y * y)))))
        seen["armed"] |= v.armed
        seen["disarmed_after"] |= seen["armed"] and not v.armed

    return wakes, on_step, seen


def test_a_starved_loop_lands_the_vehicle_on_its_own_controller():
    wakes, on_step, seen = _starve_after_entry(3.25 * PERIOD_S)
    starved = fly(Impairment(), FLIGHT, on_step=on_step, offboard_wakes=wakes)
    result, timing = starved.report["result"], starved.report["loop_timing"]
    assert result["exit_code"] == 1 and "deadlines" in result["message"], result
    assert seen["disarmed_after"] and seen["max_tilt"] < 0.5, seen  # landed and disarmed, upright
    # about two of every three deadlines skipped from the starvation on, each counted once, none run late
    assert timing["skipped_deadlines"] > 0 and timing["late_wakeups"] == 0
    assert timing["missed_deadlines"] <= timing["deadlines"]
    assert timing["missed_deadlines"] == timing["skipped_deadlines"] + timing["overruns"]
    phases = [p for _, p in starved.offboard.session.phase_log]
    assert "land" in phases and phases.index("land") > phases.index("fly")


def test_a_loop_missing_fewer_deadlines_than_the_guard_flies_on():
    # woken on a 7 ms grid: about three 4 ms deadlines in seven pass without a cycle (43 %, under the guard's 50 %)
    assert OVERLOAD_FRACTION > 0.45
    wakes, on_step, seen = _starve_after_entry(1.75 * PERIOD_S)
    late = fly(Impairment(), FLIGHT, on_step=on_step, offboard_wakes=wakes)
    result, timing = late.report["result"], late.report["loop_timing"]
    assert result["exit_code"] == 0, result
    assert seen["disarmed_after"] and seen["max_tilt"] < 0.5, seen
    # (over the whole flight, the on-time connect and take-off included)
    assert 0.1 < timing["skipped_deadlines"] / timing["deadlines"] < OVERLOAD_FRACTION, timing
