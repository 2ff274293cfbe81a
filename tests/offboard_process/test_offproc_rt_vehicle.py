"""The offboard in real time against the REAL vehicle core (sitl.core.VehicleCore, real-time mode), both in
memory on a virtual wall clock, through quad-netem's impairment core each way (tools.netem_memory).

tests/offboard_process/test_offproc_lossy.py flies the scripted vehicle; this one flies the SITL vehicle, which
is what tests/integration/test_lossy_link.py flies over UDP. Behind a steady 20 ms each way the real-time tick
used to run at ``now + half the round trip``, 20 ms before its setpoint took effect (the vehicle clock's
``now`` is the vehicle's time less the downlink's smallest delay, which one-way stamps cannot see), and S2
diverged (3-D RMSE 632 mm against 0.37 mm clean; through 20 % loss and 20 +- 10 ms, 30.9 mm). Deterministic
(seeded shaper, virtual wall), so the default run checks it; the full lossy flight is slow.
"""

from __future__ import annotations

import math

import pytest

from tools import netem_memory
from tools.netem import Impairment
from tools.netem_memory import LOSSY


def fly(imp: Impairment, duration_s: float, seed: int = 5, wall_limit_s: float = 120.0) -> dict:
    """One real-time S2 flight (vehicle seed 2, noise 1e-4) through ``imp`` both ways; the offboard's report."""
    argv = ["--trajectory", "S2", "--duration", str(duration_s), "--quiet"]
    return netem_memory.fly(imp, argv, seed=seed, wall_limit_s=wall_limit_s).report


def rmse_3d(report: dict) -> float:
    r = report["tracking_rmse"]
    return math.sqrt(r["x"] ** 2 + r["y"] ** 2 + r["z"] ** 2)


def check(clean: dict, impaired: dict) -> None:
    assert clean["result"]["exit_code"] == 0 and impaired["result"]["exit_code"] == 0, impaired["result"]
    phases = [p["phase"] for p in impaired["result"]["phases"]]
    assert phases == ["wait_data", "arm", "takeoff", "offboard", "fly", "land", "done"], phases
    assert not any("offboard lost" in t.lower() for t in impaired["result"]["statustext"])
    assert rmse_3d(impaired) <= 3 * rmse_3d(clean), (clean["tracking_rmse"], impaired["tracking_rmse"])


def test_the_real_vehicle_behind_a_steady_20_ms_each_way_tracks_within_3x_the_clean_flight():
    check(fly(Impairment(), 3.0), fly(Impairment(delay_ms=20), 3.0))


@pytest.mark.slow  # the steady-delay flight above covers the tick's lead in the default run
def test_the_real_vehicle_through_a_lossy_link_tracks_within_3x_the_clean_flight():
    clean, lossy = fly(Impairment(), 6.0), fly(LOSSY, 6.0)
    check(clean, lossy)
    assert lossy["estimator"]["late"] > 0 and lossy["estimator"]["duplicate"] > 0, lossy["estimator"]
