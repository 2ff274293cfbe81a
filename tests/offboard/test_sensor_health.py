"""The offboard's measurement watch (offboard/sensor_health.py): a stream that stops is lost after LOST_AFTER_S,
one whose values repeat exactly is stuck after STUCK_AFTER_S, a moving or noisy one is neither, and a repeated
time stamp is not a new sample."""

from __future__ import annotations

import math

from offboard.sensor_health import LOST_AFTER_S, STUCK_AFTER_S, SensorHealth

DT = 0.004


def _feed(h: SensorHealth, t0: float, t1: float, values=lambda t: (t, 0.0, -3.0, 0.1, 0.0, 0.0)) -> float:
    t = t0
    while t < t1:
        h.on_sample("position", t, values(t))
        h.on_sample("attitude", t, (0.0, 0.0, math.sin(t), 0.0, 0.0, 0.1))
        assert h.check(t) == ""
        t += DT
    return t


def test_a_live_stream_is_healthy_and_a_stopped_one_is_lost():
    h = SensorHealth()
    h.restart(0.0)
    t = _feed(h, 0.0, 3.0)
    last = t - DT
    while True:  # position stops; attitude goes on
        h.on_sample("attitude", t, (0.0, 0.0, math.sin(t), 0.0, 0.0, 0.1))
        why = h.check(t)
        if why:
            break
        t += DT
    assert why.startswith("position measurements lost")
    assert math.isclose(t - last, LOST_AFTER_S, abs_tol=DT + 1e-9)
    h.on_sample("attitude", t + DT, (0.0, 0.0, 0.5, 0.0, 0.0, 0.1))
    assert h.check(t + DT) == ""  # said once


def test_identical_values_with_moving_stamps_are_stuck():
    h = SensorHealth()
    h.restart(0.0)
    t = _feed(h, 0.0, 1.0)
    stuck_from = t
    frozen = (1.0, 2.0, -3.0, 0.0, 0.5, 0.0)
    why = ""
    while not why:
        h.on_sample("position", t, frozen)
        h.on_sample("attitude", t, (0.0, 0.0, math.sin(t), 0.0, 0.0, 0.1))
        why = h.check(t)
        t += DT
    assert why.startswith("position measurements stuck")
    assert math.isclose(t - DT - stuck_from, STUCK_AFTER_S, abs_tol=DT + 1e-9)


def test_values_frozen_at_exact_rest_are_not_judged_stuck():
    h = SensorHealth()
    h.restart(0.0)
    t = 0.0
    while t < 3.0:
        h.on_sample("position", t, (0.0, 0.0, -1.0, 0.0, 0.0, 0.0))  # a noise-free hover, settled
        h.on_sample("attitude", t, (0.0, 0.0, 0.2, 0.0, 0.0, 0.0))
        assert h.check(t) == ""
        t += DT


def test_a_repeated_stamp_is_not_a_new_sample_and_restart_forgets_the_ground():
    h = SensorHealth()
    for _ in range(1000):  # on the ground: one sample, re-sent (nothing judged before restart matters)
        h.on_sample("position", 0.1, (0.0,) * 6)
        h.on_sample("attitude", 0.1, (0.0,) * 6)
    assert h.channels["position"].last_t_s == 0.1
    h.restart(5.0)
    assert h.check(5.0 + LOST_AFTER_S - 0.01) == ""
    assert "lost" in h.check(5.0 + LOST_AFTER_S + 0.01)
