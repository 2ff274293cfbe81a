"""``quad-fleet`` (= ``quad-fly --vehicles N``): N vehicles, each flown by its own offboard process, in formation.

Vehicle k (system id k+1) starts at its own home, a grid offset of ``--spacing`` metres (north by rows, east by
columns) from the first one's, and its offboard flies the trajectory in the vehicle's own local frame, so the
fleet flies offset copies of it. Every vehicle's GCS link streams to ``--gcs-remote`` (PX4's 127.0.0.1:14550:
one QGroundControl or MAVProxy there sees all N, told apart by system id); their API links use free ports of
their own, each offboard flying only its vehicle (``--sysid``). One live dashboard shows all of them; the run
folder holds one folder per vehicle (its .tlog, truth CSV, logs, report, samples, plots) and the fleet summary
(``fleet.json``, ``fleet.md``: per vehicle tracking RMSE and missed deadlines, and the worst).

Real time on a small machine: the offboards default to ``--output attitude --rate 25 --spin-us 0`` here. Each
sends an attitude and thrust for its vehicle's own attitude loop 25 times a second (the NLQT and the EKF as
always; the vehicle's 250 Hz attitude controller in place of the paper's rotation LQT) and sleeps between ticks
instead of polling a core. The paper's rotor-torque output needs 50 Hz or more and a CPU that answers within a
few ms, which ten pairs on two cores do not give (docs/results.md, "Ten pairs"). quad-bench's
``fleet_vehicles_rt`` measures how many pairs keep real time.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from sitl.geodesy import Home
from tools.fly import ChildError, Flight

log = logging.getLogger("quad-fleet")

#: the offboards' loop in a fleet (see the module docstring)
FLEET_RATE_HZ, FLEET_SPIN_US, FLEET_OUTPUT = 25.0, 0.0, "attitude"
MISSED_LIMIT = 0.01  # a vehicle keeps real time with fewer missed deadlines than this fraction


def formation(n: int, spacing_m: float) -> list[tuple[float, float]]:
    """North/east offsets (m) of ``n`` vehicles on a square-ish grid, ``spacing_m`` apart, row by row."""
    cols = max(1, math.ceil(math.sqrt(n)))
    return [((k // cols) * spacing_m, (k % cols) * spacing_m) for k in range(n)]


def home_at(offset_ne_m: tuple[float, float], origin: Home | None = None) -> str:
    """``--home`` of a vehicle ``offset_ne_m`` from ``origin`` (default: the vehicle's default home)."""
    lat, lon, alt = (origin or Home()).to_geodetic((offset_ne_m[0], offset_ne_m[1], 0.0))
    return f"{lat:.9f},{lon:.9f},{alt:.3f}"


class Fleet:
    """N :class:`tools.fly.Flight` pairs and their supervision."""

    def __init__(self, args: argparse.Namespace, out: Path) -> None:
        self.args = args
        self.out = out
        self.offsets = formation(args.vehicles, args.spacing)
        self.flights = []
        for k, off in enumerate(self.offsets):
            folder = out / f"vehicle-{k + 1}"
            folder.mkdir(parents=True, exist_ok=True)
            self.flights.append(Flight(args, folder, k + 1, home=home_at(off)))
        self._interrupts = 0

    def start(self) -> None:
        """All vehicles side by side (their start-up is mostly imports), then all offboards."""
        with ThreadPoolExecutor(len(self.flights)) as pool:
            for fut in [pool.submit(f.start_vehicle) for f in self.flights]:
                fut.result()
        for f in self.flights:
            f.start_offboard()

    def follow(self, dash: FleetDashboard) -> dict[int, int]:
        """Read every offboard's progress until all exit; their exit codes by system id."""
        def pump(f: Flight) -> None:
            assert f.offboard is not None and f.offboard.stdout is not None
            with (f.out / "progress.jsonl").open("w") as prog:
                for line in f.offboard.stdout:
                    prog.write(line)
                    try:
                        f.last = json.loads(line)
                    except json.JSONDecodeError:
                        continue
                    f.records += 1
        threads = [threading.Thread(target=pump, args=(f,), daemon=True) for f in self.flights]
        for t in threads:
            t.start()
        while any(t.is_alive() for t in threads):
            dash.update(self.flights)
            time.sleep(0.25)
        dash.update(self.flights)
        return {f.sysid: f.offboard.wait() for f in self.flights if f.offboard is not None}

    def interrupt(self, signum: int, frame: object) -> None:
        """Ctrl-C: every offboard lands its vehicle and exits (again: stop everything now)."""
        self._interrupts += 1
        if self._interrupts == 1:
            log.warning("interrupted: landing every vehicle first (Ctrl-C again to stop at once)")
        for f in self.flights:
            f.interrupt(signum, frame)

    def stop(self) -> dict[int, int | None]:
        with ThreadPoolExecutor(len(self.flights)) as pool:
            codes = list(pool.map(lambda f: f.stop_vehicle(), self.flights))
        return {f.sysid: c for f, c in zip(self.flights, codes, strict=True)}


class FleetDashboard:
    """One table, a row per vehicle (rich Live on a TTY; a plain line per second otherwise)."""

    def __init__(self, live: bool | None) -> None:
        self.live_mode = sys.stdout.isatty() if live is None else live
        self._live = None
        self._next_plain = 0.0

    def __enter__(self) -> FleetDashboard:
        if self.live_mode:
            from rich.live import Live

            self._live = Live(self._render([]), refresh_per_second=4)
            self._live.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._live is not None:
            self._live.__exit__(None, None, None)

    def update(self, flights: list[Flight]) -> None:
        if self._live is not None:
            self._live.update(self._render(flights))
        elif time.monotonic() >= self._next_plain:
            self._next_plain = time.monotonic() + 1.0
            print(" | ".join(f"v{f.sysid} {f.last.get('phase', '-')} t={f.last.get('t_s', 0):.1f}" for f in flights),
                  flush=True)

    @staticmethod
    def _render(flights: list[Flight]):
        from rich.table import Table

        t = Table(title=f"quad-fleet: {len(flights)} vehicles")
        for col in ("sysid", "t (s)", "phase", "mode", "armed", "track err (mm)", "cycles", "missed", "ignored"):
            t.add_column(col, justify="right")
        for f in flights:
            r = f.last
            err = r.get("track_err_m")
            t.add_row(str(f.sysid), f"{r.get('t_s', 0):.2f}", str(r.get("phase", "-")), str(r.get("mode", "-")),
                      "yes" if r.get("armed") else "no", "-" if err is None else f"{err * 1e3:.1f}",
                      str(r.get("cycles", 0)), str(r.get("missed_deadlines", 0)),
                      str((r.get("strangers") or {}).get("messages", 0)))
        return t


def summarise(fleet: Fleet, codes: dict[int, int]) -> dict[str, Any]:
    """The fleet summary: per vehicle tracking RMSE, missed deadlines and exit code, and the worst of each."""
    rows = []
    for f, off in zip(fleet.flights, fleet.offsets, strict=True):
        path = f.out / "report.json"
        rep = json.loads(path.read_text()) if path.exists() else {}
        rmse = rep.get("tracking_rmse") or {}
        lt = rep.get("loop_timing") or {}
        cycles = lt.get("deadlines") or lt.get("cycles") or 0  # (deadlines: the cycles run and the skipped)
        missed = lt.get("missed_deadlines") or 0
        rows.append({"sysid": f.sysid, "offset_ne_m": list(off), "exit_code": codes.get(f.sysid),
                     "ok": bool((rep.get("result") or {}).get("ok")),
                     "rmse_xyz_m": math.sqrt(sum((rmse.get(a) or 0.0) ** 2 for a in "xyz")) if rmse else None,
                     "rmse": {a: rmse.get(a) for a in ("x", "y", "z")}, "cycles": cycles, "missed_deadlines": missed,
                     "missed_pct": 100.0 * missed / cycles if cycles else None,
                     "cycle_p99_us": lt.get("cycle_p99_us")})
    flown = [r for r in rows if r["rmse_xyz_m"] is not None]
    worst_rmse = max(flown, key=lambda r: r["rmse_xyz_m"], default=None)
    worst_missed = max(flown, key=lambda r: r["missed_pct"] or 0.0, default=None)
    a = fleet.args
    return {"vehicles": rows, "all_ok": all(r["ok"] for r in rows) and len(flown) == len(rows),
            "worst_rmse": worst_rmse and {"sysid": worst_rmse["sysid"], "rmse_xyz_m": worst_rmse["rmse_xyz_m"]},
            "worst_missed": worst_missed and {"sysid": worst_missed["sysid"], "missed_pct": worst_missed["missed_pct"]},
            "real_time": a.lockstep is False and all((r["missed_pct"] or 0.0) < 100 * MISSED_LIMIT for r in flown),
            "settings": {"vehicles": a.vehicles, "spacing_m": a.spacing, "trajectory": a.trajectory,
                         "duration_s": a.duration, "rate_hz": a.rate, "output": a.output, "spin_us": a.spin_us,
                         "lockstep": a.lockstep}}


def write_summary(doc: dict[str, Any], out: Path) -> None:
    (out / "fleet.json").write_text(json.dumps(doc, indent=2) + "\n")
    lines = ["| sysid | offset N, E (m) | tracking RMSE x, y, z (mm) | missed deadlines | exit |",
             "|---|---|---|---|---|"]
    for r in doc["vehicles"]:
        rm = r["rmse"]
        rmse = ", ".join("-" if rm.get(a) is None else f"{rm[a] * 1e3:.2f}" for a in "xyz")
        missed = ("-" if r["missed_pct"] is None
                  else f"{r['missed_deadlines']} / {r['cycles']} ({r['missed_pct']:.2f} %)")
        lines.append(f"| {r['sysid']} | {r['offset_ne_m'][0]:g}, {r['offset_ne_m'][1]:g} | {rmse} | {missed} | "
                     f"{r['exit_code']} |")
    if doc["worst_rmse"]:
        lines.append(f"\nworst tracking: vehicle {doc['worst_rmse']['sysid']} "
                     f"({doc['worst_rmse']['rmse_xyz_m'] * 1e3:.2f} mm RMS); most missed deadlines: vehicle "
                     f"{doc['worst_missed']['sysid']} ({doc['worst_missed']['missed_pct'] or 0:.2f} %)")
    (out / "fleet.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def run_fleet(args: argparse.Namespace, out: Path) -> int:
    """Fly the fleet into ``out``; the exit code (0: every vehicle flew and landed)."""
    if args.rate is None:
        args.rate = FLEET_RATE_HZ
    if args.spin_us is None:
        args.spin_us = FLEET_SPIN_US
    if args.output is None:
        args.output = FLEET_OUTPUT
    fleet = Fleet(args, out)
    old = signal.signal(signal.SIGINT, fleet.interrupt)
    signal.signal(signal.SIGTERM, fleet.interrupt)
    live = {"auto": None, "live": True, "plain": False}[args.dashboard]
    codes: dict[int, int] = {}
    try:
        log.info("%d vehicles (system ids 1..%d), %g m apart; offboards at %g Hz (%s output), spin %g us; run "
                 "folder %s", args.vehicles, args.vehicles, args.spacing, args.rate, args.output, args.spin_us, out)
        fleet.start()
        with FleetDashboard(live) as dash:
            codes = fleet.follow(dash)
    except ChildError as exc:
        log.error("%s", exc)
        for f in fleet.flights:
            f.kill_all()
        return 1
    finally:
        vcodes = fleet.stop()
        signal.signal(signal.SIGINT, old)
    doc = summarise(fleet, codes)
    write_summary(doc, out)
    if not args.no_plots:
        from tools.plots import make_plots

        for f in fleet.flights:
            if (f.out / "samples.csv").exists() and (f.out / "report.json").exists():
                make_plots(f.out / "samples.csv", f.out, f"vehicle {f.sysid}: {args.trajectory}",
                           json.loads((f.out / "report.json").read_text()))
    failed = {s: c for s, c in codes.items() if c != 0}
    died = {s: c for s, c in vcodes.items() if c not in (0, None, -signal.SIGINT)}
    if failed or died or not doc["all_ok"]:
        log.error("fleet flight failed: offboard exits %s, vehicle exits %s", failed or "ok", died or "ok")
        return 130 if failed and set(failed.values()) == {130} else 1
    print(f"run folder: {out} (fleet.json, fleet.md, vehicle-N/: report.json, samples.csv, *.tlog, logs, plots)")
    return 0


def main(argv: list[str] | None = None) -> int:
    from tools.fly import main as fly_main

    argv = list(sys.argv[1:] if argv is None else argv)
    if not any(a == "--vehicles" or a.startswith("--vehicles=") for a in argv):
        argv += ["--vehicles", "3"]
    return fly_main(argv)


if __name__ == "__main__":
    sys.exit(main())
