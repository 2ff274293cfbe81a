"""One sweep task = one lockstep flight, run where Dask puts it, turned into one results row.

:func:`run_task` is what a Dask worker executes. It never raises: a flight that fails is flown once more
(``retries``), and if it fails again the row records the error and the tail of its logs. Two links:

* ``udp``: ``quad-sitl --lockstep`` and ``quad-offboard`` as two processes on loopback, as a user runs them;
* ``memory``: both cores in this process, exchanging the same MAVLink bytes through memory
  (:mod:`tools.sweep.memory_link`); the same flight, sample for sample, without sockets or process hand-overs.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import subprocess
import sys
import time
import traceback
from functools import cache
from pathlib import Path
from typing import Any

from sitl.testing import LaunchError, start
from tools.sweep.spec import OPTIONS, Task
from tools.sweep.store import metrics_from_report

log = logging.getLogger(__name__)

FLIGHT_TIMEOUT_S = 900.0
LOG_TAIL_CHARS = 2000


class FlightError(RuntimeError):
    """A flight did not complete; ``log_tail`` holds the end of its logs."""

    def __init__(self, message: str, log_tail: str = "") -> None:
        super().__init__(message)
        self.log_tail = log_tail


@cache
def software_version() -> str:
    """This project's version, with the git commit when run from a checkout."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        v = version("quad-nlqt-sitl")
    except PackageNotFoundError:
        v = "unknown"
    root = Path(__file__).resolve().parents[2]
    with contextlib.suppress(OSError, subprocess.SubprocessError):
        r = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                           text=True, timeout=5)
        if r.returncode == 0 and r.stdout.strip():
            v += "+" + r.stdout.strip()
    return v


def vehicle_args(task: Task) -> list[str]:
    """``quad-sitl`` flags for ``task`` (lockstep, seed and the vehicle's options)."""
    args = ["--lockstep", "--seed", str(task.seed)]
    for name, opt in OPTIONS.items():
        value = task.value(name)
        if opt.side == "vehicle" and value is not None:
            args += [opt.flag, str(value)]
    return args


def offboard_args(task: Task) -> list[str]:
    """``quad-offboard`` flags for ``task`` (its options; the report and the link are added by the caller)."""
    args = ["--quiet"]
    for name, opt in OPTIONS.items():
        value = task.value(name)
        if opt.side == "offboard" and value is not None:
            args += [opt.flag, str(value)]
    return args


def _tail(*paths: Path) -> str:
    parts = []
    for p in paths:
        with contextlib.suppress(OSError):
            parts.append(f"--- {p.name}\n" + p.read_text(errors="replace")[-LOG_TAIL_CHARS:])
    return "\n".join(parts)


def vehicle_crashed(report: dict[str, Any]) -> bool:
    """Whether the offboard's report says the vehicle disarmed itself in flight (an outcome, not a fault)."""
    return bool(report.get("result", {}).get("crashed"))


def fly_udp(task: Task, workdir: Path) -> dict[str, Any]:
    """The flight as two processes over loopback; returns the offboard's report (also when the vehicle crashed)."""
    tag = task.key
    vlog, olog, report = workdir / f"{tag}-vehicle.log", workdir / f"{tag}-offboard.log", workdir / f"{tag}.json"
    try:  # on free ports of its own (sitl.testing), so any number of flights run side by side
        vehicle = start(log_path=vlog, args=vehicle_args(task), startup_timeout_s=30)
    except LaunchError as exc:
        raise FlightError("the vehicle did not start", _tail(vlog)) from exc
    ocmd = [sys.executable, "-m", "offboard.cli", "--connect", vehicle.offboard_connect, "--sysid",
            str(vehicle.sysid), "--report", str(report), *offboard_args(task)]
    try:
        with olog.open("w") as of:
            code = subprocess.run(ocmd, stdout=of, stderr=subprocess.STDOUT, timeout=FLIGHT_TIMEOUT_S).returncode
    except subprocess.TimeoutExpired:
        raise FlightError(f"the flight took over {FLIGHT_TIMEOUT_S:g} s", _tail(vlog, olog)) from None
    finally:
        vehicle.stop()
    if not report.exists():
        raise FlightError(f"quad-offboard exited with {code} and wrote no report", _tail(olog, vlog))
    doc = json.loads(report.read_text())
    if code != 0 and not vehicle_crashed(doc):
        raise FlightError(f"quad-offboard exited with {code}", _tail(olog, vlog))
    return doc


def fly(task: Task, workdir: Path) -> dict[str, Any]:
    """The flight on its link; returns the offboard's report (raises :class:`FlightError`)."""
    if task.link == "udp":
        return fly_udp(task, workdir)
    from tools.sweep.memory_link import fly_memory

    return fly_memory(task, workdir)


def run_task(task: Task, workdir: str, retries: int = 1) -> dict[str, Any]:
    """One results row for ``task`` (see :mod:`tools.sweep.store`); never raises."""
    work = Path(workdir)
    work.mkdir(parents=True, exist_ok=True)
    row: dict[str, Any] = {"key": task.key, "seed": task.seed, "link": task.link,
                           **{name: task.value(name) for name in OPTIONS}, "version": software_version()}
    error, tail = "", ""
    for attempt in range(1, retries + 2):
        t0 = time.perf_counter()
        try:
            report = fly(task, work)
        except FlightError as exc:
            error, tail = str(exc), exc.log_tail
        except Exception as exc:  # a bug in a flight must not stop the sweep: record it with its traceback
            error, tail = f"{type(exc).__name__}: {exc}", traceback.format_exc()[-LOG_TAIL_CHARS:]
        else:
            result = report.get("result", {})
            ok, crashed = bool(result.get("ok")), vehicle_crashed(report)
            row.update(metrics_from_report(report), status="ok" if ok else "crashed" if crashed else "failed",
                       attempts=attempt, wall_s=time.perf_counter() - t0,
                       error="" if ok else str(result.get("message", "flight failed")))
            if ok or crashed:  # a crash is the flight's outcome (the same seed crashes again), not a fault
                return row
            error, tail = row["error"], ""
        log.warning("%s (pid %d): attempt %d failed: %s", task.label(), os.getpid(), attempt, error)
        row.update(status="failed", attempts=attempt, wall_s=time.perf_counter() - t0)
    row.update(error=error, log_tail=tail)
    return row
