"""Shared fixtures: real vehicle processes on loopback, each on its own instance, from ONE port allocator.

:func:`free_instance` reserves an instance (tools/ports.py: its four UDP ports are bound and HELD by this
process). :func:`start_vehicle` releases the two ports the vehicle binds right before it starts it; the two
ports the vehicle streams to stay held until a test asks for them (:attr:`VehicleProcess.offboard_port`,
:attr:`VehicleProcess.gcs_port`: asking hands the port over, for the client the test is about to start).
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from tools.ports import Reservation, forget, instance_ports, reserve_instance

ROOT = Path(__file__).resolve().parent.parent
#: the instances tests use (tools use 60..159)
TEST_INSTANCES = (20, 60)


def free_instance() -> Reservation:
    """A reserved instance in TEST_INSTANCES whose ports are held and clash with no running test vehicle."""
    return reserve_instance(*TEST_INSTANCES)


@dataclass
class VehicleProcess:
    """A running ``quad-sitl`` subprocess."""

    instance: int
    proc: subprocess.Popen
    log_path: Path
    reservation: Reservation = field(repr=False)

    @property
    def sysid(self) -> int:
        return self.instance + 1

    @property
    def gcs_port(self) -> int:
        """Where the vehicle streams its GCS link (released to the caller, who is about to bind it)."""
        port = instance_ports(self.instance)[1]
        self.reservation.release(port)
        return port

    @property
    def offboard_port(self) -> int:
        """Where the vehicle streams its offboard link (released to the caller, who is about to bind it)."""
        port = instance_ports(self.instance)[3]
        self.reservation.release(port)
        return port

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def stop(self, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.reservation.release()
        forget(self.instance)
        return self.proc.returncode


def start_vehicle(tmp_path: Path, *args: str, instance: Reservation | None = None) -> VehicleProcess:
    """Start ``python -m sitl.cli`` (what ``quad-sitl`` runs) and wait until its links are bound."""
    res = free_instance() if instance is None else instance
    n = res.instance
    log_path = tmp_path / f"sitl-{n}.log"
    f = log_path.open("w")
    gcs_bind, _, offboard_bind, _ = instance_ports(n)
    res.release(gcs_bind, offboard_bind)  # the vehicle binds these now
    proc = subprocess.Popen([sys.executable, "-m", "sitl.cli", "--instance", str(n), *args],
                            stdout=f, stderr=subprocess.STDOUT, cwd=tmp_path)
    vp = VehicleProcess(n, proc, log_path, res)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        if "offboard link: bound" in vp.log():
            return vp
        if proc.poll() is not None:
            vp.stop()
            raise RuntimeError(f"vehicle exited with {proc.returncode}:\n{vp.log()}")
        time.sleep(0.05)
    vp.stop()
    raise RuntimeError(f"vehicle did not start:\n{vp.log()}")


@pytest.fixture
def vehicle_factory(tmp_path: Path) -> Iterator:
    """``vehicle_factory(*args)`` starts a vehicle; all are stopped at teardown."""
    started: list[VehicleProcess] = []

    def make(*args: str, instance: Reservation | None = None) -> VehicleProcess:
        vp = start_vehicle(tmp_path, *args, instance=instance)
        started.append(vp)
        return vp

    yield make
    for vp in started:
        vp.stop()
