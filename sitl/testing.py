"""Launch a simulated vehicle for your own tests: ``with sitl.testing.launch() as vehicle: ...``.

It starts ``python -m sitl.cli`` (what ``quad-sitl`` runs) as a process of its own on free, explicit ports
(its links bind port 0; the ports they stream to are held by :mod:`sitl.ports` until a client asks for them),
waits until both links are bound, and yields a :class:`LaunchedVehicle`: connection strings for MAVSDK,
MAVProxy and pymavlink, its system id, its ports and its log. On leaving the block the vehicle is stopped
(SIGINT, then SIGKILL after ``stop_timeout_s``); if the block raised, the end of the vehicle's log is attached
to the exception (and logged). Any number of launched vehicles run side by side::

    from sitl.testing import launch

    with launch(speedup=2, params={"MIS_TAKEOFF_ALT": 3.0}) as vehicle:
        await drone.connect(vehicle.mavsdk_url)     # "udpin://127.0.0.1:PORT" (the API / offboard link)
        ...                                         # vehicle.mavproxy_master, vehicle.mavutil_url("gcs") too

The pytest plugin :mod:`sitl.pytest_plugin` gives the same as fixtures.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from sitl.ports import Addr, HeldPort, LinkAddresses, hold_port

log = logging.getLogger(__name__)

#: What the vehicle logs once a link is bound (sitl.runner): the offboard (API) link's line comes last.
_BOUND_RE = re.compile(r"(GCS|offboard) link: bound ([\d.]+):(\d+), streaming to ([\d.]+):(\d+)")
LOG_TAIL_LINES = 40


class LaunchError(RuntimeError):
    """The vehicle did not start (its log's end is in the message)."""


@dataclass
class LaunchedVehicle:
    """A running vehicle process and how to reach it.

    Attributes:
        sysid: its MAVLink system id.
        proc: the process.
        log_path: its log (stdout and stderr).
        gcs_bind, api_bind: where its GCS and API (offboard) links are bound (send here to speak first).
        gcs_remote, api_remote: where they stream (a client listens here; see :attr:`mavsdk_url`).
    """

    sysid: int
    proc: subprocess.Popen
    log_path: Path
    gcs_bind: Addr
    api_bind: Addr
    gcs_remote: Addr
    api_remote: Addr
    holds: dict[str, HeldPort] = field(default_factory=dict, repr=False)

    # ----------------------------------------------------------- where clients listen
    def port(self, link: str = "api") -> int:
        """The port ``link`` (``api`` or ``gcs``) streams to, released now for the client about to bind it."""
        if link not in ("api", "gcs"):
            raise ValueError(f"link must be 'api' or 'gcs', got {link!r}")
        hold = self.holds.pop(link, None)
        if hold is not None:
            hold.release()
        return (self.api_remote if link == "api" else self.gcs_remote)[1]

    @property
    def api_port(self) -> int:
        """The port the API (offboard) link streams to: MAVSDK's and offboard programs' (released on reading)."""
        return self.port("api")

    @property
    def gcs_port(self) -> int:
        """The port the GCS link streams to: a ground station's (released on reading)."""
        return self.port("gcs")

    @property
    def mavsdk_url(self) -> str:
        """For MAVSDK's ``add_any_connection`` / ``System.connect``: ``udpin://HOST:PORT`` on the API link."""
        return f"udpin://{self.api_remote[0]}:{self.port('api')}"

    @property
    def mavproxy_master(self) -> str:
        """For MAVProxy: ``--master=udpin:HOST:PORT`` on the GCS link."""
        return f"--master=udpin:{self.gcs_remote[0]}:{self.port('gcs')}"

    def mavutil_url(self, link: str = "gcs") -> str:
        """For ``pymavlink.mavutil.mavlink_connection``: ``udpin:HOST:PORT`` on ``link`` (``gcs`` or ``api``)."""
        host = (self.api_remote if link == "api" else self.gcs_remote)[0]
        return f"udpin:{host}:{self.port(link)}"

    @property
    def offboard_connect(self) -> str:
        """For ``quad-offboard --connect`` (with ``--sysid``): the API link."""
        return self.mavsdk_url

    # ----------------------------------------------------------- process
    def log(self) -> str:
        """The vehicle's log so far."""
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def log_tail(self, lines: int = LOG_TAIL_LINES) -> str:
        """The last ``lines`` lines of its log."""
        return "\n".join(self.log().splitlines()[-lines:])

    @property
    def running(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGINT (the vehicle flushes its logs and saves its parameters), SIGKILL after ``timeout_s``; the exit
        code. Idempotent."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                log.warning("vehicle %d did not stop on SIGINT within %.0f s: killed", self.sysid, timeout_s)
                self.proc.kill()
                self.proc.wait(5)
        for hold in self.holds.values():
            hold.release()
        self.holds.clear()
        return self.proc.returncode


def _redacted(cmd: Sequence[str]) -> list[str]:
    """``cmd`` with the value of ``--signing-key`` hidden (a key never reaches an exception message)."""
    out = list(cmd)
    for i, arg in enumerate(out[:-1]):
        if arg == "--signing-key":
            out[i + 1] = "<hidden>"
    return [("--signing-key=<hidden>" if a.startswith("--signing-key=") else a) for a in out]


def _addr(a: Addr) -> str:
    return f"{a[0]}:{a[1]}"


def start(*, lockstep: bool = False, speedup: float | None = None, airframe: str = "paper", seed: int = 0,
          sysid: int | None = None, instance: int | None = None, params: Mapping[str, float] | None = None,
          noise_var: float | None = None, args: Sequence[str] = (), log_dir: Path | None = None,
          log_path: Path | None = None, gcs_remote: Addr | None = None, api_remote: Addr | None = None,
          host: str = "127.0.0.1", startup_timeout_s: float = 20.0, env: Mapping[str, str] | None = None,
          cwd: Path | None = None, start_new_session: bool = False) -> LaunchedVehicle:
    """Start a vehicle process and wait until its links are bound; the caller stops it (:func:`launch` does).

    Args:
        lockstep: let a lockstep peer drive simulated time (``--lockstep``); else real time.
        speedup: simulated s per wall s in real time (default 1).
        airframe: ``paper``, ``realistic`` or a TOML path.
        seed: the noise seed.
        sysid: its MAVLink system id (1..255; default 1, or N+1 for ``instance`` N).
        instance: PX4's fixed ports of instance N instead of free ones (18570+N -> 14550, 14580+N -> 14540+N or
            14549 from N = 10): for whoever needs PX4's defaults; such vehicles clash with others on those ports.
        params: parameters set at start (``--param NAME=VALUE``).
        noise_var: telemetry noise variance (``--noise-var``).
        args: further ``quad-sitl`` arguments.
        log_dir: where it writes its .tlog and truth CSV (``--log``; default none).
        log_path: where its own log goes (default a temporary file).
        gcs_remote, api_remote: where its links stream (default: a free port each, held until asked for).
        host: the address its links bind and stream to.
        startup_timeout_s: how long to wait for the bound links.
        env: the process's environment (default this one's).
        cwd: its working directory.
        start_new_session: start it in a session of its own (a terminal's Ctrl-C then does not reach it: the
            caller stops it, e.g. after its offboard has landed).

    Raises:
        LaunchError: it exited or did not bind within ``startup_timeout_s`` (with its log's end).
    """
    holds: dict[str, HeldPort] = {}
    if instance is not None:
        px4 = LinkAddresses.for_instance(instance, host)
        sysid = instance + 1 if sysid is None else sysid
        binds = [px4.gcs_bind, px4.api_bind]
        gcs_remote, api_remote = gcs_remote or px4.gcs_remote, api_remote or px4.api_remote
    else:
        sysid = 1 if sysid is None else sysid
        binds = [(host, 0), (host, 0)]
    if gcs_remote is None:
        holds["gcs"] = hold_port(host)
        gcs_remote = holds["gcs"].addr
    if api_remote is None:
        holds["api"] = hold_port(host)
        api_remote = holds["api"].addr
    cmd = [sys.executable, "-m", "sitl.cli", "--sysid", str(sysid), "--airframe", airframe, "--seed", str(seed),
           "--host", host, "--gcs-bind", _addr(binds[0]), "--api-bind", _addr(binds[1]),
           "--gcs-remote", _addr(gcs_remote), "--api-remote", _addr(api_remote)]
    if lockstep:
        cmd.append("--lockstep")
    if speedup is not None:
        cmd += ["--speedup", str(speedup)]
    if noise_var is not None:
        cmd += ["--noise-var", str(noise_var)]
    if log_dir is not None:
        cmd += ["--log", str(log_dir)]
    for name, value in (params or {}).items():
        cmd += ["--param", f"{name}={value}"]
    cmd += list(args)
    if log_path is None:
        fd, name = tempfile.mkstemp(prefix=f"sitl-{sysid}-", suffix=".log")
        os.close(fd)
        log_path = Path(name)
    with log_path.open("w") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=None if env is None else dict(env),
                                cwd=cwd, start_new_session=start_new_session)
    deadline = time.monotonic() + startup_timeout_s
    while True:
        text = log_path.read_text(errors="replace")
        bound = {m[1]: (m[2], int(m[3])) for m in _BOUND_RE.finditer(text)}
        if len(bound) == 2:
            return LaunchedVehicle(sysid, proc, log_path, bound["GCS"], bound["offboard"], gcs_remote, api_remote,
                                   holds)
        failed = proc.poll() is not None
        if failed or time.monotonic() > deadline:
            if not failed:
                proc.kill()
                proc.wait(5)
            for hold in holds.values():
                hold.release()
            why = f"exited with {proc.returncode}" if failed else f"did not bind its links in {startup_timeout_s:g} s"
            tail = "\n".join(text.splitlines()[-LOG_TAIL_LINES:])
            raise LaunchError(f"vehicle ({' '.join(_redacted(cmd[1:]))}) {why}; its log {log_path}:\n{tail}")
        time.sleep(0.02)


@contextlib.contextmanager
def launch(**kwargs) -> Iterator[LaunchedVehicle]:
    """A vehicle for the ``with`` block (the arguments are :func:`start`'s); stopped on leaving it. If the block
    raises, the end of the vehicle's log is logged and attached to the exception (``add_note``)."""
    vehicle = start(**kwargs)
    try:
        yield vehicle
    except BaseException as exc:
        tail = vehicle.log_tail()
        log.error("vehicle %d's log (%s), last lines:\n%s", vehicle.sysid, vehicle.log_path, tail)
        exc.add_note(f"vehicle {vehicle.sysid}'s log ({vehicle.log_path}), last lines:\n{tail}")
        raise
    finally:
        vehicle.stop()
