"""Flights on the realistic airframe with the paper's design model and the EKF's disturbance states
(offboard/config/disturbance.toml), in memory and lockstep (tools/sweep/memory_link.py: both real cores, the
same MAVLink bytes as over UDP): a 20 % mass error and a steady 5 m/s wind, each against the same flight
without it. Without the disturbance states and the angular process noise both diverged (metres of error).

The references are independent of the filter: the vehicle's ground truth for the tracking error (the scorer,
SIM_STATE), and for the mass error the physics of a hover (the plant of mass m lifted by a design model of mass
1.2 m: the unmodelled vertical acceleration is g (1 / 1.2 - 1), upwards).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import offboard
from offboard.config import load_config
from tools.sweep.memory_link import MemoryLink

G = 9.81
CONFIG = str(Path(offboard.__file__).parent / "config" / "disturbance.toml")


def _fly(vehicle: list[str], offboard: list[str]) -> dict[str, Any]:
    flight = MemoryLink(["--seed", "3", "--airframe", "realistic", *vehicle],
                        ["--quiet", "--end", "hover", "--trajectory", "S2", "--duration", "2", "--config", CONFIG,
                         *offboard]).fly()  # fmt: skip
    assert flight.outcome.exit_code == 0, flight.outcome.message
    return flight.report


def _position_rmse_m(report: dict[str, Any]) -> float:
    t = report["tracking_rmse"]
    return math.sqrt(t["x"] ** 2 + t["y"] ** 2 + t["z"] ** 2)


@pytest.fixture(scope="module")
def matched() -> dict[str, Any]:
    return _fly(["--noise-var", "0.001"], [])


def test_twenty_percent_too_much_mass_is_tracked_and_shows_in_the_nis_and_the_disturbance(matched) -> None:
    heavy = _fly(["--noise-var", "0.001"], ["--model-mass-scale", "1.2"])
    # tracked: within 3x the matched flight (it diverged to metres before)
    assert _position_rmse_m(heavy) < 3.0 * _position_rmse_m(matched) + 0.002, (heavy["tracking_rmse"],
                                                                              matched["tracking_rmse"])
    est, ref = heavy["estimator"], matched["estimator"]
    assert est["covariance_repairs"] == 0
    # the mismatch shows: the velocity innovations are larger than the matched flight's
    assert est["nis_mean"]["velocity"] > ref["nis_mean"]["velocity"], (est["nis_mean"], ref["nis_mean"])
    # ... and the disturbance states hold it: g (1/1.2 - 1) = -1.64 m/s^2 (NED: up) at the closing hover
    d = est["disturbance_ned_m_s2"]
    assert d[2] == pytest.approx(G * (1.0 / 1.2 - 1.0), rel=0.1), d
    assert abs(ref["disturbance_ned_m_s2"][2]) < 0.2  # (matched: nothing to hold)


def test_a_steady_5_m_s_wind_leaves_the_error_within_1_5x_calm() -> None:
    calm = _fly([], [])
    windy = _fly(["--wind-speed", "5", "--wind-dir", "30"], [])
    assert _position_rmse_m(windy) <= 1.5 * _position_rmse_m(calm), (windy["tracking_rmse"], calm["tracking_rmse"])
    # the report carries the vehicle's true wind (WIND_COV): 5 m/s from 30 deg blows towards 210 deg
    towards = math.radians(210.0)
    expected = [5.0 * math.cos(towards), 5.0 * math.sin(towards), 0.0]
    assert windy["scoring"]["wind_ned_m_s"]["mean"] == pytest.approx(expected, abs=1e-6)
    assert calm["scoring"]["wind_ned_m_s"]["mean"] == [0.0, 0.0, 0.0]
    # the wind's drag is what the disturbance states hold: from 30 deg, pushing towards 210 deg (south-south-west)
    d = windy["estimator"]["disturbance_ned_m_s2"]
    assert d[0] < 0 and d[1] < 0 and math.degrees(math.atan2(d[1], d[0])) % 360 == pytest.approx(210, abs=10), d


# --- the realistic airframe's wind overlay (offboard/config/realistic_disturbance.toml) in moderate turbulence --

WIND_CONFIG = str(Path(offboard.__file__).parent / "config" / "realistic_disturbance.toml")
GUSTS = ["--wind-speed", "5", "--wind-dir", "0", "--wind-turb", "1.54"]  # MIL-F-8785C moderate, 5 m/s mean


def _fly_realistic(seed: int, vehicle: list[str], offboard: list[str]) -> dict[str, Any]:
    flight = MemoryLink(["--seed", str(seed), "--airframe", "realistic", "--noise-var", "0.001", *vehicle],
                        ["--quiet", "--end", "hover", "--trajectory", "S2", "--duration", "4", *offboard]).fly()
    assert flight.outcome.exit_code == 0, flight.outcome.message
    return flight.report


def _loop_phase_margin_deg(k_angle: float, k_rate: float, inertia: float, lag_s: float, delay_s: float) -> float:
    """Phase margin (deg) of one attitude axis: the LQT's torque ``k_angle e + k_rate e'`` on the plant's
    ``1 / (I s^2)`` through a first-order motor lag and a pure delay (one control tick), L(jw) evaluated on a
    fine grid (an independent frequency-response reference for what the overlay's gains leave)."""
    w = np.logspace(0, 4, 100_000)
    s = 1j * w
    loop = (k_rate * s + k_angle) * np.exp(-s * delay_s) / (inertia * s**2 * (1.0 + lag_s * s))
    i = int(np.argmin(np.abs(np.abs(loop) - 1.0)))
    return 180.0 + math.degrees(float(np.angle(loop[i])))


@pytest.mark.parametrize("inertia_scale", [0.8, 1.0])
def test_the_wind_overlays_attitude_loop_keeps_a_phase_margin_against_the_motor_lag(inertia_scale: float) -> None:
    """The packaged 30 rad/s attitude loop leaves about 9 deg (7 deg with a design inertia 20 % low) against the
    realistic airframe's 25 ms motor lag and a 4 ms tick: gusts that saturate the rotors then grow a ~2.3 Hz roll
    oscillation (the 5 m/s + 1.54 m/s flights of seeds 1 and 2 diverged) and -20 % design inertia flew 0.2-0.8 m.
    The wind overlay's softer attitude weights keep at least 12 deg in both cases."""
    from offboard.lqt import AttitudeLqt

    packaged, overlay = load_config(), load_config(WIND_CONFIG)
    for cfg, floor, ceiling in ((overlay, 12.0, 90.0), (packaged, 0.0, 10.0)):
        dm = dataclasses.replace(cfg.design_model, ixx_kg_m2=cfg.design_model.ixx_kg_m2 * inertia_scale)
        att = AttitudeLqt(dataclasses.replace(cfg, design_model=dm))
        pm = _loop_phase_margin_deg(float(att.k_angle_n_m_rad[0]), float(att.k_rate_n_m_s_rad[0]),
                                    cfg.design_model.ixx_kg_m2, overlay.design_model.motor_time_constant_s, 0.004)
        assert floor <= pm <= ceiling, (cfg is overlay, inertia_scale, pm)


def test_moderate_turbulence_on_a_seed_that_diverged_before_is_tracked_far_better_than_px4() -> None:
    """Seed 1's gusts (5 m/s + 1.54 m/s) drove the earlier overlay (30 rad/s attitude loop) to metres within a
    second of the hand-over, the estimate right all along. The reference is the vehicle's own px4 cascade in the
    same gusts (same seed): the NLQT must be under half its error (issue 18), and its estimate must stay sane."""
    nlqt = _fly_realistic(1, GUSTS, ["--config", WIND_CONFIG])
    px4 = _fly_realistic(1, GUSTS, ["--controller", "px4"])
    assert nlqt["control"]["saturated"] < 0.01 * nlqt["control"]["ticks"], nlqt["control"]
    assert _position_rmse_m(nlqt) <= 0.5 * _position_rmse_m(px4), (nlqt["tracking_rmse"], px4["tracking_rmse"])
    assert nlqt["estimator"]["covariance_repairs"] == 0
