"""How to add a trajectory, a controller and an estimator: three worked examples, each plugged into the project's
registries and flown, and the contract tests every implementation (the project's and these) passes.

Selecting them: ``--trajectory NAME`` looks NAME up in ``offboard.trajectories.TRAJECTORIES`` (or reads a .csv),
``--controller NAME`` in ``offboard.controller.CONTROLLERS`` (plus ``px4``), ``--estimator NAME`` in
``offboard.estimation.ESTIMATORS``. Register yours before calling ``offboard.cli.main(argv)`` from your own
script (the choices are read from the registries then).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np
import pytest
import quad_plant
from scripted_vehicle import ScriptedVehicle, fly

from offboard import controller as controllers
from offboard import estimation, trajectories
from offboard.config import load_config
from offboard.controller import Command, Controller, Estimate
from offboard.core import OffboardCore, RunOptions
from offboard.estimation import Estimator
from offboard.link import Endpoint
from offboard.lqt import AttitudeLqt, Mixer
from offboard.nlqt import invert_thrust_attitude
from offboard.session import SessionSettings
from offboard.trajectories import Trajectory, TrajectoryBase, make_trajectory

CFG = load_config()
DM = CFG.design_model


# ------------------------------------------------------------------------------------------ a trajectory
@dataclass(frozen=True)
class Ellipse(TrajectoryBase):
    """An ellipse at constant altitude: x = a cos(w t), y = b sin(w t), z = -altitude (NED m), w = 2 pi / period.

    A trajectory gives its flat outputs [x, y, z, yaw] and their first three derivatives on [0, duration_s];
    TrajectoryBase adds sample(), the hold outside that range and closed_form() (None: the NLQT samples it).
    """

    a_m: float = 1.5
    b_m: float = 0.75
    period_s: float = 8.0
    altitude_m: float = 1.0
    duration_s: float = 16.0

    def flat_outputs(self, t: np.ndarray) -> np.ndarray:
        w = 2.0 * math.pi / self.period_s
        out = np.zeros((4, t.size, 4))  # (derivative order, time, [x, y, z, yaw])
        for k in range(4):  # the k-th derivative of cos and sin: w^k and a phase of k pi/2
            out[k, :, 0] = self.a_m * w**k * np.cos(w * t + k * math.pi / 2)
            out[k, :, 1] = self.b_m * w**k * np.sin(w * t + k * math.pi / 2)
        out[0, :, 2] = -self.altitude_m
        return out


def test_a_new_trajectory_is_selected_by_name_and_flown(monkeypatch):
    monkeypatch.setitem(trajectories.TRAJECTORIES, "ellipse",
                        lambda radius_m, period_s, altitude_m: Ellipse(altitude_m=altitude_m))  # fmt: skip
    ellipse = make_trajectory("ellipse", altitude_m=1.5)  # what --trajectory ellipse --altitude 1.5 builds
    assert isinstance(ellipse, Ellipse) and ellipse.altitude_m == 1.5
    check_trajectory_contract(ellipse)
    rmse = _closed_loop_rmse(ellipse, controllers.NlqtController(CFG), 8.0)
    assert rmse < 0.0055, rmse  # the paper's noise-free cell (docs/paper.md Table 2)


# ------------------------------------------------------------------------------------------ a controller
class PdController:
    """Position PD with acceleration feedforward -> thrust and attitude (exact inversion) -> the attitude LQT.

    A controller maps (time, estimate, reference) to a Command: thrust U1 (N), body torques (N m), desired
    attitude and rate; it must not raise for bad numbers (here: a hover command, flagged as a fallback).
    """

    def __init__(self, config, kp: float = 4.0, kd: float = 3.0) -> None:
        self.dm, self.kp, self.kd = config.design_model, kp, kd
        self.attitude, self.mixer = AttitudeLqt(config), Mixer(config.design_model)

    def update(self, t_s: float, estimate: Estimate, reference_trajectory: Trajectory) -> Command:
        if not estimate.is_finite():
            return Command.hover(t_s, self.dm)
        r = reference_trajectory.sample(t_s)
        acc = r.acc_ned_m_s2 + self.kp * (r.pos_ned_m - estimate.pos_ned_m) + self.kd * (r.vel_ned_m_s -
                                                                                         estimate.vel_ned_m_s)
        inv = invert_thrust_attitude(acc, r.yaw_rad, self.dm.mass_kg, self.dm.gravity_m_s2, math.radians(35))
        euler_d = (inv.phi_rad, inv.theta_rad, r.yaw_rad)
        att = self.attitude.torque(estimate.euler_rad, estimate.rate_frd_rad_s, euler_d, (0, 0, 0), (0, 0, 0))
        w = self.mixer.desaturate(inv.thrust_n, att.torque_frd_n_m)
        return Command(t_s, w.thrust_n, np.array(w.torque_frd_n_m), np.array(euler_d),
                       np.array(att.rate_d_frd_rad_s), saturated=w.saturated, tilt_clamped=inv.clamped)


def test_a_new_controller_is_selected_by_name_and_flies_the_whole_flight(monkeypatch):
    monkeypatch.setitem(controllers.CONTROLLERS, "pd", PdController)  # what --controller pd selects
    check_controller_contract(PdController(CFG))
    out = _fly_in_memory(SessionSettings(controller="pd", track_duration_s=5.0))
    assert out.exit_code == 0, out.message
    rmse = out.session.scores()["tracking_rmse"]
    # a PD lags the circle by its own dynamics; the NLQT's preview is what takes it below 5.5 mm
    assert rmse["x"] < 0.05 and rmse["y"] < 0.05, rmse


# ------------------------------------------------------------------------------------------ an estimator
class LowPassTelemetry:
    """A first-order low-pass of the telemetry (time constant tau_s), angles filtered on their wrapped
    difference. An estimator takes LOCAL_POSITION_NED / ATTITUDE samples (stamped, s) and gives an Estimate."""

    name = "lowpass"

    def __init__(self, config, tau_s: float = 0.01) -> None:
        self.tau_s, self.x, self.t_s = tau_s, {}, {}

    def _take(self, kind: str, t_s: float, *vectors) -> bool:
        v = np.concatenate([np.asarray(a, dtype=float).reshape(3) for a in vectors])
        if not (math.isfinite(t_s) and np.all(np.isfinite(v))) or t_s <= self.t_s.get(kind, -math.inf):
            return False  # bad or stale: keep the last good one
        old = self.x.get(kind)
        k = 1.0 if old is None else 1.0 - math.exp(-(t_s - self.t_s[kind]) / self.tau_s)
        d = v - (old if old is not None else 0.0)
        if kind == "attitude":
            d[:3] = (d[:3] + math.pi) % (2 * math.pi) - math.pi
        self.x[kind], self.t_s[kind] = (v if old is None else old + k * d), t_s
        return True

    def on_position(self, t_s, pos_ned_m, vel_ned_m_s):
        return self._take("position", t_s, pos_ned_m, vel_ned_m_s)

    def on_attitude(self, t_s, euler_rad, rate_frd_rad_s):
        return self._take("attitude", t_s, euler_rad, rate_frd_rad_s)

    def ready(self) -> bool:
        return len(self.x) == 2

    def estimate(self, t_s: float) -> Estimate:
        p, a = self.x["position"], self.x["attitude"]
        return Estimate(p[0:3].copy(), p[3:6].copy(), a[0:3].copy(), a[3:6].copy())

    def set_input(self, t_s, u, thrust_known=True, torques_known=True) -> None:
        pass  # a model-free estimator ignores the input

    def stats_dict(self) -> dict:
        return {"tau_s": self.tau_s}


def test_a_new_estimator_is_selected_by_name_and_flies_the_whole_flight(monkeypatch):
    monkeypatch.setitem(estimation.ESTIMATORS, "lowpass", LowPassTelemetry)  # what --estimator lowpass selects
    check_estimator_contract(LowPassTelemetry(CFG))
    out = _fly_in_memory(SessionSettings(track_duration_s=5.0), estimator="lowpass")
    assert out.exit_code == 0, out.message
    assert out.session.estimator.name == "lowpass"
    rmse = out.session.scores()["tracking_rmse"]
    lag_m = 2 * math.pi / 5.0 * 0.01  # on clean telemetry a low-pass only adds its lag: speed x tau
    assert rmse["x"] < lag_m and rmse["y"] < lag_m, rmse


# ------------------------------------------------------------------------------------------ the contracts
def check_trajectory_contract(tr: Trajectory) -> None:
    """Shapes, analytic derivatives (finite differences), the hold outside [0, duration], and a closed form (if
    any) equal to the samples where it is given."""
    assert isinstance(tr, Trajectory) and tr.duration_s > 0
    t = np.linspace(0.05, min(tr.duration_s, 30.0) - 0.05, 23)
    flat = tr.sample_flat_outputs(t)
    assert flat.shape == (4, t.size, 4) and np.all(np.isfinite(flat))
    ref = tr.sample(float(t[3]))
    np.testing.assert_allclose(ref.pos_ned_m, flat[0, 3, :3])
    np.testing.assert_allclose(ref.vel_ned_m_s, flat[1, 3, :3])
    h = 1e-5
    dp, dm = tr.sample_flat_outputs(t + h), tr.sample_flat_outputs(t - h)
    for k in range(2):
        np.testing.assert_allclose((dp[k, :, :3] - dm[k, :, :3]) / (2 * h), flat[k + 1, :, :3],
                                   atol=1e-4 * (1 + np.abs(flat[k + 1]).max()))  # fmt: skip
    if math.isfinite(tr.duration_s):
        after = tr.sample_flat_outputs(np.array([tr.duration_s + 1.0]))
        np.testing.assert_allclose(after[1:], 0.0)  # holds its end point
        assert tr.closed_form(tr.duration_s - 0.5, tr.duration_s + 0.5) is None
    form = tr.closed_form(0.0, min(tr.duration_s, 1.0))
    if form is not None:
        ts = np.linspace(0.0, min(tr.duration_s, 1.0), 11)
        np.testing.assert_allclose(form.flat(ts), tr.sample_flat_outputs(ts), rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("name", [*trajectories.TRAJECTORIES, "hold"])
def test_every_trajectory_keeps_the_contract(name):
    from offboard.plan import HoldReference

    check_trajectory_contract(HoldReference([1.0, 2.0, -3.0], 0.4) if name == "hold" else make_trajectory(name))


def check_controller_contract(ctl: Controller) -> None:
    """A command for a hovering estimate (finite, within the thrust the rotors make); a non-finite estimate
    gives a fallback, not an exception."""
    assert isinstance(ctl, Controller)
    hover = make_trajectory("hover")
    est = Estimate(np.array([0.0, 0.0, -1.0]), np.zeros(3), np.zeros(3), np.zeros(3))
    cmd = ctl.update(0.1, est, hover)
    assert isinstance(cmd, Command) and not cmd.fallback
    assert np.all(np.isfinite(cmd.u)) and 0.0 < cmd.thrust_n <= DM.thrust_max_n
    assert cmd.thrust_n == pytest.approx(DM.mass_kg * DM.gravity_m_s2, rel=0.05)  # on the reference: hover
    bad = Estimate(np.array([math.nan, 0.0, -1.0]), np.zeros(3), np.zeros(3), np.zeros(3))
    assert ctl.update(0.104, bad, hover).fallback


@pytest.mark.parametrize("name", list(controllers.CONTROLLERS))
def test_every_controller_keeps_the_contract(name):
    check_controller_contract(controllers.CONTROLLERS[name](CFG))


def check_estimator_contract(est: Estimator) -> None:
    """Not ready before position and attitude; then a finite (3,) x 4 estimate; bad or stale samples are not
    used and raise nothing; the input is taken; its statistics are JSON."""
    assert not est.ready()
    assert not est.on_position(0.0, [math.nan, 0.0, -1.0], [0.0, 0.0, 0.0])
    assert est.on_position(0.004, [0.1, 0.0, -1.0], [0.0, 0.0, 0.0])
    assert est.on_attitude(0.004, [0.0, 0.0, 0.1], [0.0, 0.0, 0.0])
    assert est.ready()
    assert not est.on_position(0.002, [5.0, 5.0, 5.0], [0.0, 0.0, 0.0])  # older than the last: not used
    est.set_input(0.004, [DM.mass_kg * DM.gravity_m_s2, 0.0, 0.0, 0.0], thrust_known=False)
    e = est.estimate(0.008)
    for v in (e.pos_ned_m, e.vel_ned_m_s, e.euler_rad, e.rate_frd_rad_s):
        assert np.shape(v) == (3,) and np.all(np.isfinite(v))
    assert abs(e.pos_ned_m[0] - 0.1) < 0.05 and abs(e.euler_rad[2] - 0.1) < 0.05
    json.dumps(est.stats_dict())


@pytest.mark.parametrize("name", list(estimation.ESTIMATORS))
def test_every_estimator_keeps_the_contract(name):
    check_estimator_contract(estimation.make_estimator(name, CFG))


# ------------------------------------------------------------------------------------------ helpers
def _closed_loop_rmse(traj: Trajectory, ctl: Controller, seconds: float) -> float:
    """Fly ``traj`` from its start with perfect state at 250 Hz on the tests' own plant; x/y RMSE after 1 s."""
    r0 = traj.sample(0.0)
    x = np.concatenate([r0.pos_ned_m, r0.vel_ned_m_s, np.zeros(6)])
    errs = []
    for k in range(int(round(seconds / 0.004))):
        t = k * 0.004
        cmd = ctl.update(t, Estimate(x[0:3], x[3:6], x[6:9], x[9:12]), traj)
        if t >= 1.0:
            errs.append(x[0:2] - traj.sample(t).pos_ned_m[0:2])
        for _ in range(4):
            x = quad_plant.rk4(DM, x, np.array(cmd.u), 0.001)
    return float(np.sqrt(np.mean(np.square(errs))))


def _fly_in_memory(settings: SessionSettings, estimator: str = "ekf"):
    core = OffboardCore(RunOptions(Endpoint("udpin", "0.0.0.0", 14540), CFG, make_trajectory("circle"), settings,
                                   estimator=estimator), cpu_clock=lambda: 0.0)  # fmt: skip
    fly(core, [ScriptedVehicle(DM)])
    return core.outcome()
