"""Frame and attitude conventions, declared once for the whole offboard.

* World frame: NED (x north, y east, z down), metres.
* Body frame: FRD (x forward, y right, z down).
* Euler angles: ZYX (yaw psi, then pitch theta, then roll phi), radians, stored as ``[phi, theta, psi]``.
* Rotation: ``R = Rz(psi) @ Ry(theta) @ Rx(phi)`` maps body (FRD) vectors to world (NED) vectors.
* Quaternion: ``[w, x, y, z]`` (Hamilton, scalar first, as MAVLink sends it), body -> world.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def wrap_pi(angle_rad: float | ArrayLike) -> float | FloatArray:
    """Wrap an angle (scalar or array, rad) to [-pi, pi)."""
    if type(angle_rad) is float or np.isscalar(angle_rad):  # (a float asked first: np.isscalar is a Python call)
        return (float(angle_rad) + math.pi) % (2.0 * math.pi) - math.pi
    a = np.asarray(angle_rad, dtype=float)
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def rotation_body_to_ned(euler_rad: ArrayLike) -> FloatArray:
    """Rotation matrix R (3, 3) = Rz(psi) Ry(theta) Rx(phi) for euler = [phi, theta, psi] (rad)."""
    phi, theta, psi = (float(v) for v in np.asarray(euler_rad, dtype=float))
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array(
        [
            [cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
            [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
            [-st, ct * sf, ct * cf],
        ]
    )


def euler_to_quat(euler_rad: ArrayLike) -> FloatArray:
    """ZYX Euler [phi, theta, psi] (rad) -> unit quaternion [w, x, y, z] with w >= 0."""
    phi, theta, psi = euler_rad.tolist() if isinstance(euler_rad, np.ndarray) else (float(v) for v in euler_rad)
    cf, sf = math.cos(0.5 * phi), math.sin(0.5 * phi)
    ct, st = math.cos(0.5 * theta), math.sin(0.5 * theta)
    cp, sp = math.cos(0.5 * psi), math.sin(0.5 * psi)
    q = [cf * ct * cp + sf * st * sp, sf * ct * cp - cf * st * sp, cf * st * cp + sf * ct * sp,
         cf * ct * sp - sf * st * cp]  # fmt: skip
    return np.array([-v for v in q] if q[0] < 0.0 else q)


def quat_to_euler(quat_wxyz: ArrayLike) -> FloatArray:
    """Quaternion [w, x, y, z] (normalised here) -> ZYX Euler [phi, theta, psi] (rad); psi in [-pi, pi].

    Raises:
        ValueError: if the quaternion is not finite or has zero norm.
    """
    q = np.asarray(quat_wxyz, dtype=float)
    n = float(np.linalg.norm(q))
    if not (math.isfinite(n) and n > 0.0):
        raise ValueError(f"quaternion {q!r} is not finite or has zero norm")
    w, x, y, z = q / n
    phi = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    theta = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    psi = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.array([phi, theta, psi])


def quat_to_rotation(quat_wxyz: ArrayLike) -> FloatArray:
    """Quaternion [w, x, y, z] -> body-to-NED rotation matrix (3, 3)."""
    w, x, y, z = np.asarray(quat_wxyz, dtype=float) / np.linalg.norm(quat_wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def euler_rates_to_body_rates(euler_rad: ArrayLike, euler_rate_rad_s: ArrayLike) -> FloatArray:
    """Body rates [p, q, r] (FRD, rad/s) from ZYX Euler angles and their time derivatives (rad/s)."""
    phi, theta, _ = (float(v) for v in np.asarray(euler_rad, dtype=float))
    dphi, dtheta, dpsi = (float(v) for v in np.asarray(euler_rate_rad_s, dtype=float))
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    return np.array([dphi - st * dpsi, cf * dtheta + sf * ct * dpsi, -sf * dtheta + cf * ct * dpsi])


def body_rates_to_euler_rates(euler_rad: ArrayLike, rate_frd_rad_s: ArrayLike) -> FloatArray:
    """Exact ZYX kinematics: [phi_dot, theta_dot, psi_dot] (rad/s) from body rates [p, q, r] (rad/s).

    Singular at theta = +-pi/2 (cos(theta) is floored at 1e-6 there).
    """
    phi, theta, _ = (float(v) for v in np.asarray(euler_rad, dtype=float))
    p, q, r = (float(v) for v in np.asarray(rate_frd_rad_s, dtype=float))
    cf, sf = math.cos(phi), math.sin(phi)
    ct = math.cos(theta)
    ct = math.copysign(max(abs(ct), 1e-6), ct)
    st = math.sin(theta)
    w = q * sf + r * cf
    return np.array([p + w * st / ct, q * cf - r * sf, w / ct])
