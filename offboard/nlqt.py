"""Translational NLQT (Nur et al. 2017, eqs 7-27, corrected reading in docs/paper.md) and thrust inversion.

Per axis the paper uses a linear-quadratic tracker on x_i = [position, velocity] (eqs 23-24):
``A = [[0, 1], [0, 0]]``, ``B = [0, b_i]``, ``C = [1, 0]``, cost eq 9 with weights q (output error) and r
(input).

* Gain (eqs 19-20, steady-state Riccati, solved in closed form because it is 2x2):
  ``s12 = sqrt(q r)/|b|``, ``s22 = sqrt(2 r s12)/|b|``, ``s11 = (b^2/r) s12 s22``, ``K = R^-1 B^T S``.
  "Nonlinear" (eq 25): b_i depends on the state, so K is re-evaluated every step at the current estimate
  (state-dependent-Riccati reading).
* Feedforward (eq 21, ``-v' = (A - B K)^T v + C^T Q r``) integrated backward over a receding horizon T over
  the
  known future reference, and the control law eq 22, ``u = -K x + R^-1 B^T v``. With ``A_cl = A - B K``
  frozen over
  the horizon the solution is ``v(t) = int_0^T e^{A_cl^T tau} C^T Q r(t + tau) dtau + e^{A_cl^T T} v_T``; the
  terminal value v_T is the steady-state v of a reference frozen at r(t+T), ``v_T = -A_cl^{-T} C^T Q r(t+T)``
  (exact for a reference that is constant beyond the horizon, eq 17's role). The reference is represented
  on the
  horizon by cubic Hermite pieces (positions and velocities at N+1 nodes), so
  ``R^-1 B^T v = sum_j alpha_j r_j + beta_j rdot_j``: a FIR filter whose weights are precomputed once.
  Where the reference says it is a line plus sinusoids over the whole horizon (``Trajectory.closed_form``:
  circle, helix, figure eight, hover and the plan's holds) the same FIR weights are applied in closed form,
  ``sum_j w_j cos(w (t + tau_j)) = cos(w t) sum_j w_j cos(w tau_j) - sin(w t) sum_j w_j sin(w tau_j)``, with the
  moments precomputed once per form (:meth:`NlqtTranslation._closed_form_gains`); elsewhere (segment joins,
  polynomial transfers, CSV, step) the reference is sampled at the nodes. Both give the same feedforward to
  rounding (tested). The closed form is the one fast path of the controller: sampling the horizon and
  filtering it costs 55 us more per control cycle, +27 % of ``offboard_cycle_us`` (``python -m
  offboard.bench_cycle``, median of 5 interleaved runs, 201 us with it, 262 us without; docs/performance.md).

Consistent realisation of the paper's eqs 25-27 (the paper double-counts U1/m: eq 25 puts U1/m in b_x, b_y and
eqs 26-27 divide by U1/m again). Chosen here (docs/paper.md's recommendation):
* x, y: the LQT input is the desired NED acceleration (b = 1): K constant, weights precomputed once.
* z: the LQT input is the thrust U1 with the state-dependent ``b_z = -cos(phi) cos(theta)/m`` (NED: thrust
  accelerates up, i.e. -z), gravity as feedforward ``U1_g = m g/(cos(phi) cos(theta))``. K_z changes with
  b_z; the
  z feedforward weights depend only on |b_z| and are precomputed on a grid of |b_z| and interpolated linearly
  (b_z moves slowly; the DC gain of every grid filter is exactly k1, so a constant reference is exact). The
  resulting desired vertical acceleration is ``a_z = b_z dU1``.
* Desired roll/pitch and the final U1 come from the exact inversion of the plant translational equations
  (replacing eqs 26-27), valid for any yaw; see :func:`invert_thrust_attitude`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from offboard.config import OffboardConfig
from offboard.reference import HarmonicForm, Trajectory

FloatArray = NDArray[np.float64]

_GAUSS_POINTS = 8
_ROW_ALPHA = np.array([0, 2, 4])
_ROW_BETA = np.array([1, 3, 5])
_COLS = np.array([0, 1, 2])


def riccati_2x2(q: float, r: float, b: float) -> FloatArray:
    """Closed-form stabilising solution S (2, 2) of the ARE for A = [[0,1],[0,0]], B = [0,b], C = [1,0].

    Args:
        q: output-error weight (> 0). r: input weight (> 0). b: input gain (!= 0).
    """
    ab = abs(b)
    s12 = math.sqrt(q * r) / ab
    s22 = math.sqrt(2.0 * r * s12) / ab
    s11 = (b * b / r) * s12 * s22
    return np.array([[s11, s12], [s12, s22]])


def lqt_gain_2x2(q: float, r: float, b: float) -> tuple[float, float]:
    """K = R^-1 B^T S = sgn(b) [sqrt(q/r), sqrt(2 sqrt(q/r)/|b|)] (eq 20). Closed loop wn^4 = b^2 q/r, zeta
    0.707."""
    k1 = math.sqrt(q / r)
    return math.copysign(k1, b), math.copysign(math.sqrt(2.0 * k1 / abs(b)), b)


def _closed_loop(q: float, r: float, b: float) -> FloatArray:
    k1, k2 = lqt_gain_2x2(q, r, b)
    return np.array([[0.0, 1.0], [-b * k1, -b * k2]])


def _expm_t_batch(M: FloatArray, taus: FloatArray) -> FloatArray:
    """e^{M tau} for a diagonalisable 2x2 M and many tau: (len(taus), 2, 2)."""
    lam, V = np.linalg.eig(M)
    Vi = np.linalg.inv(V)
    E = np.exp(np.outer(taus, lam))  # (n, 2)
    return np.real(np.einsum("ij,nj,jk->nik", V, E, Vi))


def feedforward_weights(
    q: float, r: float, b: float, horizon_s: float, nodes: int
) -> tuple[FloatArray, FloatArray]:
    """FIR weights of the eq-21 feedforward
    ``R^-1 B^T v(t) = sum_j alpha_j r(t+tau_j) + beta_j rdot(t+tau_j)``.

    ``tau_j = j horizon_s/nodes``, j = 0..nodes. The terminal term (steady-state v at r(t+T)) is folded into
    alpha_nodes. Returns alpha (nodes+1,) in input units per metre and beta (nodes+1,) per (m/s).
    """
    Acl = _closed_loop(q, r, b)
    h = horizon_s / nodes
    xg, wg = np.polynomial.legendre.leggauss(_GAUSS_POINTS)
    s = 0.5 * (xg + 1.0)  # on [0, 1]
    ws = 0.5 * wg * h
    taus = (np.arange(nodes)[:, None] * h + s[None, :] * h).ravel()
    Phi = _expm_t_batch(Acl.T, taus)
    g = (b / r) * q * Phi[:, 1, 0]  # e2^T e^{Acl^T tau} [q, 0]^T (b/r)
    g = g.reshape(nodes, _GAUSS_POINTS) * ws[None, :]
    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
    alpha = np.zeros(nodes + 1)
    beta = np.zeros(nodes + 1)
    alpha[:-1] += g @ h00
    alpha[1:] += g @ h01
    beta[:-1] += h * (g @ h10)
    beta[1:] += h * (g @ h11)
    PhiT = _expm_t_batch(Acl.T, np.array([horizon_s]))[0]
    vT_per_r = -np.linalg.solve(Acl.T, np.array([q, 0.0]))
    alpha[-1] += (b / r) * (PhiT @ vT_per_r)[1]
    return alpha, beta


class Inversion(NamedTuple):
    """Result of :func:`invert_thrust_attitude`: U1 (N), roll and pitch (rad), and whether a limit acted."""

    thrust_n: float
    phi_rad: float
    theta_rad: float
    clamped: bool


def invert_thrust_attitude(
    acc_ned_m_s2: Sequence[float],
    yaw_rad: float,
    mass_kg: float,
    gravity_m_s2: float,
    tilt_max_rad: float | None = None,
    min_vertical_accel_m_s2: float = -math.inf,
) -> Inversion:
    """Exact thrust/attitude for a desired NED acceleration (replaces the paper's eqs 26-27).

    Plant (NED): ``m a = [0, 0, m g] + R [0, 0, -U1]``, i.e. ``a = g e3 - (U1/m) R e3``. With
    ``t = [-a_x, -a_y, g - a_z]`` this requires ``R e3 = t/|t|`` and ``U1 = m |t|``. Undoing the yaw,
    ``Rz(-psi) t/|t| = [s_theta c_phi, -s_phi, c_theta c_phi]``, hence (docs/paper.md's formula, checked here
    and in the round-trip test)::

        phi   = asin((c_psi a_y - s_psi a_x)/|t|)
        theta = atan2(-(c_psi a_x + s_psi a_y), g - a_z)

    Limits (the controller's; the defaults apply none): ``g - a_z`` is floored at ``min_vertical_accel_m_s2`` and
    the tilt of t limited to ``tilt_max_rad`` by shrinking its horizontal part (``clamped`` reports either).
    """
    ax, ay, az = acc_ned_m_s2
    tx, ty, tz = -ax, -ay, gravity_m_s2 - az
    clamped = False
    if not tz >= min_vertical_accel_m_s2:
        tz = min_vertical_accel_m_s2
        clamped = True
    if tilt_max_rad is not None:
        th = math.hypot(tx, ty)
        th_max = tz * math.tan(tilt_max_rad)
        if th > th_max:
            tx, ty = tx * th_max / th, ty * th_max / th
            clamped = True
    norm = math.sqrt(tx * tx + ty * ty + tz * tz)
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    phi = math.asin(max(-1.0, min(1.0, (s * tx - c * ty) / norm)))
    return Inversion(mass_kg * norm, phi, math.atan2(c * tx + s * ty, tz), clamped)


class Feedforward(NamedTuple):
    """The eq-21 feedforward ``R^-1 B^T v`` and its first two time derivatives, ``values[order][axis]`` (x, y
    in m/s^2 (/s, /s^2); z in N for sgn(b_z) = +1), and the reference's flat outputs (4, 4) at t (orders x
    [x, y, z, psi]) it came with."""

    values: list[list[float]]
    reference: FloatArray


class NlqtStep(NamedTuple):
    """One NLQT step (:meth:`NlqtTranslation.step`). Euler angles ZYX [phi, theta, psi]."""

    acc_cmd_ned_m_s2: tuple[float, float, float]  # desired acceleration (after the LQT, before clamping)
    thrust_n: float  # U1 from the inversion, N (not yet saturated to the rotor limits)
    euler_d_rad: tuple[float, float, float]  # desired attitude (psi from the reference)
    euler_rate_d_rad_s: tuple[float, float, float]  # its time derivative (feedforward for the attitude LQT)
    euler_acc_d_rad_s2: tuple[float, float, float]  # its second derivative
    b_z: float  # state-dependent z input gain used this step, 1/kg
    clamped: bool  # tilt or vertical-thrust clamp active
    reference_flat: FloatArray  # (4, 4) the reference's flat outputs at t (orders x [x, y, z, psi])


class NlqtTranslation:
    """Translational NLQT with receding-horizon feedforward and exact attitude inversion (pure core).

    Args:
        config: offboard configuration (design model + [nlqt] weights).
    """

    def __init__(self, config: OffboardConfig) -> None:
        dm, nl = config.design_model, config.nlqt
        self._m, self._g = dm.mass_kg, dm.gravity_m_s2
        tilt_max = math.radians(nl.tilt_max_deg)
        self._tilt_max = tilt_max
        self._min_vert = nl.min_vertical_accel_m_s2
        self._k1z = math.sqrt(nl.q_z / nl.r_z)
        self._kx = lqt_gain_2x2(nl.q_x, nl.r_x, 1.0)
        self._ky = lqt_gain_2x2(nl.q_y, nl.r_y, 1.0)
        self._taus = np.linspace(0.0, nl.horizon_s, nl.horizon_nodes + 1)
        self._horizon_s = float(self._taus[-1])
        # the FIR weights, rows alpha_x, beta_x, alpha_y, beta_y (fixed) and alpha_z, beta_z (blended per step)
        ax, bx = feedforward_weights(nl.q_x, nl.r_x, 1.0, nl.horizon_s, nl.horizon_nodes)
        ay, by = feedforward_weights(nl.q_y, nl.r_y, 1.0, nl.horizon_s, nl.horizon_nodes)
        self._W = np.zeros((6, nl.horizon_nodes + 1))
        self._W[0:4] = np.stack([ax, bx, ay, by])
        # z: weights for |b_z| on a grid (sign applied at run time), from cos(2 tilt_max)/m to 1/m.
        cos_lo = math.cos(min(2.0 * tilt_max, math.radians(85.0)))
        self._bz_grid = np.linspace(cos_lo / self._m, 1.0 / self._m, nl.z_gain_grid_points)
        wz = [feedforward_weights(nl.q_z, nl.r_z, bz, nl.horizon_s, nl.horizon_nodes) for bz in self._bz_grid]
        self._wz = np.stack([np.stack(w) for w in wz])  # (grid, 2, N+1)
        self._dwz = np.diff(self._wz, axis=0)  # (grid - 1, 2, N+1): the step to the next grid point
        self._bz_lo, self._bz_hi = float(self._bz_grid[0]), float(self._bz_grid[-1])
        self._bz_steps = self._bz_grid.size - 1
        self._cf_gains: tuple[HarmonicForm, FloatArray] | None = None  # the last form's

    @property
    def horizon_times_s(self) -> FloatArray:
        """Horizon node offsets tau_j (N+1,), s."""
        return self._taus.copy()

    def _z_blend(self, abs_b: float) -> tuple[int, float]:
        """(grid interval i, fraction w in [0, 1]) of |b_z| = abs_b: the z weights are wz[i] + w (wz[i+1] -
        wz[i]) (b_z moves slowly; the DC gain of every grid filter is exactly k1)."""
        lo, hi = self._bz_lo, self._bz_hi
        x = lo if abs_b < lo else hi if abs_b > hi else abs_b
        f = (x - lo) / (hi - lo) * self._bz_steps
        i = min(int(f), self._bz_steps - 1)
        return i, f - i

    def feedforward(self, t_s: float, trajectory: Trajectory, abs_bz: float) -> Feedforward:
        """``R^-1 B^T v`` (eqs 21-22) and its first two time derivatives at t_s, previewing ``trajectory`` over
        the horizon; ``abs_bz`` = |b_z| for the z filter. In closed form where the trajectory has one on the
        whole horizon (module docstring), else on the reference sampled at the horizon nodes."""
        form = trajectory.closed_form(t_s, t_s + self._horizon_s)
        if form is not None:
            return self._closed_form_feedforward(form, t_s, abs_bz)
        flat = trajectory.sample_flat_outputs(t_s + self._taus)  # (4 orders, N+1 nodes, 4 outputs)
        i, f = self._z_blend(abs_bz)
        W = self._W.copy()
        W[4:6] = self._wz[i] + f * self._dwz[i]
        R = (W @ flat).tolist()  # (4 orders, 6 rows, 4 outputs): alpha rows on order o, beta rows on order o + 1
        values = [[R[o][0][0] + R[o + 1][1][0], R[o][2][1] + R[o + 1][3][1], R[o][4][2] + R[o + 1][5][2]]
                  for o in range(3)]  # fmt: skip
        return Feedforward(values, flat[:, 0, :])

    def _closed_form_gains(self, form: HarmonicForm) -> tuple[HarmonicForm, FloatArray]:
        """Precompute the feedforward on a closed-form reference (kept while the forms handed in are equal).

        The form is linear in the basis ``beta(s) = [1, s, cos(w_h s), sin(w_h s), ...]`` (s = t - t0), and so
        is the FIR: ``sum_j W_rj cos(w (s + tau_j)) = cos(w s) Mc_r - sin(w s) Ms_r`` with the moments
        ``Mc_r = sum_j W_rj cos(w tau_j)``, ``Ms_r = sum_j W_rj sin(w tau_j)`` (and ``M0_r = sum_j W_rj``,
        ``M1_r = sum_j W_rj tau_j`` for the constant and linear parts). So the nine feedforward values
        (3 orders x 3 axes) are ``G beta(s)`` with G (9, nb) built once per |b_z| grid point (z blended like its
        weights), and the reference at t is ``C16 beta(s)``.
        Returns (form, gains (grid - 1, 6 + 16 + 6, nb)): per |b_z| grid interval i, the x, y rows of G, C16, and
        the z rows of G at grid points i and i + 1 (stacked, so that one product gives all of a step's values).
        """
        taus = self._taus
        H = len(form.freqs_rad_s)
        nb = 2 + 2 * H
        basis = np.empty((taus.size, nb))
        basis[:, 0], basis[:, 1] = 1.0, taus
        for h, w in enumerate(form.freqs_rad_s):
            basis[:, 2 + 2 * h], basis[:, 3 + 2 * h] = np.cos(w * taus), np.sin(w * taus)
        # C[c, o, k]: coefficient of basis component c in flat output k, order o
        C = np.empty((nb, 4, 4))
        C[0], C[1] = form.const, form.slope
        C[2::2], C[3::2] = form.cos_coef, form.sin_coef

        def response(m: FloatArray) -> FloatArray:
            """(nb comps, nb beta): FIR (moments m (nb,)) of each basis component, in terms of beta(s)."""
            R = np.zeros((nb, nb))
            R[0, 0] = m[0]
            R[1, 0], R[1, 1] = m[1], m[0]
            for h in range(H):
                c, d = 2 + 2 * h, 3 + 2 * h
                R[c, c], R[c, d] = m[c], -m[d]
                R[d, c], R[d, d] = m[d], m[c]
            return R

        mom_xy = self._W[0:4] @ basis  # rows alpha_x, beta_x, alpha_y, beta_y
        G = np.empty((self._wz.shape[0], 9, nb))
        for g, wz in enumerate(self._wz):
            mom = np.vstack([mom_xy, wz @ basis])  # (6 rows, nb)
            Rs = [response(m) for m in mom]
            for o in range(3):
                for k in range(3):
                    G[g, 3 * o + k] = C[:, o, k] @ Rs[2 * k] + C[:, o + 1, k] @ Rs[2 * k + 1]
        # fixed rows: the x, y feedforward [o0x, o0y, o1x, o1y, o2x, o2y] (independent of b_z), then the
        # reference's flat outputs at t (16, row-major (order, output)); the z rows on the |b_z| grid
        fixed = np.vstack([G[0][[0, 1, 3, 4, 6, 7]], C.reshape(nb, 16).T])
        Gz = G[:, [2, 5, 8]]
        return form, np.stack([np.vstack([fixed, Gz[i], Gz[i + 1]]) for i in range(len(Gz) - 1)])

    def _closed_form_feedforward(self, form: HarmonicForm, t_s: float, abs_bz: float) -> Feedforward:
        """:meth:`feedforward` from the closed form (:meth:`_closed_form_gains`): one product of the gains of
        |b_z|'s grid interval with beta(s)."""
        if self._cf_gains is None or not (self._cf_gains[0] is form or self._cf_gains[0] == form):
            self._cf_gains = self._closed_form_gains(form)
        s = t_s - form.t0_s
        b = [1.0, s]
        for w in form.freqs_rad_s:
            b.append(math.cos(w * s))
            b.append(math.sin(w * s))
        i, f = self._z_blend(abs_bz)
        out = self._cf_gains[1][i] @ np.array(b)
        v = out.tolist()
        z0, z1, z2, n0, n1, n2 = v[22:28]  # z at grid points i, i + 1: blended
        return Feedforward([[v[0], v[1], z0 + f * (n0 - z0)], [v[2], v[3], z1 + f * (n1 - z1)],
                            [v[4], v[5], z2 + f * (n2 - z2)]], out[6:22].reshape(4, 4))  # fmt: skip

    def step(
        self,
        t_s: float,
        pos_ned_m: Sequence[float],
        vel_ned_m_s: Sequence[float],
        euler_rad: Sequence[float],
        trajectory: Trajectory,
        disturbance_ned_m_s2: Sequence[float] | None = None,
    ) -> NlqtStep:
        """One control step (eq 22 per axis, then the inversion).

        Args:
            t_s: time, s. pos_ned_m, vel_ned_m_s: estimate (3). euler_rad: estimated [phi, theta, psi] (3).
            trajectory: the known reference (previewed over the horizon; its yaw is the desired yaw).
            disturbance_ned_m_s2: an estimated unmodelled acceleration (3, NED, m/s^2; :mod:`offboard.disturbance`),
                subtracted from the desired acceleration before the inversion; None: none.
        """
        phi, theta = euler_rad[0], euler_rad[1]
        # eq 25 (z only, NED sign): state-dependent input gain at the current estimate.
        b_z = min(-math.cos(phi) * math.cos(theta) / self._m, -1e-3 / self._m)
        ff, ref0 = self.feedforward(t_s, trajectory, -b_z)
        yaw, dyaw, ddyaw = ref0[0:3, 3].tolist()
        px, py, pz = pos_ned_m
        vx, vy, vz = vel_ned_m_s
        acc, jerk, snap = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        for axis, (k1, k2), p, v in ((0, self._kx, px, vx), (1, self._ky, py, vy)):
            u = -k1 * p - k2 * v + ff[0][axis]  # eq 22 with b = 1: u is the desired acceleration
            # derivatives assuming the inner loop delivers u (acc = u): feedforward through the attitude loop
            du = -k1 * v - k2 * u + ff[1][axis]
            acc[axis], jerk[axis], snap[axis] = u, du, -k1 * u - k2 * du + ff[2][axis]
        # eq 20, recomputed every step (sgn(b_z) = -1): K_z = lqt_gain_2x2(q_z, r_z, b_z)
        k1z = -self._k1z
        k2z = -math.sqrt(2.0 * self._k1z / -b_z)
        du1 = -k1z * pz - k2z * vz - ff[0][2]  # eq 22, input = thrust deviation from U1_g = -g/b_z, N
        az = b_z * du1  # resulting vertical acceleration (gravity cancelled by U1_g)
        du1_dot = -k1z * vz - k2z * az - ff[1][2]
        du1_ddot = -k1z * az - k2z * b_z * du1_dot - ff[2][2]
        acc[2], jerk[2], snap[2] = az, b_z * du1_dot, b_z * du1_ddot
        if disturbance_ned_m_s2 is not None:  # cancel the unmodelled acceleration: the vehicle gets acc net of it
            acc = [acc[0] - disturbance_ned_m_s2[0], acc[1] - disturbance_ned_m_s2[1],
                   acc[2] - disturbance_ned_m_s2[2]]
        limits = (self._m, self._g, self._tilt_max, self._min_vert)
        inv = invert_thrust_attitude(acc, yaw, *limits)
        # attitude-reference derivatives: the inversion along a(t+s) = a + s a' + s^2/2 a'' at s = +-h
        h = 1e-3
        hh = 0.5 * h * h
        (a0, a1, a2), (j0, j1, j2), (s0, s1, s2) = acc, jerk, snap
        plus = invert_thrust_attitude((a0 + h * j0 + hh * s0, a1 + h * j1 + hh * s1, a2 + h * j2 + hh * s2),
                                      yaw + h * dyaw + hh * ddyaw, *limits)  # fmt: skip
        minus = invert_thrust_attitude((a0 - h * j0 + hh * s0, a1 - h * j1 + hh * s1, a2 - h * j2 + hh * s2),
                                       yaw - h * dyaw + hh * ddyaw, *limits)  # fmt: skip
        return NlqtStep(
            acc_cmd_ned_m_s2=(acc[0], acc[1], acc[2]),
            thrust_n=inv.thrust_n,
            euler_d_rad=(inv.phi_rad, inv.theta_rad, yaw),
            euler_rate_d_rad_s=((plus.phi_rad - minus.phi_rad) / (2 * h), (plus.theta_rad - minus.theta_rad) / (2 * h),
                                dyaw),  # fmt: skip
            euler_acc_d_rad_s2=((plus.phi_rad - 2 * inv.phi_rad + minus.phi_rad) / (h * h),
                                (plus.theta_rad - 2 * inv.theta_rad + minus.theta_rad) / (h * h), ddyaw),  # fmt: skip
            b_z=b_z,
            clamped=inv.clamped,
            reference_flat=ref0,
        )
