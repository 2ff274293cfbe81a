"""The offboard flies S2 in real time through a lossy link (``quad-netem``: 20 % loss, 20 +- 10 ms delay, 1 %
duplicates and reordering, both directions) and tracks within 3x the clean figure measured in the same test,
with no OFFBOARD exit (no gap reached COM_OF_LOSS_T).

Two real vehicle processes (one per flight, the same seed), ``quad-offboard`` as a process; the relay is
:func:`tools.netem.running_relay` between the vehicle's API link and the offboard. The EKF fuses each
measurement at its own stamp (late, reordered and repeated samples counted in the report). Real time, so both
are slow tests (6 s of S2, and the full S2); the default run flies the same deterministically in memory
(tests/offboard_process/test_offproc_lossy.py).
"""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from tools.netem import Impairment, running_relay

pytestmark = pytest.mark.integration

LOSSY = Impairment(loss_pct=20, delay_ms=20, jitter_ms=10, duplicate_pct=1, reorder_pct=1)
VEHICLE = ("--seed", "2", "--noise-var", "0.0001")


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _fly(tmp_path: Path, name: str, connect: str, duration: str | None) -> dict:
    report = tmp_path / f"{name}.json"
    extra = [] if duration is None else ["--duration", duration]
    r = subprocess.run([sys.executable, "-m", "offboard.cli", "--connect", connect, "--trajectory", "S2", *extra,
                        "--report", str(report), "--quiet"], capture_output=True, text=True, timeout=400)  # fmt: skip
    assert r.returncode == 0, f"{name}: exit {r.returncode}\n{r.stderr[-4000:]}"
    return json.loads(report.read_text())


def _rmse_3d(report: dict) -> float:
    r = report["tracking_rmse"]
    return math.sqrt(r["x"] ** 2 + r["y"] ** 2 + r["z"] ** 2)


def lossy_vs_clean(vehicle_factory, tmp_path: Path, duration: str | None) -> tuple[dict, dict, dict]:
    """(clean report, lossy report, the relay's counters)."""
    clean = _fly(tmp_path, "clean", vehicle_factory(*VEHICLE).offboard_connect, duration)
    vp = vehicle_factory(*VEHICLE)
    client_port = _free_port()
    with running_relay(("127.0.0.1", vp.api_port), ("127.0.0.1", client_port), LOSSY, seed=5) as relay:
        lossy = _fly(tmp_path, "lossy", f"udpin://127.0.0.1:{client_port}", duration)
        stats = relay.stats()
    return clean, lossy, stats


def _check(clean: dict, lossy: dict, stats: dict) -> None:
    down, up = stats["down"], stats["up"]
    figures = {"clean_rmse_mm": round(_rmse_3d(clean) * 1e3, 3), "lossy_rmse_mm": round(_rmse_3d(lossy) * 1e3, 3),
               "ratio": round(_rmse_3d(lossy) / _rmse_3d(clean), 2), "relay": stats,
               "estimator": {k: lossy["estimator"][k] for k in ("late", "duplicate", "reorder_lag_s")}}  # fmt: skip
    print(json.dumps(figures))  # the figures a run reports (pytest -s)
    assert down["lost"] > 0.15 * down["received"] and up["lost"] > 0.15 * up["received"], stats
    assert down["duplicated"] > 0 and down["reordered"] > 0, stats
    phases = [p["phase"] for p in lossy["result"]["phases"]]
    assert phases == ["wait_data", "arm", "takeoff", "offboard", "fly", "land", "done"], phases
    assert not any("offboard lost" in t.lower() for t in lossy["result"]["statustext"]), lossy["result"]
    est = lossy["estimator"]
    assert est["late"] > 0 and est["duplicate"] > 0, est  # the reordered and repeated samples were seen
    assert est["reorder_lag_s"] > 0.005, est  # the front-end waited for the jitter it measured
    assert _rmse_3d(lossy) <= 3 * _rmse_3d(clean), (clean["tracking_rmse"], lossy["tracking_rmse"])


@pytest.mark.slow  # real time, two flights: tests/offboard_process/test_offproc_lossy.py flies the same in memory
def test_s2_through_a_lossy_link_tracks_within_3x_the_clean_flight(vehicle_factory, tmp_path):
    _check(*lossy_vs_clean(vehicle_factory, tmp_path, "6"))


@pytest.mark.slow  # as above, the full S2
def test_full_s2_through_a_lossy_link_tracks_within_3x_the_clean_flight(vehicle_factory, tmp_path):
    _check(*lossy_vs_clean(vehicle_factory, tmp_path, None))
