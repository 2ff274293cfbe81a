"""Quaternion helpers, thrust vector -> attitude setpoint, and the attitude P controller (PX4 style).

Quaternions are [w, x, y, z], body FRD -> world NED, as tuples of floats (plain math: faster than numpy
for 4-vectors). The attitude controller follows PX4's ``mc_att_control/AttitudeControl`` (read, not
copied): the error is split into a *reduced* attitude (the shortest rotation that aligns the thrust axis,
roll/pitch) and the remaining yaw, which is weighted by ``MC_YAW_WEIGHT`` so that roll and pitch have
priority; the rate setpoint is ``2 sign(qe_w) qe_xyz * K`` with ``qe = q^-1 qd``, plus the yaw-rate
feedforward mapped to body axes, limited to ``MC_*RATE_MAX``.
"""

from __future__ import annotations

import math

from sitl.control.params import ControlParams

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]


def qmul(a: Quat, b: Quat) -> Quat:
    """Hamilton product ``a (x) b``."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def qconj(q: Quat) -> Quat:
    """Conjugate (the inverse of a unit quaternion)."""
    return (q[0], -q[1], -q[2], -q[3])


def qnormalize(q: Quat) -> Quat:
    """Unit quaternion in the direction of ``q`` (``q`` must not be zero)."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def dcm_z(q: Quat) -> Vec3:
    """Body z axis expressed in world NED (third column of R(q))."""
    w, x, y, z = q
    return (2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y))


def yaw_of(q: Quat) -> float:
    """ZYX yaw (rad) of ``q``."""
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quat_from_yaw(yaw_rad: float) -> Quat:
    """Level attitude with heading ``yaw_rad``."""
    return (math.cos(0.5 * yaw_rad), 0.0, 0.0, math.sin(0.5 * yaw_rad))


def quat_between(u: Vec3, v: Vec3) -> Quat:
    """Shortest-arc rotation taking unit vector ``u`` to unit vector ``v``."""
    d = u[0] * v[0] + u[1] * v[1] + u[2] * v[2]
    cx = u[1] * v[2] - u[2] * v[1]
    cy = u[2] * v[0] - u[0] * v[2]
    cz = u[0] * v[1] - u[1] * v[0]
    if d < -1.0 + 1e-9:  # antiparallel: half-turn about any axis perpendicular to u
        ax = (0.0, -u[2], u[1]) if abs(u[0]) < 0.9 else (-u[1], u[0], 0.0)
        return qnormalize((0.0, ax[0], ax[1], ax[2]))
    return qnormalize((1.0 + d, cx, cy, cz))


def quat_from_dcm_cols(c0: Vec3, c1: Vec3, c2: Vec3) -> Quat:
    """Unit quaternion of the rotation matrix with columns ``c0, c1, c2`` (Shepperd's method)."""
    r00, r10, r20 = c0
    r01, r11, r21 = c1
    r02, r12, r22 = c2
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    elif r00 > r11 and r00 > r22:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        q = ((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s)
    elif r11 > r22:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        q = ((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
        q = ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s)
    return q if q[0] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])


def thrust_to_attitude(thr_ned: Vec3, yaw_rad: float) -> tuple[Quat, float]:
    """Normalised thrust vector (NED, pointing up) and yaw -> (attitude setpoint, collective 0..1).

    The body z axis is ``-thr/|thr|``; the body x axis is the heading direction projected onto the plane
    normal to it (PX4's ``bodyzToAttitude``). Zero thrust gives a level attitude.
    """
    t = math.sqrt(thr_ned[0] * thr_ned[0] + thr_ned[1] * thr_ned[1] + thr_ned[2] * thr_ned[2])
    if t < 1e-9:
        return quat_from_yaw(yaw_rad), 0.0
    bz = (-thr_ned[0] / t, -thr_ned[1] / t, -thr_ned[2] / t)
    yc = (-math.sin(yaw_rad), math.cos(yaw_rad), 0.0)
    bx = (yc[1] * bz[2] - yc[2] * bz[1], yc[2] * bz[0] - yc[0] * bz[2], yc[0] * bz[1] - yc[1] * bz[0])
    if bz[2] < 0.0:
        bx = (-bx[0], -bx[1], -bx[2])
    n = math.sqrt(bx[0] * bx[0] + bx[1] * bx[1] + bx[2] * bx[2])
    if n < 1e-9:  # thrust horizontal and along the heading: choose x straight down
        bx, n = (0.0, 0.0, 1.0), 1.0
    bx = (bx[0] / n, bx[1] / n, bx[2] / n)
    by = (bz[1] * bx[2] - bz[2] * bx[1], bz[2] * bx[0] - bz[0] * bx[2], bz[0] * bx[1] - bz[1] * bx[0])
    return quat_from_dcm_cols(bx, by, bz), t


class AttitudeControl:
    """Quaternion attitude P controller (pure; no state besides its gains).

    Args:
        params: ``MC_ROLL_P``, ``MC_PITCH_P``, ``MC_YAW_P`` (rad/s per rad), ``MC_YAW_WEIGHT``,
            ``MC_*RATE_MAX`` (deg/s).
    """

    def __init__(self, params: ControlParams) -> None:
        self.set_params(params)

    def set_params(self, p: ControlParams) -> None:
        """Adopt new gains and rate limits."""
        self.yaw_w = min(1.0, max(0.0, p.mc_yaw_weight))
        # PX4 divides the yaw gain by the weight, so that the weighted error times gain is MC_YAW_P's.
        kyaw = p.mc_yaw_p / self.yaw_w if self.yaw_w > 1e-4 else p.mc_yaw_p
        self.k = (p.mc_roll_p, p.mc_pitch_p, kyaw)
        self.rate_max = (math.radians(p.mc_rollrate_max), math.radians(p.mc_pitchrate_max),
                         math.radians(p.mc_yawrate_max))

    def update(self, q: Quat, qd: Quat, yaw_rate_ff_rad_s: float = 0.0) -> Vec3:
        """Body-rate setpoint (FRD, rad/s) that turns unit attitude ``q`` towards ``qd``.

        Args:
            q: current attitude (unit).
            qd: desired attitude (unit).
            yaw_rate_ff_rad_s: world-frame yaw rate feedforward (rad/s); NaN counts as 0.
        """
        ez = dcm_z(q)
        ezd = dcm_z(qd)
        qr = quat_between(ez, ezd)
        # thrust axis upside down: the reduced attitude is undefined, use the full one
        qd_red = qd if abs(qr[1]) > 1.0 - 1e-5 or abs(qr[2]) > 1.0 - 1e-5 else qmul(qr, q)
        qm = qmul(qconj(qd_red), qd)
        if qm[0] < 0.0:
            qm = (-qm[0], -qm[1], -qm[2], -qm[3])
        w = min(1.0, max(-1.0, qm[0]))
        z = min(1.0, max(-1.0, qm[3]))
        yw = self.yaw_w
        qd_mix = qmul(qd_red, (math.cos(yw * math.acos(w)), 0.0, 0.0, math.sin(yw * math.asin(z))))
        qe = qmul(qconj(q), qd_mix)
        s = 2.0 if qe[0] >= 0.0 else -2.0
        k = self.k
        rx, ry, rz = s * qe[1] * k[0], s * qe[2] * k[1], s * qe[3] * k[2]
        if yaw_rate_ff_rad_s == yaw_rate_ff_rad_s and yaw_rate_ff_rad_s != 0.0:
            # world z expressed in body axes: third row of R(q)
            qw, qx, qy, qz = q
            rx += 2.0 * (qx * qz - qw * qy) * yaw_rate_ff_rad_s
            ry += 2.0 * (qy * qz + qw * qx) * yaw_rate_ff_rad_s
            rz += (1.0 - 2.0 * (qx * qx + qy * qy)) * yaw_rate_ff_rad_s
        m = self.rate_max
        return (min(m[0], max(-m[0], rx)), min(m[1], max(-m[1], ry)), min(m[2], max(-m[2], rz)))
