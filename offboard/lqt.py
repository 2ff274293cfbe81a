"""Rotational LQT (attitude) and the rotor mixing of the design model.

The paper's rotational LQT (eqs 28-30: A = 0, B = diag(1/I), C = I on p, q, r) is only a rate P-controller.
Here each axis is closed on [angle, rate] as a double integrator with b = 1/I (same closed-form ARE as the
translational NLQT, :func:`offboard.nlqt.lqt_gain_2x2`): ``K = [sqrt(q/r), sqrt(2 I sqrt(q/r))]``,
``wn = sqrt(sqrt(q/r)/I)``, zeta = 0.707. Output: body torques U2, U3, U4 (N m, FRD).

Rotor spin table (one place; PAPER.md Fig. 1 reading): rotors 1 front (+x), 2 right (+y), 3 rear, 4 left;
1 and 3 spin clockwise seen from above, i.e. their angular velocity points down = +z FRD; 2 and 4
anticlockwise
(-z). Rotor angular momentum ``h_z = Jr sum_i s_i Om_i = Jr (Om1 + Om3 - Om2 - Om4)``. Euler's equation with
the rotors: ``I w' = tau - w x (I w) - w x (0, 0, h_z)``::

    p' = ((Iyy - Izz) q r - q h_z + U2)/Ixx
    q' = ((Izz - Ixx) p r + p h_z + U3)/Iyy
    r' = ((Ixx - Iyy) p q + U4)/Izz

With the paper's residual ``Om = Om2 + Om4 - Om1 - Om3 = -h_z/Jr`` this is ``p' = ... + (Jr/Ixx) q Om``: the
opposite sign to the paper's eq 29 and to PAPER.md's transcription (which follow Bresciani's z-up frame). With
the paper's Jr = 1.125e-7 kg m^2 the term is ~1e-6 of the control torque either way.
Reaction (drag) torque on the body is opposite to each rotor's spin: ``U4 = d sum_i (-s_i) Om_i^2``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from offboard.config import DesignModel, OffboardConfig
from offboard.frames import as_floats, wrap_pi
from offboard.nlqt import lqt_gain_2x2

FloatArray = NDArray[np.float64]

#: +1: spins clockwise seen from above (angular velocity +z FRD); rotors 1 front, 2 right, 3 rear, 4 left.
SPIN_DIRECTION: tuple[int, int, int, int] = (+1, -1, +1, -1)
#: rotor positions in the body frame (FRD), unit arm length: front, right, rear, left.
ROTOR_POSITION_FRD: tuple[tuple[float, float], ...] = ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))


def mixing_matrix(arm_length_m: float, thrust_coeff: float, drag_coeff: float) -> FloatArray:
    """M (4, 4) with [U1, U2, U3, U4] = M @ Om^2, built from the spin table and the rotor positions.

    Thrust T_i = b Om_i^2 along -z_body at r_i = l (x_i, y_i, 0): tau = r_i x (0, 0, -T_i) = l (-y_i T_i,
    x_i T_i, 0). Drag: -s_i d Om_i^2 about z. This gives PAPER.md's
    U2 = l b (Om4^2 - Om2^2), U3 = l b (Om1^2 - Om3^2), U4 = d (Om2^2 + Om4^2 - Om1^2 - Om3^2).
    """
    M = np.zeros((4, 4))
    for i, ((x, y), s) in enumerate(zip(ROTOR_POSITION_FRD, SPIN_DIRECTION, strict=True)):
        M[0, i] = thrust_coeff
        M[1, i] = -y * arm_length_m * thrust_coeff
        M[2, i] = x * arm_length_m * thrust_coeff
        M[3, i] = -s * drag_coeff
    return M


def rotor_speeds_from_wrench(
    thrust_n: float, torque_frd_n_m: FloatArray, dm: DesignModel, inv_mix: FloatArray | None = None
) -> tuple[FloatArray, bool]:
    """Inverse mixing: rotor speeds (4,) rad/s and a saturation flag (any Om_i^2 clamped to its limits).

    ``inv_mix`` (4, 4): optional precomputed inverse of :func:`mixing_matrix` (saves ~5 us).
    """
    if inv_mix is None:
        inv_mix = np.linalg.inv(mixing_matrix(dm.arm_length_m, dm.thrust_coeff_n_s2, dm.drag_coeff_n_m_s2))
    w2 = (inv_mix @ np.array([thrust_n, *torque_frd_n_m])).tolist()
    lo, hi = dm.rotor_speed_min_rad_s**2, dm.rotor_speed_max_rad_s**2
    saturated = not (lo <= min(w2) and max(w2) <= hi)  # also True for nan
    return np.array([math.sqrt(min(max(v, lo), hi)) if v == v else lo for v in w2]), saturated


def _max_scale(base: list[float], d: list[float], lo: float, hi: float) -> float:
    """Largest s in [0, 1] with lo <= base_i + s d_i <= hi for every i (base already inside)."""
    s = 1.0
    for i in range(len(base)):
        b, di = base[i], d[i]
        if di > 0.0:
            if b + di > hi and (hi - b) / di < s:
                s = (hi - b) / di
        elif di < 0.0 and b + di < lo and (lo - b) / di < s:
            s = (lo - b) / di
    return s if s > 0.0 else 0.0


def desaturate_wrench(
    thrust_n: float, torque_frd_n_m: FloatArray, dm: DesignModel, inv_mix: FloatArray
) -> tuple[float, FloatArray, FloatArray, bool]:
    """Wrench the rotors can make, keeping the collective thrust: (U1 N, [U2, U3, U4] N m, Om (4,) rad/s,
    saturated).

    Clamping each Om_i^2 on its own (:func:`rotor_speeds_from_wrench`) changes U1: a negative Om_i^2 clamped
    up to Om_min^2 adds thrust, so torque saturation on noisy attitudes makes the vehicle climb. Here, as in
    PX4's desaturation but without its thrust changes: U1 is only clamped to [4 b Om_min^2, 4 b Om_max^2];
    then roll/pitch torque is scaled down (one factor, the direction kept) until every rotor fits, and
    then the yaw torque with the room left (yaw has the lowest priority).
    """
    T, tau, w2, saturated = desaturate_floats(thrust_n, torque_frd_n_m, dm, inv_mix.tolist())
    return T, np.array(tau), np.sqrt(np.array(w2)), saturated


def desaturate_floats(
    thrust_n: float, torque_frd_n_m: FloatArray | list[float], dm: DesignModel, inv_mix_rows: list[list[float]]
) -> tuple[float, list[float], list[float], bool]:
    """Plain-float core of :func:`desaturate_wrench`: (U1 N, [U2, U3, U4] N m, Om_i^2 (4) rad^2/s^2,
    saturated); ``inv_mix_rows`` is the inverse mixing matrix as nested lists."""
    lo, hi = dm.rotor_speed_min_rad_s**2, dm.rotor_speed_max_rad_s**2
    t1, t2, t3 = torque_frd_n_m.tolist() if isinstance(torque_frd_n_m, np.ndarray) else torque_frd_n_m
    T = float(thrust_n)
    if not math.isfinite(T + t1 + t2 + t3):
        return 4.0 * dm.thrust_coeff_n_s2 * lo, [0.0, 0.0, 0.0], [lo] * 4, True
    M = inv_mix_rows
    base = [M[0][0] * T, M[1][0] * T, M[2][0] * T, M[3][0] * T]  # equal share of U1 per rotor
    saturated = False
    b0 = base[0]
    if b0 < lo or b0 > hi:  # thrust outside what four rotors can make: clamp it (only then)
        b0 = min(max(b0, lo), hi)
        T = b0 / M[0][0]
        base = [M[i][0] * T for i in range(4)]
        saturated = True
    m0, m1, m2, m3 = M
    d_rp = [m0[1] * t1 + m0[2] * t2, m1[1] * t1 + m1[2] * t2, m2[1] * t1 + m2[2] * t2, m3[1] * t1 + m3[2] * t2]
    # the usual case: the whole wrench fits (both scales are 1; the same floats as the general path below)
    p0, p1, p2, p3 = base[0] + d_rp[0], base[1] + d_rp[1], base[2] + d_rp[2], base[3] + d_rp[3]
    if lo <= p0 <= hi and lo <= p1 <= hi and lo <= p2 <= hi and lo <= p3 <= hi:
        w0, w1, w2_, w3 = p0 + m0[3] * t3, p1 + m1[3] * t3, p2 + m2[3] * t3, p3 + m3[3] * t3
        if lo <= w0 <= hi and lo <= w1 <= hi and lo <= w2_ <= hi and lo <= w3 <= hi:
            return T, [t1, t2, t3], [w0, w1, w2_, w3], saturated
    s_rp = _max_scale(base, d_rp, lo, hi)
    base = [base[0] + s_rp * d_rp[0], base[1] + s_rp * d_rp[1], base[2] + s_rp * d_rp[2], base[3] + s_rp * d_rp[3]]
    d_y = [m0[3] * t3, m1[3] * t3, m2[3] * t3, m3[3] * t3]
    s_y = _max_scale(base, d_y, lo, hi)
    w2 = []
    for b, d in zip(base, d_y, strict=True):  # (clamped for rounding only: the scales keep every rotor inside)
        w = b + s_y * d
        w2.append(lo if w < lo else hi if w > hi else w)
    saturated = saturated or s_rp < 1.0 or s_y < 1.0
    return T, [s_rp * t1, s_rp * t2, s_y * t3], w2, saturated


def rotor_momentum_z(rotor_speed_rad_s: FloatArray, rotor_inertia_kg_m2: float) -> float:
    """h_z = Jr sum_i s_i Om_i (kg m^2/s, FRD z) from the spin table."""
    return rotor_inertia_kg_m2 * float(np.dot(SPIN_DIRECTION, rotor_speed_rad_s))


def body_angular_acceleration(
    rate_frd_rad_s: FloatArray,
    torque_frd_n_m: FloatArray,
    h_z: float,
    inertia_kg_m2: tuple[float, float, float],
) -> FloatArray:
    """Euler's equation with rotor momentum (module docstring): [p', q', r'] in rad/s^2."""
    p, q, r = (float(v) for v in rate_frd_rad_s)
    ixx, iyy, izz = inertia_kg_m2
    return np.array(
        [
            ((iyy - izz) * q * r - q * h_z + torque_frd_n_m[0]) / ixx,
            ((izz - ixx) * p * r + p * h_z + torque_frd_n_m[1]) / iyy,
            ((ixx - iyy) * p * q + torque_frd_n_m[2]) / izz,
        ]
    )


class AttitudeLqt:
    """Per-axis attitude LQT on [angle, rate] (pure core).

    ``tau = K1 (W e_eta) + K2 (w_d - w) + I w'_d + w x (I w + h)``, with e_eta the wrapped Euler-angle error,
    W the Euler-rate -> body-rate map at the current attitude, w_d / w'_d the desired body rate / angular
    acceleration from the desired Euler angles and their derivatives. The last two terms are the optional
    feedforwards ([attitude_lqt] feedforward_accel, feedforward_gyro). With both on, the closed-loop error
    obeys
    ``I e'' + K2 e' + K1 e = 0`` per axis.
    """

    def __init__(self, config: OffboardConfig) -> None:
        dm, a = config.design_model, config.attitude_lqt
        self._inertia = np.array(dm.inertia_kg_m2)
        gains = [
            lqt_gain_2x2(q, r, 1.0 / i)
            for q, r, i in (
                (a.q_roll, a.r_roll, dm.ixx_kg_m2),
                (a.q_pitch, a.r_pitch, dm.iyy_kg_m2),
                (a.q_yaw, a.r_yaw, dm.izz_kg_m2),
            )
        ]
        self.k_angle_n_m_rad = np.array([g[0] for g in gains])
        self.k_rate_n_m_s_rad = np.array([g[1] for g in gains])
        self._ka = tuple(float(v) for v in self.k_angle_n_m_rad)
        self._kr = tuple(float(v) for v in self.k_rate_n_m_s_rad)
        self._ii = dm.inertia_kg_m2
        self._ff_gyro = a.feedforward_gyro
        self._ff_accel = a.feedforward_accel

    def torque(
        self,
        euler_rad: FloatArray,
        rate_frd_rad_s: FloatArray,
        euler_d_rad: FloatArray,
        euler_rate_d_rad_s: FloatArray,
        euler_acc_d_rad_s2: FloatArray,
        h_z: float = 0.0,
    ) -> tuple[FloatArray, FloatArray]:
        """Body torques [U2, U3, U4] (N m) and the desired body rate w_d (rad/s), both (3,).

        Args:
            euler_rad, rate_frd_rad_s: estimated attitude [phi, theta, psi] and body rates [p, q, r].
            euler_d_rad, euler_rate_d_rad_s, euler_acc_d_rad_s2: desired Euler angles and derivatives.
            h_z: rotor angular momentum along body z (kg m^2/s), for the gyroscopic feedforward.
        """
        tau, wd = self.torque_floats(euler_rad, rate_frd_rad_s, euler_d_rad, euler_rate_d_rad_s, euler_acc_d_rad_s2,
                                     h_z)  # fmt: skip
        return np.array(tau), np.array(wd)

    def torque_floats(
        self,
        euler_rad: FloatArray | list[float],
        rate_frd_rad_s: FloatArray | list[float],
        euler_d_rad: FloatArray | list[float],
        euler_rate_d_rad_s: FloatArray | list[float],
        euler_acc_d_rad_s2: FloatArray | list[float],
        h_z: float = 0.0,
    ) -> tuple[list[float], tuple[float, float, float]]:
        """:meth:`torque` on plain floats: ([U2, U3, U4] N m, w_d rad/s)."""
        phi, th, psi = as_floats(euler_rad)
        p, q, r = as_floats(rate_frd_rad_s)
        fd, tdd, psd = as_floats(euler_d_rad)
        # wrapped Euler error, mapped to body axes by W(eta) (Euler rates -> body rates)
        e1, e2, e3 = fd - phi, tdd - th, (psd - psi + math.pi) % (2.0 * math.pi) - math.pi
        cf, sf, ct, st = math.cos(phi), math.sin(phi), math.cos(th), math.sin(th)
        eb = (e1 - st * e3, cf * e2 + sf * ct * e3, -sf * e2 + cf * ct * e3)
        if self._ff_accel:
            d1, d2, d3 = as_floats(euler_rate_d_rad_s)
            a1, a2, a3 = as_floats(euler_acc_d_rad_s2)
            cf, sf, ct, st = math.cos(fd), math.sin(fd), math.cos(tdd), math.sin(tdd)
            wd = (d1 - st * d3, cf * d2 + sf * ct * d3, -sf * d2 + cf * ct * d3)
            # d/dt of W(eta_d) eta'_d, exact
            wdd = (
                a1 - ct * d2 * d3 - st * a3,
                -sf * d1 * d2 + cf * a2 + cf * ct * d1 * d3 - sf * st * d2 * d3 + sf * ct * a3,
                -cf * d1 * d2 - sf * a2 - sf * ct * d1 * d3 - cf * st * d2 * d3 + cf * ct * a3,
            )
        else:
            wd = wdd = (0.0, 0.0, 0.0)
        ka, kr, ii = self._ka, self._kr, self._ii
        tau = [
            ka[0] * eb[0] + kr[0] * (wd[0] - p) + ii[0] * wdd[0],
            ka[1] * eb[1] + kr[1] * (wd[1] - q) + ii[1] * wdd[1],
            ka[2] * eb[2] + kr[2] * (wd[2] - r) + ii[2] * wdd[2],
        ]
        if self._ff_gyro:
            hx, hy, hz = ii[0] * p, ii[1] * q, ii[2] * r + h_z  # I w + h
            tau[0] += q * hz - r * hy
            tau[1] += r * hx - p * hz
            tau[2] += p * hy - q * hx
        return tau, wd


def yaw_error_rad(psi_d_rad: float, psi_rad: float) -> float:
    """Yaw error wrapped to [-pi, pi), rad."""
    return float(wrap_pi(psi_d_rad - psi_rad))


__all__ = [
    "SPIN_DIRECTION",
    "AttitudeLqt",
    "body_angular_acceleration",
    "desaturate_floats",
    "desaturate_wrench",
    "mixing_matrix",
    "rotor_momentum_z",
    "rotor_speeds_from_wrench",
    "yaw_error_rad",
]
