"""quad-sweep as a user runs it, on real Dask clusters: a LocalCluster (interrupted with Ctrl-C and resumed) and a
separately started ``dask scheduler`` with two ``dask worker`` processes on loopback, which must store the same
rows. 2 noise variances x 2 estimators x 3 seeds, short flights on the in-memory link."""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

SWEEP = ["--axis", "noise_var=0,0.004", "--axis", "estimator=ekf,none", "--seeds", "3", "--set", "duration_s=0.5",
         "--no-plots"]  # fmt: skip
N_FLIGHTS = 2 * 2 * 3
#: the columns that depend on the flight only (not on the machine's speed at the time)
DONE = ("ok", "crashed")  # flown to their end ('crashed': the vehicle disarmed itself in flight, an outcome)
TIMING_COLUMNS = {"wall_s", "missed_deadlines", "cycle_p99_us", "version", "attempts"}


def _sweep(out: Path, log: Path, *extra: str) -> subprocess.Popen:
    with log.open("w") as fh:
        return subprocess.Popen([sys.executable, "-m", "tools.sweep.cli", *SWEEP, "--out", str(out), *extra],
                                stdout=fh, stderr=subprocess.STDOUT)


def _finish(proc: subprocess.Popen, log: Path, timeout_s: float) -> str:
    proc.wait(timeout_s)
    return log.read_text(errors="replace")


def _rows(out: Path) -> list[dict[str, str]]:
    path = out / "results.csv"
    if not path.exists():
        return []
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def _flight_columns(rows: list[dict[str, str]]) -> dict[str, dict[str, str]]:
    return {r["key"]: {k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows}


@pytest.fixture
def dask_cluster(tmp_path: Path):
    """``dask scheduler`` and two single-threaded ``dask worker`` processes on loopback; yields the address."""
    sched_file = tmp_path / "scheduler.json"
    logs = tmp_path / "dask.log"
    fh = logs.open("w")
    procs = [subprocess.Popen(["dask", "scheduler", "--host", "127.0.0.1", "--port", "0", "--dashboard-address",
                               ":0", "--scheduler-file", str(sched_file)], stdout=fh, stderr=subprocess.STDOUT)]
    try:
        deadline = time.monotonic() + 60
        while not sched_file.exists() or not sched_file.read_text().strip():
            assert time.monotonic() < deadline and procs[0].poll() is None, logs.read_text()
            time.sleep(0.2)
        address = json.loads(sched_file.read_text())["address"]
        for _ in range(2):
            procs.append(subprocess.Popen(["dask", "worker", address, "--nthreads", "1", "--nworkers", "1",
                                           "--no-dashboard"], stdout=fh, stderr=subprocess.STDOUT))  # fmt: skip
        from dask.distributed import Client

        with Client(address, timeout="30s") as c:
            c.wait_for_workers(2, timeout=60)
        yield address
    finally:
        for p in reversed(procs):
            p.send_signal(signal.SIGINT)
        for p in procs:
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
        fh.close()


def _local_sweep_interrupted_and_resumed(tmp_path: Path) -> list[dict[str, str]]:
    """The sweep on a LocalCluster, interrupted (Ctrl-C) once a few flights are stored, then run again: only the
    missing flights fly. Returns the twelve rows."""
    local = tmp_path / "local"
    first = _sweep(local, tmp_path / "first.log", "--workers", "2")
    deadline = time.monotonic() + 600
    while len(_rows(local)) < 3:
        assert first.poll() is None, (tmp_path / "first.log").read_text()
        assert time.monotonic() < deadline, "no flights stored in 600 s"
        time.sleep(0.2)
    first.send_signal(signal.SIGINT)
    out1 = _finish(first, tmp_path / "first.log", 120)
    assert first.returncode == 130, out1[-3000:]
    kept = _rows(local)
    assert 3 <= len(kept) < N_FLIGHTS and all(r["status"] in DONE for r in kept), out1[-3000:]

    second = _sweep(local, tmp_path / "second.log", "--workers", "2")
    out2 = _finish(second, tmp_path / "second.log", 900)
    assert second.returncode == 0, out2[-3000:]
    assert f"{N_FLIGHTS} flights, {len(kept)} stored already, {N_FLIGHTS - len(kept)} to fly" in out2
    rows = _rows(local)
    assert len(rows) == N_FLIGHTS and len({r["key"] for r in rows}) == N_FLIGHTS  # nothing flown twice
    assert [r["key"] for r in rows[: len(kept)]] == [r["key"] for r in kept]
    assert all(r["status"] in DONE and r["link"] == "memory" for r in rows)
    assert all(r["status"] == "ok" for r in rows if r["estimator"] == "ekf" or r["noise_var"] == "0")
    assert "mean ± 95 % CI over seeds" in out2 and (local / "summary.md").exists()
    summary = (local / "summary.csv").read_text()
    assert summary.count("\n") == 1 + 4  # header + one line per cell
    # the figures a user reads: the EKF is better than raw telemetry under noise in every seed (raw telemetry
    # may also crash the vehicle: its attitude-failure check disarms it)
    by = {(r["noise_var"], r["estimator"], r["seed"]): (r["status"], float(r["x"])) for r in rows}
    assert all(by[("0.004", "none", s)][0] == "crashed" or by[("0.004", "ekf", s)][1] < by[("0.004", "none", s)][1]
               for s in ("0", "1", "2"))  # fmt: skip
    return rows


def test_sweep_interrupted_resumes_and_an_external_cluster_stores_the_same_rows(tmp_path: Path,
                                                                                dask_cluster: str) -> None:
    """The LocalCluster's twelve flights; on the external cluster the noisy cell's flights of seed 0 (both
    estimators) must give the same rows (all twelve: the slow test below)."""
    rows = _local_sweep_interrupted_and_resumed(tmp_path)
    remote = tmp_path / "remote"
    third = subprocess.Popen([sys.executable, "-m", "tools.sweep.cli", "--axis", "estimator=ekf,none", "--set",
                              "noise_var=0.004", "--seeds", "1", "--set", "duration_s=0.5", "--no-plots",
                              "--out", str(remote), "--scheduler", dask_cluster],
                             stdout=(tmp_path / "third.log").open("w"), stderr=subprocess.STDOUT)  # fmt: skip
    out3 = _finish(third, tmp_path / "third.log", 900)
    assert third.returncode == 0, out3[-3000:]
    remote_rows = _flight_columns(_rows(remote))
    assert len(remote_rows) == 2
    local_rows = _flight_columns(rows)
    assert {k: local_rows[k] for k in remote_rows} == remote_rows  # the same tasks (keys), the same figures


@pytest.mark.slow  # the default run checks the external cluster on two of these flights (above)
def test_the_whole_sweep_on_an_external_cluster_stores_the_same_rows(tmp_path: Path, dask_cluster: str) -> None:
    rows = _local_sweep_interrupted_and_resumed(tmp_path)
    remote = tmp_path / "remote"
    third = _sweep(remote, tmp_path / "third.log", "--scheduler", dask_cluster)
    out3 = _finish(third, tmp_path / "third.log", 900)
    assert third.returncode == 0, out3[-3000:]
    assert _flight_columns(_rows(remote)) == _flight_columns(rows)
