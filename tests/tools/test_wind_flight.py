"""A steady wind leaves no steady tracking error: an in-memory lockstep flight of the realistic airframe in a
5 m/s wind, the NLQT with its disturbance observer (offboard/disturbance.py), against the same flight in calm.

The references are independent of the code under test: the calm flight with the same arguments (the target,
issue 18: S2 RMSE in a steady 5 m/s wind within 1.5x calm), the true wind the vehicle streams (WIND_COV), and
the same windy flight without the observer (its steady error must be the larger: the observer is what removes
it). One S2 lap (5 s) each; the realistic airframe's own design model (offboard/config/realistic_model.toml)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from tools.sweep.memory_link import MemoryLink

MODEL = str(Path(__file__).resolve().parents[2] / "offboard" / "config" / "realistic_model.toml")
OFFBOARD = ("--trajectory", "S2", "--duration", "5", "--quiet", "--config", MODEL)


def _fly(wind_m_s: float, observer_rad_s: float) -> dict:
    vehicle = ["--airframe", "realistic", "--wind-speed", str(wind_m_s), "--wind-dir", "90"]
    flight = MemoryLink(vehicle, [*OFFBOARD, "--disturbance-observer", str(observer_rad_s)]).fly()
    assert flight.outcome.exit_code == 0, flight.outcome.message
    return flight.report


def _pos_rmse(report: dict) -> float:
    t = report["tracking_rmse"]
    return math.sqrt(t["x"] ** 2 + t["y"] ** 2 + t["z"] ** 2)


# The default run's tests/offboard/test_wind_and_mismatch_flights.py::test_a_steady_5_m_s_wind_leaves_the_error_
# within_1_5x_calm covers a steady wind within 1.5x calm (with the EKF's disturbance states); this one flies the
# older disturbance observer, whose cancelling is unit-tested in tests/offboard/test_disturbance.py.
@pytest.mark.slow
def test_a_steady_wind_leaves_s2_within_1_5x_calm() -> None:
    calm = _fly(0.0, 4.0)
    windy = _fly(5.0, 4.0)
    wind = windy["scoring"]["wind_ned_m_s"]
    assert wind is not None and wind["mean"][1] == pytest.approx(-5.0, abs=1e-6)  # from the east: blows west
    assert calm["scoring"]["wind_ned_m_s"]["mean"] == [0.0, 0.0, 0.0]
    assert _pos_rmse(windy) <= 1.5 * _pos_rmse(calm), (windy["tracking_rmse"], calm["tracking_rmse"])


@pytest.mark.slow  # tests/offboard/test_disturbance.py covers the observer by default; this one shows it is needed
def test_without_the_observer_a_steady_wind_leaves_its_offset() -> None:
    assert _pos_rmse(_fly(5.0, 0.0)) > 2 * _pos_rmse(_fly(5.0, 4.0))
