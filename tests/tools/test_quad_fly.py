"""quad-fly and quad-table2, run as a user runs them (console entry points as subprocesses), headless."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration


def _run(args: list[str], cwd: Path, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *args], cwd=cwd, capture_output=True, text=True, timeout=timeout)


def _reached_fly(progress: Path) -> bool:
    """True once a progress record (JSON lines, offboard.progress) says the flight is in its tracking phase."""
    if not progress.exists():
        return False
    for line in progress.read_text().splitlines():
        try:
            if json.loads(line).get("phase") == "fly":
                return True
        except json.JSONDecodeError:
            continue  # a line being written
    return False


def test_quad_fly_lockstep_short_run_writes_report_and_plots(tmp_path):
    out = tmp_path / "run"
    r = _run(["tools.fly", "--lockstep", "--duration", "3", "--out", str(out)], tmp_path)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    rep = json.loads((out / "report.json").read_text())
    assert rep["result"]["ok"] is True
    rmse = rep["tracking_rmse"]
    assert 0 < rmse["x"] < 0.01 and 0 < rmse["y"] < 0.01 and rmse["z"] < 0.01
    assert (out / "samples.csv").stat().st_size > 1000
    assert list(out.glob("vehicle-*.tlog")) and list(out.glob("truth-*.csv"))
    assert (out / "progress.jsonl").read_text().count("\n") > 50
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        assert "no plots" in r.stderr
    else:
        for name in ("position.png", "attitude.png", "tracking_error.png"):
            data = (out / name).read_bytes()
            assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    assert "tracking RMSE" in r.stdout and "t=" in r.stdout  # summary and plain progress lines (no TTY)


def test_quad_fly_reports_a_child_that_fails_to_start(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'x'\n[body]\nmass_kg = -1\n")
    r = _run(["tools.fly", "--lockstep", "--airframe", str(bad), "--out", str(tmp_path / "run")], tmp_path,
             timeout=60)
    assert r.returncode != 0
    assert "vehicle process failed" in r.stderr and "bad.toml" in r.stderr


def test_quad_fly_reports_a_vehicle_that_dies_mid_flight(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "tools.fly", "--duration", "20", "--out", str(out)], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 40
    while time.monotonic() < deadline and not _reached_fly(out / "progress.jsonl"):
        time.sleep(0.2)
    assert _reached_fly(out / "progress.jsonl"), "never reached the tracking phase"
    # Kill the vehicle (found by its run folder, its --log argument) the hard way.
    pids = subprocess.run(["pgrep", "-f", f"sitl.cli .*--log {out}"], capture_output=True, text=True).stdout.split()
    assert pids, "vehicle process not found"
    for pid in pids:
        os.kill(int(pid), signal.SIGKILL)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode != 0
    assert "failed" in stderr and "last vehicle log lines" in stderr


def test_quad_table2_one_seed_gives_a_row_per_variance_and_estimator(tmp_path):
    js = tmp_path / "rows.json"
    r = _run(["tools.table2", "--seeds", "1", "--duration", "2", "--variances", "0,0.009", "--out",
              str(tmp_path / "t2"), "--json", str(js)], tmp_path, timeout=400)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    rows = json.loads(js.read_text())
    assert [(row["variance"], row["estimator"]) for row in rows] == [
        (v, e) for v in (0.0, 0.009) for e in ("ekf", "none")]
    for row in rows:  # one seed each: flown to the end, or crashed (the raw noise at 0.009 can flip the vehicle)
        assert row["seeds"] + row["crashed"] == 1
        assert row["crashed"] or all(row[a] >= 0 for a in ("x", "y", "z", "roll", "pitch", "yaw"))
    assert rows[0]["seeds"] == rows[1]["seeds"] == rows[2]["seeds"] == 1  # no noise, and the EKF: never crashed
    clean, noisy = rows[0], rows[2]
    assert clean["x"] < noisy["x"]  # noise makes it worse
    assert noisy["x"] <= 0.0062 and noisy["y"] <= 0.0062  # the paper's EKF cell at 0.009 (Table 2)
    assert (tmp_path / "t2" / "table2.md").read_text().count("| ekf |") == 2
    assert (tmp_path / "t2" / "table2.csv").exists()
    assert len((tmp_path / "t2" / "results.csv").read_text().splitlines()) == 1 + 4  # the sweep's rows, kept
    again = _run(["tools.table2", "--seeds", "1", "--duration", "2", "--variances", "0,0.009", "--out",
                  str(tmp_path / "t2")], tmp_path, timeout=120)  # re-run: everything stored, nothing flown
    assert again.returncode == 0 and "4 stored already, 0 to fly" in again.stderr, again.stderr[-2000:]


def test_quad_fly_ctrl_c_lands_first_and_keeps_the_logs(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "tools.fly", "--duration", "30", "--out", str(out)], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    prog = out / "progress.jsonl"
    deadline = time.monotonic() + 40
    while time.monotonic() < deadline and not _reached_fly(prog):
        time.sleep(0.2)
    assert _reached_fly(prog), "never reached the tracking phase"
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr[-2000:]
    records = [json.loads(line) for line in prog.read_text().splitlines() if line.strip()]
    offboard_log = (out / "offboard.log").read_text()
    # The last phase in flight is the landing (a terminal record may follow it: an interrupted run ends "failed").
    flying = [r for r in records if r["phase"] not in ("done", "failed")]
    assert flying and flying[-1]["phase"] == "land", flying[-1:]
    assert "interrupted: landed and disarmed" in offboard_log, offboard_log[-2000:]
    (truth,) = out.glob("truth-*.csv")
    last = truth.read_text().strip().splitlines()[-1].split(",")
    assert last[-3:] == ["0", "AUTO.LOITER", "1"], last  # the vehicle ended disarmed, on the ground
    assert "landing the vehicle first" in stderr, stderr[-2000:]
    assert list(out.glob("vehicle-*.tlog"))
    time.sleep(0.5)
    # The run folder is on every child's command line (--log, --report, --csv): none may be left.
    left = subprocess.run(["pgrep", "-f", "--", str(out)], capture_output=True, text=True).stdout.split()
    assert not [p for p in left if int(p) != proc.pid], left
