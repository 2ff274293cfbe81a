"""The vehicle's simulated clock over an hour: on its 1 ms grid, one sample per sensor period, stamps on time.

The hour-long soak (tools/soak.py) flew a vehicle whose time was a running sum of 1 ms steps. That sum drifts:
after 2,139,000 steps it read 2138.999999977022 s (-2.3e-8 s), past the 1e-9 s tolerances of the sensor
schedule and of time_boot_ms. From 41 s on each sensor sampled twice per period (at 4k and 4k+1 ms: its
schedule's step came out 0 just before a slot), from 334 s every stamp was 1 ms early (in-memory S2 from the
clock of the 2100th second: x RMSE 0.94 mm against 0.29 mm on an exact clock), and at 2139.18 s the double
sampling stopped: where the soak's estimate stopped converging and diverged. These tests start the clock where
the running sum had taken it, so they reach that state in a few thousand steps.
"""

from __future__ import annotations

import math
import random

import numpy as np

from sitl.airframe import load_airframe
from sitl.dynamics import on_time_grid
from sitl.sensors import NoisySensor, SensorSpec
from sitl.simulation import Simulation
from sitl.vehicle_params import make_param_table

STEP_S = 0.001
SENSOR_PERIOD_S = 0.004  # SIM_POS_RATE 250 Hz


def running_sum_clock(steps: int) -> tuple[float, float]:
    """(plant time, sensor schedule) after ``steps`` 1 ms steps as a running float sum gave them (the old clock:
    ``t += 0.001``; the schedule ``next += 0.004`` at each sample), the independent reference for the drift."""
    t = nxt = 0.0
    for _ in range(steps):
        t += STEP_S
        if t + 1e-9 >= nxt:
            nxt += max(1, math.floor((t - nxt) / SENSOR_PERIOD_S + 1e-9) + 1) * SENSOR_PERIOD_S
    return t, nxt


def test_the_running_sum_drifts_past_the_tolerances_by_the_soaks_divergence():
    t, _ = running_sum_clock(2_139_000)
    assert abs(t - 2139.0) > 1e-8  # ten times the sensor schedule's and time_boot_ms's 1e-9 s


def test_a_sensor_just_before_its_slot_samples_once_per_period():
    sensor = NoisySensor(SensorSpec(0.0, 1.0 / SENSOR_PERIOD_S), 3, np.random.default_rng(0))
    sensor.next_t_s = 41.068 + 4e-12  # the running sums at 41.068 s: the slot a hair after the plant time
    assert sensor.due(41.068)
    assert not sensor.due(41.069)  # (was: due again, its schedule not moved on)
    assert sensor.next_t_s == 41.072


def test_the_vehicle_clock_stays_on_its_grid_and_samples_once_per_period_on_time():
    """From 2139 s (the exact clock's time after 2,139,000 steps: each step lands on the grid again, so it stays
    there from 0 s), with the sensor schedule a hair after the plant time as the running sums had it there."""
    af = load_airframe("paper")
    sim = Simulation(af, make_param_table(af, seed=1), np.random.default_rng(0), STEP_S)
    sim.plant.t_s = 2139.0
    sim.sensors.next_due_s = 2139.0 + 4.5e-11
    for sensor in sim.sensors.sensors.values():
        sensor.next_t_s = 2139.0 + 4.5e-11  # running_sum_clock(2_139_000): schedule - plant time = 4.5e-11 s
    samples = []
    for k in range(1, 4001):  # 4 s, through 2139.18 s, where the running sum stopped double sampling
        sim.step()
        assert sim.plant.t_s == round(2139.0 + k * STEP_S, 9)  # (a running sum is 1e-9 s off within this)
        reading = sim.readings.pos_ned_m
        if not samples or reading.t_s != samples[-1]:
            samples.append(reading.t_s)
    assert samples[0] == 2139.001  # the slot of 2139.0, where the plant started, taken at its first step
    ms = [int(t * 1000.0 + 1e-6) for t in samples[1:]]  # time_boot_ms, as sitl.status stamps them
    assert len(ms) == 1000  # 250 Hz, not 500
    assert ms == list(range(2139004, 2143001, 4))  # on the 4 ms grid, none early


def test_the_time_grid_is_the_decimal_round_to_the_nanosecond():
    """on_time_grid(t) is round(t, 9) for sums of grid times (up to 11 days) and the steps and sensor periods the
    vehicle uses; a period of an odd number of half nanoseconds (1/1024 s) gives one of the two neighbours; inf (a
    disabled sensor's next sample) and NaN stay as they are."""
    rng = random.Random(3)
    for _ in range(20000):
        t = rng.randrange(0, 1_000_000_000_000_000) / 1e9
        for h in (0.001, 0.004, 1 / 250, 1 / 300, 1 / 50, 1 / 7, 0.5):
            assert on_time_grid(t + h) == round(t + h, 9)
        x = t + 1 / 1024
        g = on_time_grid(x)
        assert g == round(g, 9) and abs(g - x) <= 0.5e-9 + 1e-15 * x  # a neighbouring nanosecond
    assert on_time_grid(math.inf) == math.inf and math.isnan(on_time_grid(math.nan))
