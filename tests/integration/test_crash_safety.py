"""The vehicle's logs survive its end: SIGINT closes the tlog and truth CSV with everything it sent; after a
SIGKILL the tlog is still readable by pymavlink's ``mavlogdump.py`` up to the last second (the runner flushes
both logs twice a wall second).

The reference is what a ground station received over UDP before the end (its newest ATTITUDE's time_boot_ms),
not the vehicle's own account; the reader is the real ``mavlogdump.py``.
"""

from __future__ import annotations

import csv
import io
import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from lockstep_peer import LockstepPeer
from mavutil_client import Gcs

from sitl.mav.streams import ATTITUDE, DEFAULT_RATES_HZ, HEARTBEAT

pytestmark = pytest.mark.integration


def _quiet(g: Gcs, link: str) -> None:
    """Turn off every stream of ``link`` but HEARTBEAT and, on the GCS link, ATTITUDE at 2 Hz: a few hundred
    bytes a second, so a log buffer of 8 KiB would hold many seconds of it."""
    for msg_id in DEFAULT_RATES_HZ[link]:
        if msg_id != HEARTBEAT:
            interval = 500_000 if (link, msg_id) == ("gcs", ATTITUDE) else -1
            ack = g.command(511, msg_id, interval)
            assert ack is not None and ack.result == 0


def _fly_watch(vp, seconds: float, quiet: bool = False) -> int:
    """Listen on the GCS link for ``seconds`` (``quiet``: after turning the streams down); the newest ATTITUDE
    time_boot_ms (ms) received."""
    gcs = Gcs(vp.gcs_port)
    newest = -1
    try:
        gcs.heartbeat()
        if quiet:
            api = Gcs(vp.api_port)
            api.heartbeat()
            _quiet(api, "offboard")
            api.close()
            _quiet(gcs, "gcs")
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            m = gcs.recv("ATTITUDE", 0.5)
            if m is not None:
                newest = max(newest, m.time_boot_ms)
    finally:
        gcs.close()
    assert newest > 0
    return newest


def _mavlogdump_attitude_ms(tlog: Path) -> list[int]:
    """time_boot_ms of every ATTITUDE ``mavlogdump.py`` reads from ``tlog`` (it must exit cleanly)."""
    tool = shutil.which("mavlogdump.py")
    cmd = [tool] if tool else [sys.executable, "-m", "pymavlink.tools.mavlogdump"]
    r = subprocess.run([*cmd, "--format", "json", "--types", "ATTITUDE", str(tlog)], capture_output=True, text=True,
                       timeout=120)  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    return [json.loads(line)["data"]["time_boot_ms"] for line in r.stdout.splitlines() if line.startswith("{")]


def _truth_t_s(path: Path) -> list[float]:
    """t_s of every complete row of a truth CSV (a SIGKILL may cut the last one)."""
    rows = list(csv.reader(io.StringIO(path.read_text())))
    assert rows and rows[0][0] == "t_s"
    width = len(rows[0])
    return [float(r[0]) for r in rows[1:] if len(r) == width and r[-1] != ""]


def test_after_sigkill_the_tlog_reads_to_within_a_second_of_the_end(vehicle_factory, tmp_path: Path):
    logs = tmp_path / "logs"
    vp = vehicle_factory("--log", str(logs))
    newest_ms = _fly_watch(vp, 3.0, quiet=True)
    vp.proc.send_signal(signal.SIGKILL)
    vp.proc.wait(10)
    (tlog,) = logs.glob("vehicle-*.tlog")
    (truth,) = logs.glob("truth-*.csv")
    logged = _mavlogdump_attitude_ms(tlog)
    assert len(logged) > 5
    assert logged[-1] >= newest_ms - 1000  # nothing older than the last second lost
    assert _truth_t_s(truth)[-1] >= newest_ms * 1e-3 - 1.0


@pytest.mark.slow  # the default run's SIGTERM test: tests/integration/test_commands_and_logs.py
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_sigint_and_sigterm_close_the_logs_with_everything_sent(vehicle_factory, tmp_path: Path, sig):
    logs = tmp_path / "logs"
    vp = vehicle_factory("--log", str(logs))
    newest_ms = _fly_watch(vp, 1.5)
    vp.proc.send_signal(sig)
    assert vp.proc.wait(15) == 0
    (tlog,) = logs.glob("vehicle-*.tlog")
    (truth,) = logs.glob("truth-*.csv")
    assert _mavlogdump_attitude_ms(tlog)[-1] >= newest_ms  # all it sent, to its last frame
    assert _truth_t_s(truth)[-1] >= newest_ms * 1e-3 - 0.01  # a row every 10 ms of simulated time


def test_sigint_stops_a_lockstep_vehicle_at_once_while_it_waits_for_a_silent_peer(vehicle_factory, tmp_path: Path):
    """The peer answered some ticks and went quiet: the vehicle holds its clock, waiting up to the lockstep
    time-out (5 s) for the reply. SIGINT ends that wait at once, and the logs are closed whole."""
    logs = tmp_path / "logs"
    vp = vehicle_factory("--lockstep", "--log", str(logs))
    peer = LockstepPeer(vp.api_port)
    try:
        peer.connect()
        peer.run(lambda p: p.ticks >= 50)  # holds tick 50 unanswered
        time.sleep(0.5)  # the vehicle is waiting for it (and asks again every 0.2 s)
        t0 = time.monotonic()
        vp.proc.send_signal(signal.SIGINT)
        assert vp.proc.wait(15) == 0
        took_s = time.monotonic() - t0
    finally:
        peer.close()
    assert took_s < 2.5, f"SIGINT took {took_s:.1f} s: it waited for the lockstep time-out (5 s)"
    (tlog,) = logs.glob("vehicle-*.tlog")
    assert _mavlogdump_attitude_ms(tlog)[-1] >= 190  # the ticks it flew are in the tlog, to the last frame
