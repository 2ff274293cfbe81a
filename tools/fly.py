"""``quad-fly``: one command flies the paper's experiment.

It starts ``quad-sitl`` and ``quad-offboard`` as two processes on loopback (as a user would; the offboard flies
only its vehicle, by system id, ``--sysid``), shows a live dashboard, and leaves a run folder with the vehicle's
.tlog and truth CSV, the offboard's JSON report and samples CSV, both processes' logs and (with the ``plot``
extra) PNG plots like the paper's Figs. 4-6.

Ctrl-C lands the vehicle (the offboard process lands first, then exits), stops both processes and keeps
the logs. A child that dies is reported with its last log lines and a non-zero exit code.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from sitl.testing import LaunchedVehicle, LaunchError, start
from tools.dashboard import Dashboard

log = logging.getLogger("quad-fly")

EXIT_CHILD_FAILED = 1


def _tail(path: Path, n: int = 15) -> str:
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return "(no log)"
    return "\n".join(lines[-n:])


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="quad-fly", description=__doc__.splitlines()[0])
    p.add_argument("--lockstep", action="store_true", help="lockstep: as fast as the two processes allow")
    p.add_argument("--duration", type=float, default=8.0, help="tracking time (s, default 8)")
    p.add_argument("--trajectory", default="circle", help="hover|step|circle|helix|figure8|fast_circle|FILE.csv")
    p.add_argument("--radius", type=float, default=None, help="circle radius (m)")
    p.add_argument("--period", type=float, default=None, help="period (s)")
    p.add_argument("--altitude", type=float, default=None, help="altitude above home (m)")
    p.add_argument("--noise-var", type=float, default=0.0,
                   help="telemetry noise variance (position m^2, attitude rad^2)")
    p.add_argument("--estimator", choices=("ekf", "ukf", "none"), default="ekf")
    p.add_argument("--controller", choices=("nlqt", "px4"), default="nlqt")
    p.add_argument("--output", choices=("actuators", "attitude"), default=None,
                   help="what the offboard sends: rotor thrust and torques (the paper's LQT; default) or an attitude "
                        "and thrust for the vehicle's own attitude loop (default with --vehicles N > 1)")
    p.add_argument("--airframe", default="paper", help="paper | realistic | PATH")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rate", type=float, default=None,
                   help="control and telemetry rate (Hz; default 250, with --vehicles N > 1: 25)")
    p.add_argument("--config", default=None, help="offboard design-model TOML")
    p.add_argument("--spin-us", type=float, default=None,
                   help="real time: the offboard polls for the last SPIN_US of each period instead of sleeping "
                        "(default the whole period: one CPU core; 0 sleeps; with --vehicles N > 1 default 0)")
    p.add_argument("--vehicles", type=int, default=1,
                   help="fly N vehicles at once, each with its own offboard, in formation (quad-fleet; default 1)")
    p.add_argument("--spacing", type=float, default=2.0, help="with --vehicles: the formation's grid spacing (m)")
    p.add_argument("--sysid", type=int, default=1, help="the vehicle's system id (default 1)")
    p.add_argument("--gcs-remote", default="127.0.0.1:14550", metavar="HOST:PORT",
                   help="where the vehicle streams its GCS link (default PX4's 127.0.0.1:14550: QGroundControl "
                        "or MAVProxy there sees the flight); its other ports are free ones of its own")
    p.add_argument("--out", type=Path, default=None, help="run folder (default runs/<date>-<trajectory>)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--dashboard", choices=("auto", "live", "plain"), default="auto",
                   help="live panel (TTY), plain lines, or auto (default)")
    return p


def parse_addr(text: str) -> tuple[str, int]:
    """``HOST:PORT`` -> ``(host, port)``."""
    host, _, port = text.rpartition(":")
    return host or "127.0.0.1", int(port)


class Flight:
    """The two child processes and their supervision.

    Args:
        args: quad-fly's arguments.
        out: the run folder (the vehicle's logs, the offboard's report, samples, progress and log).
        sysid: the vehicle's system id (the offboard flies only it).
        home: the vehicle's ``--home`` (None: the default).
    """

    def __init__(self, args: argparse.Namespace, out: Path, sysid: int, home: str | None = None) -> None:
        self.args = args
        self.out = out
        self.sysid = sysid
        self.home = home
        self.launched: LaunchedVehicle | None = None
        self.offboard: subprocess.Popen | None = None
        self.records = 0
        self.last: dict = {}
        self._interrupts = 0

    @property
    def vehicle(self) -> subprocess.Popen | None:
        return None if self.launched is None else self.launched.proc

    def vehicle_args(self) -> list[str]:
        a = self.args
        # A fleet's GCS link streams telemetry once a ground station is heard (HEARTBEAT before): ten vehicles'
        # telemetry to a port nobody reads costs the cores the fleet needs (quad-sitl --gcs-streams).
        quiet = ["--gcs-streams", "when-heard"] if a.vehicles > 1 else []
        return ["--noise-var", str(a.noise_var), *quiet] + ([] if self.home is None else ["--home", self.home])

    def offboard_cmd(self) -> list[str]:
        a = self.args
        assert self.launched is not None
        cmd = [sys.executable, "-m", "offboard.cli", "--connect", self.launched.offboard_connect, "--sysid",
               str(self.sysid), "--trajectory", a.trajectory,
               "--duration", str(a.duration), "--estimator", a.estimator, "--controller", a.controller,
               "--output", a.output, "--rate", str(a.rate), "--report", str(self.out / "report.json"),
               "--csv", str(self.out / "samples.csv"), "--progress", "-", "--quiet"]
        for flag, val in (("--radius", a.radius), ("--period", a.period), ("--altitude", a.altitude),
                          ("--config", a.config), ("--spin-us", a.spin_us)):
            if val is not None:
                cmd += [flag, str(val)]
        return cmd

    def start_vehicle(self) -> None:
        """Start the vehicle on free ports of its own (its GCS link to ``--gcs-remote``) and wait for its links."""
        a = self.args
        try:
            self.launched = start(lockstep=a.lockstep, airframe=a.airframe, seed=a.seed, sysid=self.sysid,
                                  args=self.vehicle_args(), log_dir=self.out, log_path=self.out / "vehicle.log",
                                  gcs_remote=parse_addr(a.gcs_remote), start_new_session=True)
        except LaunchError as exc:
            raise ChildError("vehicle", None, str(exc)) from None

    def start_offboard(self) -> subprocess.Popen:
        errf = (self.out / "offboard.log").open("w")
        self.offboard = subprocess.Popen(self.offboard_cmd(), stdout=subprocess.PIPE, stderr=errf, text=True,
                                         start_new_session=True)
        return self.offboard

    def run_offboard(self, dash: Dashboard) -> int:
        self.start_offboard()
        assert self.offboard is not None and self.offboard.stdout is not None
        with (self.out / "progress.jsonl").open("w") as prog:
            for line in self.offboard.stdout:
                prog.write(line)
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:
                    continue
                self.records += 1
                self.last = rec
                dash.update(rec)
        # (read to the end even when the vehicle died: the offboard rides an outage out for --link-timeout,
        # reporting all the while, and would block on a full pipe before it gives up and exits)
        return self.offboard.wait()

    def interrupt(self, signum: int, frame: object) -> None:
        """Ctrl-C: ask the offboard to land and exit (a second Ctrl-C stops everything now)."""
        self._interrupts += 1
        if self.offboard is not None and self.offboard.poll() is None:
            if self._interrupts == 1:
                log.warning("interrupted: landing the vehicle first (Ctrl-C again to stop at once)")
            os.killpg(self.offboard.pid, signal.SIGINT)
        elif self.vehicle is not None and self.vehicle.poll() is None:
            os.killpg(self.vehicle.pid, signal.SIGINT)

    def stop_vehicle(self) -> int | None:
        if self.launched is None:
            return None
        return self.launched.stop()

    def kill_all(self) -> None:
        for p in (self.offboard, self.vehicle):
            if p is not None and p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                    p.wait(5)
                except (ProcessLookupError, subprocess.TimeoutExpired):
                    pass


class ChildError(RuntimeError):
    """A child process failed."""

    def __init__(self, who: str, code: int | None, tail: str) -> None:
        super().__init__(f"{who} process failed (exit {code}):\n{tail}")
        self.who, self.code, self.tail = who, code, tail


def summary(report: dict, out: Path, plots: list[Path]) -> None:
    """The closing table (rich)."""
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"quad-fly run: {out}")
    t.add_column("")
    for a in ("x", "y", "z", "roll", "pitch", "yaw"):
        t.add_column(a, justify="right")
    for key, label in (("tracking_rmse", "tracking RMSE (truth vs ref)"), ("estimate_rmse", "estimate RMSE")):
        row = report.get(key) or {}
        t.add_row(label, *[("-" if row.get(a) is None else f"{row[a]:.3g}") for a in
                           ("x", "y", "z", "roll", "pitch", "yaw")])
    Console(width=None if sys.stdout.isatty() else 120).print(t)
    lt = report.get("loop_timing", {})
    res = report.get("result", {})
    print(f"result: {res.get('message', '?')}; cycle p50 {lt.get('cycle_p50_us', 0):.0f} us, "
          f"p99 {lt.get('cycle_p99_us', 0):.0f} us, missed deadlines {lt.get('missed_deadlines', 0)}; "
          f"simulated {lt.get('sim_s', 0) or 0:.1f} s in {lt.get('wall_s', 0) or 0:.1f} s wall")
    print("units: m for x, y, z; rad for roll, pitch, yaw")
    print(f"run folder: {out} (report.json, samples.csv, *.tlog, truth-*.csv, logs"
          + (", " + ", ".join(p.name for p in plots) if plots else "") + ")")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    fleet = f"-fleet{args.vehicles}" if args.vehicles > 1 else ""
    out = args.out or Path("runs") / f"{time.strftime('%Y%m%d-%H%M%S')}-{Path(args.trajectory).stem}{fleet}"
    out.mkdir(parents=True, exist_ok=True)
    if not 1 <= args.sysid <= 255:
        log.error("--sysid must be in 1..255")
        return 2
    if not 1 <= args.vehicles <= 100 or not (math.isfinite(args.spacing) and args.spacing >= 0):
        log.error("--vehicles must be in 1..100 and --spacing a distance >= 0")
        return 2
    if args.vehicles > 1:
        from tools.fleet import run_fleet

        return run_fleet(args, out)
    if args.rate is None:
        args.rate = 250.0
    if args.output is None:
        args.output = "actuators"
    flight = Flight(args, out, args.sysid)
    old = signal.signal(signal.SIGINT, flight.interrupt)
    signal.signal(signal.SIGTERM, flight.interrupt)
    live = {"auto": None, "live": True, "plain": False}[args.dashboard]
    code = 0
    try:
        log.info("vehicle %d (%s airframe%s); run folder %s", args.sysid, args.airframe,
                 ", lockstep" if args.lockstep else "", out)
        flight.start_vehicle()
        with Dashboard(live=live) as dash:
            code = flight.run_offboard(dash)
    except ChildError as exc:
        log.error("%s", exc)
        flight.kill_all()
        return EXIT_CHILD_FAILED
    finally:
        vcode = flight.stop_vehicle()
        signal.signal(signal.SIGINT, old)
    vehicle_died = vcode not in (0, None, -signal.SIGINT)
    if code != 0 or vehicle_died:
        who = "offboard" if code != 0 else "vehicle"
        log.error("%s process failed (offboard exit %s, vehicle exit %s)", who, code, vcode)
        log.error("last offboard log lines:\n%s", _tail(out / "offboard.log"))
        log.error("last vehicle log lines:\n%s", _tail(out / "vehicle.log"))
        return code if code not in (0, None) else EXIT_CHILD_FAILED
    report_path = out / "report.json"
    if not report_path.exists():
        log.error("the offboard wrote no report")
        return EXIT_CHILD_FAILED
    report = json.loads(report_path.read_text())
    plots: list[Path] = []
    if not args.no_plots:
        from tools.plots import make_plots

        title = (f"{args.trajectory}, noise var {args.noise_var:g}, estimator {args.estimator}, "
                 f"{args.controller}, {args.airframe} airframe, seed {args.seed}")
        plots = make_plots(out / "samples.csv", out, title, report)
        if not plots:
            log.warning("no plots written (install the plot extra: pip install -e '.[plot]')")
    summary(report, out, plots)
    return 0


if __name__ == "__main__":
    sys.exit(main())
