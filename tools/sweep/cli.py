"""``quad-sweep``: Monte-Carlo sweeps of lockstep flights on Dask.

A sweep is a TOML file (:mod:`tools.sweep.spec`) or the same on the command line::

    quad-sweep sweeps/noise.toml
    quad-sweep --axis noise_var=0,0.009 --axis estimator=ekf,none --seeds 3 --set trajectory=circle

Each task is one lockstep flight (:mod:`tools.sweep.flights`). Tasks run on Dask: a ``LocalCluster`` with one
single-threaded worker process per core by default (``--workers N``), or an existing cluster
(``--scheduler tcp://HOST:8786``; each worker needs only ``pip install`` of this project). Rows are appended to
``results.csv`` in the run folder as flights finish; re-running with the same ``--out`` flies only the flights
not stored yet. Ctrl-C cancels what has not finished and keeps what has. At the end: a summary table (printed,
``summary.md``, ``summary.csv``) and plots.

Exit codes: 0 every flight stored ok; 1 some flights failed (their rows say why); 2 bad usage or sweep file;
130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path

from tools.sweep.flights import run_task, software_version
from tools.sweep.spec import (
    DEFAULT_LINK,
    LINKS,
    OPTIONS,
    Sweep,
    SweepError,
    Task,
    build_sweep,
    load_sweep,
    parse_assignment,
)
from tools.sweep.store import ResultStore
from tools.sweep.summary import markdown, plot, print_table, summarise, write_csv

log = logging.getLogger("quad-sweep")

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    p = argparse.ArgumentParser(prog="quad-sweep", description=__doc__.split("\n\n")[0],
                                epilog="Exit codes: 0 all ok, 1 some flights failed, 2 usage, 130 interrupted.")
    p.add_argument("file", nargs="?", type=Path, help="sweep TOML file (see --help-file)")
    p.add_argument("--axis", action="append", default=[], metavar="NAME=V1,V2",
                   help="an axis and its values (repeatable; added to the file's)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="a fixed option for every flight (repeatable; overrides the file's)")
    p.add_argument("--seeds", default=None, help="seeds per cell: a count (3) or a list (0,4,7)")
    p.add_argument("--link", choices=LINKS, default=None,
                   help=f"udp: two processes over loopback, as a user runs them; memory: both cores in one worker "
                        f"process (default {DEFAULT_LINK})")
    p.add_argument("--metrics", default=None, help="comma-separated metrics for the summary (default x,y,z)")
    p.add_argument("--name", default=None, help="sweep name (default the file's stem, or 'sweep')")
    p.add_argument("--out", type=Path, default=None, help="run folder (default runs/sweep-NAME); re-running with "
                                                          "the same folder resumes")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786", help="an existing Dask scheduler")
    p.add_argument("--workers", type=int, default=None, help="LocalCluster workers (default: one per core)")
    p.add_argument("--retries", type=int, default=1, help="fly a failed flight this many more times (default 1)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--list-options", action="store_true", help="print every option a sweep can set, and exit")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    return p


def sweep_from_args(args: argparse.Namespace) -> Sweep:
    """The sweep the command line describes (a file, plus or minus the flags)."""
    base = load_sweep(args.file) if args.file is not None else None
    axes = dict(base.axes) if base else {}
    fixed = dict(base.fixed) if base else {}
    for text in args.axis:
        name, values = parse_assignment(text, many=True)
        axes[name] = values
        fixed.pop(name, None)
    for text in args.set:
        name, value = parse_assignment(text, many=False)
        fixed[name] = value
        axes.pop(name, None)
    if args.seeds is not None:
        seeds = parse_assignment(f"seeds={args.seeds}", many="," in args.seeds)[1]
    else:
        seeds = list(base.seeds) if base else 1
    metrics = args.metrics.split(",") if args.metrics else (base.metrics if base else ("x", "y", "z"))
    name = args.name or (base.name if base else "sweep")
    link = args.link or (base.link if base else DEFAULT_LINK)
    return build_sweep(axes, fixed, seeds, name=name, link=link, metrics=metrics,
                       source=str(args.file) if args.file else "<command line>")


def _client(args: argparse.Namespace):
    """A Dask client: the given scheduler, or a LocalCluster sized to this machine."""
    from dask.distributed import Client, LocalCluster

    if args.scheduler:
        return Client(args.scheduler, timeout="20s"), None
    workers = args.workers or os.cpu_count() or 1
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                           silence_logs=logging.WARNING)
    if not args.verbose:  # (the cluster's start sets its loggers' levels again)
        _quiet_dask()
    return Client(cluster), cluster


def _quiet_dask() -> None:
    """Dask's own INFO chatter off (--verbose keeps it)."""
    for noisy in ("distributed", "tornado", "bokeh"):
        logging.getLogger(noisy).setLevel(logging.WARNING)


def run_sweep(sweep: Sweep, out: Path, args: argparse.Namespace) -> tuple[int, ResultStore]:
    """Fly every task not stored yet; rows appended as they finish. Returns (exit code, store)."""
    from dask.distributed import as_completed
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    store = ResultStore(out / "results.csv")
    (out / "sweep.json").write_text(json.dumps({**sweep.describe(), "version": software_version()}, indent=2))
    tasks = sweep.tasks()
    done = store.done_keys()
    todo: list[Task] = [t for t in tasks if t.key not in done]
    log.info("sweep %s: %d flights, %d stored already, %d to fly (%s link); results in %s", sweep.name, len(tasks),
             len(tasks) - len(todo), len(todo), sweep.link, out / "results.csv")
    if not todo:
        return EXIT_OK, store
    client, cluster = _client(args)
    failed = 0
    interrupted = False
    try:
        log.info("Dask: %s; dashboard %s", client.scheduler.address if client.scheduler else args.scheduler,
                 client.dashboard_link)
        workdir = str(out / "logs")
        futures = {client.submit(run_task, t, workdir, args.retries, key=f"flight-{t.key}", pure=False): t
                   for t in todo}
        columns = (TextColumn("{task.description}"), BarColumn(),
                   TextColumn("{task.completed}/{task.total} done, {task.fields[failed]} failed, "
                              "{task.fields[left]} left"), TimeElapsedColumn(), TextColumn("ETA"),
                   TimeRemainingColumn())
        with Progress(*columns, disable=not sys.stderr.isatty()) as progress:
            bar = progress.add_task(f"sweep {sweep.name}", total=len(todo), failed=0, left=len(todo))
            t0 = time.monotonic()
            try:
                for fut in as_completed(list(futures)):
                    task = futures[fut]
                    try:
                        row = fut.result()
                    except Exception as exc:  # the worker died (or the cluster failed) under this flight
                        row = {"key": task.key, "seed": task.seed, "link": task.link, "status": "failed",
                               "attempts": 1, **{n: task.value(n) for n in OPTIONS},
                               "error": f"worker lost: {type(exc).__name__}: {exc}", "version": software_version()}
                    store.append(row)
                    failed += row["status"] == "failed"  # ('crashed' is the flight's outcome, not a failure)
                    n_done = progress.tasks[0].completed + 1
                    progress.update(bar, advance=1, failed=failed, left=len(todo) - n_done)
                    if not sys.stderr.isatty():
                        log.info("%d/%d %s %s (%.1f s)", n_done, len(todo), row["status"], task.label(),
                                 time.monotonic() - t0)
            except KeyboardInterrupt:
                interrupted = True
                log.warning("interrupted: cancelling the flights not finished; the %d stored stay in %s",
                            progress.tasks[0].completed, out / "results.csv")
                client.cancel(list(futures))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    if interrupted:
        return EXIT_INTERRUPTED, store
    return (EXIT_FAILED if failed else EXIT_OK), store


def report(sweep: Sweep, store: ResultStore, out: Path, plots: bool) -> None:
    """Print and write the summary (and plots) of every stored flight of ``sweep``."""
    latest = store.latest()
    cells = summarise(sweep, latest)
    print_table(sweep, cells)
    (out / "summary.md").write_text(markdown(sweep, cells) + "\n")
    write_csv(sweep, cells, out / "summary.csv")
    written = plot(sweep, latest, cells, out) if plots else []
    log.info("summary: %s%s", out / "summary.md", "".join(f", {p}" for p in written))


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, stream=sys.stderr,
                        format="%(levelname)s %(name)s: %(message)s")
    if not args.verbose:
        _quiet_dask()
    if args.list_options:
        for name, opt in OPTIONS.items():
            choices = f" ({' | '.join(opt.choices)})" if opt.choices else ""
            print(f"{name:12s} {opt.side:8s} default {opt.default!s:10s} {opt.help}{choices}")
        return EXIT_OK
    if args.retries < 0 or (args.workers is not None and args.workers < 1):
        log.error("--retries must be >= 0 and --workers >= 1")
        return EXIT_USAGE
    try:
        sweep = sweep_from_args(args)
    except SweepError as exc:
        log.error("%s", exc)
        return EXIT_USAGE
    out = args.out or Path("runs") / f"sweep-{sweep.name}"
    try:
        code, store = run_sweep(sweep, out, args)
    except ValueError as exc:  # a results store of another version
        log.error("%s", exc)
        return EXIT_USAGE
    except OSError as exc:
        log.error("cannot reach the Dask scheduler or the run folder: %s", exc)
        return EXIT_USAGE
    report(sweep, store, out, plots=not args.no_plots)
    if code == EXIT_FAILED:
        log.error("some flights failed: their rows in %s hold the error and the log tail", out / "results.csv")
    return code


if __name__ == "__main__":
    sys.exit(main())
