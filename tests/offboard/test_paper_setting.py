"""The paper's setting (position and attitude angles fused, both noisy): the EKF's process-noise design holds.

The design (offboard/config/paper_setting.toml, which --ekf-fuse paper uses; docs/results.md): the commanded
input reaches the vehicle ``input_delay_s`` after its tick; while it is known the model is trusted (Q a
conditioning floor), while the vehicle's own controller flies it is not (the unknown-input densities). References are
independent of the code: the paper's Table 2 cells, and the chi-square statistics of a consistent filter's
NIS and gate.

* default run: the delayed input, exactly (front-end vs a hand-driven filter), and a short in-memory flight at
  the paper's worst noise: the gate rejects about what a consistent filter's would, z is within the paper's
  cell (z needs no long convergence: the thrust is known and z is a double integrator);
* slow: two seeds of the full Table 2 flight at variance 0.009 with the convergence hold: x, y and z at or below
  the paper's cells (the default test above covers the same design in a cheap form).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from offboard.cli import PAPER_SETTING_CONFIG
from offboard.config import load_config
from offboard.ekf import QuadEkf
from offboard.estimation import EkfEstimator
from tools.sweep.memory_link import MemoryLink

CFG = load_config(PAPER_SETTING_CONFIG)
DM = CFG.design_model
HOVER = [DM.mass_kg * DM.gravity_m_s2, 0.0, 0.0, 0.0]
#: the paper's Table 2 at variance 0.009 (x, y, z in m; z printed 0.123, read 0.0123): docs/paper.md
PAPER_0009 = (0.0062, 0.0062, 0.0123)


def test_a_command_acts_input_delay_after_its_tick() -> None:
    """The front-end hands the filter a command input_delay_s after the tick that gave it: the same as a
    filter driven by hand with the old input up to t + delay and the new one after."""
    delay = 0.003
    cfg = dataclasses.replace(CFG, ekf=dataclasses.replace(CFG.ekf, input_delay_s=delay, fuse_velocity=False,
                                                           fuse_rates=False))  # fmt: skip
    est = EkfEstimator(cfg)
    est.on_position(0.0, [0.0, 0.0, -1.0], [0.0, 0.0, 0.0])
    est.on_attitude(0.0, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    kick = [HOVER[0] * 1.2, 0.01, -0.02, 0.003]
    est.set_input(0.0, HOVER)
    est.set_input(0.004, kick)
    got = est.estimate(0.008)

    ref = QuadEkf(cfg, x0=[0, 0, -1.0, 0, 0, 0, 0, 0, 0, 0, 0, 0], t0_s=0.0)
    ref.set_input_model(True, True)
    ref.predict_to(0.003, HOVER)
    ref.predict_to(0.004 + delay)
    ref.predict_to(0.008, kick)
    np.testing.assert_allclose(np.concatenate([got.pos_ned_m, got.vel_ned_m_s, got.euler_rad, got.rate_frd_rad_s]),
                               ref.x, rtol=0, atol=1e-15)  # fmt: skip
    assert got.rate_frd_rad_s[0] > 0.0 and got.vel_ned_m_s[2] < 0.0  # the kick acted (roll torque, more thrust)


def _flight(seed: int, duration_s: float, hold_s: float) -> dict:
    return MemoryLink(["--seed", str(seed), "--noise-var", "0.009"],
                      ["--quiet", "--ekf-fuse", "paper", "--trajectory", "circle", "--duration", str(duration_s),
                       "--hold", str(hold_s)]).fly().report  # fmt: skip


def test_short_flight_gate_and_z_in_the_papers_setting() -> None:
    """A 4 s S2 flight at variance 0.009, position and angles fused: over the whole flight (take-off, tracking,
    landing) the gate rejects about what it would of a consistent filter (the chi-square tail), the mean NIS of
    both blocks is near 3, and z is within the paper's cell."""
    report = _flight(seed=7, duration_s=4.0, hold_s=0.5)
    assert report["result"]["ok"], report["result"]
    est = report["estimator"]
    assert est["fused"] == {"position": True, "velocity": False, "attitude": True, "rate": False}
    n = sum(est["accepted"].values()) + est["gated"]
    p = CFG.ekf.gate_probability
    expected = (1.0 - p) * n  # a consistent filter's rejections, and a generous binomial margin
    assert est["gated"] <= expected + 6.0 * np.sqrt(expected * p) + 10, (est["gated"], n)
    for block in ("position", "attitude"):  # (3 for a consistent filter; a few % low for the angles' noise, which
        assert 2.7 < est["nis_mean"][block] < 3.3, (block, est["nis_mean"])  # the vehicle draws on the quaternion)
    assert est["covariance_repairs"] == 0 and est["covariance_capped"] == 0
    assert report["tracking_rmse"]["z"] <= PAPER_0009[2], report["tracking_rmse"]


@pytest.mark.slow  # ~1.5 min of CPU; the default test_short_flight_gate_and_z_in_the_papers_setting covers the design
@pytest.mark.parametrize("seed", [0, 1])
def test_table2_cell_0009_at_or_below_the_paper(seed: int) -> None:
    """Table 2's worst cell (variance 0.009, S2 15 s), position and angles fused, after the 15 s convergence hold
    of the README's command: x, y and z tracking RMSE at or below the paper's."""
    report = _flight(seed=seed, duration_s=15.0, hold_s=15.0)
    assert report["result"]["ok"], report["result"]
    rmse = report["tracking_rmse"]
    assert all(r <= p for r, p in zip((rmse["x"], rmse["y"], rmse["z"]), PAPER_0009, strict=True)), rmse
