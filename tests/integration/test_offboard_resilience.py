"""quad-offboard against real processes when the vehicle restarts or the link drops mid-flight.

* restart: the vehicle process is killed mid-track and a new one started on the same ports; the offboard sees
  the silence within 1 s, the restart when the new process's clock starts again, connects again from scratch
  (parameters, streams) and flies the flight again: exit 0, one restart in the report;
* link drop: ``quad-netem`` cuts both directions mid-track: for 0.6 s (under COM_OF_LOSS_T = 1 s) the flight
  resumes (exit 0); for 3 s the vehicle fails safe (Hold) and the offboard lands it (exit 4).

Real time, so slow under load: marked slow; the same behaviour is checked in memory by the default run
(tests/offboard_process/test_offproc_core.py restarts, tests/offboard_process/test_offproc_lossy.py drops).
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sitl.testing import start
from tools.netem import Impairment, running_relay

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _offboard(tmp_path: Path, connect: str, *args: str) -> tuple[subprocess.Popen, Path, Path]:
    report, log = tmp_path / "offboard.json", tmp_path / "offboard.log"
    proc = subprocess.Popen([sys.executable, "-m", "offboard.cli", "--connect", connect, "--trajectory", "S2",
                             "--duration", "8", "--report", str(report), "--quiet", "--progress", "-", *args],
                            stdout=subprocess.PIPE, stderr=log.open("w"), text=True)  # fmt: skip
    return proc, report, log


def _wait_for_tracking(proc: subprocess.Popen, seconds_in: float) -> None:
    """Read the offboard's progress until it has tracked for ``seconds_in`` vehicle seconds."""
    t_fly = None
    assert proc.stdout is not None
    for line in proc.stdout:
        rec = json.loads(line)
        if rec["phase"] == "fly":
            t_fly = rec["t_s"] if t_fly is None else t_fly
            if rec["t_s"] - t_fly >= seconds_in:
                return
    raise AssertionError("the offboard ended before tracking")


def test_a_vehicle_restart_on_the_same_ports_mid_flight_is_flown_again(tmp_path):
    a = start(seed=1, log_path=tmp_path / "vehicle-a.log")
    try:
        api_port = a.api_port
        # (a loaded machine may take tens of seconds to start a Python process: wait for it)
        proc, report, log = _offboard(tmp_path, f"udpin://127.0.0.1:{api_port}", "--link-timeout", "120")
        _wait_for_tracking(proc, 3.0)
        a.proc.kill()
        a.proc.wait(10)
        b = start(seed=1, log_path=tmp_path / "vehicle-b.log", gcs_remote=a.gcs_remote, api_remote=a.api_remote,
                  args=["--gcs-bind", f"{a.gcs_bind[0]}:{a.gcs_bind[1]}",
                        "--api-bind", f"{a.api_bind[0]}:{a.api_bind[1]}"])  # fmt: skip
        try:
            for _ in proc.stdout:  # (drain the progress)
                pass
            code = proc.wait(300)
        finally:
            b.stop()
    finally:
        a.stop()
    out = json.loads(report.read_text())
    assert code == 0, log.read_text()[-3000:]
    assert out["result"]["restarts"] == 1, out["result"]
    ev = {e["event"]: e for e in out["result"]["events"]}
    assert ev["link down"]["phase"] == "fly"
    assert "vehicle restart" in ev


@pytest.mark.parametrize("outage_s, code", [(0.6, 0), (3.0, 4)])
def test_a_link_drop_mid_flight_resumes_or_lands(tmp_path, outage_s, code):
    vp = start(seed=1, log_path=tmp_path / "vehicle.log")
    try:
        client_port = _free_port()
        with running_relay(("127.0.0.1", vp.api_port), ("127.0.0.1", client_port), Impairment(), seed=1) as relay:
            proc, report, log = _offboard(tmp_path, f"udpin://127.0.0.1:{client_port}")
            _wait_for_tracking(proc, 3.0)
            t_cut = time.monotonic() - relay._t0
            cut = Impairment(outages_s=((t_cut, outage_s),))
            relay.down.impairment = relay.up.impairment = cut  # from now on (the relay's clock)
            for _ in proc.stdout:
                pass
            got = proc.wait(300)
    finally:
        vp.stop()
    out = json.loads(report.read_text())
    assert got == code, log.read_text()[-3000:]
    events = [e["event"] for e in out["result"]["events"]]
    assert events[:2] == ["link down", "link back"], events
    down = out["result"]["events"][0]
    assert down["phase"] == "fly"
    if code == 4:
        assert "failed safe" in out["result"]["message"]
