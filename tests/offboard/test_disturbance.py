"""The disturbance observer (offboard/disturbance.py) against a constant force it must recover exactly, and the
NLQT cancelling what it estimates."""

from __future__ import annotations

import math

import numpy as np
import pytest

from offboard.disturbance import MAX_DISTURBANCE_M_S2, DisturbanceObserver, model_acceleration


def test_model_acceleration_is_gravity_minus_thrust_along_body_z() -> None:
    assert model_acceleration((0.0, 0.0, 0.0), 0.53 * 9.81, 0.53, 9.81) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    # pitched nose up by theta at yaw 0: thrust tilts backwards, a_x = -sin(theta) U1/m (NED, docs/paper.md)
    th = 0.2
    a = model_acceleration((0.0, th, 0.0), 10.0, 1.0, 9.81)
    assert a == pytest.approx((-math.sin(th) * 10.0, 0.0, 9.81 - math.cos(th) * 10.0), abs=1e-12)


@pytest.mark.parametrize("force_n", [(0.5, -0.2, 0.1), (-1.0, 0.0, -0.3)])
def test_the_estimate_converges_to_a_constant_force_over_the_mass(force_n: tuple[float, float, float]) -> None:
    """A point mass m driven by a known, varying model acceleration plus an unknown constant force F: the
    estimate converges to F / m (the error decays like exp(-zeta w t)) with no steady error."""
    mass, dt, w = 0.53, 0.004, 4.0
    rng = np.random.default_rng(1)
    obs = DisturbanceObserver(w)
    v = np.zeros(3)
    d_true = np.array(force_n) / mass
    for k in range(int(8.0 / dt)):
        t = k * dt
        a_model = np.array([math.sin(2 * t), math.cos(3 * t), 0.5 * math.sin(t)]) + 0.1 * rng.standard_normal(3)
        obs.update(t, v.tolist(), a_model.tolist())
        v = v + dt * (a_model + d_true)  # the truth over the next step: the model's acceleration plus F / m
    assert obs.d_hat_ned_m_s2 == pytest.approx(d_true.tolist(), abs=2e-3 * np.abs(d_true).max())


def test_a_gap_restarts_and_non_finite_input_is_ignored() -> None:
    obs = DisturbanceObserver(4.0, max_dt_s=0.05)
    for k in range(2000):
        obs.update(k * 0.004, [0.0, 0.0, 0.0], [-1.0, 0.0, 0.0])  # velocity stays 0 against a -1 model accel
    assert obs.d_hat_ned_m_s2[0] == pytest.approx(1.0, abs=1e-3)
    before = obs.d_hat_ned_m_s2
    assert obs.update(8.1, [math.nan, 0.0, 0.0], [0.0, 0.0, 0.0]) == before
    obs.update(20.0, [1.0, 0.0, 0.0], [0.0, 0.0, 0.0])  # a 12 s gap: re-initialised velocity, estimate kept
    assert obs.d_hat_ned_m_s2 == before
    obs.reset()
    assert obs.d_hat_ned_m_s2 == (0.0, 0.0, 0.0)


def test_the_estimate_is_clamped() -> None:
    obs = DisturbanceObserver(10.0)
    for k in range(5000):
        obs.update(k * 0.004, [0.0, 0.0, 0.0], [-100.0, 0.0, 0.0])
    assert obs.d_hat_ned_m_s2[0] == MAX_DISTURBANCE_M_S2


def test_bad_bandwidth_is_refused() -> None:
    with pytest.raises(ValueError, match="bandwidth"):
        DisturbanceObserver(0.0)
