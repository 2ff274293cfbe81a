"""The results of a sweep: one CSV row per flight, appended as each flight finishes, kept across runs.

``results.csv`` in the run folder has one row per flight with every option value, the seed, the task key, the
status ('ok'; 'crashed': the vehicle disarmed itself in flight, an outcome of the flight; or 'failed'), every
figure of the flight's report (:data:`METRIC_COLUMNS`), the wall time, the software version and, for a failed
flight, its error and the tail of its log. A row is written and flushed the moment its flight finishes, so a
sweep killed half-way keeps everything that finished; re-running the same sweep skips every task whose key has
an 'ok' or 'crashed' row and flies the rest (failed ones again), appending their rows. When a task has several
rows (a failed flight flown again), the last one counts.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from tools.sweep.spec import OPTIONS

AXES6 = ("x", "y", "z", "roll", "pitch", "yaw")
NIS_BLOCKS = ("position", "velocity", "attitude", "rate")

#: report figures stored per flight: tracking RMSE (truth vs reference) under the axis names, the estimate's
#: RMSE (estimate vs truth) as est_*, the EKF's mean NIS per block, and the control and loop counters
METRIC_COLUMNS: tuple[str, ...] = (
    *AXES6,
    *(f"est_{a}" for a in AXES6),
    *(f"nis_{b}" for b in NIS_BLOCKS),
    "ekf_gated", "saturated", "tilt_clamped", "fallback", "control_ticks",
    "missed_deadlines", "cycles", "cycle_p99_us", "sim_s",
)
HEAD_COLUMNS: tuple[str, ...] = ("key", "status", "attempts", "seed", "link", *OPTIONS)
TAIL_COLUMNS: tuple[str, ...] = ("wall_s", "version", "error", "log_tail")
COLUMNS: tuple[str, ...] = (*HEAD_COLUMNS, *METRIC_COLUMNS, *TAIL_COLUMNS)


def metrics_from_report(report: Mapping[str, Any]) -> dict[str, float | None]:
    """The :data:`METRIC_COLUMNS` of one ``quad-offboard`` report (None where the report has no value)."""
    def get(*path: str) -> Any:
        node: Any = report
        for p in path:
            if not isinstance(node, Mapping) or p not in node:
                return None
            node = node[p]
        return node

    out: dict[str, float | None] = {}
    for a in AXES6:
        out[a] = get("tracking_rmse", a)
        out[f"est_{a}"] = get("estimate_rmse", a)
    for b in NIS_BLOCKS:
        out[f"nis_{b}"] = get("estimator", "nis_mean", b)
    out["ekf_gated"] = get("estimator", "gated")
    for name in ("saturated", "tilt_clamped", "fallback"):
        out[name] = get("control", name)
    out["control_ticks"] = get("control", "ticks")
    out["missed_deadlines"] = get("loop_timing", "missed_deadlines")
    out["cycles"] = get("loop_timing", "cycles")
    out["cycle_p99_us"] = get("loop_timing", "cycle_p99_us")
    out["sim_s"] = get("loop_timing", "sim_s")
    return out


def _text(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return "nan" if math.isnan(value) else repr(value)
    return str(value)


def _value(column: str, text: str) -> Any:
    """A stored cell back as the type it was written with (numbers as float/int, '' as None)."""
    if text == "":
        return None
    if column in ("status", "link", "key", "version", "error", "log_tail"):
        return text
    opt = OPTIONS.get(column)
    if opt is not None and opt.kind is str:
        return text
    try:
        number = float(text)
    except ValueError:
        return text
    return int(number) if column in ("seed", "attempts") else number


class ResultStore:
    """``results.csv`` of one run folder.

    Args:
        path: the CSV file (created with its header if missing).
    Raises:
        ValueError: the file exists but was written with other columns (another version's store): it is left
            untouched, and the message says to use another run folder.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.rows: list[dict[str, Any]] = []
        if self.path.exists() and self.path.stat().st_size > 0:
            with self.path.open(newline="", encoding="utf-8") as fh:
                reader = csv.DictReader(fh)
                if tuple(reader.fieldnames or ()) != COLUMNS:
                    raise ValueError(f"{self.path} has other columns than this version writes; "
                                     "give the sweep another --out folder")
                self.rows = [{k: _value(k, v) for k, v in row.items()} for row in reader]
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with self.path.open("w", newline="", encoding="utf-8") as fh:
                csv.writer(fh).writerow(COLUMNS)

    def done_keys(self) -> set[str]:
        """Keys of the tasks whose latest row is 'ok' or 'crashed' (flown to their end: not flown again)."""
        return {k for k, row in self.latest().items() if row["status"] in ("ok", "crashed")}

    def latest(self) -> dict[str, dict[str, Any]]:
        """Task key -> its last row."""
        return {row["key"]: row for row in self.rows}

    def append(self, row: Mapping[str, Any]) -> None:
        """Write one row (missing columns empty) and flush it to disk at once."""
        unknown = set(row) - set(COLUMNS)
        if unknown:
            raise KeyError(f"not a results column: {', '.join(sorted(unknown))}")
        full = {c: row.get(c) for c in COLUMNS}
        with self.path.open("a", newline="", encoding="utf-8") as fh:
            csv.writer(fh).writerow([_text(full[c]) for c in COLUMNS])
            fh.flush()
        self.rows.append(full)

    def ok_rows(self, keys: Iterable[str] | None = None) -> list[dict[str, Any]]:
        """The latest 'ok' row of every task (of ``keys`` only, if given)."""
        latest = self.latest()
        wanted = latest.keys() if keys is None else keys
        return [latest[k] for k in wanted if k in latest and latest[k]["status"] == "ok"]
