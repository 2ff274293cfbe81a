"""A sweep's summary: per cell (one combination of the axes) the mean, standard deviation and a 95 % confidence
interval over the seeds of each metric, as a table (terminal, Markdown, CSV) and plots.

The interval is Student's t: mean ± t(0.975, n - 1) s / sqrt(n) for n seeds (none for one seed). Plots: a box
plot per metric with one box per cell, and, where the sweep has a numeric axis, each metric against that axis,
one line per combination of the other axes (e.g. error against noise variance, one line per estimator).
"""

from __future__ import annotations

import csv
import logging
import math
import statistics
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from scipy.stats import t as student_t

from tools.sweep.spec import Sweep

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Stat:
    """One metric over a cell's seeds."""

    n: int
    mean: float
    std: float
    ci95: float  # half-width of the 95 % interval (nan for n < 2)

    @classmethod
    def of(cls, values: Sequence[float]) -> Stat:
        """The statistics of ``values`` (finite values only)."""
        xs = [float(v) for v in values if v is not None and math.isfinite(float(v))]
        n = len(xs)
        if n == 0:
            return cls(0, math.nan, math.nan, math.nan)
        mean = statistics.fmean(xs)
        if n < 2:
            return cls(1, mean, math.nan, math.nan)
        std = statistics.stdev(xs)
        return cls(n, mean, std, float(student_t.ppf(0.975, n - 1)) * std / math.sqrt(n))


@dataclass(frozen=True)
class CellSummary:
    """One cell: its axis values, how many flights it has (ok), crashed and failed, and each metric's
    :class:`Stat` over the ok flights (a crashed flight's figures stop at the crash: not comparable)."""

    cell: dict[str, Any]
    flights: int
    failed: int
    stats: dict[str, Stat]
    crashed: int = 0

    def counts(self) -> str:
        """'N', with '(k crashed, j failed)' as they apply."""
        extra = [f"{n} {what}" for n, what in ((self.crashed, "crashed"), (self.failed, "failed")) if n]
        return f"{self.flights}" + (f" ({', '.join(extra)})" if extra else "")


def summarise(sweep: Sweep, latest: dict[str, dict[str, Any]]) -> list[CellSummary]:
    """Per cell of ``sweep``, the statistics of its flights' latest rows (``latest``: task key -> row)."""
    out = []
    by_cell: dict[tuple, list] = {}
    for task in sweep.tasks():
        cell = tuple((k, task.value(k)) for k in sweep.axes)
        by_cell.setdefault(cell, []).append(latest.get(task.key))
    for cell, rows in by_cell.items():
        ok = [r for r in rows if r is not None and r["status"] == "ok"]
        crashed = sum(1 for r in rows if r is not None and r["status"] == "crashed")
        failed = sum(1 for r in rows if r is not None and r["status"] not in ("ok", "crashed"))
        out.append(CellSummary(dict(cell), len(ok), failed, {m: Stat.of([r.get(m) for r in ok])
                                                             for m in sweep.metrics}, crashed))
    return out


def _fmt(x: float) -> str:
    return "-" if not math.isfinite(x) else f"{x:.3g}"


def markdown(sweep: Sweep, cells: list[CellSummary]) -> str:
    """The summary as a Markdown table: one row per cell, 'mean ± ci95 (std)' per metric."""
    head = [*sweep.axes, "flights", *sweep.metrics]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c in cells:
        vals = [str(c.cell[a]) for a in sweep.axes] + [c.counts()]
        for m in sweep.metrics:
            s = c.stats[m]
            vals.append(f"{_fmt(s.mean)} ± {_fmt(s.ci95)} ({_fmt(s.std)})" if s.n > 1 else _fmt(s.mean))
        lines.append("| " + " | ".join(vals) + " |")
    lines += ["", "mean ± half-width of the 95 % confidence interval over seeds (Student's t), standard deviation "
              "in brackets; units as in the flight report (m for x, y, z; rad for roll, pitch, yaw)."]
    return "\n".join(lines)


def write_csv(sweep: Sweep, cells: list[CellSummary], path: Path) -> None:
    """``summary.csv``: axis values, flights, failed, crashed, and n/mean/std/ci95 per metric."""
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow([*sweep.axes, "flights", "failed", "crashed",
                    *(f"{m}_{k}" for m in sweep.metrics for k in ("n", "mean", "std", "ci95"))])
        for c in cells:
            w.writerow([*(c.cell[a] for a in sweep.axes), c.flights, c.failed, c.crashed,
                        *(v for m in sweep.metrics for v in (c.stats[m].n, c.stats[m].mean, c.stats[m].std,
                                                             c.stats[m].ci95))])


def print_table(sweep: Sweep, cells: list[CellSummary]) -> None:
    """The summary in the terminal (rich)."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"sweep {sweep.name}: mean ± 95 % CI over seeds")
    for a in sweep.axes:
        table.add_column(a)
    table.add_column("flights", justify="right")
    for m in sweep.metrics:
        table.add_column(m, justify="right")
    for c in cells:
        stats = [f"{_fmt(c.stats[m].mean)} ± {_fmt(c.stats[m].ci95)}" if c.stats[m].n > 1
                 else _fmt(c.stats[m].mean) for m in sweep.metrics]
        table.add_row(*(str(c.cell[a]) for a in sweep.axes),
                      c.counts(), *stats)
    Console(stderr=False).print(table)


def plot(sweep: Sweep, latest: dict[str, dict[str, Any]], cells: list[CellSummary], out: Path) -> list[Path]:
    """Box plots per metric and metric-vs-axis plots (PNG, needs matplotlib); the files written."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        log.info("matplotlib not installed (pip install -e '.[plot]'): no plots")
        return []
    written = []
    labels = [", ".join(f"{k}={v}" for k, v in c.cell.items()) or "all" for c in cells]
    values: dict[str, list[list[float]]] = {m: [] for m in sweep.metrics}
    for c in cells:
        rows = [latest[t.key] for t in sweep.tasks()
                if t.key in latest and latest[t.key]["status"] == "ok"
                and all(t.value(k) == v for k, v in c.cell.items())]
        for m in sweep.metrics:
            values[m].append([float(r[m]) for r in rows if r.get(m) is not None])
    fig, axes = plt.subplots(len(sweep.metrics), 1, figsize=(max(6, 0.9 * len(cells) + 2), 2.6 * len(sweep.metrics)),
                             squeeze=False)
    for ax, m in zip(axes[:, 0], sweep.metrics, strict=True):
        ax.boxplot(values[m], tick_labels=labels if m == sweep.metrics[-1] else [""] * len(labels))
        ax.set_ylabel(m)
        ax.set_yscale("log") if all(v > 0 for vs in values[m] for v in vs) and any(values[m]) else None
    for label in axes[-1, 0].get_xticklabels():
        label.set_rotation(30)
        label.set_ha("right")
    fig.tight_layout()
    path = out / "boxplots.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    written.append(path)
    numeric = [a for a, vs in sweep.axes.items() if all(isinstance(v, int | float) for v in vs) and len(vs) > 1]
    if numeric:
        x_axis = numeric[0]
        others = [a for a in sweep.axes if a != x_axis]
        fig, axes = plt.subplots(1, len(sweep.metrics), figsize=(4.2 * len(sweep.metrics), 3.6), squeeze=False)
        for ax, m in zip(axes[0], sweep.metrics, strict=True):
            groups: dict[tuple, list[CellSummary]] = {}
            for c in cells:
                groups.setdefault(tuple((a, c.cell[a]) for a in others), []).append(c)
            for key, group in groups.items():
                xs = [c.cell[x_axis] for c in group]
                ys = [c.stats[m].mean for c in group]
                err = [0.0 if not math.isfinite(c.stats[m].ci95) else c.stats[m].ci95 for c in group]
                ax.errorbar(xs, ys, yerr=err, marker="o", capsize=3,
                            label=", ".join(f"{a}={v}" for a, v in key) or m)
            ax.set_xlabel(x_axis)
            ax.set_ylabel(m)
            ax.legend(fontsize=7)
        fig.tight_layout()
        path = out / f"metrics_vs_{x_axis}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written
