"""``quad-table2``: reproduce the paper's Table 2: a preset of ``quad-sweep``.

The sweep: telemetry noise variance (0, 0.001, 0.005, 0.009) x estimator (EKF, none), ``--seeds`` seeds per
cell, the reference (S2 circle by default) flown in lockstep on Dask (:mod:`tools.sweep`; the in-memory link by
default, ``--link udp`` for ``quad-sitl --lockstep`` + ``quad-offboard`` pairs on loopback). Its rows are kept in
``OUT/results.csv`` like any sweep's (re-running resumes); the table printed beside the paper's is the mean over
seeds per cell, also written as markdown, CSV, JSON (``--json``) and a PNG.

What is noised: Gaussian noise of the given variance is added by the vehicle to the position (LOCAL_POSITION_NED
x, y, z; m^2) and attitude angles (ATTITUDE roll, pitch, yaw; rad^2) it sends, sampled at SIM_POS_RATE /
SIM_ATT_RATE (250 Hz); velocities and body rates are sent clean. Scores are RMS of truth (the vehicle's
ODOMETRY ground truth) against the reference over the tracking phase.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
import sys
import time
from pathlib import Path

from tools.sweep.cli import EXIT_INTERRUPTED, run_sweep
from tools.sweep.spec import LINKS, Sweep, SweepError, build_sweep
from tools.sweep.summary import summarise

log = logging.getLogger("quad-table2")

AXES = ("x", "y", "z", "roll", "pitch", "yaw")
VARIANCES = (0.0, 0.001, 0.005, 0.009)
ESTIMATORS = ("ekf", "none")

#: The paper's Table 2 (RMS; most likely the with-EKF case; z at 0.009 printed 0.123, read 0.0123).
PAPER_EKF = {
    0.0: (0.0055, 0.0053, 0.0091, 2.3e-5, 2.8e-5, 0.0),
    0.001: (0.0055, 0.0053, 0.0122, 4.9e-3, 4e-5, 0.0),
    0.005: (0.0056, 0.0053, 0.0123, 1.1e-2, 7e-5, 0.0),
    0.009: (0.0062, 0.0062, 0.0123, 1.5e-2, 9e-5, 0.0),
}
#: what the EKF fuses under each --ekf-fuse (for the table's caption)
FUSED = {"paper": "position and angles only (the paper's setting)",
         "all": "position, velocity, angles and body rates",
         "config": "what the offboard TOML says (packaged: position, velocity, angles and body rates)"}
#: The paper's conclusion, variance 0.009 without the EKF: x 0.0099 m, y 0.0095 m (other axes not given).
PAPER_NONE = {0.009: (0.0099, 0.0095, None, None, None, None)}


def table2_sweep(args: argparse.Namespace) -> Sweep:
    """The paper's axes with this command line's reference, airframe, seeds and link."""
    fixed: dict = {"trajectory": args.trajectory, "airframe": args.airframe}
    if args.ekf_fuse != "config":
        fixed["ekf_fuse"] = args.ekf_fuse
    if args.hold is not None:
        fixed["hold_s"] = args.hold
    for name, value in (("duration_s", args.duration), ("radius_m", args.radius), ("period_s", args.period),
                        ("altitude_m", args.altitude)):
        if value is not None:
            fixed[name] = value
    return build_sweep({"noise_var": list(args.variances), "estimator": list(ESTIMATORS)}, fixed, args.seeds,
                       name="table2", link=args.link, metrics=AXES, source="quad-table2")


def run_grid(args: argparse.Namespace) -> list[dict]:
    """Fly the sweep (what is stored already is not flown again); rows are means over seeds per (variance,
    estimator). Raises SystemExit when a flight failed or the run was interrupted."""
    sweep = table2_sweep(args)
    code, store = run_sweep(sweep, args.out, args)
    if code == EXIT_INTERRUPTED:
        raise SystemExit(EXIT_INTERRUPTED)
    cells = summarise(sweep, store.latest())
    failed = sum(c.failed for c in cells)
    if failed or any(c.flights + c.crashed < args.seeds for c in cells):
        raise SystemExit(f"{failed} flight(s) failed: their rows in {args.out / 'results.csv'} hold the error and "
                         "the log tail")
    return [{"variance": c.cell["noise_var"], "estimator": c.cell["estimator"],
             **{a: c.stats[a].mean for a in AXES}, "seeds": c.flights, "crashed": c.crashed} for c in cells]


def _ours(r: dict, a: str) -> str:
    """Our value in a cell ('crashed' when every seed's vehicle disarmed itself in flight), with the number of
    seeds that crashed (their figures stop at the crash: the mean is over the others)."""
    crashed = r.get("crashed", 0)
    if r["seeds"] == 0:
        return f"crashed ({crashed})"
    return f"{r[a]:.2e}" + (f" ({crashed} crashed)" if crashed else "")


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
            mark = " ✓" if p is not None and r["seeds"] and r[a] <= p + 1e-12 else ""
            cells.append(f"{_ours(r, a)} / {'-' if p is None else f'{p:.2g}'}{mark}")
        lines.append(f"| {r['variance']:g} | {r['estimator']} | " + " | ".join(cells) + " |")
    lines += ["", "Units: m for x, y, z; rad for roll, pitch, yaw. ✓: ours <= the paper's value. Paper's EKF "
              "rows: its Table 2 (z at 0.009 printed 0.123, read 0.0123); paper's 'none' at 0.009: its conclusion. "
              "'crashed': seeds whose vehicle disarmed itself in flight (its attitude-failure or crash check); the "
              "mean is over the other seeds."]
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
        w.writerow(["variance", "estimator", *AXES, "seeds", "crashed", *(f"paper_{a}" for a in AXES)])
        for r in rows:
            paper = paper_row(r["variance"], r["estimator"])
            w.writerow([r["variance"], r["estimator"], *(f"{r[a]:.6g}" for a in AXES), r["seeds"],
                        r.get("crashed", 0),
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
            ok = p is not None and r["seeds"] and r[a] <= p + 1e-12
            cells.append(f"{_ours(r, a)}/{'-' if p is None else f'{p:.2g}'}" + (" [green]✓[/]" if ok else ""))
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
    ap.add_argument("--ekf-fuse", choices=("config", "all", "paper"), default="config",
                    help="what the EKF fuses: paper = position and angles only (the paper's setting), all = also the "
                         "velocities and body rates, config = the offboard TOML's choice (default; it fuses all)")
    ap.add_argument("--hold", type=float, default=None,
                    help="hold before the transfer to the reference, s (quad-offboard --hold; default its 0.5): "
                         "time on the offboard's own commands in which the EKF converges before tracking")
    ap.add_argument("--variances", type=lambda s: tuple(float(x) for x in s.split(",")), default=VARIANCES,
                    help="comma-separated (default 0,0.001,0.005,0.009)")
    ap.add_argument("--workers", "--jobs", type=int, default=None,
                    help="Dask LocalCluster workers, flights in parallel (default: one per core)")
    ap.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786", help="an existing Dask scheduler")
    ap.add_argument("--link", choices=LINKS, default="memory",
                    help="memory: both cores in one worker process (default); udp: quad-sitl + quad-offboard pairs")
    ap.add_argument("--retries", type=int, default=1, help="fly a failed flight this many more times (default 1)")
    ap.add_argument("--out", type=Path, default=Path("runs/table2"),
                    help="run folder: results.csv (re-running resumes), table2.md, .csv, .png")
    ap.add_argument("--json", type=Path, default=None, help="write the rows as JSON")
    args = ap.parse_args(argv)
    args.verbose = False
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    for noisy in ("distributed", "tornado", "bokeh"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
    if (args.seeds < 1 or (args.workers is not None and args.workers < 1) or args.retries < 0
            or any(not (math.isfinite(v) and 0 <= v <= 1) for v in args.variances)
            or (args.hold is not None and not (math.isfinite(args.hold) and 0 <= args.hold <= 600))):
        log.error("--seeds and --workers must be >= 1, --retries >= 0, variances in [0, 1], --hold in [0, 600] s")
        return 2
    if args.duration is None:
        from offboard.trajectories import make_trajectory

        args.duration = make_trajectory(args.trajectory, args.radius, args.period, args.altitude).duration_s
    setup = (f"Reference: {args.trajectory}"
             + (f" r={args.radius} m" if args.radius else "") + (f" period={args.period} s" if args.period else "")
             + f", {args.duration:g} s tracking; airframe {args.airframe}; lockstep, 250 Hz control "
             f"and telemetry; noise on position (m^2) and attitude angles (rad^2) at 250 Hz, velocities and rates "
             f"clean; the EKF fuses {FUSED[args.ekf_fuse]}; hold {0.5 if args.hold is None else args.hold:g} s "
             f"before the transfer; seeds 0..{args.seeds - 1}; means over seeds; {args.link} link.")
    t0 = time.monotonic()
    try:
        rows = run_grid(args)
    except (SweepError, ValueError) as exc:  # (ValueError: a results store of another version in --out)
        log.error("%s", exc)
        return 2
    print_table(rows, setup)
    for p in write_outputs(rows, setup, args.out, args.json):
        print(f"wrote {p}")
    print(f"{len(rows) * args.seeds} flights stored in {args.out / 'results.csv'}; this run took "
          f"{time.monotonic() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
