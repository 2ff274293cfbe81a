"""Shared fixtures: real vehicle processes on loopback, each on its own free instance number."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from tools.ports import ports_free

ROOT = Path(__file__).resolve().parent.parent


_rng = random.Random(os.getpid() ^ int(time.time()))
_used: set[int] = set()
_alive: set[int] = set()

#: Instances this far apart share a port: N streams its offboard link to 14540 + N, the GCS link of N - 10
#: streams to 14550 + (N - 10), the same port, and 14540 + N is also the offboard bind port of N - 40.
_CLASHING_OFFSETS = (0, 10, 40)


def free_instance() -> int:
    """An instance number whose four ports are free now and that shares no port with a running test vehicle.

    Tests use 20..59 (tools use 60..159).
    """
    start = _rng.randrange(20, 60)
    for k in range(40):
        n = 20 + (start - 20 + k) % 40
        if n in _used or any(abs(n - m) in _CLASHING_OFFSETS for m in _alive):
            continue
        if ports_free(n):
            _used.add(n)
            return n
    _used.clear()  # a long session: allow reuse of instances whose vehicles have stopped
    for n in range(20, 60):
        if not any(abs(n - m) in _CLASHING_OFFSETS for m in _alive) and ports_free(n):
            _used.add(n)
            return n
    raise RuntimeError("no free vehicle instance")


@dataclass
class VehicleProcess:
    """A running ``quad-sitl`` subprocess."""

    instance: int
    proc: subprocess.Popen
    log_path: Path

    @property
    def sysid(self) -> int:
        return self.instance + 1

    @property
    def gcs_port(self) -> int:
        return 14550 + self.instance

    @property
    def offboard_port(self) -> int:
        return 14540 + self.instance

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def stop(self, timeout: float = 10.0) -> int:
        _alive.discard(self.instance)
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        return self.proc.returncode


def start_vehicle(tmp_path: Path, *args: str, instance: int | None = None) -> VehicleProcess:
    """Start ``python -m sitl.cli`` (what ``quad-sitl`` runs) and wait until its links are bound."""
    n = free_instance() if instance is None else instance
    log_path = tmp_path / f"sitl-{n}.log"
    f = log_path.open("w")
    proc = subprocess.Popen([sys.executable, "-m", "sitl.cli", "--instance", str(n), *args],
                            stdout=f, stderr=subprocess.STDOUT, cwd=tmp_path)
    vp = VehicleProcess(n, proc, log_path)
    _alive.add(n)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        if "offboard link: bound" in vp.log():
            return vp
        if proc.poll() is not None:
            raise RuntimeError(f"vehicle exited with {proc.returncode}:\n{vp.log()}")
        time.sleep(0.05)
    vp.stop()
    raise RuntimeError(f"vehicle did not start:\n{vp.log()}")


@pytest.fixture
def vehicle_factory(tmp_path: Path) -> Iterator:
    """``vehicle_factory(*args)`` starts a vehicle; all are stopped at teardown."""
    started: list[VehicleProcess] = []

    def make(*args: str, instance: int | None = None) -> VehicleProcess:
        vp = start_vehicle(tmp_path, *args, instance=instance)
        started.append(vp)
        return vp

    yield make
    for vp in started:
        vp.stop()
