"""Rotational LQT (attitude) and the rotor mixing of the design model.

The paper's rotational LQT (eqs 28-30: A = 0, B = diag(1/I), C = I on p, q, r) is only a rate P-controller.
Here each axis is closed on [angle, rate] as a double integrator with b = 1/I (same closed-form ARE as the
translational NLQT, :func:`offboard.nlqt.lqt_gain_2x2`): ``K = [sqrt(q/r), sqrt(2 I sqrt(q/r))]``,
``wn = sqrt(sqrt(q/r)/I)``, zeta = 0.707. Output: body torques U2, U3, U4 (N m, FRD).

Motor lag. When the design model declares one (``motor_time_constant_s`` = tau > 0: the rotors follow their
command as ``T' = (T_cmd - T) / tau``), each axis is designed on the lag-augmented model instead:
state [angle, rate, torque], ``angle' = rate``, ``rate' = torque / I``, ``torque' = (u - torque) / tau``, the
same weights (q on the angle, r on the commanded torque u), the LQR gain ``K = [K1, K2, K3]`` from the
continuous algebraic Riccati equation (:func:`lag_lqt_gain`). The torque state is not measured: the controller
reconstructs it from its own commands through the same lag (:class:`offboard.controller.NlqtController`, as the
EKF's input model does). Ignoring the lag left the packaged 30 rad/s loop about 9 deg of phase margin on a
25 ms lag and a 4 ms control tick; the lag-aware gains leave about 36 deg (tests/offboard/test_lag_lqt.py).
With tau = 0 the closed-form 2x2 gains and arithmetic below are used unchanged.

Rotor spin table (one place; docs/paper.md Fig. 1 reading): rotors 1 front (+x), 2 right (+y), 3 rear, 4 left;
1 and 3 spin clockwise seen from above, i.e. their angular velocity points down = +z FRD; 2 and 4
anticlockwise
(-z). Rotor angular momentum ``h_z = Jr sum_i s_i Om_i = Jr (Om1 + Om3 - Om2 - Om4)``. Euler's equation with
the rotors: ``I w' = tau - w x (I w) - w x (0, 0, h_z)``::

    p' = ((Iyy - Izz) q r - q h_z + U2)/Ixx
    q' = ((Izz - Ixx) p r + p h_z + U3)/Iyy
    r' = ((Ixx - Iyy) p q + U4)/Izz

With the paper's residual ``Om = Om2 + Om4 - Om1 - Om3 = -h_z/Jr`` this is ``p' = ... + (Jr/Ixx) q Om``: the
opposite sign to the paper's eq 29 and to docs/paper.md's transcription (which follow Bresciani's z-up frame). With
the paper's Jr = 1.125e-7 kg m^2 the term is ~1e-6 of the control torque either way.
Reaction (drag) torque on the body is opposite to each rotor's spin: ``U4 = d sum_i (-s_i) Om_i^2``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import solve_continuous_are

from offboard.config import DesignModel, OffboardConfig
from offboard.nlqt import lqt_gain_2x2

FloatArray = NDArray[np.float64]

#: +1: spins clockwise seen from above (angular velocity +z FRD); rotors 1 front, 2 right, 3 rear, 4 left.
SPIN_DIRECTION: tuple[int, int, int, int] = (+1, -1, +1, -1)
#: rotor positions in the body frame (FRD), unit arm length: front, right, rear, left.
ROTOR_POSITION_FRD: tuple[tuple[float, float], ...] = ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))


def mixing_matrix(arm_length_m: float, thrust_coeff: float, drag_coeff: float) -> FloatArray:
    """M (4, 4) with [U1, U2, U3, U4] = M @ Om^2, built from the spin table and the rotor positions.

    Thrust T_i = b Om_i^2 along -z_body at r_i = l (x_i, y_i, 0): tau = r_i x (0, 0, -T_i) = l (-y_i T_i,
    x_i T_i, 0). Drag: -s_i d Om_i^2 about z. This gives docs/paper.md's
    U2 = l b (Om4^2 - Om2^2), U3 = l b (Om1^2 - Om3^2), U4 = d (Om2^2 + Om4^2 - Om1^2 - Om3^2).
    """
    M = np.zeros((4, 4))
    for i, ((x, y), s) in enumerate(zip(ROTOR_POSITION_FRD, SPIN_DIRECTION, strict=True)):
        M[0, i] = thrust_coeff
        M[1, i] = -y * arm_length_m * thrust_coeff
        M[2, i] = x * arm_length_m * thrust_coeff
        M[3, i] = -s * drag_coeff
    return M


class Wrench(NamedTuple):
    """What the rotors can make (:meth:`Mixer.desaturate`): U1 (N), [U2, U3, U4] (N m), the rotor speeds
    squared Om_i^2 (4, rad^2/s^2) that make it, and whether anything was reduced."""

    thrust_n: float
    torque_frd_n_m: tuple[float, float, float]
    rotor_speed_sq: tuple[float, float, float, float]
    saturated: bool


def _max_scale(base: list[float], d: list[float], lo: float, hi: float) -> float:
    """Largest s in [0, 1] with lo <= base_i + s d_i <= hi for every i (base already inside)."""
    s = 1.0
    for b, di in zip(base, d, strict=True):
        if di > 0.0:
            if b + di > hi and (hi - b) / di < s:
                s = (hi - b) / di
        elif di < 0.0 and b + di < lo and (lo - b) / di < s:
            s = (lo - b) / di
    return max(s, 0.0)


class Mixer:
    """The design model's rotors: wrench [U1, U2, U3, U4] <-> rotor speeds, with their limits.

    Args:
        dm: the design model (arm length, thrust and drag coefficients, rotor speed limits, rotor inertia).
    """

    def __init__(self, dm: DesignModel) -> None:
        self.matrix = mixing_matrix(dm.arm_length_m, dm.thrust_coeff_n_s2, dm.drag_coeff_n_m_s2)
        self._inverse = np.linalg.inv(self.matrix).tolist()  # rows: rotors; columns: per unit U1, U2, U3, U4
        self._lo, self._hi = dm.rotor_speed_min_rad_s**2, dm.rotor_speed_max_rad_s**2
        self._thrust_min_n = 4.0 * dm.thrust_coeff_n_s2 * self._lo
        self._rotor_inertia = dm.rotor_inertia_kg_m2

    def rotor_speeds(self, thrust_n: float, torque_frd_n_m: Sequence[float]) -> tuple[list[float], bool]:
        """Inverse mixing: rotor speeds (4, rad/s), each Om_i^2 clamped to its limits, and whether any was
        clamped (the plain inverse, no desaturation: see :meth:`desaturate`)."""
        t1, t2, t3 = torque_frd_n_m
        w2 = [r0 * thrust_n + r1 * t1 + r2 * t2 + r3 * t3 for r0, r1, r2, r3 in self._inverse]
        lo, hi = self._lo, self._hi
        saturated = not (lo <= min(w2) and max(w2) <= hi)  # also True for nan
        return [math.sqrt(hi if v > hi else v if v >= lo else lo) for v in w2], saturated  # (nan -> lo)

    def rotor_momentum(self, rotor_speed_rad_s: Sequence[float]) -> float:
        """h_z = Jr sum_i s_i Om_i (kg m^2/s, FRD z) of these rotor speeds."""
        return rotor_momentum_z(rotor_speed_rad_s, self._rotor_inertia)

    def wrench_momentum(self, thrust_n: float, torque_frd_n_m: Sequence[float]) -> float:
        """h_z (kg m^2/s) of the rotor speeds that make this wrench (the EKF's input model, offboard.ekf)."""
        return self.rotor_momentum(self.rotor_speeds(thrust_n, torque_frd_n_m)[0])

    def desaturate(self, thrust_n: float, torque_frd_n_m: Sequence[float]) -> Wrench:
        """The wrench the rotors can make, keeping the collective thrust.

        Clamping each Om_i^2 on its own (:meth:`rotor_speeds`) changes U1: a negative Om_i^2 clamped up to
        Om_min^2 adds thrust, so torque saturation on noisy attitudes makes the vehicle climb. Here, as in PX4's
        desaturation but without its thrust changes: U1 is only clamped to [4 b Om_min^2, 4 b Om_max^2]; then
        roll/pitch torque is scaled down (one factor, the direction kept) until every rotor fits, and then the
        yaw torque with the room left (yaw has the lowest priority). A non-finite request gives the smallest
        thrust and no torque (saturated).
        """
        lo, hi = self._lo, self._hi
        t1, t2, t3 = torque_frd_n_m
        T = thrust_n
        if not math.isfinite(T + t1 + t2 + t3):
            return Wrench(self._thrust_min_n, (0.0, 0.0, 0.0), (lo,) * 4, True)
        M = self._inverse
        share = M[0][0]  # every rotor's share of U1 (the same for the four)
        saturated = not lo <= share * T <= hi
        if saturated:  # thrust outside what four rotors can make: clamp it (only then)
            T = min(max(share * T, lo), hi) / share
        (m00, m01, m02, m03), (m10, m11, m12, m13), (m20, m21, m22, m23), (m30, m31, m32, m33) = M
        b0, b1, b2, b3 = m00 * T, m10 * T, m20 * T, m30 * T
        d0, d1, d2, d3 = m01 * t1 + m02 * t2, m11 * t1 + m12 * t2, m21 * t1 + m22 * t2, m31 * t1 + m32 * t2
        y0, y1, y2, y3 = m03 * t3, m13 * t3, m23 * t3, m33 * t3
        p0, p1, p2, p3 = b0 + d0, b1 + d1, b2 + d2, b3 + d3
        w0, w1, w2, w3 = p0 + y0, p1 + y1, p2 + y2, p3 + y3
        if (lo <= p0 <= hi and lo <= p1 <= hi and lo <= p2 <= hi and lo <= p3 <= hi
                and lo <= w0 <= hi and lo <= w1 <= hi and lo <= w2 <= hi and lo <= w3 <= hi):
            # every rotor fits the whole wrench: both scales are 1 (the same numbers as scaling by 1 below)
            return Wrench(T, (t1, t2, t3), (w0, w1, w2, w3), saturated)
        s_rp = _max_scale([b0, b1, b2, b3], [d0, d1, d2, d3], lo, hi)
        b0, b1, b2, b3 = b0 + s_rp * d0, b1 + s_rp * d1, b2 + s_rp * d2, b3 + s_rp * d3
        d0, d1, d2, d3 = y0, y1, y2, y3
        s_y = _max_scale([b0, b1, b2, b3], [d0, d1, d2, d3], lo, hi)
        # each Om_i^2 clamped to [lo, hi] for rounding only (the scales keep every rotor inside)
        w0, w1, w2, w3 = b0 + s_y * d0, b1 + s_y * d1, b2 + s_y * d2, b3 + s_y * d3
        rotor_speed_sq = (lo if w0 < lo else hi if w0 > hi else w0, lo if w1 < lo else hi if w1 > hi else w1,
                          lo if w2 < lo else hi if w2 > hi else w2, lo if w3 < lo else hi if w3 > hi else w3)
        return Wrench(T, (s_rp * t1, s_rp * t2, s_y * t3), rotor_speed_sq, saturated or s_rp < 1.0 or s_y < 1.0)


def rotor_momentum_z(rotor_speed_rad_s: Sequence[float], rotor_inertia_kg_m2: float) -> float:
    """h_z = Jr sum_i s_i Om_i (kg m^2/s, FRD z) from the spin table."""
    (s1, s2, s3, s4), (om1, om2, om3, om4) = SPIN_DIRECTION, rotor_speed_rad_s
    return rotor_inertia_kg_m2 * (s1 * om1 + s2 * om2 + s3 * om3 + s4 * om4)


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


def lag_lqt_gain(q: float, r: float, inertia_kg_m2: float, tau_s: float) -> tuple[float, float, float]:
    """LQR gain [K1 (N m/rad), K2 (N m s/rad), K3 (-)] of one attitude axis with a first-order motor lag.

    Model (module docstring): x = [angle, rate, torque], ``A = [[0, 1, 0], [0, 0, 1/I], [0, 0, -1/tau]]``,
    ``B = [0, 0, 1/tau]``; cost ``int q angle^2 + r u^2 dt``; ``K = R^-1 B^T S`` with S from the continuous ARE.
    The torque command is ``u = -K x`` (about the reference). K1 = sqrt(q/r) as in the lag-free design.
    """
    if not tau_s > 0.0:
        raise ValueError(f"motor time constant {tau_s!r} s: the lag-augmented design needs tau > 0")
    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0 / inertia_kg_m2], [0.0, 0.0, -1.0 / tau_s]])
    b = np.array([[0.0], [0.0], [1.0 / tau_s]])
    s = solve_continuous_are(a, b, np.diag([q, 0.0, 0.0]), np.array([[r]]))
    k = (b.T @ s)[0] / r
    return float(k[0]), float(k[1]), float(k[2])


#: With a motor lag, a large angle error does not ask for more rate than this fraction of the design model's
#: torque authority at hover (:func:`hover_angular_authority`) can brake to zero over the error:
#: ``(K1/K2) |e| <= sqrt(2 f alpha |e|)`` (the "square-root controller" of PX4's and ArduPilot's attitude loops).
#: Linear below ``|e| = 2 f alpha (K2/K1)^2`` (0.21 rad for the realistic overlay's roll). Without it the stiff
#: lag-aware loop (q = 200) saturated the rotors on a hand-over in gusts with the design mass 20 % high (roll
#: error 0.33 rad asking for 4.7 N m of 0.6 available), overshot and flipped (seed 1); with 0.5 every cell of
#: issue 18's table flies on seeds 0-2 and 0.8 flipped again (in-memory flights, docs/results.md); on a saturated
#: 0.5 rad step it cuts the overshoot from about 40 % to 15 % (tests/offboard/test_lag_lqt.py).
BRAKING_FRACTION = 0.5


def hover_angular_authority(dm: DesignModel) -> tuple[float, float, float]:
    """The largest angular acceleration (rad/s^2) about x, y, z the design model's rotors make at hover while
    keeping the collective thrust: the room ``min(Om_max^2 - Om_h^2, Om_h^2 - Om_min^2)`` on the two rotors of an
    axis (four for yaw), ``Om_h^2 = m g / (4 b)``."""
    hover = dm.mass_kg * dm.gravity_m_s2 / (4.0 * dm.thrust_coeff_n_s2)
    room = max(min(dm.rotor_speed_max_rad_s**2 - hover, hover - dm.rotor_speed_min_rad_s**2), 0.0)
    roll_pitch = 2.0 * dm.arm_length_m * dm.thrust_coeff_n_s2 * room
    return roll_pitch / dm.ixx_kg_m2, roll_pitch / dm.iyy_kg_m2, 4.0 * dm.drag_coeff_n_m_s2 * room / dm.izz_kg_m2


class AttitudeCommand(NamedTuple):
    """:meth:`AttitudeLqt.torque`'s output: [U2, U3, U4] (N m, FRD) and the desired body rate (rad/s, FRD)."""

    torque_frd_n_m: tuple[float, float, float]
    rate_d_frd_rad_s: tuple[float, float, float]


class AttitudeLqt:
    """Per-axis attitude LQT on [angle, rate] (pure core).

    ``tau = K1 (W e_eta) + K2 (w_d - w) + I w'_d + w x (I w + h)``, with e_eta the wrapped Euler-angle error,
    W the Euler-rate -> body-rate map at the current attitude, w_d / w'_d the desired body rate / angular
    acceleration from the desired Euler angles and their derivatives. The last two terms are the optional
    feedforwards ([attitude_lqt] feedforward_accel, feedforward_gyro). With both on, the closed-loop error
    obeys
    ``I e'' + K2 e' + K1 e = 0`` per axis.

    With a motor lag in the design model (module docstring) the feedforward torque ``tau_d = I w'_d + w x (I w +
    h)`` is also the torque state's reference, and ``K3 (tau_d - tau_hat)`` is added, tau_hat the torque the
    rotors make now (reconstructed by the caller from the commands through the lag). The feedforward of
    ``tau tau_d'`` (the lag's own lead on the reference) is left out: on the project's trajectories tau_d
    changes slowly against the 25 ms lag.
    """

    def __init__(self, config: OffboardConfig) -> None:
        dm, a = config.design_model, config.attitude_lqt
        self._inertia = np.array(dm.inertia_kg_m2)
        axes = ((a.q_roll, a.r_roll, dm.ixx_kg_m2), (a.q_pitch, a.r_pitch, dm.iyy_kg_m2),
                (a.q_yaw, a.r_yaw, dm.izz_kg_m2))  # fmt: skip
        #: the motor lag the gains are designed for (s; 0: none, the closed-form 2x2 design)
        self.motor_time_constant_s = dm.motor_time_constant_s
        if self.motor_time_constant_s > 0.0:
            gains = [lag_lqt_gain(q, r, i, self.motor_time_constant_s) for q, r, i in axes]
        else:
            gains = [(*lqt_gain_2x2(q, r, 1.0 / i), 0.0) for q, r, i in axes]
        self.k_angle_n_m_rad = np.array([g[0] for g in gains])
        self.k_rate_n_m_s_rad = np.array([g[1] for g in gains])
        #: gain on the torque-state error (-, 0 without a motor lag)
        self.k_torque = np.array([g[2] for g in gains])
        self._kt = tuple(float(v) for v in self.k_torque)
        #: per axis, the angular deceleration (rad/s^2) the angle term may plan to brake with (lag only)
        self.braking_rad_s2 = tuple(BRAKING_FRACTION * a for a in hover_angular_authority(dm))
        self._ka = tuple(float(v) for v in self.k_angle_n_m_rad)
        self._kr = tuple(float(v) for v in self.k_rate_n_m_s_rad)
        self._ii = dm.inertia_kg_m2
        self._ff_gyro = a.feedforward_gyro
        self._ff_accel = a.feedforward_accel

    def torque(
        self,
        euler_rad: Sequence[float],
        rate_frd_rad_s: Sequence[float],
        euler_d_rad: Sequence[float],
        euler_rate_d_rad_s: Sequence[float],
        euler_acc_d_rad_s2: Sequence[float],
        h_z: float = 0.0,
        torque_now_frd_n_m: Sequence[float] | None = None,
    ) -> AttitudeCommand:
        """Body torques [U2, U3, U4] (N m) and the desired body rate w_d (rad/s) (class docstring).

        Args:
            euler_rad, rate_frd_rad_s: estimated attitude [phi, theta, psi] and body rates [p, q, r].
            euler_d_rad, euler_rate_d_rad_s, euler_acc_d_rad_s2: desired Euler angles and derivatives.
            h_z: rotor angular momentum along body z (kg m^2/s), for the gyroscopic feedforward.
            torque_now_frd_n_m: with a motor lag, the torque the rotors make now (N m, FRD; the lag state,
                reconstructed from the commands; None: taken at its reference, so the K3 term vanishes); no lag:
                not used.
        """
        phi, th, psi = euler_rad
        p, q, r = rate_frd_rad_s
        fd, tdd, psd = euler_d_rad
        # wrapped Euler error, mapped to body axes by W(eta) (Euler rates -> body rates)
        e1, e2, e3 = fd - phi, tdd - th, (psd - psi + math.pi) % (2.0 * math.pi) - math.pi
        cf, sf, ct, st = math.cos(phi), math.sin(phi), math.cos(th), math.sin(th)
        eb = (e1 - st * e3, cf * e2 + sf * ct * e3, -sf * e2 + cf * ct * e3)
        if self._ff_accel:
            d1, d2, d3 = euler_rate_d_rad_s
            a1, a2, a3 = euler_acc_d_rad_s2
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
        (ka1, ka2, ka3), (kr1, kr2, kr3), (ixx, iyy, izz) = self._ka, self._kr, self._ii
        if self.motor_time_constant_s > 0.0:  # gains designed on the lag: its law (and braking limit) only
            return AttitudeCommand(self._lag_aware(eb, wd, wdd, (p, q, r), h_z, torque_now_frd_n_m), wd)
        tau1 = ka1 * eb[0] + kr1 * (wd[0] - p) + ixx * wdd[0]
        tau2 = ka2 * eb[1] + kr2 * (wd[1] - q) + iyy * wdd[1]
        tau3 = ka3 * eb[2] + kr3 * (wd[2] - r) + izz * wdd[2]
        if self._ff_gyro:
            hx, hy, hz = ixx * p, iyy * q, izz * r + h_z  # I w + h
            tau1 += q * hz - r * hy
            tau2 += r * hx - p * hz
            tau3 += p * hy - q * hx
        return AttitudeCommand((tau1, tau2, tau3), wd)

    def _lag_aware(self, eb: Sequence[float], wd: Sequence[float], wdd: Sequence[float], rate: Sequence[float],
                   h_z: float, torque_now: Sequence[float] | None) -> tuple[float, float, float]:
        """The torque command with a motor lag (class docstring): ``tau_d + K1 e + K2 (w_d - w) + K3 (tau_d -
        tau_hat)``, tau_d the feedforward torque (N m), the angle term within its braking limit
        (:data:`BRAKING_FRACTION`)."""
        p, q, r = rate
        ixx, iyy, izz = self._ii
        ff = [ixx * wdd[0], iyy * wdd[1], izz * wdd[2]]
        if self._ff_gyro:
            hx, hy, hz = ixx * p, iyy * q, izz * r + h_z  # I w + h
            ff[0] += q * hz - r * hy
            ff[1] += r * hx - p * hz
            ff[2] += p * hy - q * hx
        if torque_now is None:
            torque_now = ff
        out = []
        for ka, kr, kt, e, w_d, w, f, t, brake in zip(self._ka, self._kr, self._kt, eb, wd, rate, ff, torque_now,
                                                      self.braking_rad_s2, strict=True):
            # the angle term asks for the rate (K1 / K2) e: at most the rate it can brake to zero over |e|
            rate_max = math.sqrt(2.0 * brake * abs(e))
            if ka * abs(e) > kr * rate_max:
                e = math.copysign(rate_max * kr / ka, e)
            out.append(ka * e + kr * (w_d - w) + f + kt * (f - t))
        return out[0], out[1], out[2]


__all__ = [
    "BRAKING_FRACTION",
    "SPIN_DIRECTION",
    "AttitudeCommand",
    "AttitudeLqt",
    "Mixer",
    "Wrench",
    "body_angular_acceleration",
    "hover_angular_authority",
    "lag_lqt_gain",
    "mixing_matrix",
    "rotor_momentum_z",
]
