"""PNG plots of a flight, like the paper's Figs. 4-6: position vs reference, attitude, tracking error.

Reads the offboard's per-sample CSV (``quad-offboard --csv``: t_s, ref_*, truth_*, est_* for x, y, z, roll,
pitch, yaw; NED metres and radians). Needs the optional ``plot`` extra (matplotlib); :func:`make_plots`
returns ``[]`` and says why when it is missing.
"""

from __future__ import annotations

import csv
import logging
import math
from pathlib import Path

log = logging.getLogger(__name__)

AXES = ("x", "y", "z", "roll", "pitch", "yaw")


def read_samples(path: Path) -> dict[str, list[float]]:
    """Columns of the samples CSV as lists (empty cells -> NaN)."""
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        return {}
    header, body = rows[0], rows[1:]
    cols: dict[str, list[float]] = {h: [] for h in header}
    for r in body:
        for h, c in zip(header, r, strict=False):
            cols[h].append(float(c) if c else math.nan)
    return cols


def have_matplotlib() -> bool:
    """True when matplotlib can be imported."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True


def make_plots(samples_csv: Path, out_dir: Path, title: str = "", report: dict | None = None) -> list[Path]:
    """Write position.png, attitude.png and tracking_error.png; returns the files written.

    With the offboard's ``report``, the plots cover the offboard flight (from the plan's start to the landing)
    and shade the scored tracking window.
    """
    if not have_matplotlib():
        log.warning("matplotlib is not installed: no plots (pip install -e '.[plot]')")
        return []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = read_samples(samples_csv)
    if not cols or not cols.get("t_s"):
        log.warning("%s has no samples: no plots", samples_csv)
        return []
    plan = (report or {}).get("plan") or {}
    phases = (report or {}).get("result", {}).get("phases", [])
    t_land = next((p["t_s"] for p in phases if p.get("phase") == "land"), math.inf)
    t_from = plan.get("t0_s", -math.inf)
    keep = [i for i, tt in enumerate(cols["t_s"]) if t_from <= tt <= t_land]
    if keep:
        cols = {k: [v[i] for i in keep] for k, v in cols.items()}
    track = (plan.get("track_start_s"), plan.get("track_end_s"))
    t = cols["t_s"]
    out: list[Path] = []

    def shade(ax) -> None:
        if track[0] is not None and track[1] is not None:
            ax.axvspan(track[0], track[1], color="C2", alpha=0.08, lw=0)
    names = {"x": "x north (m)", "y": "y east (m)", "z": "altitude -z (m)", "roll": "roll (rad)",
             "pitch": "pitch (rad)", "yaw": "yaw (rad)"}

    def series(kind: str, axis: str) -> list[float]:
        v = cols.get(f"{kind}_{axis}", [])
        return [-a for a in v] if axis == "z" else v

    for fname, axes, heading in (("position.png", AXES[:3], "Position against the reference (Fig. 4)"),
                                 ("attitude.png", AXES[3:], "Attitude (Figs. 5-6)")):
        fig, subplots = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
        for ax, a in zip(subplots, axes, strict=True):
            ax.plot(t, series("ref", a), "k--", lw=1.2, label="reference")
            ax.plot(t, series("truth", a), "C0", lw=1.0, label="vehicle (truth)")
            if any(not math.isnan(v) for v in series("est", a)):
                ax.plot(t, series("est", a), "C1", lw=0.8, alpha=0.8, label="estimate (EKF)")
            ax.set_ylabel(names[a])
            ax.grid(alpha=0.3)
            shade(ax)
        subplots[0].legend(loc="upper right", fontsize=8)
        subplots[-1].set_xlabel("time (s)")
        fig.suptitle(f"{heading}\n{title}", fontsize=10)
        fig.tight_layout()
        path = out_dir / fname
        fig.savefig(path, dpi=110)
        plt.close(fig)
        out.append(path)
    fig, ax = plt.subplots(figsize=(9, 4))
    for a in AXES[:3]:
        err = [tr - rf for tr, rf in zip(cols.get(f"truth_{a}", []), cols.get(f"ref_{a}", []), strict=False)]
        ax.plot(t[: len(err)], [e * 1000 for e in err], lw=0.9, label=f"{a} error")
    shade(ax)
    ax.set_xlabel("time (s)  (shaded: the scored tracking window)")
    ax.set_ylabel("tracking error (mm)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"Tracking error, truth minus reference\n{title}", fontsize=10)
    fig.tight_layout()
    path = out_dir / "tracking_error.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    out.append(path)
    return out
