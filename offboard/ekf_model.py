"""The EKF's process model: the design model's equations of motion, their Jacobian and its discretisation.

State ``x`` (12,) = ``[pos_ned_m (3), vel_ned_m_s (3), [phi, theta, psi] rad, [p, q, r] rad/s FRD]``, indexed by
the names below (``x[VN]``, ``A[VN, ROLL]``); input ``u = [U1 N, U2, U3, U4 N m]`` (the commanded collective
thrust and body torques); ``h_z`` the rotor angular momentum along body z (kg m^2/s, offboard.lqt). Equations
(docs/paper.md "Plant", with the exact ZYX kinematics instead of the paper's small-angle ones):

* position: ``p' = v``;
* velocity: ``m v' = [0, 0, m g] - U1 b3 + F_drag``, ``b3 = R(eta) e3`` the body z axis in NED, and the design
  model's optional linear body drag ``F_drag = -(c_xy v + (c_z - c_xy) b3 (b3 . v))`` (0 for the paper
  airframe);
* angles: ``eta' = W(eta) w`` (body rates to ZYX Euler rates);
* rates: Euler's equations with the rotor momentum, ``I w' = tau - w x (I w) - w x (0, 0, h_z)``.

:func:`linearize` returns the derivative and the analytic Jacobian ``A = d(x')/dx``, every partial derivative
written out by name (tested against finite differences). :func:`discrete_step` integrates by second-order
Taylor sub-steps of at most ``max_step_s``: ``x+ = x + h x' + h^2/2 g`` with ``g = [v', 0, W w', 0]`` (position
and angles get their h^2/2 acceleration terms; explicit Euler alone leaves a h^2/2 a position bias per step,
a few mm/s on S2 once velocity is fused); its transition matrix ``F = I + h A + h^2/2 G`` is the exact Jacobian
of that map (``G = dg/dx``). The Jacobian is taken at the current estimate, not "around the equilibrium" as
the paper says.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from offboard.config import DesignModel

FloatArray = NDArray[np.float64]

N_STATES = 12
#: state indices: position north, east, down (m); velocity (m/s); roll, pitch, yaw (rad); body rates (rad/s)
PN, PE, PD, VN, VE, VD, ROLL, PITCH, YAW, RATE_P, RATE_Q, RATE_R = range(N_STATES)
POS, VEL, ANGLES, RATES = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)
#: the smallest |cos(theta)| the kinematics divide by (they are singular at theta = +-90 deg)
COS_THETA_FLOOR = 1e-6


class Linearization(NamedTuple):
    """The model at one (x, u): ``xdot`` (12 floats), ``A`` = d(xdot)/dx (12, 12), and what the discretisation
    reuses: the Euler-kinematics matrix ``W`` (3 rows, body rates -> Euler rates) and (sin phi, cos phi,
    sin theta, cos theta floored)."""

    xdot: list[float]
    A: FloatArray
    W: list[list[float]]
    trig: tuple[float, float, float, float]


def euler_kinematics(
    sin_phi: float, cos_phi: float, sin_theta: float, cos_theta: float, w: tuple[float, float, float]
) -> tuple[list[float], list[float], list[float]]:
    """``eta' = W(phi, theta) w`` for a body-frame vector w = (p, q, r), and its partial derivatives
    (cos_theta already floored, :data:`COS_THETA_FLOOR`).

    Returns ``(eta', d eta'/d phi, d eta'/d theta)``, each a 3-list. Used for the angle rows of A (w = the body
    rates) and of G (w = the angular acceleration).
    """
    p, q, r = w
    sf, cf, st = sin_phi, cos_phi, sin_theta
    tt, sec = st / cos_theta, 1.0 / cos_theta
    s = q * sf + r * cf  # (q, r) projected on the roll-rotated z axis
    ds_dphi = q * cf - r * sf
    eta_dot = [p + s * tt, q * cf - r * sf, s * sec]
    d_dphi = [ds_dphi * tt, -q * sf - r * cf, ds_dphi * sec]
    d_dtheta = [s * sec * sec, 0.0, s * st * sec * sec]
    return eta_dot, d_dphi, d_dtheta


def kinematics_matrix(sin_phi: float, cos_phi: float, sin_theta: float, cos_theta: float) -> list[list[float]]:
    """W (3 rows) with ``eta' = W w``: body rates (FRD) to ZYX Euler-angle rates (cos_theta floored)."""
    tt, sec = sin_theta / cos_theta, 1.0 / cos_theta
    return [[1.0, sin_phi * tt, cos_phi * tt], [0.0, cos_phi, -sin_phi], [0.0, sin_phi * sec, cos_phi * sec]]


def linearize(x: ArrayLike, u: ArrayLike, h_z: float, dm: DesignModel) -> Linearization:
    """Derivative and analytic Jacobian of the design model at state x (12,) and input u (4,) (module
    docstring). Every partial derivative is a named scalar written into A at its named indices."""
    _, _, _, vn, ve, vd, phi, theta, psi, p, q, r = x.tolist() if isinstance(x, np.ndarray) else x
    u1, u2, u3, u4 = u.tolist() if isinstance(u, np.ndarray) else u
    m, g = dm.mass_kg, dm.gravity_m_s2
    ixx, iyy, izz = dm.ixx_kg_m2, dm.iyy_kg_m2, dm.izz_kg_m2
    sf, cf, st, sp, cp = math.sin(phi), math.cos(phi), math.sin(theta), math.sin(psi), math.cos(psi)
    ct = math.copysign(max(abs(math.cos(theta)), COS_THETA_FLOOR), math.cos(theta))
    A = np.zeros((N_STATES, N_STATES))

    # position: p' = v
    A[PN, VN] = A[PE, VE] = A[PD, VD] = 1.0

    # velocity: v' = g e3 - (U1/m) b3 - drag, with b3 = R e3 (body z in NED) and its derivatives by the angles
    b3 = (cp * st * cf + sp * sf, sp * st * cf - cp * sf, ct * cf)
    db3 = {
        ROLL: (-cp * st * sf + sp * cf, -sp * st * sf - cp * cf, -ct * sf),
        PITCH: (cp * ct * cf, sp * ct * cf, -st * cf),
        YAW: (-sp * st * cf + cp * sf, cp * st * cf + sp * sf, 0.0),
    }
    k = u1 / m  # thrust acceleration
    acc = [-k * b3[0], -k * b3[1], g - k * b3[2]]
    for col, d in db3.items():  # d v'/d angle = -(U1/m) d b3/d angle
        A[VN, col], A[VE, col], A[VD, col] = -k * d[0], -k * d[1], -k * d[2]
    c_xy, c_z = dm.drag_xy_n_s_m / m, dm.drag_z_n_s_m / m
    if c_xy != 0.0 or c_z != 0.0:  # drag/m = -(c_xy v + dc b3 (b3 . v))
        v = (vn, ve, vd)
        dc = c_z - c_xy
        b3v = b3[0] * vn + b3[1] * ve + b3[2] * vd
        for i in range(3):
            acc[i] -= c_xy * v[i] + dc * b3[i] * b3v
            for j in range(3):  # d v'_i/d v_j
                A[VN + i, VN + j] = -(c_xy if i == j else 0.0) - dc * b3[i] * b3[j]
        for col, d in db3.items():  # d v'/d angle: the drag part
            dv = d[0] * vn + d[1] * ve + d[2] * vd
            for i in range(3):
                A[VN + i, col] -= dc * (d[i] * b3v + b3[i] * dv)

    # angles: eta' = W(eta) w
    eta_dot, deta_dphi, deta_dtheta = euler_kinematics(sf, cf, st, ct, (p, q, r))
    W = kinematics_matrix(sf, cf, st, ct)
    A[ROLL, ROLL], A[PITCH, ROLL], A[YAW, ROLL] = deta_dphi
    A[ROLL, PITCH], A[PITCH, PITCH], A[YAW, PITCH] = deta_dtheta
    A[ANGLES, RATES] = W

    # rates: Euler's equations with the rotor momentum h_z (offboard.lqt)
    p_dot = ((iyy - izz) * q * r - q * h_z + u2) / ixx
    q_dot = ((izz - ixx) * p * r + p * h_z + u3) / iyy
    r_dot = ((ixx - iyy) * p * q + u4) / izz
    A[RATE_P, RATE_Q] = ((iyy - izz) * r - h_z) / ixx
    A[RATE_P, RATE_R] = (iyy - izz) * q / ixx
    A[RATE_Q, RATE_P] = ((izz - ixx) * r + h_z) / iyy
    A[RATE_Q, RATE_R] = (izz - ixx) * p / iyy
    A[RATE_R, RATE_P] = (ixx - iyy) * q / izz
    A[RATE_R, RATE_Q] = (ixx - iyy) * p / izz

    xdot = [vn, ve, vd, *acc, *eta_dot, p_dot, q_dot, r_dot]
    return Linearization(xdot, A, W, (sf, cf, st, ct))


def derivative(x: ArrayLike, u: ArrayLike, h_z: float, dm: DesignModel) -> FloatArray:
    """Continuous-time x' (12,) of the design model at state x (12,) and input u (4,)."""
    return np.array(linearize(x, u, h_z, dm).xdot)


def jacobian(x: ArrayLike, u: ArrayLike, h_z: float, dm: DesignModel) -> FloatArray:
    """Analytic d(x')/dx (12, 12) at (x, u)."""
    return linearize(x, u, h_z, dm).A


def taylor_step(x: ArrayLike, u: ArrayLike, h: float, h_z: float, dm: DesignModel) -> tuple[list[float], FloatArray]:
    """One second-order Taylor step of h seconds: (x+ (12 floats), F = dx+/dx (12, 12)) (module docstring).

    ``g = [v', 0, W w', 0]`` and ``F = I + h A + h^2/2 G`` with ``G = dg/dx`` (added to F in place, block by
    block): its position rows are the velocity rows of A; its angle rows ``d(W w')/d eta`` (w' held) on the
    angle columns and ``W dw'/dw`` on the rate columns (the dW/dt w part of the angular acceleration,
    quadratic in the rates, is left out of g).
    """
    xs = x.tolist() if isinstance(x, np.ndarray) else list(x)
    lin = linearize(xs, u, h_z, dm)
    xdot, A, W = lin.xdot, lin.A, lin.W
    sf, cf, st, ct = lin.trig
    g_angles, dg_dphi, dg_dtheta = euler_kinematics(sf, cf, st, ct, (xdot[RATE_P], xdot[RATE_Q], xdot[RATE_R]))
    hh = 0.5 * h * h
    F = h * A
    F[POS, :] += hh * A[VEL, :]  # G's position rows: d v'/dx
    F[ROLL, ROLL] += hh * dg_dphi[0]  # G's angle rows: d(W w')/d eta (w' held) ...
    F[PITCH, ROLL] += hh * dg_dphi[1]
    F[YAW, ROLL] += hh * dg_dphi[2]
    F[ROLL, PITCH] += hh * dg_dtheta[0]
    F[YAW, PITCH] += hh * dg_dtheta[2]
    dw = A[RATES, RATES].tolist()  # ... and W dw'/dw on the rate columns
    for i in range(3):
        for j in range(3):
            F[ROLL + i, RATE_P + j] += hh * (W[i][0] * dw[0][j] + W[i][1] * dw[1][j] + W[i][2] * dw[2][j])
    F.ravel()[:: N_STATES + 1] += 1.0  # + I
    x_next = [xi + h * di for xi, di in zip(xs, xdot, strict=True)]
    for i in range(3):
        x_next[PN + i] += hh * xdot[VN + i]
        x_next[ROLL + i] += hh * g_angles[i]
    return x_next, F


def discrete_step(
    x: ArrayLike, u: ArrayLike, dt_s: float, dm: DesignModel, h_z: float = 0.0, max_step_s: float = 0.005
) -> tuple[FloatArray, FloatArray]:
    """Propagate x (12,) by dt_s (s) in :func:`taylor_step` sub-steps of at most max_step_s; returns
    (x_next (12,), F (12, 12) = d x_next / d x)."""
    n = max(1, math.ceil(dt_s / max_step_s - 1e-9))
    h = dt_s / n
    xs = np.asarray(x, dtype=float).tolist()
    F = None
    for _ in range(n):
        xs, Fk = taylor_step(xs, u, h, h_z, dm)
        F = Fk if F is None else Fk @ F
    return np.array(xs), F
