"""Position and velocity loops: position P -> velocity PID -> acceleration -> thrust vector (PX4 style).

The design follows PX4's ``mc_pos_control/PositionControl`` (read, not copied):

1. ``vel_sp = MPC_*_P (pos_sp - pos) + vel_ff`` per axis where a position is set, else the velocity setpoint;
   horizontal speed limited to ``MPC_XY_VEL_MAX``, vertical to ``[-MPC_Z_VEL_MAX_UP, MPC_Z_VEL_MAX_DN]``.
2. ``acc_sp = P (vel_sp - vel) + I int(vel error) + D (acc_ff - d(vel)/dt) + acc_ff``: the derivative acts
   on the measurement (no kick on setpoint steps) relative to the acceleration feedforward (so a known
   acceleration is not damped away, unlike PX4's ``- D d(vel)/dt``); d(vel)/dt low-passed at ``MPC_VELD_LP``.
3. Thrust vector, normalised (``|thr| = T / T_max``, NED, pointing up): the body z axis is
   ``normalize(-a_x, -a_y, g)`` (tilt decoupled from vertical acceleration) limited to ``MPC_TILTMAX_AIR``,
   and the collective is ``(a_z hover/g - hover) / bz_z``, hover = ``MPC_THR_HOVER``.
4. Thrust limits with priority to the vertical axis, keeping ``MPC_THR_XY_MARG`` for horizontal control;
   anti-windup: the vertical integrator stops while its thrust is saturated, the horizontal one is fed back
   the part of the acceleration that could not be produced (tracking anti-windup, gain 2 / P).

NaN means "not set". This core assumes finite state and a consistent setpoint (every axis has a position,
a velocity or an acceleration); :mod:`sitl.control.cascade` checks that. Plain floats: no numpy.
"""

from __future__ import annotations

import math

from sitl.control.params import ControlParams

Vec3 = tuple[float, float, float]


def limit_tilt(bz: Vec3, max_tilt_rad: float) -> Vec3:
    """Tilt a unit body z axis (NED) back to at most ``max_tilt_rad`` from straight down (0, 0, 1)."""
    cos_t = bz[2]
    if cos_t >= math.cos(max_tilt_rad):
        return bz
    hx, hy = bz[0], bz[1]
    h = math.hypot(hx, hy)
    if h < 1e-9:  # pointing straight up: any horizontal direction will do
        hx, hy, h = 1.0, 0.0, 1.0
    s, c = math.sin(max_tilt_rad), math.cos(max_tilt_rad)
    return (s * hx / h, s * hy / h, c)


class PositionControl:
    """Pure position/velocity controller core; one instance per vehicle.

    Args:
        params: gains and limits (:class:`ControlParams`).
        gravity_m_s2: gravity used for the hover-thrust scaling (m/s^2).
    """

    def __init__(self, params: ControlParams, gravity_m_s2: float = 9.81) -> None:
        self.g = gravity_m_s2
        self.set_params(params)
        self.reset()

    def set_params(self, p: ControlParams) -> None:
        """Adopt new parameters (the integrators are kept)."""
        self.p = p
        self.kp = (p.mpc_xy_p, p.mpc_xy_p, p.mpc_z_p)
        self.kv = (p.mpc_xy_vel_p_acc, p.mpc_xy_vel_p_acc, p.mpc_z_vel_p_acc)
        self.ki = (p.mpc_xy_vel_i_acc, p.mpc_xy_vel_i_acc, p.mpc_z_vel_i_acc)
        self.kd = (p.mpc_xy_vel_d_acc, p.mpc_xy_vel_d_acc, p.mpc_z_vel_d_acc)
        self.tilt_max_rad = math.radians(p.mpc_tiltmax_air)
        self.hover = p.mpc_thr_hover
        self.thr_min, self.thr_max = p.mpc_thr_min, p.mpc_thr_max

    def reset(self) -> None:
        """Zero the integrators and forget the velocity history (call on arming / takeoff)."""
        self.vel_int: list[float] = [0.0, 0.0, 0.0]
        self._vel_prev: Vec3 | None = None
        self.vel_dot: list[float] = [0.0, 0.0, 0.0]

    def update(self, dt_s: float, pos: Vec3, vel: Vec3, pos_sp: Vec3, vel_sp_in: Vec3, acc_ff: Vec3,
               ) -> tuple[Vec3, Vec3, Vec3]:
        """One step.

        Args:
            dt_s: step (s), > 0.
            pos, vel: position (m) and velocity (m/s), NED, finite.
            pos_sp, vel_sp_in, acc_ff: setpoints NED (m, m/s, m/s^2); NaN components are "not set".
        Returns:
            (thr_sp, vel_sp, acc_sp): normalised thrust vector NED (``|thr|`` in 0..1, pointing up), the
            velocity setpoint actually used (m/s) and the acceleration setpoint (m/s^2).
        """
        p = self.p
        # ---- velocity derivative on measurement, low-passed (MPC_VELD_LP)
        vd = self.vel_dot
        if self._vel_prev is not None:
            pv = self._vel_prev
            a = 1.0 if p.mpc_veld_lp <= 0.0 else dt_s / (dt_s + 1.0 / (2.0 * math.pi * p.mpc_veld_lp))
            for i in range(3):
                vd[i] += a * ((vel[i] - pv[i]) / dt_s - vd[i])
        self._vel_prev = vel

        # ---- position P (+ velocity feedforward), velocity limits
        vs = [0.0, 0.0, 0.0]
        for i in range(3):
            if pos_sp[i] == pos_sp[i]:
                ff = vel_sp_in[i]
                vs[i] = self.kp[i] * (pos_sp[i] - pos[i]) + (ff if ff == ff else 0.0)
            else:
                vs[i] = vel_sp_in[i]
        if vs[0] == vs[0] and vs[1] == vs[1]:
            n = math.hypot(vs[0], vs[1])
            if n > p.mpc_xy_vel_max:
                vs[0] *= p.mpc_xy_vel_max / n
                vs[1] *= p.mpc_xy_vel_max / n
        if vs[2] == vs[2]:
            vs[2] = min(p.mpc_z_vel_max_dn, max(-p.mpc_z_vel_max_up, vs[2]))

        # ---- velocity PID -> acceleration setpoint
        acc = [0.0, 0.0, 0.0]
        ev = [0.0, 0.0, 0.0]
        for i in range(3):
            ff = acc_ff[i]
            ff = ff if ff == ff else 0.0
            if vs[i] == vs[i]:
                ev[i] = vs[i] - vel[i]
                # D on the measured acceleration relative to the feedforward: no kick on setpoint steps,
                # and a known acceleration feedforward is not damped away.
                acc[i] = self.kv[i] * ev[i] + self.vel_int[i] + self.kd[i] * (ff - vd[i]) + ff
            else:
                acc[i] = ff

        # ---- acceleration -> thrust vector (tilt limited), collective from the vertical acceleration
        g, hover = self.g, self.hover
        n = math.sqrt(acc[0] * acc[0] + acc[1] * acc[1] + g * g)
        bz = limit_tilt((-acc[0] / n, -acc[1] / n, g / n), self.tilt_max_rad)
        ct = (acc[2] * hover / g - hover) / bz[2]
        ct = min(ct, -self.thr_min)
        tx, ty, tz = bz[0] * ct, bz[1] * ct, bz[2] * ct

        # ---- vertical anti-windup, vertical priority, horizontal margin
        if (tz >= -self.thr_min and ev[2] >= 0.0) or (tz <= -self.thr_max and ev[2] <= 0.0):
            ev[2] = 0.0
        thr_max_sq = self.thr_max * self.thr_max
        txy = math.hypot(tx, ty)
        alloc_xy = min(txy, p.mpc_thr_xy_marg)
        tz = max(tz, -math.sqrt(max(0.0, thr_max_sq - alloc_xy * alloc_xy)))
        txy_max = math.sqrt(max(0.0, thr_max_sq - tz * tz))
        if txy > txy_max:
            tx *= txy_max / txy
            ty *= txy_max / txy

        # ---- horizontal tracking anti-windup: feed back what could not be produced
        ax_p, ay_p = tx * g / hover, ty * g / hover
        if acc[0] * acc[0] + acc[1] * acc[1] > ax_p * ax_p + ay_p * ay_p:
            arw = 2.0 / self.kv[0]
            ev[0] -= arw * (acc[0] - ax_p)
            ev[1] -= arw * (acc[1] - ay_p)

        # ---- integrate (only axes under velocity control); vertical integral bounded by g
        vi = self.vel_int
        for i in range(3):
            if vs[i] == vs[i]:
                vi[i] += self.ki[i] * ev[i] * dt_s
        vi[2] = max(-g, min(g, vi[2]))
        return (tx, ty, tz), (vs[0], vs[1], vs[2]), (acc[0], acc[1], acc[2])


__all__ = ["PositionControl", "limit_tilt"]
