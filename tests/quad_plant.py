"""A quadrotor plant written out for the tests, independent of the offboard's own model code (and of sitl).

Plant (docs/paper.md, NED/FRD): m a = [0, 0, m g] + R [0, 0, -U1]; exact ZYX Euler kinematics; Euler's
equations with the rotor momentum h_z = Jr (Om1 + Om3 - Om2 - Om4); rotor speeds from the plus-configuration
mixing solved by hand (front, right, rear, left; 1 and 3 clockwise), clipped to [0, Om_max]. RK4.
"""

from __future__ import annotations

import math

import numpy as np

from offboard.config import DesignModel


def rotor_speeds(dm: DesignModel, u: np.ndarray) -> np.ndarray:
    """Plus mixing, solved by hand: U2 = l b (w4 - w2), U3 = l b (w1 - w3), U4 = d (w2 + w4 - w1 - w3)."""
    b, d, arm = dm.thrust_coeff_n_s2, dm.drag_coeff_n_m_s2, dm.arm_length_m
    u1, u2, u3, u4 = u
    w1 = u1 / (4 * b) + u3 / (2 * arm * b) - u4 / (4 * d)
    w3 = u1 / (4 * b) - u3 / (2 * arm * b) - u4 / (4 * d)
    w2 = u1 / (4 * b) - u2 / (2 * arm * b) + u4 / (4 * d)
    w4 = u1 / (4 * b) + u2 / (2 * arm * b) + u4 / (4 * d)
    return np.sqrt(np.clip([w1, w2, w3, w4], 0.0, dm.rotor_speed_max_rad_s**2))


def plant_derivative(dm: DesignModel, x: np.ndarray, u: np.ndarray, h_z: float) -> np.ndarray:
    """x' of x = [pos NED, vel NED, phi, theta, psi, p, q, r] under the wrench u = [U1, U2, U3, U4]."""
    phi, th, psi = x[6:9]
    p, q, r = x[9:12]
    m, g = dm.mass_kg, dm.gravity_m_s2
    ixx, iyy, izz = dm.ixx_kg_m2, dm.iyy_kg_m2, dm.izz_kg_m2
    cf, sf, ct, st, cp, sp = np.cos(phi), np.sin(phi), np.cos(th), np.sin(th), np.cos(psi), np.sin(psi)
    acc = np.array([-(cp * st * cf + sp * sf) * u[0] / m, -(sp * st * cf - cp * sf) * u[0] / m,
                    g - ct * cf * u[0] / m])  # fmt: skip
    euler_dot = np.array([p + (q * sf + r * cf) * st / ct, q * cf - r * sf, (q * sf + r * cf) / ct])
    rate_dot = np.array([((iyy - izz) * q * r - q * h_z + u[1]) / ixx, ((izz - ixx) * p * r + p * h_z + u[2]) / iyy,
                         ((ixx - iyy) * p * q + u[3]) / izz])  # fmt: skip
    return np.concatenate([x[3:6], acc, euler_dot, rate_dot])


def rk4(dm: DesignModel, x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """One RK4 step of dt (s) with the rotors' speeds (and their momentum) from the wrench u."""
    om = rotor_speeds(dm, u)
    made = np.array([dm.thrust_coeff_n_s2 * np.sum(om**2),
                     dm.arm_length_m * dm.thrust_coeff_n_s2 * (om[3] ** 2 - om[1] ** 2),
                     dm.arm_length_m * dm.thrust_coeff_n_s2 * (om[0] ** 2 - om[2] ** 2),
                     dm.drag_coeff_n_m_s2 * (om[1] ** 2 + om[3] ** 2 - om[0] ** 2 - om[2] ** 2)])  # fmt: skip
    h_z = dm.rotor_inertia_kg_m2 * (om[0] + om[2] - om[1] - om[3])
    k1 = plant_derivative(dm, x, made, h_z)
    k2 = plant_derivative(dm, x + 0.5 * dt * k1, made, h_z)
    k3 = plant_derivative(dm, x + 0.5 * dt * k2, made, h_z)
    k4 = plant_derivative(dm, x + dt * k3, made, h_z)
    return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


def euler_to_quat(phi: float, theta: float, psi: float) -> list[float]:
    """ZYX Euler angles -> quaternion [w, x, y, z]."""
    cf, sf = math.cos(phi / 2), math.sin(phi / 2)
    ct, st = math.cos(theta / 2), math.sin(theta / 2)
    cp, sp = math.cos(psi / 2), math.sin(psi / 2)
    return [cf * ct * cp + sf * st * sp, sf * ct * cp - cf * st * sp, cf * st * cp + sf * ct * sp,
            cf * ct * sp - sf * st * cp]  # fmt: skip
