"""``quad-table2``: reproduce the paper's Table 2 over the real MAVLink path, in lockstep.

For each telemetry noise variance (0, 0.001, 0.005, 0.009) and each estimator (EKF, none), fly the reference
(S2 circle by default) with ``--seeds`` seeds, as ``quad-sitl --lockstep`` + ``quad-offboard`` pairs on
loopback, several pairs in parallel. Prints our table beside the paper's, and writes markdown, CSV, JSON
(``--json``) and a PNG.

What is noised: Gaussian noise of the given variance is added by the vehicle to the position (LOCAL_POSITION_NED
x, y, z; m^2) and attitude angles (ATTITUDE roll, pitch, yaw; rad^2) it sends, sampled at SIM_POS_RATE /
SIM_ATT_RATE (250 Hz); velocities and body rates are sent clean. Scores are RMS of truth (the vehicle's
ODOMETRY ground truth) against the reference over the tracking phase.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import csv
import json
import logging
import math
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from sitl.testing import LaunchError, start

log = logging.getLogger("quad-table2")

AXES = ("x", "y", "z", "roll", "pitch", "yaw")
VARIANCES = (0.0, 0.001, 0.005, 0.009)

#: The paper's Table 2 (RMS; most likely the with-EKF case; z at 0.009 printed 0.123, read 0.0123).
PAPER_EKF = {
    0.0: (0.0055, 0.0053, 0.0091, 2.3e-5, 2.8e-5, 0.0),
    0.001: (0.0055, 0.0053, 0.0122, 4.9e-3, 4e-5, 0.0),
    0.005: (0.0056, 0.0053, 0.0123, 1.1e-2, 7e-5, 0.0),
    0.009: (0.0062, 0.0062, 0.0123, 1.5e-2, 9e-5, 0.0),
}
#: The paper's conclusion, variance 0.009 without the EKF: x 0.0099 m, y 0.0095 m (other axes not given).
PAPER_NONE = {0.009: (0.0099, 0.0095, None, None, None, None)}


@dataclass(frozen=True)
class Job:
    variance: float
    estimator: str
    seed: int


def fly(job: Job, args: argparse.Namespace, workdir: Path) -> dict:
    """One lockstep flight on free ports of its own (:mod:`sitl.testing`; the offboard flies only its vehicle's
    system id); returns the report's tracking RMSE (or raises with the logs' tails)."""
    tag = f"v{job.variance:g}-{job.estimator}-s{job.seed}"
    vlog = workdir / f"{tag}-vehicle.log"
    olog = workdir / f"{tag}-offboard.log"
    report = workdir / f"{tag}.json"
    try:
        vehicle = start(lockstep=True, airframe=args.airframe, seed=job.seed, noise_var=job.variance, log_path=vlog)
    except LaunchError as exc:
        raise RuntimeError(f"{tag}: {exc}") from None
    ocmd = [sys.executable, "-m", "offboard.cli", "--connect", vehicle.offboard_connect, "--sysid",
            str(vehicle.sysid), "--trajectory", args.trajectory, "--estimator", job.estimator, "--report",
            str(report), "--quiet"]
    if args.duration is not None:
        ocmd += ["--duration", str(args.duration)]
    for flag, val in (("--radius", args.radius), ("--period", args.period), ("--altitude", args.altitude)):
        if val is not None:
            ocmd += [flag, str(val)]
    try:
        with olog.open("w") as of:
            code = subprocess.run(ocmd, stdout=of, stderr=subprocess.STDOUT, timeout=600).returncode
    finally:
        vehicle.stop()
    if code != 0 or not report.exists():
        raise RuntimeError(f"{tag}: offboard exit {code}:\n{olog.read_text()[-1500:]}")
    rep = json.loads(report.read_text())
    return {a: rep["tracking_rmse"][a] for a in AXES}


def run_grid(args: argparse.Namespace) -> list[dict]:
    """All flights; rows are means over seeds per (variance, estimator)."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    jobs = [Job(v, e, s) for v in args.variances for e in ("ekf", "none") for s in range(args.seeds)]
    results: dict[tuple[float, str], list[dict]] = {}
    workdir = Path(tempfile.mkdtemp(prefix="quad-table2-"))
    failures: list[str] = []
    with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                  TimeElapsedColumn(), disable=not sys.stderr.isatty()) as progress:
        task = progress.add_task("flights", total=len(jobs))
        with cf.ThreadPoolExecutor(max_workers=args.jobs) as pool:
            futures = {pool.submit(fly, j, args, workdir): j for j in jobs}
            for fut in cf.as_completed(futures):
                job = futures[fut]
                try:
                    results.setdefault((job.variance, job.estimator), []).append(fut.result())
                except Exception as exc:
                    failures.append(str(exc))
                    log.error("%s", exc)
                progress.advance(task)
                if not sys.stderr.isatty():
                    log.info("flight %d/%d done (variance %g, %s, seed %d)", progress.tasks[0].completed,
                             len(jobs), job.variance, job.estimator, job.seed)
    if failures:
        raise SystemExit(f"{len(failures)} flight(s) failed; logs in {workdir}")
    rows = []
    for v in args.variances:
        for est in ("ekf", "none"):
            runs = results[(v, est)]
            rows.append({"variance": v, "estimator": est,
                         **{a: sum(r[a] for r in runs) / len(runs) for a in AXES}, "seeds": len(runs)})
    return rows


def paper_row(variance: float, estimator: str) -> tuple[float | None, ...]:
    """The paper's numbers for this cell (None where the paper gives none)."""
    table = PAPER_EKF if estimator == "ekf" else PAPER_NONE
    return table.get(variance, (None,) * 6)


def markdown(rows: list[dict], setup: str) -> str:
    """Our table beside the paper's; a check mark where ours <= paper."""
    lines = [setup, "", "| variance | estimator | " + " | ".join(f"{a} ours / paper" for a in AXES) + " |",
             "|---|---|" + "---|" * len(AXES)]
    for r in rows:
        paper = paper_row(r["variance"], r["estimator"])
        cells = []
        for a, p in zip(AXES, paper, strict=True):
            ours = r[a]
            mark = " ✓" if p is not None and ours <= p + 1e-12 else ""
            cells.append(f"{ours:.2e} / {'-' if p is None else f'{p:.2g}'}{mark}")
        lines.append(f"| {r['variance']:g} | {r['estimator']} | " + " | ".join(cells) + " |")
    lines += ["", "Units: m for x, y, z; rad for roll, pitch, yaw. ✓: ours <= the paper's value. Paper's EKF "
              "rows: its Table 2 (z at 0.009 printed 0.123, read 0.0123); paper's 'none' at 0.009: its conclusion."]
    return "\n".join(lines)


def write_outputs(rows: list[dict], setup: str, out: Path, json_path: Path | None) -> list[Path]:
    """table2.md, table2.csv, table2.png (with matplotlib) in ``out``; the JSON rows to ``json_path``."""
    out.mkdir(parents=True, exist_ok=True)
    written = []
    md = out / "table2.md"
    md.write_text(markdown(rows, setup) + "\n")
    written.append(md)
    cp = out / "table2.csv"
    with cp.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["variance", "estimator", *AXES, "seeds", *(f"paper_{a}" for a in AXES)])
        for r in rows:
            paper = paper_row(r["variance"], r["estimator"])
            w.writerow([r["variance"], r["estimator"], *(f"{r[a]:.6g}" for a in AXES), r["seeds"],
                        *("" if p is None else p for p in paper)])
    written.append(cp)
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(rows, indent=2) + "\n")
        written.append(json_path)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 3, figsize=(12, 3.8))
        for ax, a in zip(axes, ("x", "y", "z"), strict=True):
            for est, style in (("ekf", "o-"), ("none", "s-")):
                vs = [r["variance"] for r in rows if r["estimator"] == est]
                ax.plot(vs, [r[a] * 1000 for r in rows if r["estimator"] == est], style, label=f"ours, {est}")
            pv = sorted(PAPER_EKF)
            ax.plot(pv, [PAPER_EKF[v][AXES.index(a)] * 1000 for v in pv], "k^--", label="paper (EKF)")
            ax.set_xlabel("noise variance")
            ax.set_ylabel(f"{a} RMSE (mm)")
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=8)
        fig.suptitle("Table 2 reproduced: RMSE against the telemetry noise variance", fontsize=10)
        fig.tight_layout()
        png = out / "table2.png"
        fig.savefig(png, dpi=110)
        plt.close(fig)
        written.append(png)
    except ImportError:
        log.warning("matplotlib not installed: no table2.png (pip install -e '.[plot]')")
    return written


def print_table(rows: list[dict], setup: str) -> None:
    from rich.console import Console
    from rich.table import Table

    t = Table(title="Table 2: RMS tracking error, ours / paper (✓ ours <= paper)", caption=setup)
    t.add_column("variance")
    t.add_column("estimator")
    for a in AXES:
        t.add_column(a, justify="right")
    for r in rows:
        paper = paper_row(r["variance"], r["estimator"])
        cells = []
        for a, p in zip(AXES, paper, strict=True):
            ok = p is not None and r[a] <= p + 1e-12
            cells.append(f"{r[a]:.2e}/{'-' if p is None else f'{p:.2g}'}" + (" [green]✓[/]" if ok else ""))
        t.add_row(f"{r['variance']:g}", r["estimator"], *cells)
    Console(width=None if sys.stdout.isatty() else 160).print(t)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="quad-table2", description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3, help="seeds per cell (default 3)")
    ap.add_argument("--trajectory", default="circle", help="reference (default S2 circle)")
    ap.add_argument("--duration", type=float, default=None, help="tracking time (s; default the reference's)")
    ap.add_argument("--radius", type=float, default=None)
    ap.add_argument("--period", type=float, default=None)
    ap.add_argument("--altitude", type=float, default=None)
    ap.add_argument("--airframe", default="paper")
    ap.add_argument("--variances", type=lambda s: tuple(float(x) for x in s.split(",")), default=VARIANCES,
                    help="comma-separated (default 0,0.001,0.005,0.009)")
    ap.add_argument("--jobs", type=int, default=2, help="vehicle/offboard pairs in parallel (default 2)")
    ap.add_argument("--out", type=Path, default=Path("runs/table2"), help="folder for md, csv, png")
    ap.add_argument("--json", type=Path, default=None, help="write the rows as JSON")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    if args.seeds < 1 or args.jobs < 1 or any(not (math.isfinite(v) and 0 <= v <= 1) for v in args.variances):
        log.error("--seeds and --jobs must be >= 1, variances in [0, 1]")
        return 2
    if args.duration is None:
        from offboard.trajectories import make_trajectory

        args.duration = make_trajectory(args.trajectory, args.radius, args.period, args.altitude).duration_s
    setup = (f"Reference: {args.trajectory}"
             + (f" r={args.radius} m" if args.radius else "") + (f" period={args.period} s" if args.period else "")
             + f", {args.duration:g} s tracking; airframe {args.airframe}; lockstep, 250 Hz control "
             f"and telemetry; noise on position (m^2) and attitude angles (rad^2) at 250 Hz, velocities and rates "
             f"clean; seeds 0..{args.seeds - 1}; means over seeds.")
    t0 = time.monotonic()
    rows = run_grid(args)
    print_table(rows, setup)
    for p in write_outputs(rows, setup, args.out, args.json):
        print(f"wrote {p}")
    print(f"{len(rows) * args.seeds} flights in {time.monotonic() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
