"""Live progress of a flight as JSON lines, for dashboards (``quad-offboard --progress FILE|-``).

One line every ``every_s`` of vehicle time: phase, vehicle mode and armed state, estimate and reference
position, the tracking error against ground truth (scoring only: it never feeds back), the estimator's NIS,
loop timing, link counters and the traffic of strangers (:mod:`offboard.binding`). The writer only reads the
core; a failure to write never stops a flight.
"""

from __future__ import annotations

import json
import logging
import math
from typing import IO, Any

logger = logging.getLogger(__name__)


def _vec(v: Any) -> list[float] | None:
    try:
        return [float(x) for x in v]
    except (TypeError, ValueError):
        return None


class ProgressWriter:
    """Writes a progress line at most every ``every_s`` seconds of vehicle time.

    Args:
        stream: a text stream (line-buffered output is flushed after each line).
        every_s: vehicle-time interval between lines (s).
    """

    def __init__(self, stream: IO[str], every_s: float = 0.1) -> None:
        self.stream = stream
        self.every_s = every_s
        self._next_t = -math.inf
        self._broken = False

    def update(self, t_s: float, core: Any) -> None:
        """Called every control tick with the offboard core (:class:`offboard.core.OffboardCore`); writes when a
        line is due. Never raises."""
        if self._broken or t_s < self._next_t or core.session is None:
            return
        self._next_t = t_s + self.every_s
        try:
            self.stream.write(json.dumps(self.snapshot(t_s, core.session, core.timing, core.codec, core.binding),
                                         allow_nan=False, default=str) + "\n")
            self.stream.flush()
        except (OSError, ValueError) as exc:
            logger.warning("progress output stopped: %s", exc)
            self._broken = True

    @staticmethod
    def snapshot(t_s: float, session: Any, timing: Any, codec: Any, binding: Any) -> dict[str, Any]:
        """The progress record (finite numbers or None)."""
        rec: dict[str, Any] = {"t_s": round(t_s, 4), "phase": getattr(session.phase, "value", str(session.phase)),
                               "mode": session.vehicle.mode_name, "armed": bool(session.vehicle.armed)}
        est = None
        try:
            if session.estimator.ready():
                est = session.estimator.estimate(t_s)
        except Exception:  # the estimator's own tick reports its failures
            est = None
        rec["est_pos_ned_m"] = _vec(est.pos_ned_m) if est is not None else None
        rec["est_euler_rad"] = _vec(est.euler_rad) if est is not None else None
        ref = None
        if session.plan is not None and rec["phase"] in ("offboard", "fly"):  # the reference is flown only there
            try:
                ref = session.plan.sample(t_s)
            except Exception:
                ref = None
        rec["ref_pos_ned_m"] = _vec(ref.pos_ned_m) if ref is not None else None
        latest = session.scorer.latest_truth()
        rec["truth_pos_ned_m"] = _vec(latest[1][:3]) if latest is not None else None
        if rec["ref_pos_ned_m"] and rec["truth_pos_ned_m"]:
            rec["track_err_m"] = math.dist(rec["ref_pos_ned_m"], rec["truth_pos_ned_m"])
        stats = session.estimator.stats_dict()
        nis = stats.get("nis_mean", {})
        rec["nis"] = {k: v for k, v in nis.items() if isinstance(v, int | float) and math.isfinite(v)} \
            if isinstance(nis, dict) else {}
        cycles = list(timing.recent_us)
        if cycles:
            s = sorted(cycles)
            rec["cycle_p50_us"] = s[len(s) // 2]
            rec["cycle_p99_us"] = s[min(len(s) - 1, int(0.99 * len(s)))]
        rec["cycles"] = timing.cycles
        rec["missed_deadlines"] = timing.missed_deadlines
        st = codec.stats.as_dict()
        rec["link"] = {"messages_in": sum(st.get("messages_in", {}).values()),
                       "messages_out": sum(st.get("messages_out", {}).values()),
                       "parse_errors": st.get("parse_errors", 0), "gaps": st.get("gaps", 0)}
        rec["strangers"] = {"sources": len(binding.strangers), "messages": binding.stranger_messages()}
        rec["setpoints_sent"] = session.setpoints_sent
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in rec.items()}
