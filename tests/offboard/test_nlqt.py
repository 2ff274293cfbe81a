"""NLQT: closed-form Riccati, receding-horizon feedforward vs the exact steady-state LQT, inversion."""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from offboard.config import load_config
from offboard.nlqt import (
    NlqtTranslation,
    feedforward_weights,
    invert_thrust_attitude,
    lqt_gain_2x2,
    riccati_2x2,
)

CFG = load_config()
A = np.array([[0.0, 1.0], [0.0, 0.0]])


@settings(max_examples=200, deadline=None)
@given(
    b=st.floats(1e-3, 1e3).flatmap(lambda m: st.sampled_from([m, -m])),
    q=st.floats(1e-3, 1e6),
    r=st.floats(1e-3, 1e3),
)
def test_closed_form_riccati_matches_scipy(b: float, q: float, r: float) -> None:
    B = np.array([[0.0], [b]])
    S_ref = scipy.linalg.solve_continuous_are(A, B, np.diag([q, 0.0]), np.array([[r]]))
    S = riccati_2x2(q, r, b)
    np.testing.assert_allclose(S, S_ref, rtol=1e-6, atol=1e-9 * np.abs(S_ref).max())
    K_ref = (B.T @ S_ref / r)[0]
    np.testing.assert_allclose(lqt_gain_2x2(q, r, b), K_ref, rtol=1e-6)
    # closed loop: wn^4 = b^2 q / r, zeta = 1/sqrt(2)
    eig = np.linalg.eigvals(A - B @ K_ref[None, :])
    wn = (b * b * q / r) ** 0.25
    np.testing.assert_allclose(np.abs(eig), [wn, wn], rtol=1e-6)
    np.testing.assert_allclose(-eig.real / np.abs(eig), [2**-0.5] * 2, rtol=1e-6)


class _SineX:
    """x = amp sin(w t); y = 0; z = z0. Implements the Trajectory protocol (no closed form: sampled)."""

    def __init__(self, amp: float, w: float, z0: float = -1.0) -> None:
        self.amp, self.w, self.z0, self.duration_s = amp, w, z0, 1e9

    def sample_flat_outputs(self, t_s):
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        out = np.zeros((4, t.size, 4))
        for k in range(4):
            out[k, :, 0] = self.amp * self.w**k * np.sin(self.w * t + k * math.pi / 2)
        out[0, :, 2] = self.z0
        return out

    def sample(self, t_s):  # pragma: no cover - unused here
        raise NotImplementedError

    def closed_form(self, t_lo_s, t_hi_s):
        return None


def _exact_ff_sine(q: float, r: float, b: float, w: float, t: float) -> float:
    """Infinite-horizon eq 21 for r = sin(w t): v = Im(-(A_cl^T + j w I)^-1 C^T Q e^{j w t}); returns (b/r)
    v_2."""
    k1, k2 = lqt_gain_2x2(q, r, b)
    Acl = np.array([[0.0, 1.0], [-b * k1, -b * k2]])
    v = -np.linalg.solve(Acl.T + 1j * w * np.eye(2), np.array([q, 0.0])) * np.exp(1j * w * t)
    return float((b / r) * v[1].imag)


def test_feedforward_constant_reference_is_exact() -> None:
    for b in (1.0, -1.9, 0.4):
        alpha, beta = feedforward_weights(1e4, 1.0, b, 1.5, 30)
        assert math.isclose(alpha.sum(), math.copysign(100.0, b), rel_tol=1e-9)  # u_ff = k1 r: zero error
        assert abs(beta.sum()) < 1.0  # velocity weights only shape the preview


def test_feedforward_matches_exact_steady_state_sinusoid() -> None:
    """Receding-horizon FIR (T = 1.5 s) equals the infinite-horizon eq-21 solution for a sinusoid."""
    nl = NlqtTranslation(CFG)
    q, r = CFG.nlqt.q_x, CFG.nlqt.r_x
    for w in (0.5, 2 * math.pi / 5, 3.0):
        traj = _SineX(1.0, w)
        for t in (0.3, 2.0, 7.1):
            ff = nl.feedforward(t, traj, 1.0 / CFG.design_model.mass_kg).values
            exact = _exact_ff_sine(q, r, 1.0, w, t)
            assert abs(ff[0][0] - exact) < 1e-4 * 100.0, (w, t, ff[0][0], exact)
            # derivative rows: same filter on the derivative of the reference
            assert abs(ff[1][0] - w * _exact_ff_sine(q, r, 1.0, w, t + math.pi / (2 * w))) < 1e-4 * 100 * w


def test_lqt_closed_loop_sinusoid_response_is_the_transfer_function() -> None:
    """Double integrator under eq 22 with the FIR feedforward: steady-state y = H(jw) r with
    H(s) = (q/r) T(s) T(-s), T = C (sI - A_cl)^-1 B, which for this plant is real: H(jw) = wn^4/(wn^4 +
    w^4)."""
    q, r = 1.0, 1.0  # wn = 1 rad/s, so the attenuation is visible; horizon 10 s >> 1/(zeta wn)
    nl_cfg = CFG.nlqt.__class__(
        **{**CFG.nlqt.__dict__, "q_x": q, "r_x": r, "horizon_s": 10.0, "horizon_nodes": 100}
    )
    nl = NlqtTranslation(CFG.__class__(**{**CFG.__dict__, "nlqt": nl_cfg}))
    k1, k2 = lqt_gain_2x2(q, r, 1.0)
    w, amp = 1.3, 1.0
    traj = _SineX(amp, w)

    def f(t: float, x: np.ndarray) -> np.ndarray:
        uff = nl.feedforward(t, traj, 1.0).values[0][0]
        return np.array([x[1], -k1 * x[0] - k2 * x[1] + uff])

    dt, x, t = 0.01, np.zeros(2), 0.0
    ys, ts = [], []
    while t < 40.0:
        s1 = f(t, x)
        s2 = f(t + dt / 2, x + dt / 2 * s1)
        s3 = f(t + dt / 2, x + dt / 2 * s2)
        s4 = f(t + dt, x + dt * s3)
        x = x + dt / 6 * (s1 + 2 * s2 + 2 * s3 + s4)
        t += dt
        if t > 25.0:
            ys.append(x[0])
            ts.append(t)
    H = 1.0 / (1.0 + w**4)  # wn = 1
    expected = H * amp * np.sin(w * np.asarray(ts))
    err = np.max(np.abs(np.asarray(ys) - expected))
    assert err < 2e-3 * amp, err
    # and the answer is not trivially the reference: attenuation 1/(1 + w^4) = 0.26 here
    assert np.max(np.abs(np.asarray(ys) - amp * np.sin(w * np.asarray(ts)))) > 0.5 * amp


@settings(max_examples=300, deadline=None)
@given(ax=st.floats(-4, 4), ay=st.floats(-4, 4), az=st.floats(-5, 5), yaw=st.floats(-math.pi, math.pi))
def test_inversion_round_trip(ax: float, ay: float, az: float, yaw: float) -> None:
    """a_cmd -> (U1, phi, theta) -> plant translational equations gives back a_cmd (when not clamped)."""
    m, g = CFG.design_model.mass_kg, CFG.design_model.gravity_m_s2
    inv = invert_thrust_attitude((ax, ay, az), yaw, m, g, math.radians(80), 0.5)
    if inv.clamped:
        return
    phi, th, psi = inv.phi_rad, inv.theta_rad, yaw
    k = inv.thrust_n / m
    xdd = -(math.cos(psi) * math.sin(th) * math.cos(phi) + math.sin(psi) * math.sin(phi)) * k
    ydd = -(math.sin(psi) * math.sin(th) * math.cos(phi) - math.cos(psi) * math.sin(phi)) * k
    zdd = g - math.cos(th) * math.cos(phi) * k
    np.testing.assert_allclose([xdd, ydd, zdd], [ax, ay, az], atol=1e-9)


def test_inversion_clamps_tilt_and_upward_thrust() -> None:
    m, g = CFG.design_model.mass_kg, CFG.design_model.gravity_m_s2
    inv = invert_thrust_attitude((20.0, 0.0, 0.0), 0.0, m, g, math.radians(30), 1.0)
    assert inv.clamped and math.isclose(abs(inv.theta_rad), math.radians(30), rel_tol=1e-9)
    inv = invert_thrust_attitude((0.0, 0.0, 30.0), 0.0, m, g, math.radians(30), 1.0)  # free fall and more
    assert inv.clamped and math.isclose(inv.thrust_n, m * 1.0)
    assert not invert_thrust_attitude((0.0, 0.0, 0.0), 0.3, m, g, 0.5, 1.0).clamped


def test_hover_on_reference_gives_hover_thrust_level_attitude() -> None:
    from offboard.trajectories import make_trajectory

    nl = NlqtTranslation(CFG)
    out = nl.step(0.5, np.array([0.0, 0.0, -1.0]), np.zeros(3), np.zeros(3), make_trajectory("hover"))
    m, g = CFG.design_model.mass_kg, CFG.design_model.gravity_m_s2
    assert math.isclose(out.thrust_n, m * g, rel_tol=1e-9)
    np.testing.assert_allclose(out.euler_d_rad, 0.0, atol=1e-12)
    np.testing.assert_allclose(out.euler_rate_d_rad_s, 0.0, atol=1e-6)


class _SampledOnly:
    """A reference without a closed form: forces the NLQT's sampled (FIR) path."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.duration_s = inner.duration_s

    def sample_flat_outputs(self, t):
        return self.inner.sample_flat_outputs(t)

    def sample(self, t):
        return self.inner.sample(t)

    def closed_form(self, t_lo_s, t_hi_s):
        return None


def _assert_same_step(a, b) -> None:
    assert math.isclose(a.thrust_n, b.thrust_n, rel_tol=1e-12, abs_tol=1e-12)
    np.testing.assert_allclose(a.acc_cmd_ned_m_s2, b.acc_cmd_ned_m_s2, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(a.euler_d_rad, b.euler_d_rad, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(a.euler_rate_d_rad_s, b.euler_rate_d_rad_s, atol=1e-8)
    # (a central second difference with h = 1e-3: rounding of 1e-16 becomes ~1e-10)
    np.testing.assert_allclose(a.euler_acc_d_rad_s2, b.euler_acc_d_rad_s2, atol=1e-8)
    np.testing.assert_allclose(a.reference_flat, b.reference_flat, rtol=1e-12, atol=1e-12)


def test_closed_form_feedforward_equals_the_sampled_fir() -> None:
    """The closed-form path (circle, helix, fast circle, figure eight, hover, flight plans over each, with a 2 pi
    yaw offset and a track longer than the trajectory, the plans' holds before the transfer and after the stop,
    the hold reference) gives the same step as sampling the horizon and
    applying the FIR, across segment joins and trajectory ends where it falls back to sampling, at tilted
    attitudes (the z filter blends its |b_z| grid), with ONE controller switching between all the references
    (its cached forms must follow)."""
    from offboard.plan import FlightPlan, HoldReference, with_duration
    from offboard.trajectories import make_trajectory

    fast, sampled = NlqtTranslation(CFG), NlqtTranslation(CFG)
    horizon = fast.horizon_times_s[-1]
    used_closed_form = 0
    for name in ("circle", "helix", "S5", "figure8", "hover"):
        traj = make_trajectory(name)
        refs = (
            traj,
            FlightPlan(traj, 0.3, traj.sample(0.0).pos_ned_m + 0.1, 0.2, 10.0),
            FlightPlan(with_duration(traj, 6.0), 0.3, traj.sample(0.0).pos_ned_m, 2.0 * math.pi + 0.2, 7.5),
            FlightPlan(traj, 0.3, traj.sample(0.0).pos_ned_m - 0.2, -0.3, 4.0, hold_s=3.0),  # long holds
            HoldReference([1.0, 2.0, -3.0], 0.4),
        )
        for t in np.linspace(0.0, 25.0, 101):
            eul = np.array([0.3 * math.sin(t), 0.2 * math.cos(1.3 * t), 0.3])
            pos, vel = np.array([0.1, 0.2, -1.0]), np.array([0.3, 0.1, -0.2])
            for ref in refs:
                used_closed_form += ref.closed_form(t, t + horizon) is not None
                a = fast.step(t, pos, vel, eul, ref)
                _assert_same_step(a, sampled.step(t, pos, vel, eul, _SampledOnly(ref)))
    assert used_closed_form > 1250  # most steps (of 2525) took the closed form (the rest: joins, ends, the step)


def test_closed_form_stops_exactly_where_the_trajectory_ends() -> None:
    """A plan whose track starts at an awkward time: t_track_start + duration rounds up past the trajectory's
    own end. A horizon ending on that rounded time is past the trajectory's end (it holds there), so the
    closed form must not be used, not even re-used from the step before."""
    from offboard.plan import FlightPlan, with_duration
    from offboard.trajectories import make_trajectory

    traj = with_duration(make_trajectory("circle"), 8.0)
    fast = NlqtTranslation(CFG)
    horizon = fast.horizon_times_s[-1]
    for k in range(5000):
        plan = FlightPlan(traj, 0.3 + k * 0.00731, traj.sample(0.0).pos_ned_m + 0.1, 0.0, 8.0)
        if plan.t_track_end_s - plan.t_track_start_s > traj.duration_s:
            break
    else:
        raise AssertionError("no start time found whose track end rounds up")
    t = plan.t_track_end_s - horizon
    for _ in range(16):  # the step whose horizon ends exactly on the rounded track end
        if t + horizon == plan.t_track_end_s:
            break
        t = math.nextafter(t, math.inf if t + horizon < plan.t_track_end_s else -math.inf)
    assert t + horizon == plan.t_track_end_s
    args = (np.array([0.1, 0.2, -1.0]), np.array([0.3, 0.1, -0.2]), np.array([0.1, 0.05, 0.0]))
    fast.step(t - 0.004, *args, plan)  # the form's gains are kept from the step before
    assert plan.closed_form(t, t + horizon) is None
    _assert_same_step(fast.step(t, *args, plan), NlqtTranslation(CFG).step(t, *args, _SampledOnly(plan)))


def test_hold_reference_at_non_finite_times_is_not_taken_in_closed_form() -> None:
    from offboard.plan import HoldReference

    hold = HoldReference([1.0, 2.0, -3.0], 0.4)
    for t in (math.nan, math.inf, -1.0):
        assert hold.closed_form(t, t + 1.5) is None
        out = NlqtTranslation(CFG).step(t, np.zeros(3), np.zeros(3), np.zeros(3), hold)
        ref = NlqtTranslation(CFG).step(t, np.zeros(3), np.zeros(3), np.zeros(3), _SampledOnly(hold))
        assert out.thrust_n == ref.thrust_n or (math.isnan(out.thrust_n) and math.isnan(ref.thrust_n))


def test_harmonic_forms_reproduce_their_trajectories() -> None:
    from offboard.trajectories import make_trajectory

    t = np.linspace(0.0, 15.0, 301)
    for name in ("circle", "helix", "S5", "figure8", "hover"):
        traj = make_trajectory(name)
        form = traj.closed_form(0.0, traj.duration_s)
        np.testing.assert_allclose(form.flat(t), traj.sample_flat_outputs(t), rtol=1e-12, atol=1e-12)
    assert make_trajectory("step").closed_form(0.0, 1.0) is None
    circle = make_trajectory("circle")
    assert circle.closed_form(14.0, 15.5) is None  # past the end the reference holds: not the closed form
