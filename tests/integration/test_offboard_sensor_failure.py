"""quad-offboard against a quad-sitl process (lockstep, UDP loopback) when the vehicle's GPS is switched off
mid-flight by MAV_CMD_INJECT_FAILURE from a ground station: LOCAL_POSITION_NED stops, the offboard's
measurement watch flags the lost position, and the offboard lands (the vehicle's AUTO.LAND) and exits 1 with
the reason."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mavutil_client import Gcs

pytestmark = pytest.mark.integration

ARMED = 128
INJECT, UNIT_GPS, TYPE_OFF = 420, 4, 1


def _offboard(tmp_path: Path, *args: str) -> tuple[subprocess.Popen, Path, Path]:
    exe = shutil.which("quad-offboard")
    base = [exe] if exe else [sys.executable, "-m", "offboard.cli"]
    log, report = tmp_path / "offboard.log", tmp_path / "offboard.json"
    proc = subprocess.Popen([*base, "--report", str(report), *args], stdout=log.open("w"), stderr=subprocess.STDOUT,
                            cwd=tmp_path)
    return proc, log, report


def _wait_for(proc: subprocess.Popen, log: Path, text: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if text in log.read_text(errors="replace"):
            return
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    pytest.fail(f"no {text!r} in the offboard's log:\n{log.read_text(errors='replace')[-3000:]}")


@pytest.mark.slow  # ~20-50 s of wall time (a whole lockstep offboard flight); covered in the default run by
# tests/offboard_process/test_offproc_sensor_loss.py (the session lands on a lost/stuck position stream) and
# tests/integration/test_failsafes.py (GPS off stops LOCAL_POSITION_NED over UDP)
def test_gps_off_mid_flight_the_offboard_flags_it_and_lands(vehicle_factory, tmp_path):
    vp = vehicle_factory("--lockstep", "--param", "SYS_FAILURE_EN=1")
    gcs = Gcs(vp.gcs_port)
    proc, log, report = _offboard(tmp_path, "--connect", f"udpin://127.0.0.1:{vp.api_port}", "--duration", "30",
                                  "--quiet")
    try:
        gcs.heartbeat()
        _wait_for(proc, log, "phase fly", 90)
        ack = gcs.command(INJECT, UNIT_GPS, TYPE_OFF, 0)
        assert ack is not None and ack.result == 0
        rc = proc.wait(90)
        text = log.read_text(errors="replace")
        assert rc == 1, text[-3000:]
        r = json.loads(report.read_text())
        assert r["result"]["message"].startswith("position measurements lost"), r["result"]
        phases = [p["phase"] for p in r["result"]["phases"]]
        assert phases[-3:] == ["fly", "land", "failed"], phases
        assert gcs.recv("HEARTBEAT", 5.0, cond=lambda h: not h.base_mode & ARMED) is not None  # landed, disarmed
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        gcs.close()
