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

:func:`partials` returns the derivative and every partial derivative, written out by name and kept as 3x3
blocks (:class:`Partials`); :func:`jacobian` assembles them into ``A = d(x')/dx`` (tested against finite
differences). :func:`discrete_step` integrates by second-order
Taylor sub-steps of at most ``max_step_s``: ``x+ = x + h x' + h^2/2 g`` with ``g = [v', 0, W w', 0]`` (position
and angles get their h^2/2 acceleration terms; explicit Euler alone leaves a h^2/2 a position bias per step,
a few mm/s on S2 once velocity is fused); its transition matrix ``F = I + h A + h^2/2 G`` is the exact Jacobian
of that map (``G = dg/dx``). The Jacobian is taken at the current estimate, not "around the equilibrium" as
the paper says.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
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
#: F's starting point in :func:`taylor_step` (copied: np.eye costs five times a copy)
_IDENTITY = np.eye(N_STATES)
#: the entries (row, column) of F that :func:`taylor_step` writes besides the identity's zeros and ones, in the
#: order of its list of values (written with one indexed assignment: 41 scalar writes cost 4 us a step)
_F_ENTRIES = (
    (PN, VN), (PE, VE), (PD, VD),
    (PN, ROLL), (PN, PITCH), (PN, YAW), (PE, ROLL), (PE, PITCH), (PE, YAW), (PD, ROLL), (PD, PITCH), (PD, YAW),
    (VN, ROLL), (VN, PITCH), (VN, YAW), (VE, ROLL), (VE, PITCH), (VE, YAW), (VD, ROLL), (VD, PITCH), (VD, YAW),
    (ROLL, ROLL), (PITCH, ROLL), (YAW, ROLL), (ROLL, PITCH), (YAW, PITCH),
    (ROLL, RATE_P), (ROLL, RATE_Q), (ROLL, RATE_R), (PITCH, RATE_P), (PITCH, RATE_Q), (PITCH, RATE_R),
    (YAW, RATE_P), (YAW, RATE_Q), (YAW, RATE_R),
    (RATE_P, RATE_Q), (RATE_P, RATE_R), (RATE_Q, RATE_P), (RATE_Q, RATE_R), (RATE_R, RATE_P), (RATE_R, RATE_Q),
)  # fmt: skip
_F_ENTRIES_FLAT = np.array([r * N_STATES + c for r, c in _F_ENTRIES])


class Trig(NamedTuple):
    """The attitude's trigonometry that the model uses: sin / cos of roll, sin / cos of pitch and tan / sec of
    pitch, cos(theta) floored (:data:`COS_THETA_FLOOR`: the kinematics divide by it)."""

    sin_phi: float
    cos_phi: float
    sin_theta: float
    cos_theta: float
    tan_theta: float
    sec_theta: float


class Partials(NamedTuple):
    """The model at one (x, u): the derivative and its partial derivatives, by 3x3 block (lists of rows).

    ``xdot`` (12); ``dacc_dvel`` = d v'/d v (the drag; None without drag: zero); ``dacc_dang`` = d v'/d [phi,
    theta, psi]; ``deta_droll``, ``deta_dpitch`` = d eta'/d phi, d eta'/d theta (3 each; eta' does not depend on
    psi); ``W`` = d eta'/d w (body rates -> Euler rates); ``drate_drate`` = d w'/d w (Euler's equations);
    ``trig`` (:class:`Trig`) for the discretisation.
    """

    xdot: list[float]
    dacc_dvel: list[list[float]] | None
    dacc_dang: list[list[float]]
    deta_droll: list[float]
    deta_dpitch: list[float]
    W: list[list[float]]
    drate_drate: list[list[float]]
    trig: Trig


def euler_kinematics(trig: Trig, p: float, q: float, r: float) -> tuple[list[float], list[float], list[float]]:
    """``eta' = W(phi, theta) w`` for a body-frame vector w = (p, q, r), and its partial derivatives.

    Returns ``(eta', d eta'/d phi, d eta'/d theta)``, each a 3-list. Used for the angle rows of A (w = the body
    rates) and of G (w = the angular acceleration).
    """
    sf, cf, st, _, tt, sec = trig
    s = q * sf + r * cf  # (q, r) projected on the roll-rotated z axis
    ds_dphi = q * cf - r * sf
    return ([p + s * tt, ds_dphi, s * sec], [ds_dphi * tt, -q * sf - r * cf, ds_dphi * sec],
            [s * sec * sec, 0.0, s * st * sec * sec])  # fmt: skip


def kinematics_matrix(trig: Trig) -> list[list[float]]:
    """W (3 rows) with ``eta' = W w``: body rates (FRD) to ZYX Euler-angle rates."""
    sf, cf, _, _, tt, sec = trig
    return [[1.0, sf * tt, cf * tt], [0.0, cf, -sf], [0.0, sf * sec, cf * sec]]


def attitude_trig(phi: float, theta: float) -> Trig:
    """:class:`Trig` of roll phi and pitch theta (rad)."""
    c_theta = math.cos(theta)
    ct = math.copysign(max(abs(c_theta), COS_THETA_FLOOR), c_theta)
    st = math.sin(theta)
    return Trig(math.sin(phi), math.cos(phi), st, ct, st / ct, 1.0 / ct)


def partials(x: ArrayLike, u: ArrayLike, h_z: float, dm: DesignModel,
             accel_ned_m_s2: Sequence[float] | None = None) -> Partials:
    """The derivative and every partial derivative of the design model at state x (12) and input u (4)
    (module docstring), as named 3x3 blocks; ``accel_ned_m_s2`` (3, NED, m/s^2): an unmodelled acceleration
    added to v' (the EKF's disturbance states; state-independent, so no partial changes)."""
    _, _, _, vn, ve, vd, phi, theta, psi, p, q, r = x.tolist() if isinstance(x, np.ndarray) else x
    u1, u2, u3, u4 = u.tolist() if isinstance(u, np.ndarray) else u
    m, g = dm.mass_kg, dm.gravity_m_s2
    ixx, iyy, izz = dm.ixx_kg_m2, dm.iyy_kg_m2, dm.izz_kg_m2
    trig = attitude_trig(phi, theta)
    sf, cf, st, ct, _, _ = trig
    sp, cp = math.sin(psi), math.cos(psi)

    # velocity: v' = g e3 - (U1/m) b3 - drag, with b3 = R e3 (body z in NED) and its derivatives by the angles
    cpst, spst = cp * st, sp * st
    b3n, b3e, b3d = cpst * cf + sp * sf, spst * cf - cp * sf, ct * cf
    db3n_droll, db3e_droll, db3d_droll = sp * cf - cpst * sf, -spst * sf - cp * cf, -ct * sf
    db3n_dpitch, db3e_dpitch, db3d_dpitch = cp * ct * cf, sp * ct * cf, -st * cf
    db3n_dyaw, db3e_dyaw = cp * sf - spst * cf, b3n  # (d b3/d psi = e3 x b3: no vertical part)
    k = u1 / m  # thrust acceleration
    nk = -k
    acc = [nk * b3n, nk * b3e, g - k * b3d]
    dacc_dang = [[nk * db3n_droll, nk * db3n_dpitch, nk * db3n_dyaw],
                 [nk * db3e_droll, nk * db3e_dpitch, nk * db3e_dyaw],
                 [nk * db3d_droll, nk * db3d_dpitch, 0.0]]  # fmt: skip
    dacc_dvel = None
    c_xy, c_z = dm.drag_xy_n_s_m / m, dm.drag_z_n_s_m / m
    if c_xy != 0.0 or c_z != 0.0:  # drag/m = -(c_xy v + dc b3 (b3 . v))
        b3, v = (b3n, b3e, b3d), (vn, ve, vd)
        dc = c_z - c_xy
        b3v = b3n * vn + b3e * ve + b3d * vd
        dacc_dvel = [[-(c_xy if i == j else 0.0) - dc * b3[i] * b3[j] for j in range(3)] for i in range(3)]
        for j, db3 in enumerate(((db3n_droll, db3e_droll, db3d_droll), (db3n_dpitch, db3e_dpitch, db3d_dpitch),
                                 (db3n_dyaw, db3e_dyaw, 0.0))):  # fmt: skip
            db3v = db3[0] * vn + db3[1] * ve + db3[2] * vd
            for i in range(3):
                dacc_dang[i][j] -= dc * (db3[i] * b3v + b3[i] * db3v)
        for i in range(3):
            acc[i] -= c_xy * v[i] + dc * b3[i] * b3v
    if accel_ned_m_s2 is not None:
        acc = [acc[0] + accel_ned_m_s2[0], acc[1] + accel_ned_m_s2[1], acc[2] + accel_ned_m_s2[2]]

    # angles: eta' = W(eta) w
    eta_dot, deta_droll, deta_dpitch = euler_kinematics(trig, p, q, r)

    # rates: Euler's equations with the rotor momentum h_z (offboard.lqt)
    jyz, jzx, jxy = iyy - izz, izz - ixx, ixx - iyy
    drate_drate = [[0.0, (jyz * r - h_z) / ixx, jyz * q / ixx],
                   [(jzx * r + h_z) / iyy, 0.0, jzx * p / iyy],
                   [jxy * q / izz, jxy * p / izz, 0.0]]  # fmt: skip
    xdot = [vn, ve, vd, *acc, *eta_dot,
            (jyz * q * r - q * h_z + u2) / ixx, (jzx * p * r + p * h_z + u3) / iyy, (jxy * p * q + u4) / izz]
    return Partials(xdot, dacc_dvel, dacc_dang, deta_droll, deta_dpitch, kinematics_matrix(trig), drate_drate,
                    trig)  # fmt: skip


def derivative(x: ArrayLike, u: ArrayLike, h_z: float, dm: DesignModel) -> FloatArray:
    """Continuous-time x' (12,) of the design model at state x (12,) and input u (4,)."""
    return np.array(partials(x, u, h_z, dm).xdot)


def jacobian(x: ArrayLike, u: ArrayLike, h_z: float, dm: DesignModel) -> FloatArray:
    """Analytic A = d(x')/dx (12, 12) at (x, u), assembled from :func:`partials`' blocks."""
    d = partials(x, u, h_z, dm)
    A = np.zeros((N_STATES, N_STATES))
    A[POS, VEL] = np.eye(3)
    if d.dacc_dvel is not None:
        A[VEL, VEL] = d.dacc_dvel
    A[VEL, ANGLES] = d.dacc_dang
    A[ANGLES, ROLL] = d.deta_droll
    A[ANGLES, PITCH] = d.deta_dpitch
    A[ANGLES, RATES] = d.W
    A[RATES, RATES] = d.drate_drate
    return A


def taylor_step(x: ArrayLike, u: ArrayLike, h: float, h_z: float, dm: DesignModel,
                accel_ned_m_s2: Sequence[float] | None = None,
                jacobian: bool = True) -> tuple[list[float], FloatArray | None]:
    """One second-order Taylor step of h seconds: (x+ (12 floats), F = dx+/dx (12, 12)) (module docstring),
    with ``accel_ned_m_s2`` (3, m/s^2) added to v' if given (:func:`partials`); F is None with ``jacobian``
    False (the mean only: a prediction ahead of the filter, a sigma point).

    ``x+ = x + h x' + h^2/2 g`` with ``g = [v', 0, W w', 0]``, and ``F = I + h A + h^2/2 G`` with ``G = dg/dx``,
    written entry by entry from the named partial derivatives: G's position rows are the velocity rows of A;
    its angle rows ``d(W w')/d eta`` (w' held) on the angle columns and ``W dw'/dw`` on the rate columns (the
    dW/dt w part of the angular acceleration, quadratic in the rates, is left out of g).
    """
    xs = x.tolist() if isinstance(x, np.ndarray) else x
    d = partials(xs, u, h_z, dm, accel_ned_m_s2)
    xdot = d.xdot
    g_angles, dg_droll, dg_dpitch = euler_kinematics(d.trig, xdot[RATE_P], xdot[RATE_Q], xdot[RATE_R])
    hh = 0.5 * h * h
    pn, pe, pd, vn, ve, vd, roll, pitch, yaw, p, q, r = xs
    (dpn, dpe, dpd, dvn, dve, dvd, droll, dpitch, dyaw, dp, dq, dr), (g_roll, g_pitch, g_yaw) = xdot, g_angles
    x_next = [pn + h * dpn + hh * dvn, pe + h * dpe + hh * dve, pd + h * dpd + hh * dvd,
              vn + h * dvn, ve + h * dve, vd + h * dvd,
              roll + h * droll + hh * g_roll, pitch + h * dpitch + hh * g_pitch, yaw + h * dyaw + hh * g_yaw,
              p + h * dp, q + h * dq, r + h * dr]  # fmt: skip
    if not jacobian:
        return x_next, None
    (dvn_droll, dvn_dpitch, dvn_dyaw), (dve_droll, dve_dpitch, dve_dyaw), (dvd_droll, dvd_dpitch, dvd_dyaw) = \
        d.dacc_dang  # fmt: skip
    (_, dpdot_dq, dpdot_dr), (dqdot_dp, _, dqdot_dr), (drdot_dp, drdot_dq, _) = d.drate_drate
    (w_rp, w_rq, w_rr), (w_pp, w_pq, w_pr), (w_yp, w_yq, w_yr) = d.W  # W's rows: roll, pitch, yaw
    F = _IDENTITY.copy()
    F.reshape(-1)[_F_ENTRIES_FLAT] = [  # the entries of _F_ENTRIES, in its order (one write instead of 41)
        # position rows: p+ = p + h v + h^2/2 v'
        h, h, h,
        hh * dvn_droll, hh * dvn_dpitch, hh * dvn_dyaw,
        hh * dve_droll, hh * dve_dpitch, hh * dve_dyaw,
        hh * dvd_droll, hh * dvd_dpitch, hh * dvd_dyaw,
        # velocity rows: v+ = v + h v'
        h * dvn_droll, h * dvn_dpitch, h * dvn_dyaw,
        h * dve_droll, h * dve_dpitch, h * dve_dyaw,
        h * dvd_droll, h * dvd_dpitch, h * dvd_dyaw,
        # angle rows on the angles: eta+ = eta + h W w + h^2/2 W w' (eta' depends on roll and pitch, not yaw)
        1.0 + (h * d.deta_droll[0] + hh * dg_droll[0]),
        h * d.deta_droll[1] + hh * dg_droll[1],
        h * d.deta_droll[2] + hh * dg_droll[2],
        h * d.deta_dpitch[0] + hh * dg_dpitch[0],
        h * d.deta_dpitch[2] + hh * dg_dpitch[2],
        # angle rows on the rates: h W + h^2/2 W dw'/dw
        h * w_rp + hh * (w_rq * dqdot_dp + w_rr * drdot_dp),
        h * w_rq + hh * (w_rp * dpdot_dq + w_rr * drdot_dq),
        h * w_rr + hh * (w_rp * dpdot_dr + w_rq * dqdot_dr),
        h * w_pp + hh * (w_pq * dqdot_dp + w_pr * drdot_dp),
        h * w_pq + hh * (w_pp * dpdot_dq + w_pr * drdot_dq),
        h * w_pr + hh * (w_pp * dpdot_dr + w_pq * dqdot_dr),
        h * w_yp + hh * (w_yq * dqdot_dp + w_yr * drdot_dp),
        h * w_yq + hh * (w_yp * dpdot_dq + w_yr * drdot_dq),
        h * w_yr + hh * (w_yp * dpdot_dr + w_yq * dqdot_dr),
        # rate rows: w+ = w + h w'
        h * dpdot_dq, h * dpdot_dr,
        h * dqdot_dp, h * dqdot_dr,
        h * drdot_dp, h * drdot_dq,
    ]  # fmt: skip
    if d.dacc_dvel is not None:  # (the drag) on the position and velocity rows' velocity columns
        for i, row in enumerate(d.dacc_dvel):
            for j, dv_dv in enumerate(row):
                F[PN + i, VN + j] += hh * dv_dv
                F[VN + i, VN + j] += h * dv_dv
    return x_next, F


def discrete_step(
    x: ArrayLike, u: ArrayLike, dt_s: float, dm: DesignModel, h_z: float = 0.0, max_step_s: float = 0.005,
    accel_ned_m_s2: Sequence[float] | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Propagate x (12,) by dt_s (s) in :func:`taylor_step` sub-steps of at most max_step_s, with an unmodelled
    acceleration ``accel_ned_m_s2`` (3, NED, m/s^2) held over the step if given; returns (x_next (12,), F (12, 12)
    = d x_next / d x)."""
    x_next, F, _ = _substeps(x, u, dt_s, dm, h_z, max_step_s, accel_ned_m_s2, False)
    return x_next, F


def disturbed_step(
    x: ArrayLike, u: ArrayLike, dt_s: float, dm: DesignModel, h_z: float, max_step_s: float,
    accel_ned_m_s2: Sequence[float],
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """:func:`discrete_step` and the sensitivity of x_next to the held acceleration: (x_next (12,), F (12, 12),
    G (12, 3) = d x_next / d accel_ned_m_s2). Per sub-step of h the acceleration enters only v' (position
    h^2/2, velocity h), so ``G_{k+1} = F_k G_k + B(h)`` with ``B = [h^2/2 I; h I; 0; 0]`` (the drag carries it
    on through F)."""
    x_next, F, G = _substeps(x, u, dt_s, dm, h_z, max_step_s, accel_ned_m_s2, True)
    assert G is not None
    return x_next, F, G


def _substeps(x: ArrayLike, u: ArrayLike, dt_s: float, dm: DesignModel, h_z: float, max_step_s: float,
              accel_ned_m_s2: Sequence[float] | None, with_g: bool,
              jacobian: bool = True) -> tuple[FloatArray, FloatArray, FloatArray | None]:
    n = max(1, math.ceil(dt_s / max_step_s - 1e-9))
    h = dt_s / n
    xs = x.tolist() if isinstance(x, np.ndarray) else [float(v) for v in x]
    if not jacobian:  # the mean only (propagate_mean)
        for _ in range(n):
            xs = taylor_step(xs, u, h, h_z, dm, accel_ned_m_s2, jacobian=False)[0]
        return np.array(xs), None, None
    B = None
    if with_g:
        B = np.zeros((N_STATES, 3))
        B[POS] = 0.5 * h * h * np.eye(3)
        B[VEL] = h * np.eye(3)
    F = G = None
    for _ in range(n):
        xs, Fk = taylor_step(xs, u, h, h_z, dm, accel_ned_m_s2)
        if F is None:
            F, G = Fk, B
        else:
            F = Fk @ F
            if B is not None:
                G = Fk @ G + B
    return np.array(xs), F, G


#: the disturbance states of the augmented filter (offboard.ekf): an unmodelled NED acceleration (m/s^2)
N_DISTURBANCE = 3
DIST = slice(N_STATES, N_STATES + N_DISTURBANCE)


def lagged_input(u: list[float], lagged: list[float], dt_s: float, tau_s: float) -> tuple[list[float], list[float]]:
    """The commanded input u (4) through a first-order lag of time constant tau_s (s) over dt_s (s), from the
    lagged value ``lagged`` (4): (its mean over the step, its value at the end); (u, lagged) unchanged for
    tau_s <= 0 (no lag modelled)."""
    if tau_s <= 0.0:
        return u, lagged
    lam = math.exp(-dt_s / tau_s)
    f = tau_s / dt_s * (1.0 - lam)
    return ([c + (e - c) * f for c, e in zip(u, lagged, strict=True)],
            [c + (e - c) * lam for c, e in zip(u, lagged, strict=True)])  # fmt: skip


def augmented_step(x: ArrayLike, u: ArrayLike, dt_s: float, dm: DesignModel, h_z: float, max_step_s: float,
                   accel_ned_m_s2: Sequence[float] | None = None) -> tuple[FloatArray, FloatArray]:
    """The filter's process model (offboard.ekf): x (12,) or, with the disturbance states, (15,) = [x (12),
    d (3, NED, m/s^2)], d a random walk (held over the step) added to v'. ``accel_ned_m_s2``: a known
    acceleration added too (the disturbance observer's, offboard.disturbance). Returns (x_next, F = dx_next/dx),
    (12,) and (12, 12) or (15,) and (15, 15) with ``F = [[F12, G], [0, I]]`` (:func:`disturbed_step`)."""
    if len(x) == N_STATES:
        return discrete_step(x, u, dt_s, dm, h_z, max_step_s, accel_ned_m_s2)
    xs = np.asarray(x, dtype=float)
    x12, F12, G = disturbed_step(xs[:N_STATES], u, dt_s, dm, h_z, max_step_s, _held_acceleration(xs, accel_ned_m_s2))
    n = N_STATES + N_DISTURBANCE
    F = np.eye(n)
    F[:N_STATES, :N_STATES] = F12
    F[:N_STATES, DIST] = G
    return np.concatenate([x12, xs[DIST]]), F


def propagate_mean(x: ArrayLike, u: ArrayLike, dt_s: float, dm: DesignModel, h_z: float, max_step_s: float,
                   accel_ned_m_s2: Sequence[float] | None = None) -> FloatArray:
    """:func:`augmented_step`'s x_next alone, the same sub-steps and numbers without building the Jacobian: the
    mean propagated ahead of the filter (:meth:`offboard.ekf.QuadEkf.mean_at`) and the sigma points
    (offboard.ukf). x (12,) or (15,) with the disturbance states (held over the step)."""
    if len(x) == N_STATES:
        return _substeps(x, u, dt_s, dm, h_z, max_step_s, accel_ned_m_s2, False, jacobian=False)[0]
    xs = np.asarray(x, dtype=float)
    x12 = _substeps(xs[:N_STATES], u, dt_s, dm, h_z, max_step_s, _held_acceleration(xs, accel_ned_m_s2), False,
                    jacobian=False)[0]  # fmt: skip
    return np.concatenate([x12, xs[DIST]])


def _held_acceleration(xs: FloatArray, accel_ned_m_s2: Sequence[float] | None) -> list[float]:
    """The acceleration a (15,) state adds to v' over a step: its disturbance states plus the known one."""
    d = xs[DIST].tolist()
    if accel_ned_m_s2 is not None:
        d = [d[0] + accel_ned_m_s2[0], d[1] + accel_ned_m_s2[1], d[2] + accel_ned_m_s2[2]]
    return d


def tilt_balance(x: ArrayLike, dm: DesignModel) -> list[float]:
    """The NED acceleration (3, m/s^2) that the attitude of x (12) holds against in a steady hover: with the thrust
    that carries the weight (``U1 = m g / b3_z``, b3 the body z axis in NED), the design model's horizontal
    acceleration ``-g b3_xy / b3_z`` plus its drag at x's velocity, negated, so that ``a_model + d = 0``. Zero
    when level and still; vertical part 0 (the thrust is unknown, the weight is assumed carried)."""
    xs = x.tolist() if isinstance(x, np.ndarray) else list(x)
    b3z = math.cos(xs[ROLL]) * math.cos(xs[PITCH])
    if b3z < 0.5:  # beyond 60 deg of tilt this is no hover
        return [0.0, 0.0, 0.0]
    hover = [dm.mass_kg * dm.gravity_m_s2 / b3z, 0.0, 0.0, 0.0]
    acc = partials(xs, hover, 0.0, dm).xdot[VEL]
    return [-acc[0], -acc[1], 0.0]


def disturbance_feedforward(x: ArrayLike, dm: DesignModel) -> list[float]:
    """What the NLQT must cancel besides gravity (NED, m/s^2): the disturbance states of x (15,) plus the
    design model's drag at x's velocity and attitude (0 for the paper airframe). The NLQT inverts thrust and
    gravity only (offboard.nlqt), so the rest of the acceleration the filter's model predicts goes here."""
    xs = x.tolist() if isinstance(x, np.ndarray) else list(x)
    acc = partials(xs[:N_STATES], [0.0, 0.0, 0.0, 0.0], 0.0, dm).xdot[VEL]  # no thrust: gravity + drag
    d = xs[N_STATES:N_STATES + N_DISTURBANCE]
    return [acc[0] + d[0], acc[1] + d[1], acc[2] - dm.gravity_m_s2 + d[2]]
