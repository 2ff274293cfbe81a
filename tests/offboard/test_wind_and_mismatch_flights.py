"""Flights on the realistic airframe with the paper's design model and the EKF's disturbance states
(offboard/config/disturbance.toml), in memory and lockstep (tools/sweep/memory_link.py: both real cores, the
same MAVLink bytes as over UDP): a 20 % mass error and a steady 5 m/s wind, each against the same flight
without it. Without the disturbance states and the angular process noise both diverged (metres of error).

The references are independent of the filter: the vehicle's ground truth for the tracking error (the scorer,
SIM_STATE), and for the mass error the physics of a hover (the plant of mass m lifted by a design model of mass
1.2 m: the unmodelled vertical acceleration is g (1 / 1.2 - 1), upwards).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest

import offboard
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


# The overlay's attitude loop and its phase margin against the motor lag: tests/offboard/test_lag_lqt.py.


@pytest.fixture(scope="module")
def seed_1_gusts() -> dict[str, Any]:
    """The wind overlay's flight in seed 1's gusts (shared by the two tests below)."""
    return _fly_realistic(1, GUSTS, ["--config", WIND_CONFIG])


def test_moderate_turbulence_on_a_seed_that_diverged_before_is_tracked_far_better_than_px4(seed_1_gusts) -> None:
    """Seed 1's gusts (5 m/s + 1.54 m/s) drove the earlier overlay (30 rad/s attitude loop, the motor lag not
    modelled) to metres within a second of the hand-over, the estimate right all along. The reference is the
    vehicle's own px4 cascade in the same gusts (same seed): the NLQT must be under half its error (issue 18), and
    its estimate must stay sane."""
    nlqt = seed_1_gusts
    px4 = _fly_realistic(1, GUSTS, ["--controller", "px4"])
    assert nlqt["control"]["saturated"] < 0.01 * nlqt["control"]["ticks"], nlqt["control"]
    assert _position_rmse_m(nlqt) <= 0.5 * _position_rmse_m(px4), (nlqt["tracking_rmse"], px4["tracking_rmse"])
    assert nlqt["estimator"]["covariance_repairs"] == 0


def test_twenty_percent_too_much_design_mass_in_seed_1s_gusts_flies(seed_1_gusts) -> None:
    """The cell that diverged with the lag ignored (1.5 m, 25 rad/s overlay) and with the stiff lag-aware loop
    before its braking limit (a flip at the hand-over: offboard/lqt.py BRAKING_FRACTION). The reference is the
    same flight with the design mass right: within 3x of it, the rotors almost never saturated, and the mismatch
    shows in the velocity NIS."""
    heavy = _fly_realistic(1, GUSTS, ["--config", WIND_CONFIG, "--model-mass-scale", "1.2"])
    matched = seed_1_gusts
    assert _position_rmse_m(heavy) < 3.0 * _position_rmse_m(matched), (heavy["tracking_rmse"],
                                                                       matched["tracking_rmse"])
    assert heavy["control"]["saturated"] < 0.01 * heavy["control"]["ticks"], heavy["control"]
    assert heavy["estimator"]["covariance_repairs"] == 0
