"""The run's report: JSON (``--report``), per-sample CSV (``--csv``) and the rich summary table.

Report keys: ``result`` (exit code, message, phases, the vehicle restarts flown again after, ``events``: each
link outage and restart with its wall time, phase and length), ``tracking_rmse`` / ``estimate_rmse`` ({x, y, z in m;
roll, pitch, yaw in rad}, over the tracking window), ``control`` (effort, saturation), ``loop_timing``
(cycle p50 / p99 in us, missed deadlines, lockstep real-time factor), ``link`` (messages in/out per type,
parse errors, sequence gaps; ``binding``: our vehicle's system id and address, and every stranger: system
id, address, why, message count), ``estimator`` (its counters, NIS), ``settings`` (every setting of the run:
trajectory, rates, controller, output, noise / seed / airframe params as the vehicle reports them).
"""

from __future__ import annotations

import csv
import json
import logging
import math
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from offboard.scoring import AXES

logger = logging.getLogger(__name__)

CSV_FIELDS = ("t_s", *(f"ref_{a}" for a in AXES), *(f"truth_{a}" for a in AXES), *(f"est_{a}" for a in AXES))


def _clean(x: Any) -> Any:
    """JSON-safe copy: NaN / inf -> None, numpy scalars/arrays -> Python."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return _clean(x.tolist())
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def build_report(outcome, settings: dict[str, Any]) -> dict[str, Any]:
    """The report dict of a finished run (``outcome``: :class:`offboard.core.RunOutcome`)."""
    s = outcome.session
    report: dict[str, Any] = {
        "result": {
            "ok": outcome.exit_code == 0,
            "crashed": s is not None and s.crashed,  # the vehicle disarmed itself in flight (crash check)
            "exit_code": outcome.exit_code,
            "message": outcome.message,
            "phases": [] if s is None else [{"t_s": t, "phase": p} for t, p in s.phase_log],
            "final_phase": None if s is None else s.phase.value,
            "vehicle_mode": None if s is None else s.vehicle.mode_name,
            "statustext": [] if s is None else [t for _, t in s.vehicle.statustext],
            "restarts": outcome.restarts,
            "events": outcome.events,
        },
    }
    if s is not None:
        scores = s.scores()
        report["tracking_rmse"] = scores.pop("tracking_rmse")
        report["estimate_rmse"] = scores.pop("estimate_rmse")
        report["scoring"] = scores
        report["plan"] = None if s.plan is None else s.plan.describe()
        report["control"] = s.control.summary(1.0 / settings.get("rate_hz", 250.0))
        report["control"]["setpoints_sent"] = s.setpoints_sent
        report["estimator"] = {"name": s.estimator.name, **s.estimator.stats_dict()}
    else:
        report["tracking_rmse"] = dict.fromkeys(AXES)
        report["estimate_rmse"] = dict.fromkeys(AXES)
    timing = outcome.timing.summary()
    timing["lockstep"] = outcome.lockstep
    timing["sim_s"] = outcome.sim_s
    timing["wall_s"] = outcome.wall_s
    timing["realtime_factor"] = outcome.realtime_factor
    report["loop_timing"] = timing
    report["link"] = {**outcome.codec.stats.as_dict(), "stream_requests": outcome.stream_acks,
                      "binding": outcome.binding}
    vehicle = {
        "sysid": outcome.vehicle_sysid,
        "params": outcome.params,
        "pos_noise_var_m2": outcome.params.get("SIM_POS_NOISE"),
        "att_noise_var_rad2": outcome.params.get("SIM_ATT_NOISE"),
        "vel_noise_var_m2_s2": outcome.params.get("SIM_VEL_NOISE"),
        "gyr_noise_var_rad2_s2": outcome.params.get("SIM_GYR_NOISE"),
        "pos_rate_hz": outcome.params.get("SIM_POS_RATE"),
        "att_rate_hz": outcome.params.get("SIM_ATT_RATE"),
        "seed": outcome.params.get("SIM_SEED"),
        "lockstep": outcome.params.get("SIM_LOCKSTEP"),
        "airframe": "not reported by the vehicle; see params (SIM_THRUST_MAX, SIM_TRQ_*_MAX, SYS_AUTOSTART)",
    }
    report["settings"] = {**settings, "vehicle": vehicle, "ekf_meas_var": outcome.ekf_meas_var}
    return _clean(report)


def write_json(report: dict[str, Any], path: Path) -> None:
    """Write the report (indented JSON)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=2, sort_keys=False) + "\n", encoding="utf-8")


def _csv_cells(row: list[float]) -> list[str]:
    return [f"{v:.6f}" if i == 0 else ("" if math.isnan(v) else f"{v:.9g}") for i, v in enumerate(row)]


def write_csv(rows: list[list[float]], fh: TextIO) -> None:
    """CSV with header :data:`CSV_FIELDS` (t in s, NED m, rad)."""
    w = csv.writer(fh)
    w.writerow(CSV_FIELDS)
    for r in rows:
        w.writerow(_csv_cells(r))


class CsvSampleWriter:
    """The ``--csv`` file written as the flight goes (the scorer's rows, :class:`offboard.scoring.Scorer`): the
    header at once, then each batch of rows as it is scored, so memory stays flat however long the flight.
    A write error is logged once and the rest of the rows dropped (the flight goes on).

    Args:
        fh: the open text file (the caller closes it).
    """

    def __init__(self, fh: TextIO) -> None:
        self._fh = fh
        self._w = csv.writer(fh)
        self.rows = 0
        self.failed = False
        self._guard(lambda: self._w.writerow(CSV_FIELDS))

    def _guard(self, write) -> None:
        if self.failed:
            return
        try:
            write()
        except OSError as exc:
            self.failed = True
            logger.error("cannot write %s: %s (no more sample rows)", getattr(self._fh, "name", "the CSV"), exc)

    def write_rows(self, rows: list[list[float]]) -> None:
        """Append rows [t, ref (6), truth (6), est (6)] (NaN: an empty cell)."""
        self._guard(lambda: self._w.writerows(_csv_cells(r) for r in rows))
        self.rows += len(rows) if not self.failed else 0

    def flush(self) -> None:
        """Flush the file."""
        self._guard(self._fh.flush)


def read_csv(fh: TextIO) -> tuple[list[str], np.ndarray]:
    """Read a CSV written by :func:`write_csv`: (header, array (N, 19)) with NaN for empty cells."""
    r = csv.reader(fh)
    header = next(r)
    data = [[float(c) if c else math.nan for c in row] for row in r if row]
    return header, np.asarray(data, dtype=float).reshape(-1, len(header))


def _fmt(v: Any, scale: float = 1.0, unit: str = "") -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v * scale:.3g}{unit}"
    return str(v)


def print_summary(report: dict[str, Any], file: TextIO | None = None) -> None:
    """A rich table of the main numbers (stderr by default)."""
    import sys

    from rich.console import Console
    from rich.table import Table

    console = Console(file=file or sys.stderr, highlight=False)
    res = report["result"]
    st = report.get("settings", {})
    title = (f"quad-offboard: {st.get('trajectory', '?')} / {st.get('controller', '?')} / "
             f"{st.get('output', '?')} / estimator {st.get('estimator', '?')}")  # fmt: skip
    t = Table(title=title, show_header=True)
    t.add_column("quantity")
    for a in AXES:
        t.add_column(a, justify="right")
    tr, er = report.get("tracking_rmse", {}), report.get("estimate_rmse", {})
    t.add_row("tracking RMSE (mm | mrad)", *(_fmt(tr.get(a), 1e3) for a in AXES))
    t.add_row("estimate RMSE (mm | mrad)", *(_fmt(er.get(a), 1e3) for a in AXES))
    console.print(t)
    lt, ln, ctl = report.get("loop_timing", {}), report.get("link", {}), report.get("control", {})
    o = Table(show_header=False)
    o.add_column("k")
    o.add_column("v")
    o.add_row("result", f"{'OK' if res['ok'] else 'FAILED'} (exit {res['exit_code']}): {res['message']}")
    o.add_row("loop", f"{lt.get('cycles')} cycles, p50 {_fmt(lt.get('cycle_p50_us'))} us, p99 "
                      f"{_fmt(lt.get('cycle_p99_us'))} us, missed {lt.get('missed_deadlines')}, "
                      f"lockstep {lt.get('lockstep')}, x{_fmt(lt.get('realtime_factor'))} real time")  # fmt: skip
    o.add_row("control", f"saturated {ctl.get('saturated', '-')}, clamped {ctl.get('clamped_output', '-')}, "
                         f"thrust mean {_fmt(ctl.get('thrust_mean_n'))} N")  # fmt: skip
    o.add_row("link", f"in {sum(ln.get('messages_in', {}).values())}, out "
                      f"{sum(ln.get('messages_out', {}).values())}, parse errors {ln.get('parse_errors')}, "
                      f"gaps {ln.get('gaps')}")  # fmt: skip
    b = ln.get("binding") or {}
    o.add_row("vehicle", f"system {b.get('vehicle_sysid')} at {b.get('vehicle_address')}; "
                         f"{len(b.get('strangers', []))} strangers ignored ({b.get('stranger_messages', 0)} "
                         "messages)")  # fmt: skip
    console.print(o)
