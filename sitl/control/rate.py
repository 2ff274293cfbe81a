"""Rate PID (normalised torque) and control allocation with desaturation onto the plant's mixer.

Gain -> torque mapping (the one place it is defined):

    u_norm   = P e + I int(e) - D d(rate)/dt          (PX4's normalised torque, e = rate_sp - rate)
    torque   = u_norm * torque_max_n_m[axis]           (N m)

with the airframe's published maxima (:class:`ActuatorScale`): ``l b Om_max^2`` for roll and pitch (one
rotor at full speed, its opposite stopped) and ``2 d Om_max^2`` for yaw. Thus ``MC_ROLLRATE_P = 0.15``
on the paper airframe is ``0.15 * 0.751 = 0.113`` N m per rad/s, an angular-acceleration gain of
``0.113 / Ixx = 18.1`` 1/s. The same scale maps SET_ACTUATOR_CONTROL_TARGET's normalised inputs.
Thrust is normalised the same way: ``U1 = thrust_norm * T_max``, ``T_max = 4 b Om_max^2``.

The integrator follows PX4's RateControl: it does not integrate in a direction in which the allocation
saturated, its gain fades with large errors (``1 - (e / 400 deg/s)^2``) and it is bounded by ``MC_*_INT_LIM``.

Allocation priority (PX4's sequential desaturation, simplified): roll/pitch torque first (scaled down only
if the rotors cannot produce it at any thrust), then collective thrust (shifted to make room for roll and
pitch), then yaw (scaled down to fit). The result is passed to :meth:`sitl.mixer.Mixer.inverse`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from sitl.airframe import Airframe
from sitl.control.params import ControlParams
from sitl.mixer import Mixer, MixResult

Vec3 = tuple[float, float, float]
_NO_SAT = (False, False, False, False)
_NO_SAT3 = (False, False, False)


@dataclass(frozen=True)
class ActuatorScale:
    """Maxima that normalised thrust and torques are scaled by.

    Attributes:
        thrust_max_n: ``4 b Om_max^2`` (N): normalised thrust 1.
        torque_max_n_m: (roll ``l b Om_max^2``, pitch ``l b Om_max^2``, yaw ``2 d Om_max^2``) (N m).
    """

    thrust_max_n: float
    torque_max_n_m: Vec3

    @classmethod
    def from_airframe(cls, af: Airframe) -> ActuatorScale:
        """The scale of airframe ``af``."""
        sq = af.rotor.speed_max_rad_s ** 2
        b, d, arm = af.rotor.thrust_coeff_n_s2, af.rotor.drag_coeff_n_m_s2, af.body.arm_length_m
        rp = arm * b * sq
        return cls(4.0 * b * sq, (rp, rp, 2.0 * d * sq))


class RateControl:
    """Body-rate PID in normalised torque units (pure).

    Args:
        params: ``MC_*RATE_P/I/D``, ``MC_*_INT_LIM``, ``IMU_DGYRO_CUTOFF``.
    """

    def __init__(self, params: ControlParams) -> None:
        self.set_params(params)
        self.reset()

    def set_params(self, p: ControlParams) -> None:
        """Adopt new gains (integrators kept)."""
        self.kp = (p.mc_rollrate_p, p.mc_pitchrate_p, p.mc_yawrate_p)
        self.ki = (p.mc_rollrate_i, p.mc_pitchrate_i, p.mc_yawrate_i)
        self.kd = (p.mc_rollrate_d, p.mc_pitchrate_d, p.mc_yawrate_d)
        self.int_lim = (p.mc_rr_int_lim, p.mc_pr_int_lim, p.mc_yr_int_lim)
        self.d_cutoff_hz = p.imu_dgyro_cutoff

    def reset(self) -> None:
        """Zero the integrators and the derivative filter."""
        self.integral: list[float] = [0.0, 0.0, 0.0]
        self.rate_dot: list[float] = [0.0, 0.0, 0.0]
        self._rate_prev: Vec3 | None = None
        self._err: Vec3 = (0.0, 0.0, 0.0)  # the rate error of the last update (rad/s), integrated afterwards

    def update(self, dt_s: float, rate: Vec3, rate_sp: Vec3) -> Vec3:
        """Normalised torque command (roll, pitch, yaw) for body rates ``rate`` -> ``rate_sp`` (rad/s).

        Call :meth:`update_integral` afterwards with the allocation's saturation flags.
        """
        rd = self.rate_dot
        if self._rate_prev is not None:
            pr = self._rate_prev
            fc = self.d_cutoff_hz
            a = 1.0 if fc <= 0.0 else dt_s / (dt_s + 1.0 / (2.0 * math.pi * fc))
            for i in range(3):
                rd[i] += a * ((rate[i] - pr[i]) / dt_s - rd[i])
        self._rate_prev = rate
        kp, kd, it = self.kp, self.kd, self.integral
        self._err = (rate_sp[0] - rate[0], rate_sp[1] - rate[1], rate_sp[2] - rate[2])
        e = self._err
        return (kp[0] * e[0] + it[0] - kd[0] * rd[0],
                kp[1] * e[1] + it[1] - kd[1] * rd[1],
                kp[2] * e[2] + it[2] - kd[2] * rd[2])

    def update_integral(self, dt_s: float, sat_pos: tuple[bool, bool, bool],
                        sat_neg: tuple[bool, bool, bool]) -> None:
        """Integrate the last error, except in directions in which the output saturated."""
        e_all = self._err
        for i in range(3):
            e = e_all[i]
            if (sat_pos[i] and e > 0.0) or (sat_neg[i] and e < 0.0):
                continue
            f = e / 6.981317  # 400 deg/s
            f = max(0.0, 1.0 - f * f)
            v = self.integral[i] + f * self.ki[i] * e * dt_s
            lim = self.int_lim[i]
            if math.isfinite(v):
                self.integral[i] = min(lim, max(-lim, v))


class Allocation(NamedTuple):
    """Result of :meth:`Allocator.allocate` (a NamedTuple: one is built every control tick).

    Attributes:
        mix: the plant mixer's result (rotor speed commands, rad/s; their achieved U1..U4).
        sat_pos, sat_neg: per torque axis (roll, pitch, yaw), the achieved torque is below / above the
            requested one (the rate integrator must not push further that way).
        thrust_changed: the collective had to be moved to make room for roll/pitch.
        rotor_saturated: per rotor, the unconstrained solution was outside the rotor's speed limits.
    """

    mix: MixResult
    sat_pos: tuple[bool, bool, bool]
    sat_neg: tuple[bool, bool, bool]
    thrust_changed: bool
    rotor_saturated: tuple[bool, bool, bool, bool]


class Allocator:
    """Desaturating allocation of (U1, U2, U3, U4) onto squared rotor speeds, then the plant's mixer."""

    def __init__(self, mixer: Mixer) -> None:
        self.mixer = mixer
        inv = np.linalg.pinv(mixer.matrix)
        self._inv = tuple(tuple(float(v) for v in row) for row in inv)
        self._m = tuple(tuple(float(v) for v in row) for row in mixer.matrix)
        col0 = [row[0] for row in self._inv]
        self._uniform_thrust = max(col0) - min(col0) <= 1e-9 * max(abs(c) for c in col0)
        self.lo = mixer.speed_min_rad_s ** 2
        self.hi = mixer.speed_max_rad_s ** 2

    def allocate(self, u1: float, u2: float, u3: float, u4: float) -> Allocation:
        """Allocate with priority roll/pitch > thrust > yaw; all inputs finite (N, N m)."""
        inv, lo, hi = self._inv, self.lo, self.hi
        if not self._uniform_thrust:  # not a symmetric frame: plain clamping by the mixer
            mix = self.mixer.inverse(u1, u2, u3, u4)
            return self._result(mix, (u1, u2, u3, u4), mix.achieved, False, mix.saturated)
        c = inv[0][0] * u1
        rp, yw, s = [], [], []  # per rotor: roll/pitch, yaw and total squared speed (plain loops: every tick)
        for row in inv:
            r, y = row[1] * u2 + row[2] * u3, row[3] * u4
            rp.append(r)
            yw.append(y)
            s.append(c + r + y)
        if min(s) >= lo and max(s) <= hi:
            return Allocation(self.mixer.inverse(u1, u2, u3, u4), _NO_SAT3, _NO_SAT3, False, _NO_SAT)
        rmin, rmax = min(rp), max(rp)
        span = rmax - rmin
        if span > hi - lo:
            k = (hi - lo) / span
            rp = [v * k for v in rp]
            rmin, rmax = rmin * k, rmax * k
        c_new = min(hi - rmax, max(lo - rmin, c))
        ky = 1.0
        for i in range(4):
            v = c_new + rp[i] + yw[i]
            if v > hi and yw[i] > 0.0:
                ky = min(ky, (hi - c_new - rp[i]) / yw[i])
            elif v < lo and yw[i] < 0.0:
                ky = min(ky, (lo - c_new - rp[i]) / yw[i])
        ky = max(0.0, ky)
        sq = [min(hi, max(lo, c_new + rp[i] + ky * yw[i])) for i in range(4)]
        m = self._m
        a = tuple(m[j][0] * sq[0] + m[j][1] * sq[1] + m[j][2] * sq[2] + m[j][3] * sq[3] for j in range(4))
        mix = self.mixer.inverse(*a)
        rs = (not lo <= s[0] <= hi, not lo <= s[1] <= hi, not lo <= s[2] <= hi, not lo <= s[3] <= hi)
        return self._result(mix, (u1, u2, u3, u4), a, abs(c_new - c) > 1e-9 * hi, rs)

    @staticmethod
    def _result(mix: MixResult, req: tuple[float, ...], ach: tuple[float, ...], moved: bool,
                rotor_sat: tuple[bool, bool, bool, bool]) -> Allocation:
        pos = []
        neg = []
        for j in (1, 2, 3):
            tol = 1e-6 * (abs(req[j]) + 1e-6)
            pos.append(ach[j] < req[j] - tol)
            neg.append(ach[j] > req[j] + tol)
        return Allocation(mix, (pos[0], pos[1], pos[2]), (neg[0], neg[1], neg[2]), moved, rotor_sat)
