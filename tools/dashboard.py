"""Live terminal dashboard of a flight (rich), or plain progress lines when there is no TTY.

It consumes the offboard's ``--progress`` JSON lines (see :mod:`offboard.progress`).
"""

from __future__ import annotations

import math
import sys
import time
from typing import IO, Any


def _fmt_vec(v: Any, scale: float = 1.0, digits: int = 3) -> str:
    if not v:
        return "-"
    return "(" + ", ".join(f"{x * scale:+.{digits}f}" for x in v) + ")"


class Dashboard:
    """Shows the latest progress record.

    Args:
        live: use a rich Live panel (a TTY); otherwise print a plain line every ``plain_every_s`` (vehicle s).
        out: where plain lines go.
    """

    def __init__(self, live: bool | None = None, out: IO[str] | None = None, plain_every_s: float = 1.0) -> None:
        self.out = out or sys.stdout
        self.live_mode = self.out.isatty() if live is None else live
        self.plain_every_s = plain_every_s
        self._next_plain = -math.inf
        self._live = None
        self._last: dict[str, Any] | None = None
        self._wall0 = time.monotonic()
        self._t0: float | None = None

    def __enter__(self) -> Dashboard:
        if self.live_mode:
            from rich.console import Console
            from rich.live import Live

            self._live = Live(self._render({}), console=Console(file=self.out), refresh_per_second=8)
            self._live.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._live is not None:
            self._live.__exit__(None, None, None)

    def update(self, rec: dict[str, Any]) -> None:
        """A new progress record."""
        self._last = rec
        if self._t0 is None:
            self._t0 = rec.get("t_s", 0.0)
        if self._live is not None:
            self._live.update(self._render(rec))
            return
        t = rec.get("t_s", 0.0)
        if t >= self._next_plain:
            self._next_plain = t + self.plain_every_s
            err = rec.get("track_err_m")
            err_s = f"{err * 1000:7.1f} mm" if isinstance(err, int | float) else "      -"
            strangers = (rec.get("strangers") or {}).get("messages", 0)
            print(f"t={t:6.2f}s phase={rec.get('phase', '?'):<9} mode={rec.get('mode', '?'):<13} "
                  f"armed={'yes' if rec.get('armed') else 'no ':<3} pos={_fmt_vec(rec.get('est_pos_ned_m'))} "
                  f"err={err_s} missed={rec.get('missed_deadlines', 0)} ignored={strangers}", file=self.out,
                  flush=True)  # fmt: skip

    def _render(self, rec: dict[str, Any]):
        from rich.table import Table

        table = Table(title="quad-fly: NLQT/LQT + EKF over MAVLink", show_header=False, min_width=72)
        table.add_column("what", style="bold")
        table.add_column("value")
        t = rec.get("t_s")
        wall = time.monotonic() - self._wall0
        table.add_row("vehicle time", "-" if t is None else f"{t:.2f} s  (wall {wall:.1f} s)")
        table.add_row("phase / mode", f"{rec.get('phase', '-')} / {rec.get('mode', '-')}")
        table.add_row("armed", "yes" if rec.get("armed") else "no")
        table.add_row("estimate pos NED (m)", _fmt_vec(rec.get("est_pos_ned_m")))
        table.add_row("reference pos NED (m)", _fmt_vec(rec.get("ref_pos_ned_m")))
        err = rec.get("track_err_m")
        table.add_row("tracking error (truth)", "-" if err is None else f"{err * 1000:.2f} mm")
        nis = rec.get("nis") or {}
        table.add_row("EKF NIS (mean)", ", ".join(f"{k} {v:.2f}" for k, v in nis.items()) or "-")
        p50, p99 = rec.get("cycle_p50_us"), rec.get("cycle_p99_us")
        cycles = rec.get("cycles", 0)
        rate = "-"
        if t is not None and self._t0 is not None and t > self._t0:
            rate = f"{cycles / max(t, 1e-9):.0f} Hz"
        table.add_row("control loop", f"{rate}, cycle p50 {p50 or 0:.0f} us, p99 {p99 or 0:.0f} us, "
                                      f"missed deadlines {rec.get('missed_deadlines', 0)}")
        link = rec.get("link") or {}
        table.add_row("link", f"in {link.get('messages_in', 0)} msgs, out {link.get('messages_out', 0)} msgs, "
                              f"gaps {link.get('gaps', 0)}, parse errors {link.get('parse_errors', 0)}")
        strangers = rec.get("strangers") or {}
        table.add_row("ignored (not our vehicle)", f"{strangers.get('messages', 0)} msgs from "
                                                   f"{strangers.get('sources', 0)} sources")  # fmt: skip
        return table
