"""Acceptance 3 of the vehicle issue: MAVProxy 1.8 driven non-interactively (commands piped on stdin)."""

from __future__ import annotations

import contextlib
import re
import shutil
import subprocess
import sys
import threading
import time

import pytest
from mavutil_client import Gcs

from sitl.airframe import load_airframe
from sitl.vehicle_params import make_param_table

pytestmark = pytest.mark.integration

MAVPROXY = shutil.which("mavproxy.py")


def test_mavproxy_gets_every_param_and_takes_off_to_3_m(vehicle_factory, tmp_path):
    # MAVProxy is part of the test extra: without it this test fails, it is not skipped.
    assert MAVPROXY is not None, "MAVProxy is missing: install the test extra, pip install -e '.[test]'"
    vp = vehicle_factory()
    proc = subprocess.Popen([sys.executable, MAVPROXY, f"--master=udpin:127.0.0.1:{vp.gcs_port}", "--no-state"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            cwd=tmp_path)
    out: list[str] = []
    reader = threading.Thread(target=lambda: out.extend(proc.stdout), daemon=True)
    reader.start()

    def wait_for(pattern: str, timeout: float) -> re.Match | None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = re.search(pattern, "".join(out))
            if m:
                return m
            time.sleep(0.1)
        return None

    watcher = Gcs(vp.api_port)
    try:
        got = wait_for(r"Received (\d+) parameters", 30)
        assert got, "".join(out)[-2000:]
        assert int(got.group(1)) == len(make_param_table(load_airframe("paper")))
        proc.stdin.write("arm throttle\n")
        proc.stdin.flush()
        assert wait_for(r"COMPONENT_ARM_DISARM: ACCEPTED", 10), "".join(out)[-2000:]
        proc.stdin.write("takeoff 3\n")
        proc.stdin.flush()
        assert wait_for(r"NAV_TAKEOFF: ACCEPTED", 10), "".join(out)[-2000:]
        watcher.heartbeat()
        lp = watcher.recv("LOCAL_POSITION_NED", 15, cond=lambda m: -m.z > 2.8)
        assert lp is not None, "vehicle did not climb to about 3 m"
        time.sleep(2.0)
        lp = watcher.local_position()
        assert abs(-lp.z - 3.0) < 0.2
    finally:
        watcher.close()
        with contextlib.suppress(OSError):
            proc.stdin.close()
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
