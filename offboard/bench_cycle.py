"""Micro-benchmark of one offboard control cycle (no sockets): ``python -m offboard.bench_cycle``.

One cycle = what a lockstep tick does with --estimator ekf --output actuators: EKF predict + position(+velocity)
update + attitude(+rate) update (:class:`offboard.estimation.EkfEstimator`), NLQT + attitude LQT
(:class:`offboard.controller.NlqtController`), actuator normalisation and SET_ACTUATOR_CONTROL_TARGET
encoding (pack to bytes). The measurements are synthetic (a noisy S2 circle) so the filter does real work.
The garbage collector is set as ``quad-offboard`` sets it for a flight (:func:`offboard.flight.control_loop_gc`).
Prints the median / p99 cycle time in microseconds and the split by stage.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from offboard import messages as msgs
from offboard.config import load_config
from offboard.controller import NlqtController
from offboard.ekf_model import discrete_step
from offboard.estimation import EkfEstimator
from offboard.flight import control_loop_gc
from offboard.link import MavCodec
from offboard.plan import FlightPlan
from offboard.trajectories import make_trajectory


def run(cycles: int = 5000, fuse_rates: bool = True, seed: int = 0) -> dict[str, float]:
    """Time ``cycles`` control cycles; returns {'median_us', 'p99_us', stage medians...}."""
    with control_loop_gc():
        return _run(cycles, fuse_rates, seed)


def _run(cycles: int, fuse_rates: bool, seed: int) -> dict[str, float]:
    cfg = load_config()
    traj = make_trajectory("circle", None, None, None)
    plan = FlightPlan(traj, 0.0, traj.sample(0.0).pos_ned_m, 0.0, 15.0, hold_s=0.0)
    est = EkfEstimator(cfg, fuse_rates=fuse_rates, fuse_velocity=fuse_rates)
    ctl = NlqtController(cfg)
    codec = MavCodec()
    scale = msgs.ActuatorScale(4 * cfg.design_model.thrust_coeff_n_s2 * 1200.0**2, (0.65, 0.65, 0.4))
    rng = np.random.default_rng(seed)
    sp, sa = math.sqrt(0.009), math.sqrt(0.009)
    sv = sg = 1e-3
    dt = 0.004
    stage = {"ekf": [], "control": [], "encode": [], "total": []}
    noise = rng.standard_normal((cycles + 1, 12)).tolist()
    warm = 200
    # plant: the design model itself (closed loop, so the filter and controller see a flying vehicle)
    x = np.zeros(12)
    x[0:3] = traj.sample(0.0).pos_ned_m
    u = np.array([cfg.design_model.mass_kg * cfg.design_model.gravity_m_s2, 0.0, 0.0, 0.0])
    for k in range(cycles + warm):
        t = k * dt
        n = noise[k % cycles]
        xs = x.tolist()
        pos = [xs[i] + sp * n[i] for i in range(3)]
        vel = [xs[3 + i] + sv * n[3 + i] for i in range(3)]
        eul = [xs[6 + i] + sa * n[6 + i] for i in range(3)]
        rates = [xs[9 + i] + sg * n[9 + i] for i in range(3)]
        c0 = time.perf_counter()
        est.on_position(t, pos, vel)
        est.on_attitude(t, eul, rates)
        e = est.estimate(t)
        c1 = time.perf_counter()
        cmd = ctl.update(t, e, plan)
        est.set_input(t, cmd.u)
        c2 = time.perf_counter()
        controls, _ = scale.normalise(cmd.thrust_n, cmd.torque_frd_n_m)
        codec.encode([msgs.actuator_target(codec.mav, 1, t, controls)])
        c3 = time.perf_counter()
        u = cmd.u
        x, _ = discrete_step(x, u, dt, cfg.design_model)
        if k >= warm:
            stage["ekf"].append(c1 - c0)
            stage["control"].append(c2 - c1)
            stage["encode"].append(c3 - c2)
            stage["total"].append(c3 - c0)
    tot = np.asarray(stage["total"]) * 1e6
    out = {"median_us": float(np.median(tot)), "p99_us": float(np.percentile(tot, 99))}
    s = est.ekf.stats if est.ekf is not None else None
    if s is not None:
        out["gated"] = float(s.gated)
        out["repairs"] = float(s.covariance_repairs)
    for k in ("ekf", "control", "encode"):
        out[f"{k}_median_us"] = float(np.median(stage[k]) * 1e6)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cycles", type=int, default=5000)
    p.add_argument("--no-rates", action="store_true", help="fuse position/angles only (the paper's setting)")
    p.add_argument("--repeat", type=int, default=3, help="runs; the best median is reported too")
    a = p.parse_args()
    res = []
    for i in range(a.repeat):
        res.append(run(a.cycles, not a.no_rates, seed=i))
        print(f"run {i}: " + ", ".join(f"{k} {v:.1f}" for k, v in res[-1].items()))
    best = min(res, key=lambda r: r["median_us"])
    print(f"best median {best['median_us']:.1f} us, p99 {best['p99_us']:.1f} us")


if __name__ == "__main__":
    main()
