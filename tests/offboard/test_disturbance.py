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


def test_the_command_line_scales_the_design_model_and_enables_the_observer() -> None:
    from offboard.cli import UsageError, build_options, build_parser
    from offboard.config import load_config

    base = load_config().design_model
    opts, settings = build_options(build_parser().parse_args(
        ["--model-mass-scale", "1.2", "--model-inertia-scale", "0.8", "--disturbance-observer", "4"]))
    dm = opts.config.design_model
    assert dm.mass_kg == pytest.approx(1.2 * base.mass_kg)
    assert dm.inertia_kg_m2 == pytest.approx(tuple(0.8 * i for i in base.inertia_kg_m2))
    assert opts.config.controller.disturbance_bandwidth_rad_s == 4.0
    assert settings["model_mass_scale"] == 1.2 and settings["disturbance_bandwidth_rad_s"] == 4.0
    with pytest.raises(UsageError, match="--model-mass-scale"):
        build_options(build_parser().parse_args(["--model-mass-scale", "3"]))
    with pytest.raises(UsageError, match="--disturbance-observer"):
        build_options(build_parser().parse_args(["--disturbance-observer", "-1"]))


def test_the_controller_cancels_what_the_observer_estimates() -> None:
    """NlqtController with the observer on a hovering vehicle whose velocity stays 0 while the design model says
    its thrust alone accelerates it: the observer's estimate becomes that acceleration with the sign reversed,
    and the NLQT's command leans against it: the roll that holds the vehicle still against d_hat is the roll it
    has (without the observer the NLQT would level it)."""
    import dataclasses

    from offboard.config import load_config
    from offboard.controller import Estimate, NlqtController
    from offboard.trajectories import make_trajectory

    cfg = load_config()
    cfg = dataclasses.replace(cfg, controller=dataclasses.replace(cfg.controller, disturbance_bandwidth_rad_s=4.0))
    ctl = NlqtController(cfg)
    traj = make_trajectory("hover", None, None, None)
    z = np.zeros(3)
    start = traj.sample(0.0).pos_ned_m
    cmd = None
    for k in range(1500):  # 6 s at 250 Hz; the estimate held at the reference with a constant 0.1 rad roll
        est = Estimate(np.asarray(start, dtype=float), z.copy(), np.array([0.1, 0.0, 0.0]), z.copy())
        cmd = ctl.update(k * 0.004, est, traj)
    assert cmd is not None and cmd.disturbance_ned_m_s2 is not None
    # rolled right by 0.1 rad the model accelerates east (+y); the vehicle did not move, so d_hat_y < 0
    assert cmd.disturbance_ned_m_s2[1] < -0.5
    assert cmd.euler_d_rad[0] == pytest.approx(0.1, abs=0.01)  # +y model acceleration cancels d_hat_y
    assert cmd.disturbance_ned_m_s2[1] == pytest.approx(-math.tan(0.1) * cfg.design_model.gravity_m_s2, rel=0.02)
