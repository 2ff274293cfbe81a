"""``python -m tools.soak``: a long lockstep flight, watched for memory growth, loop-timing drift and log loss.

The offboard flies the S2 circle for ``--duration`` simulated seconds (default ``QUAD_SOAK_S``, else 3600) in
lockstep, either as two processes over UDP (``--link udp``: ``quad-sitl --lockstep --log DIR`` and
``quad-offboard --csv --report --progress -``) or both cores in this process (``--link memory``,
:mod:`tools.sweep.memory_link`: the same flight without the process hand-overs, several times faster). Measured:

* memory: VmRSS (``/proc/PID/status``) of each process when tracking has run ``--warmup`` simulated seconds and
  when the flight phase ends (the in-memory link: this one process, both cores);
* loop timing: the CPU seconds each process spends per simulated second (``/proc/PID/stat``, sampled with the
  RSS), first vs last ``--compare-min`` minutes: the drift check, as it does not move with the machine's other
  load; beside it, reported only, the offboard's wall-clock cycle time per simulated minute (the report's
  ``loop_timing.windows``) and the lockstep real-time factor per simulated minute (progress lines), which do;
* logs (``--link udp``): the offboard's CSV rows against the flight's length, the vehicle's truth CSV and the
  last ATTITUDE in its .tlog against the vehicle's last simulated second.

The figures go to ``soak.json`` in ``--out``; the exit code is 0 when memory grew less than ``--max-growth-mb``
per process, each process's CPU per simulated second in the last minutes is within ``--max-drift`` x the first
minutes', and the logs are complete, else 1.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

log = logging.getLogger("soak")

DEFAULT_DURATION_S = 3600.0


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far, from /proc/PID/stat."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def rss_mb(pid: int) -> float:
    """VmRSS of process ``pid`` (MB), from /proc/PID/status."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"no VmRSS for process {pid}")


class MemoryWatch:
    """RSS of some processes at the start of the measured flight (tracking + warm-up) and at its end, and a
    sample every ``every_s`` simulated seconds between, from the progress of the flight (phase, t_s)."""

    def __init__(self, pids: dict[str, int], warmup_s: float, every_s: float = 60.0) -> None:
        self.pids, self.warmup_s, self.every_s = pids, warmup_s, every_s
        self.fly_t0: float | None = None
        self.start: dict[str, float] | None = None
        self.end: dict[str, float] | None = None
        self.samples: list[dict[str, float]] = []
        self.rate: list[tuple[float, float]] = []  # (t_s, wall s) once a simulated minute
        self._next = math.inf

    def _sample(self, t_s: float) -> dict[str, float]:
        rec = {"t_s": round(t_s, 3), "wall_s": round(time.monotonic(), 3)}
        rec.update({name: round(rss_mb(pid), 3) for name, pid in self.pids.items()})
        rec.update({f"{name}_cpu_s": round(cpu_s(pid), 3) for name, pid in self.pids.items()})
        self.samples.append(rec)
        return rec

    def update(self, t_s: float, phase: str) -> None:
        """The flight's progress: vehicle time and phase."""
        if phase == "fly" and self.fly_t0 is None:
            self.fly_t0 = t_s
            self._next = t_s + self.warmup_s
        if self.fly_t0 is None or self.end is not None:
            return
        if phase != "fly":
            self.end = self._sample(t_s)
            return
        if t_s >= self._next:
            rec = self._sample(t_s)
            self.rate.append((t_s, time.monotonic()))
            if self.start is None:
                self.start = rec
            self._next = t_s + self.every_s

    def growth_mb(self) -> dict[str, float | None]:
        """End minus start RSS per process (MB; None if not measured)."""
        if self.start is None or self.end is None:
            return dict.fromkeys(self.pids)
        return {n: round(self.end[n] - self.start[n], 3) for n in self.pids}


def last_tlog_attitude_s(path: Path, tail_bytes: int = 1 << 18) -> float | None:
    """The vehicle time (s, time_boot_ms) of the last ATTITUDE in a .tlog (8-byte big-endian timestamp +
    MAVLink frame per record), read from its last ``tail_bytes`` only (an hour's tlog is hundreds of MB)."""
    size = path.stat().st_size
    with path.open("rb") as fh:
        fh.seek(max(0, size - tail_bytes))
        data = fh.read()
    last = None
    i = 0
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    while True:
        i = data.find(b"\xfd", i + 1)
        if i < 0 or i + 12 > len(data):
            break
        length = data[i + 1]
        frame = data[i:i + 12 + length]
        try:
            msgs = parser.parse_buffer(bytes(frame)) or []
        except Exception:  # noqa: BLE001 - a false start inside another frame
            msgs = []
        parser.buf, parser.buf_index = bytearray(), 0
        for m in msgs:
            if m.get_type() == "ATTITUDE":
                last = m.time_boot_ms * 1e-3
    return last


def timing_drift(windows: list[dict], compare: int) -> dict[str, Any]:
    """Median of the per-minute cycle p50 / p99 (us) over the first and last ``compare`` minutes."""
    if len(windows) < 2:
        return {"windows": len(windows)}
    k = max(1, min(compare, len(windows) // 2))
    first, last = windows[:k], windows[-k:]

    def med(ws: list[dict], key: str) -> float:
        return statistics.median(w[key] for w in ws)

    out: dict[str, Any] = {"windows": len(windows), "compared_minutes": k}
    for key in ("cycle_p50_us", "cycle_p99_us"):
        out[f"first_{key}"], out[f"last_{key}"] = round(med(first, key), 1), round(med(last, key), 1)
    out["p50_ratio"] = round(out["last_cycle_p50_us"] / out["first_cycle_p50_us"], 3)
    out["missed_first"] = sum(w["missed_deadlines"] for w in first)
    out["missed_last"] = sum(w["missed_deadlines"] for w in last)
    return out


def cpu_drift(samples: list[dict], names: list[str], compare: int) -> dict[str, Any]:
    """CPU seconds per simulated second of each process between consecutive samples (a simulated minute apart):
    the median over the first and the last ``compare`` intervals, and their ratio per process."""
    out: dict[str, Any] = {}
    for name in names:
        key = f"{name}_cpu_s"
        per = [(b[key] - a[key]) / (b["t_s"] - a["t_s"]) for a, b in zip(samples, samples[1:], strict=False)
               if key in a and key in b and b["t_s"] > a["t_s"] + 1.0]  # fmt: skip
        if len(per) < 2:
            continue
        k = max(1, min(compare, len(per) // 2))
        first, last = statistics.median(per[:k]), statistics.median(per[-k:])
        out[name] = {"first_cpu_per_sim_s": round(first, 4), "last_cpu_per_sim_s": round(last, 4),
                     "ratio": round(last / first, 3) if first > 0 else None}  # fmt: skip
    return out


def rate_drift(rate: list[tuple[float, float]], compare: int) -> dict[str, Any]:
    """Lockstep real-time factor (simulated s per wall s) per minute, first vs last ``compare`` minutes."""
    per = [(b[0] - a[0]) / (b[1] - a[1]) for a, b in zip(rate, rate[1:], strict=False) if b[1] > a[1]]
    if len(per) < 2:
        return {}
    k = max(1, min(compare, len(per) // 2))
    return {"first_realtime_factor": round(statistics.median(per[:k]), 3),
            "last_realtime_factor": round(statistics.median(per[-k:]), 3)}  # fmt: skip


def _offboard_args(duration_s: float, out: Path, rate_hz: float) -> list[str]:
    return ["--trajectory", "circle", "--duration", str(duration_s), "--rate", str(rate_hz), "--quiet",
            "--report", str(out / "report.json"), "--csv", str(out / "samples.csv")]  # fmt: skip


def soak_memory(duration_s: float, out: Path, warmup_s: float, rate_hz: float, every_s: float) -> dict[str, Any]:
    """The in-memory flight (this process): figures as :func:`soak_udp`'s."""
    from tools.sweep.memory_link import MemoryLink

    watch = MemoryWatch({"process": os.getpid()}, warmup_s, every_s)
    link = MemoryLink(["--seed", "1", "--noise-var", "0.0001"], _offboard_args(duration_s, out, rate_hz),
                      progress=lambda t, core: core.session is not None and watch.update(t, core.session.phase.value))
    flight = link.fly()
    return {"exit_code": flight.outcome.exit_code, "message": flight.outcome.message, "watch": watch,
            "report": flight.report}  # fmt: skip


def soak_udp(duration_s: float, out: Path, warmup_s: float, rate_hz: float, every_s: float) -> dict[str, Any]:
    """Two processes over loopback in lockstep; the vehicle logs to ``out``."""
    from sitl.testing import start

    vehicle = start(lockstep=True, seed=1, noise_var=0.0001, log_dir=out, log_path=out / "vehicle.log")
    try:
        cmd = [sys.executable, "-m", "offboard.cli", "--connect", vehicle.offboard_connect,
               *_offboard_args(duration_s, out, rate_hz), "--progress", "-"]  # fmt: skip
        with (out / "offboard.log").open("w") as err:
            proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True)
            watch = MemoryWatch({"vehicle": vehicle.proc.pid, "offboard": proc.pid}, warmup_s, every_s)
            assert proc.stdout is not None
            for line in proc.stdout:
                try:
                    rec = json.loads(line)
                except ValueError:
                    continue
                watch.update(float(rec["t_s"]), str(rec["phase"]))
            code = proc.wait()
    finally:
        vehicle.stop()
    report = json.loads((out / "report.json").read_text())
    logs: dict[str, Any] = {}
    with (out / "samples.csv").open() as fh:
        logs["offboard_csv_rows"] = sum(1 for _ in fh) - 1
    truth = sorted(out.glob("*.csv"))
    truth = [p for p in truth if p.name != "samples.csv"]
    if truth:
        with truth[-1].open() as fh:
            rows = fh.read().splitlines()
        logs["truth_csv_rows"] = len(rows) - 1
        logs["truth_csv_last_t_s"] = float(rows[-1].split(",")[0]) if len(rows) > 1 else None
    tlogs = sorted(out.glob("*.tlog"))
    if tlogs:
        logs["tlog_bytes"] = tlogs[-1].stat().st_size
        logs["tlog_last_attitude_s"] = last_tlog_attitude_s(tlogs[-1])
    return {"exit_code": code, "message": report["result"]["message"], "watch": watch, "report": report,
            "logs": logs}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.soak", description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=float(os.environ.get("QUAD_SOAK_S", DEFAULT_DURATION_S)),
                   help="simulated tracking seconds (default $QUAD_SOAK_S, else 3600)")
    p.add_argument("--link", choices=("udp", "memory"), default="udp", help="two processes (udp) or one (memory)")
    p.add_argument("--out", type=Path, default=None, help="folder for the logs and soak.json (default a new temp one)")
    p.add_argument("--rate", type=float, default=250.0, help="control rate and lockstep tick (Hz, default 250)")
    p.add_argument("--warmup", type=float, default=30.0, help="simulated s of tracking before the first RSS sample")
    p.add_argument("--max-growth-mb", type=float, default=10.0, help="allowed RSS growth per process (MB)")
    p.add_argument("--max-drift", type=float, default=1.5,
                   help="allowed last/first ratio of each process's CPU per simulated second")
    p.add_argument("--compare-min", type=int, default=10, help="minutes compared for the timing drift")
    p.add_argument("--sample-every", type=float, default=60.0,
                   help="simulated s between RSS / CPU samples (default 60: the 'minutes' above)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    out = args.out or Path(tempfile.mkdtemp(prefix="soak-"))
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    run = (soak_udp if args.link == "udp" else soak_memory)(args.duration, out, args.warmup, args.rate,
                                                            args.sample_every)
    watch: MemoryWatch = run["watch"]
    report = run["report"]
    lt = report.get("loop_timing", {})
    figures = {
        "link": args.link, "duration_s": args.duration, "rate_hz": args.rate, "wall_s": round(time.monotonic() - t0, 1),
        "exit_code": run["exit_code"], "message": run["message"],
        "rss_start_mb": watch.start, "rss_end_mb": watch.end, "rss_growth_mb": watch.growth_mb(),
        "rss_samples": watch.samples,
        "timing": {**timing_drift(lt.get("windows", []), args.compare_min), **rate_drift(watch.rate, args.compare_min),
                   "cycles": lt.get("cycles"), "cycle_p50_us": lt.get("cycle_p50_us"),
                   "cycle_p99_us": lt.get("cycle_p99_us"), "missed_deadlines": lt.get("missed_deadlines")},
        "cpu": cpu_drift(watch.samples, list(watch.pids), args.compare_min),
        "tracking_rmse": report.get("tracking_rmse"), "logs": run.get("logs", {}),
    }  # fmt: skip
    problems = []
    if run["exit_code"] != 0:
        problems.append(f"the flight failed: {run['message']}")
    for name, g in figures["rss_growth_mb"].items():
        if g is None or g >= args.max_growth_mb:
            problems.append(f"{name}: RSS grew {g} MB (limit {args.max_growth_mb:g})")
    if not figures["cpu"]:
        problems.append("too short to compare the CPU per simulated second (two minutes of tracking at least)")
    for name, c in figures["cpu"].items():
        if c["ratio"] is None or c["ratio"] > args.max_drift:
            problems.append(f"{name}: CPU per simulated second drifted x{c['ratio']} (limit {args.max_drift:g})")
    logs = figures["logs"]
    if args.link == "udp":
        end_t = watch.end["t_s"] if watch.end else math.nan
        if not logs.get("tlog_last_attitude_s", -1) >= end_t or not logs.get("truth_csv_last_t_s", -1) >= end_t:
            problems.append(f"logs end before the flight phase did (t = {end_t} s): {logs}")
        if logs.get("offboard_csv_rows", 0) < args.rate * args.duration * 0.99:
            problems.append(f"the offboard CSV has {logs.get('offboard_csv_rows')} rows for {args.duration:g} s")
    figures["problems"] = problems
    (out / "soak.json").write_text(json.dumps(figures, indent=2) + "\n")
    log.info("soak figures in %s: %s", out / "soak.json", json.dumps({k: figures[k] for k in
             ("rss_start_mb", "rss_end_mb", "rss_growth_mb", "cpu", "timing", "problems")}))  # fmt: skip
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
