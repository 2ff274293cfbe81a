"""Translational NLQT (Nur et al. 2017, eqs 7-27, corrected reading in docs/PAPER.md) and thrust inversion.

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
  Where the reference is a line plus sinusoids over the whole horizon (circle, helix, figure eight, hover and
  the plan's holds: :class:`offboard.trajectories.HarmonicForm`) the same FIR is applied in closed form,
  ``sum_j w_j cos(w (t + tau_j)) = cos(w t) sum_j w_j cos(w tau_j) - sin(w t) sum_j w_j sin(w tau_j)``, with the
  moments precomputed once per reference; elsewhere (segment joins, polynomial transfers, CSV, step) the
  reference is sampled at the nodes. Both give the same feedforward to rounding (tested).

Consistent realisation of the paper's eqs 25-27 (the paper double-counts U1/m: eq 25 puts U1/m in b_x, b_y and
eqs 26-27 divide by U1/m again). Chosen here (PAPER.md's recommendation):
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
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from offboard.config import OffboardConfig
from offboard.frames import as_floats
from offboard.trajectories import HarmonicForm, Trajectory, harmonic_window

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


@dataclass(frozen=True)
class Inversion:
    """Result of :func:`invert_thrust_attitude`."""

    thrust_n: float
    phi_rad: float
    theta_rad: float
    clamped: bool


def invert_thrust_attitude(
    acc_ned_m_s2: FloatArray | tuple[float, float, float],
    yaw_rad: float,
    mass_kg: float,
    gravity_m_s2: float,
    tilt_max_rad: float,
    min_vertical_accel_m_s2: float,
) -> Inversion:
    """Exact thrust/attitude for a desired NED acceleration (replaces the paper's eqs 26-27).

    Plant (NED): ``m a = [0, 0, m g] + R [0, 0, -U1]``, i.e. ``a = g e3 - (U1/m) R e3``. With
    ``t = [-a_x, -a_y, g - a_z]`` this requires ``R e3 = t/|t|`` and ``U1 = m |t|``. Undoing the yaw,
    ``Rz(-psi) t/|t| = [s_theta c_phi, -s_phi, c_theta c_phi]``, hence (PAPER.md's formula, checked here
    and in
    the round-trip test)::

        phi   = asin((c_psi a_y - s_psi a_x)/|t|)
        theta = atan2(-(c_psi a_x + s_psi a_y), g - a_z)

    ``g - a_z`` is floored at ``min_vertical_accel_m_s2`` and the tilt of t limited to ``tilt_max_rad`` by
    shrinking
    its horizontal part (``clamped`` reports either).
    """
    thrust, phi, theta, clamped = _invert(
        float(acc_ned_m_s2[0]),
        float(acc_ned_m_s2[1]),
        float(acc_ned_m_s2[2]),
        yaw_rad,
        mass_kg,
        gravity_m_s2,
        math.tan(tilt_max_rad),
        min_vertical_accel_m_s2,
    )
    return Inversion(thrust, phi, theta, clamped)


def _invert(
    ax: float, ay: float, az: float, yaw: float, m: float, g: float, tan_tilt: float, min_vert: float
) -> tuple[float, float, float, bool]:
    """Scalar core of :func:`invert_thrust_attitude`: (U1 N, phi rad, theta rad, clamped)."""
    tx, ty, tz = -ax, -ay, g - az
    clamped = False
    if not tz >= min_vert:
        tz = min_vert
        clamped = True
    th = math.hypot(tx, ty)
    th_max = tz * tan_tilt
    if th > th_max:
        tx, ty = tx * th_max / th, ty * th_max / th
        clamped = True
    norm = math.sqrt(tx * tx + ty * ty + tz * tz)
    c, s = math.cos(yaw), math.sin(yaw)
    phi = math.asin(max(-1.0, min(1.0, (s * tx - c * ty) / norm)))
    return m * norm, phi, math.atan2(c * tx + s * ty, tz), clamped


@dataclass(frozen=True)
class NlqtOutput:
    """One NLQT step. Euler angles ZYX [phi, theta, psi]."""

    acc_cmd_ned_m_s2: FloatArray  # (3,) desired acceleration (after the LQT, before clamping)
    thrust_n: float  # U1 from the inversion, N (not yet saturated to the rotor limits)
    euler_d_rad: FloatArray  # (3,) desired attitude (psi from the reference)
    euler_rate_d_rad_s: FloatArray  # (3,) its time derivative (feedforward for the attitude LQT)
    euler_acc_d_rad_s2: FloatArray  # (3,) its second derivative
    b_z: float  # state-dependent z input gain used this step, 1/kg
    clamped: bool  # tilt or vertical-thrust clamp active
    reference_flat: FloatArray | None = None  # (4, 4) the reference's flat outputs at t (orders x [x, y, z, psi])


class NlqtTranslation:
    """Translational NLQT with receding-horizon feedforward and exact attitude inversion (pure core).

    Args:
        config: offboard configuration (design model + [nlqt] weights).
    """

    def __init__(self, config: OffboardConfig) -> None:
        dm, nl = config.design_model, config.nlqt
        self._m, self._g = dm.mass_kg, dm.gravity_m_s2
        self._tilt_max = math.radians(nl.tilt_max_deg)
        self._tan_tilt = math.tan(self._tilt_max)
        self._min_vert = nl.min_vertical_accel_m_s2
        self._qz, self._rz = nl.q_z, nl.r_z
        self._k1z = math.sqrt(nl.q_z / nl.r_z)
        self._kx = lqt_gain_2x2(nl.q_x, nl.r_x, 1.0)
        self._ky = lqt_gain_2x2(nl.q_y, nl.r_y, 1.0)
        self._taus = np.linspace(0.0, nl.horizon_s, nl.horizon_nodes + 1)
        self._horizon_s = float(self._taus[-1])
        self._cf_cache: tuple[HarmonicForm, FloatArray, FloatArray] | None = None
        self._cf_last: tuple[Trajectory, HarmonicForm] | None = None
        ax, bx = feedforward_weights(nl.q_x, nl.r_x, 1.0, nl.horizon_s, nl.horizon_nodes)
        ay, by = feedforward_weights(nl.q_y, nl.r_y, 1.0, nl.horizon_s, nl.horizon_nodes)
        self._W = np.zeros(
            (6, nl.horizon_nodes + 1)
        )  # rows: alpha_x, beta_x, alpha_y, beta_y, alpha_z, beta_z
        self._W[0:4] = np.stack([ax, bx, ay, by])
        # z: weights for |b_z| on a grid (sign applied at run time), from cos(2 tilt_max)/m to 1/m.
        cos_lo = math.cos(min(2.0 * self._tilt_max, math.radians(85.0)))
        self._bz_grid = np.linspace(cos_lo / self._m, 1.0 / self._m, nl.z_gain_grid_points)
        wz = [feedforward_weights(nl.q_z, nl.r_z, bz, nl.horizon_s, nl.horizon_nodes) for bz in self._bz_grid]
        self._wz = np.stack([np.stack(w) for w in wz])  # (grid, 2, N+1)
        self._dwz = np.diff(self._wz, axis=0)  # (grid - 1, 2, N+1): step to the next grid point
        self._W_z = self._W[4:6]  # view: the z rows, blended in place every step
        self._bz_lo, self._bz_hi = float(self._bz_grid[0]), float(self._bz_grid[-1])
        self._bz_steps = self._bz_grid.size - 1

    @property
    def horizon_times_s(self) -> FloatArray:
        """Horizon node offsets tau_j (N+1,), s."""
        return self._taus.copy()

    def _z_blend(self, abs_b: float) -> tuple[int, float]:
        """(grid interval i, fraction w in [0, 1]) of |b_z| = abs_b: the z weights are wz[i] + w dwz[i]."""
        lo, hi = self._bz_lo, self._bz_hi
        x = lo if abs_b < lo else hi if abs_b > hi else abs_b
        f = (x - lo) / (hi - lo) * self._bz_steps
        i = min(int(f), self._bz_steps - 1)
        return i, f - i

    def _set_z_weights(self, abs_b: float) -> None:
        """Blend the z rows of the FIR weight matrix for |b_z| = abs_b (in place)."""
        i, w = self._z_blend(abs_b)
        np.multiply(self._dwz[i], w, out=self._W_z)  # wz[i] + w (wz[i+1] - wz[i])
        self._W_z += self._wz[i]

    def _closed_form_gains(self, form: HarmonicForm) -> tuple[HarmonicForm, FloatArray, FloatArray]:
        """Precompute the feedforward of :meth:`update` on a closed-form reference (cached per form).

        The form is linear in the basis ``beta(s) = [1, s, cos(w_h s), sin(w_h s), ...]`` (s = t - t0), and so
        is the FIR: ``sum_j W_rj cos(w (s + tau_j)) = cos(w s) Mc_r - sin(w s) Ms_r`` with the moments
        ``Mc_r = sum_j W_rj cos(w tau_j)``, ``Ms_r = sum_j W_rj sin(w tau_j)`` (and ``M0_r = sum_j W_rj``,
        ``M1_r = sum_j W_rj tau_j`` for the constant and linear parts). So the nine feedforward values
        (3 orders x 3 axes, as :meth:`feedforward` picks them) are ``G beta(s)`` with G (9, nb) built once per
        |b_z| grid point (z blended like its weights), and the reference at t is ``C16 beta(s)``.
        Returns (form, fixed (6 + 16, nb): the x, y rows of G and C16, Gz (grid, 3, nb): the z rows of G).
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
        return form, fixed, np.ascontiguousarray(G[:, [2, 5, 8]])

    def _closed_form(self, form: HarmonicForm, t_s: float, abs_bz: float) -> tuple[list[list[float]], FloatArray]:
        """Feedforward [order][axis] (as :meth:`update` uses it) and the reference's flat outputs (4, 4) at
        t_s, from the closed form (:meth:`_closed_form_gains`)."""
        cache = self._cf_cache
        if cache is None or cache[0] is not form:
            cache = self._cf_cache = self._closed_form_gains(form)
        _, fixed, Gz = cache
        s = t_s - form.t0_s
        b = [1.0, s]
        for w in form.freqs_rad_s:
            b.append(math.cos(w * s))
            b.append(math.sin(w * s))
        beta = np.array(b)
        out = fixed @ beta
        v = out[0:6].tolist()
        i, f = self._z_blend(abs_bz)
        (z0, z1, z2), (n0, n1, n2) = (Gz[i:i + 2] @ beta).tolist()  # z at grid points i, i + 1: blended
        return [[v[0], v[1], z0 + f * (n0 - z0)], [v[2], v[3], z1 + f * (n1 - z1)],
                [v[4], v[5], z2 + f * (n2 - z2)]], out[6:].reshape(4, 4)  # fmt: skip

    def feedforward(self, flat: FloatArray, abs_bz: float) -> FloatArray:
        """``R^-1 B^T v`` (eqs 21-22) and its first two time derivatives: array (3 orders, 3 axes).

        Args:
            flat: reference flat outputs at t + tau_j, (4, N+1, 4) (:meth:`Trajectory.sample_flat_outputs`).
            abs_bz: |b_z| for the z filter. Units: x, y in m/s^2 (/s, /s^2); z in N for sgn(b_z) = +1.
        """
        self._set_z_weights(abs_bz)
        out = self._W @ flat  # (4 orders, 6 rows, 4 outputs)
        return out[:3, _ROW_ALPHA, _COLS] + out[1:, _ROW_BETA, _COLS]

    def update(
        self,
        t_s: float,
        pos_ned_m: FloatArray,
        vel_ned_m_s: FloatArray,
        euler_rad: FloatArray,
        trajectory: Trajectory,
    ) -> NlqtOutput:
        """One control step (eq 22 per axis, then the inversion).

        Args:
            t_s: time, s. pos_ned_m, vel_ned_m_s: estimate (3,). euler_rad: estimated [phi, theta, psi] (3,).
            trajectory: the known reference (previewed over the horizon; its yaw is the desired yaw).
        """
        a_, u1, eul_d, rate_d, acc_d, b_z, clamped, ref0 = self.step_floats(
            t_s, as_floats(pos_ned_m), as_floats(vel_ned_m_s), as_floats(euler_rad), trajectory
        )
        return NlqtOutput(
            acc_cmd_ned_m_s2=np.array(a_),
            thrust_n=u1,
            euler_d_rad=np.array(eul_d),
            euler_rate_d_rad_s=np.array(rate_d),
            euler_acc_d_rad_s2=np.array(acc_d),
            b_z=b_z,
            clamped=clamped,
            reference_flat=ref0,
        )

    def step_floats(
        self, t_s: float, pos_ned_m: list[float], vel_ned_m_s: list[float], euler_rad: list[float],
        trajectory: Trajectory,
    ) -> tuple[list[float], float, list[float], list[float], list[float], float, bool, FloatArray]:
        """:meth:`update` on plain floats (3-lists in, 3-lists out): (desired acceleration, U1, desired Euler
        angles, their rates, their accelerations, b_z, clamped, reference flat outputs (4, 4) at t_s)."""
        phi, theta = euler_rad[0], euler_rad[1]
        # eq 25 (z only, NED sign): state-dependent input gain at the current estimate.
        b_z = -math.cos(phi) * math.cos(theta) / self._m
        if b_z > -1e-3 / self._m:
            b_z = -1e-3 / self._m
        t_hi = t_s + self._horizon_s
        last = self._cf_last  # (trajectory, form): a form holds on its whole window, so it is asked for once
        if last is not None and last[0] is trajectory and last[1].covers(t_s, t_hi):
            form = last[1]
        else:
            form = harmonic_window(trajectory, t_s, t_hi)
            self._cf_last = None if form is None else (trajectory, form)
        if form is not None:  # closed form: the same FIR, without sampling the horizon
            ff, ref0 = self._closed_form(form, t_s, -b_z)
        else:
            flat = trajectory.sample_flat_outputs(t_s + self._taus)
            self._set_z_weights(-b_z)
            R = (self._W @ flat).tolist()  # (4 orders, 6 rows, 4 outputs); feedforward() picked out on floats
            ff = [[R[o][0][0] + R[o + 1][1][0], R[o][2][1] + R[o + 1][3][1], R[o][4][2] + R[o + 1][5][2]]
                  for o in range(3)]  # fmt: skip
            ref0 = flat[:, 0, :]
        f0 = ref0[:, 3].tolist()
        yaw, dyaw, ddyaw = f0[0], f0[1], f0[2]
        px, py, pz = pos_ned_m
        vx, vy, vz = vel_ned_m_s
        a_, da_, dda_ = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        for axis, (k1, k2), p, v in ((0, self._kx, px, vx), (1, self._ky, py, vy)):
            u = -k1 * p - k2 * v + ff[0][axis]  # eq 22 with b = 1: u is the desired acceleration
            # derivatives assuming the inner loop delivers u (acc = u): feedforward through the attitude loop
            du = -k1 * v - k2 * u + ff[1][axis]
            a_[axis], da_[axis], dda_[axis] = u, du, -k1 * u - k2 * du + ff[2][axis]
        # eq 20, recomputed every step (sgn(b_z) = -1): lqt_gain_2x2(q_z, r_z, b_z) inlined
        k1z = -self._k1z
        k2z = -math.sqrt(2.0 * self._k1z / -b_z)
        du1 = -k1z * pz - k2z * vz - ff[0][2]  # eq 22, input = thrust deviation from U1_g = -g/b_z, N
        az = b_z * du1  # resulting vertical acceleration (gravity cancelled by U1_g)
        du1_dot = -k1z * vz - k2z * az - ff[1][2]
        du1_ddot = -k1z * az - k2z * b_z * du1_dot - ff[2][2]
        a_[2], da_[2], dda_[2] = az, b_z * du1_dot, b_z * du1_ddot
        m, g, tt, mv = self._m, self._g, self._tan_tilt, self._min_vert
        u1, phi0, th0, clamped = _invert(a_[0], a_[1], a_[2], yaw, m, g, tt, mv)
        # attitude-reference derivatives: the inversion along a(t+s) = a + s a' + s^2/2 a'' at s = +-h
        h = 1e-3
        hh = 0.5 * h * h
        (a0, a1, a2), (d0, d1, d2), (e0, e1, e2) = a_, da_, dda_
        _, phip, thp, _ = _invert(a0 + h * d0 + hh * e0, a1 + h * d1 + hh * e1, a2 + h * d2 + hh * e2,
                                  yaw + h * dyaw + hh * ddyaw, m, g, tt, mv)  # fmt: skip
        _, phim, thm, _ = _invert(a0 - h * d0 + hh * e0, a1 - h * d1 + hh * e1, a2 - h * d2 + hh * e2,
                                  yaw - h * dyaw + hh * ddyaw, m, g, tt, mv)  # fmt: skip
        return (
            a_,
            u1,
            [phi0, th0, yaw],
            [(phip - phim) / (2 * h), (thp - thm) / (2 * h), dyaw],
            [(phip - 2 * phi0 + phim) / (h * h), (thp - 2 * th0 + thm) / (h * h), ddyaw],
            b_z,
            clamped,
            ref0,
        )

