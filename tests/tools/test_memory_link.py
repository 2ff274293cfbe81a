"""The in-memory link flies the UDP lockstep flight, sample for sample.

The reference is the flight a user runs: ``python -m sitl.cli --lockstep`` and ``python -m offboard.cli`` as two
processes over loopback, each writing what it wrote before this link existed (the offboard's per-sample CSV:
reference, ground truth from the vehicle's ODOMETRY, estimate). The in-memory flight with the same arguments
must produce the same rows, to the last digit, and the same report figures.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from tools.sweep.memory_link import MemoryLink, MemoryLinkError

FLIGHT = ("--trajectory", "circle", "--duration", "2", "--quiet")


def _rows(path: Path) -> list[list[str]]:
    with path.open(newline="") as fh:
        return list(csv.reader(fh))


@pytest.mark.parametrize("vehicle_args, offboard_args", [
    (("--seed", "3", "--noise-var", "0.004"), ("--estimator", "ekf")),
    pytest.param(("--seed", "5", "--airframe", "realistic"), ("--estimator", "none", "--ekf-fuse", "paper"),
                 marks=pytest.mark.slow),
])  # fmt: skip
def test_memory_flight_equals_the_udp_lockstep_flight(vehicle_factory, tmp_path: Path, vehicle_args: tuple,
                                                      offboard_args: tuple) -> None:
    vp = vehicle_factory("--lockstep", *vehicle_args)
    udp_csv, mem_csv = tmp_path / "udp.csv", tmp_path / "mem.csv"
    udp = subprocess.run([sys.executable, "-m", "offboard.cli", "--connect", vp.offboard_connect,
                          *FLIGHT, *offboard_args, "--csv", str(udp_csv), "--report", str(tmp_path / "udp.json")],
                         capture_output=True, text=True, timeout=300)  # fmt: skip
    assert udp.returncode == 0, udp.stderr[-3000:]

    flight = MemoryLink(["--sysid", str(vp.sysid), *vehicle_args],
                        [*FLIGHT, *offboard_args, "--csv", str(mem_csv)]).fly()
    assert flight.outcome.exit_code == 0, flight.outcome.message

    udp_rows, mem_rows = _rows(udp_csv), _rows(mem_csv)
    assert len(udp_rows) > 400  # header + a 2 s track plus the transfer and the stop at 250 Hz
    assert mem_rows == udp_rows
    ur = json.loads((tmp_path / "udp.json").read_text())
    for key in ("tracking_rmse", "estimate_rmse"):
        assert flight.report[key] == ur[key]
    assert flight.report["control"] == ur["control"]
    assert flight.report["estimator"] == ur["estimator"]
    assert [p["phase"] for p in flight.report["result"]["phases"]] == [p["phase"] for p in ur["result"]["phases"]]
    est = ur["estimator"]
    if offboard_args[-1] == "ekf":  # R = the true noise (the vehicle's SIM_* params): a consistent filter's NIS ~ 3
        assert est["fused"] == {"position": True, "velocity": True, "attitude": True, "rate": True}
        assert 2.7 < est["nis_mean"]["position"] < 3.3 and 2.7 < est["nis_mean"]["attitude"] < 3.3, est["nis_mean"]
        assert ur["settings"]["ekf_meas_var"]["velocity_m2_s2"] == pytest.approx(1e-6)  # SIM_VEL_NOISE 0, floored


def test_bad_arguments_are_refused_with_the_clis_message() -> None:
    with pytest.raises(MemoryLinkError, match="--noise-var must be in"):
        MemoryLink(["--noise-var", "-1"], ["--quiet"])
    with pytest.raises(MemoryLinkError, match="trajectory"):
        MemoryLink([], ["--trajectory", "no-such-trajectory"])
