"""Closed-loop simulation of NlqtController on the S2 circle (the tests' own RK4 plant, tests/quad_plant.py;
no sitl import). Controller at 250 Hz, zero-order hold, plant RK4 with 1 ms steps.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest
import quad_plant

from offboard.config import load_config
from offboard.controller import Estimate, NlqtController
from offboard.ekf import QuadEkf
from offboard.trajectories import make_trajectory

logger = logging.getLogger(__name__)

CFG = load_config()
DM = CFG.design_model
CONTROL_DT_S = 1.0 / 250.0
SUBSTEPS = 4


def rk4(x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    return quad_plant.rk4(DM, x, u, dt)


def simulate(duration_s: float, noise_var: float = 0.0, use_ekf: bool = False, seed: int = 1) -> dict:
    """Fly S2; returns x, y RMSE (m) over t >= 1 s and flags. Noise on position and Euler angles only."""
    rng = np.random.default_rng(seed)
    traj = make_trajectory("S2")
    ctrl = NlqtController(CFG)
    ref0 = traj.sample(0.0)
    x = np.concatenate([ref0.pos_ned_m, ref0.vel_ned_m_s, np.zeros(6)])
    ekf = QuadEkf(CFG, x0=x, t0_s=0.0) if use_ekf else None
    sigma = math.sqrt(noise_var)
    errs, n_sat, n_fallback = [], 0, 0
    n = int(round(duration_s / CONTROL_DT_S))
    for k in range(n):
        t = k * CONTROL_DT_S
        pos_meas = x[0:3] + sigma * rng.standard_normal(3)
        eul_meas = x[6:9] + sigma * rng.standard_normal(3)
        if ekf is not None:
            ekf.update_position(t, pos_meas)
            ekf.update_attitude(t, eul_meas)
            est = ekf.estimate()
        else:  # raw measurements; velocity and rates perfect (a generous baseline)
            est = Estimate(pos_meas, x[3:6].copy(), eul_meas, x[9:12].copy())
        cmd = ctrl.update(t, est, traj)
        n_sat += cmd.saturated
        n_fallback += cmd.fallback
        if ekf is not None:
            ekf.predict_to(t, cmd.u)
        if t >= 1.0:
            errs.append(x[0:3] - traj.sample(t).pos_ned_m)
        for _ in range(SUBSTEPS):
            x = rk4(x, cmd.u, CONTROL_DT_S / SUBSTEPS)
    e = np.asarray(errs)
    rmse = np.sqrt(np.mean(e**2, axis=0))
    return {"rmse_m": rmse, "saturated": n_sat, "fallback": n_fallback, "ekf": ekf}


def test_s2_perfect_state_tracks_to_a_millimetre():
    """Given perfect state at 250 Hz, when flying S2 (r 1 m, 5 s, 1 m altitude), x/y RMSE after 1 s <= 1
    mm."""
    out = simulate(8.0)
    logger.info("S2 perfect state RMSE [x y z] = %s m", out["rmse_m"])
    assert out["fallback"] == 0
    assert out["rmse_m"][0] <= 1e-3 and out["rmse_m"][1] <= 1e-3, out["rmse_m"]
    assert out["rmse_m"][2] <= 1e-3, out["rmse_m"]


def test_s2_noisy_measurements_ekf_beats_raw():
    """Given variance 0.009 noise on position and angles at 250 Hz, the EKF loop has lower x/y RMSE than
    raw."""
    raw = simulate(6.0, noise_var=0.009, use_ekf=False)
    filt = simulate(6.0, noise_var=0.009, use_ekf=True)
    logger.info("S2 noisy: raw RMSE %s m, EKF RMSE %s m", raw["rmse_m"], filt["rmse_m"])
    assert np.all(np.isfinite(filt["rmse_m"]))
    assert filt["rmse_m"][0] < raw["rmse_m"][0]
    assert filt["rmse_m"][1] < raw["rmse_m"][1]
    assert filt["ekf"].stats.covariance_repairs == 0


if __name__ == "__main__":  # pragma: no cover - manual run prints the numbers
    logging.basicConfig(level=logging.INFO)
    for kw in ({}, {"noise_var": 0.009}, {"noise_var": 0.009, "use_ekf": True}):
        o = simulate(10.0, **kw)
        logging.info("%s rmse=%s sat=%d", kw, o["rmse_m"], o["saturated"])
    _ = pytest
