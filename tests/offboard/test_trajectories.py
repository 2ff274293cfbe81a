"""Trajectories: contract, analytic derivatives vs finite differences, start-on-trajectory, CSV errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from offboard.trajectories import (
    CircleTrajectory,
    Reference,
    Trajectory,
    TrajectoryError,
    make_trajectory,
)

SMOOTH = ["S2", "S3", "S4", "S5", "hover"]


@pytest.mark.parametrize("name", ["S1", *SMOOTH])
def test_contract(name: str) -> None:
    tr = make_trajectory(name)
    assert isinstance(tr, Trajectory)
    assert tr.duration_s > 0
    ref = tr.sample(0.7)
    assert isinstance(ref, Reference)
    for v in (ref.pos_ned_m, ref.vel_ned_m_s, ref.acc_ned_m_s2, ref.jerk_ned_m_s3):
        assert v.shape == (3,) and np.all(np.isfinite(v))
    flat = tr.sample_flat_outputs(np.array([0.1, 0.7, 2.0]))
    assert flat.shape == (4, 3, 4)
    np.testing.assert_allclose(flat[0, 1, :3], ref.pos_ned_m)
    assert math.isclose(flat[0, 1, 3], ref.yaw_rad)


@pytest.mark.parametrize("name", SMOOTH)
def test_derivatives_match_finite_differences(name: str) -> None:
    tr = make_trajectory(name)
    t = np.linspace(0.05, tr.duration_s - 0.05, 37)
    h = 1e-5
    d, dp, dm = tr.sample_flat_outputs(t), tr.sample_flat_outputs(t + h), tr.sample_flat_outputs(t - h)
    for k in range(3):
        np.testing.assert_allclose(
            (dp[k] - dm[k]) / (2 * h), d[k + 1], atol=1e-5 * (1 + np.abs(d[k + 1]).max())
        )


def test_references_are_the_documented_shapes() -> None:
    s2 = make_trajectory("S2")
    t = np.linspace(0, 15, 200)
    p = s2.sample_flat_outputs(t)[0]
    np.testing.assert_allclose(np.hypot(p[:, 0], p[:, 1]), 1.0)
    np.testing.assert_allclose(p[:, 2], -1.0)
    assert math.isclose(s2.duration_s, 15.0)
    s3 = make_trajectory("S3").sample_flat_outputs(t)
    np.testing.assert_allclose(s3[1, :, 2], -0.1)  # climbing 0.1 m/s (NED z decreasing)
    s4 = make_trajectory("S4").sample_flat_outputs(t)[0]
    w = 2 * math.pi / 8
    np.testing.assert_allclose(s4[:, 0], np.sin(w * t), atol=1e-12)
    np.testing.assert_allclose(s4[:, 1], 0.5 * np.sin(2 * w * t), atol=1e-12)
    s5 = make_trajectory("S5").sample_flat_outputs(t)[0]
    np.testing.assert_allclose(np.hypot(s5[:, 0], s5[:, 1]), 2.0)
    s1 = make_trajectory("S1")
    np.testing.assert_allclose(s1.sample(0.99).pos_ned_m, [0, 0, -1])
    np.testing.assert_allclose(s1.sample(1.0).pos_ned_m, [1, 1, -2])
    c = make_trajectory("circle", radius_m=0.5, period_s=10.0, altitude_m=3.0)
    assert isinstance(c, CircleTrajectory) and c.radius_m == 0.5 and c.period_s == 10.0
    np.testing.assert_allclose(c.sample(0).pos_ned_m, [0.5, 0, -3.0])


@pytest.mark.parametrize("name", SMOOTH)
def test_starts_on_the_trajectory(name: str) -> None:
    """The t = 0 sample lies on the path with the path's own velocity (no jump when starting there)."""
    tr = make_trajectory(name)
    r0, h = tr.sample(0.0), 1e-4
    np.testing.assert_allclose((tr.sample(h).pos_ned_m - r0.pos_ned_m) / h, r0.vel_ned_m_s, atol=1e-3)
    # before t = 0 the reference holds the start point
    np.testing.assert_allclose(tr.sample(-1.0).pos_ned_m, r0.pos_ned_m)
    np.testing.assert_allclose(tr.sample(-1.0).vel_ned_m_s, 0.0)


def test_unknown_name_and_bad_parameters() -> None:
    with pytest.raises(TrajectoryError, match="unknown trajectory"):
        make_trajectory("S9")
    with pytest.raises(TrajectoryError, match="radius_m"):
        make_trajectory("S2", radius_m=-1.0)
    with pytest.raises(TrajectoryError, match="period_s"):
        make_trajectory("S2", period_s=0.0)
    with pytest.raises(TrajectoryError, match="finite"):
        make_trajectory("S2", altitude_m=math.nan)


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "traj.csv"
    p.write_text(text)
    return p


def test_csv_trajectory(tmp_path: Path) -> None:
    rows = ["t,x,y,z,yaw"] + [
        f"{t:.2f},{math.cos(t)},{math.sin(t)},-1.0,{0.1 * t}" for t in np.arange(0.0, 6.01, 0.25)
    ]
    tr = make_trajectory(str(_write(tmp_path, "\n".join(rows) + "\n")))
    assert isinstance(tr, Trajectory) and math.isclose(tr.duration_s, 6.0)
    ref = tr.sample(3.1)
    np.testing.assert_allclose(ref.pos_ned_m, [math.cos(3.1), math.sin(3.1), -1.0], atol=2e-3)
    np.testing.assert_allclose(ref.vel_ned_m_s, [-math.sin(3.1), math.cos(3.1), 0.0], atol=2e-2)
    assert math.isclose(ref.yaw_rad, 0.31, abs_tol=1e-3) and math.isclose(
        ref.yaw_rate_rad_s, 0.1, abs_tol=1e-3
    )
    t = np.linspace(0.1, 5.9, 23)
    h = 1e-5
    d, dp, dm = tr.sample_flat_outputs(t), tr.sample_flat_outputs(t + h), tr.sample_flat_outputs(t - h)
    np.testing.assert_allclose((dp[0] - dm[0]) / (2 * h), d[1], atol=1e-5)
    np.testing.assert_allclose((dp[1] - dm[1]) / (2 * h), d[2], atol=1e-4)


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        ("", r":1: empty file"),
        ("0,0,0,-1,0\n1,0,0,-1,0\n", r":1: header"),
        ("t,x,y,z\n0,0,0,-1\n", r":1: header"),
        ("t,x,y,z,yaw\n0,0,0,-1,0\n1,0,abc,-1,0\n", r":3: y = 'abc' is not a number"),
        ("t,x,y,z,yaw\n0,0,0,-1,0\n1,0,nan,-1,0\n", r":3: y = 'nan' is not finite"),
        ("t,x,y,z,yaw\n0,0,0,-1,0\n1,0,0,-1,0\n1,0,0,-1,0\n", r":4: t = 1.0 is not strictly greater"),
        ("t,x,y,z,yaw\n0,0,0,-1,0\n1,0,0,-1\n", r":3: expected 5 values, found 4"),
        ("t,x,y,z,yaw\n0,0,0,-1,0\n", r"need at least 2 data rows"),
        ("t,x,y,z,yaw\n-1,0,0,-1,0\n1,0,0,-1,0\n", r":2: t = -1.0 must be >= 0"),
    ],
)
def test_csv_errors_name_file_line_and_problem(tmp_path: Path, text: str, pattern: str) -> None:
    p = _write(tmp_path, text)
    with pytest.raises(TrajectoryError, match=pattern) as info:
        make_trajectory(str(p))
    assert str(p) in str(info.value)


def test_csv_missing_file(tmp_path: Path) -> None:
    with pytest.raises(TrajectoryError, match="cannot read"):
        make_trajectory(str(tmp_path / "nope.csv"))
