"""quad-table2's setting flags reach every flight: ``--ekf-fuse`` (what the EKF fuses) and ``--hold`` (the
convergence hold before the transfer), as the quad-offboard flags of each task; left out, the flights are the
ones quad-table2 flew before the flags existed (same task keys: stored results stay valid)."""

from __future__ import annotations

import argparse

from tools.sweep.flights import offboard_args
from tools.table2 import table2_sweep


def _args(**kw) -> argparse.Namespace:
    base = dict(trajectory="circle", airframe="paper", duration=None, radius=None, period=None, altitude=None,
                variances=(0.0, 0.009), seeds=2, link="memory", ekf_fuse="config", hold=None)
    return argparse.Namespace(**{**base, **kw})


def test_ekf_fuse_and_hold_reach_every_flight() -> None:
    tasks = table2_sweep(_args(ekf_fuse="paper", hold=15.0)).tasks()
    assert len(tasks) == 2 * 2 * 2  # variances x estimators x seeds
    for t in tasks:
        argv = offboard_args(t)
        assert argv[argv.index("--ekf-fuse") + 1] == "paper" and float(argv[argv.index("--hold") + 1]) == 15.0


def test_without_the_flags_the_flights_are_unchanged() -> None:
    plain = table2_sweep(_args()).tasks()
    assert all(dict(t.options).keys() == {"noise_var", "estimator", "trajectory", "airframe"} for t in plain)
    assert all(t.value("ekf_fuse") == "config" and t.value("hold_s") == 0.5 for t in plain)
