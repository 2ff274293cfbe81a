"""A disturbance observer: the unmodelled acceleration (wind, drag, a wrong mass) the NLQT then cancels.

The translational design model says ``v' = a_model``, ``a_model = g e3 - R(phi, theta, psi) e3 U1 / m`` (NED, the
plant equations of docs/paper.md with the design model's m). The truth adds an unknown, slowly varying
acceleration ``d`` (m/s^2, NED): the wind's drag on the airframe, drag on the vehicle's own motion, a mass or thrust
coefficient that is off. The observer estimates it from the estimated velocity, per axis::

    e   = v - v_hat
    v_hat' = a_model + d_hat + l1 e
    d_hat' = l2 e

with ``l1 = 2 zeta w``, ``l2 = w^2``: the error (v - v_hat, d - d_hat) obeys ``s^2 + l1 s + l2``, so a constant
``d`` is recovered exactly (no steady error) with bandwidth ``w`` (``ControllerConfig.disturbance_bandwidth_rad_s``)
and damping ``zeta`` = 0.707. The NLQT subtracts ``d_hat`` from its desired acceleration before the thrust and
attitude inversion (:meth:`offboard.nlqt.NlqtTranslation.step`): integral action through a model, so a steady
wind leaves no steady tracking error of the estimate. ``a_model`` uses the previous command's thrust (it acted
over the step just ended) and the current estimated attitude.

Limits: ``d_hat`` is clamped to :data:`MAX_DISTURBANCE_M_S2` per axis (a fault, not a wind, beyond that); the
estimator does not know ``d`` (the EKF's process model has no wind), so with noisy position measurements its
estimate lags a steady force by about ``d / K_v`` (its velocity gain): the observer zeroes the estimate's error,
not that lag. Pure: no clocks, no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

#: damping of the observer's error dynamics
ZETA = 0.707
#: largest disturbance estimate per axis (m/s^2): half of gravity
MAX_DISTURBANCE_M_S2 = 4.9


def model_acceleration(euler_rad: Sequence[float], thrust_n: float, mass_kg: float,
                       gravity_m_s2: float) -> tuple[float, float, float]:
    """``g e3 - R e3 U1 / m`` (NED, m/s^2): what the design model says thrust ``thrust_n`` (N) at attitude
    ``euler_rad`` = (phi, theta, psi) (rad) does to a vehicle of mass ``mass_kg`` (docs/paper.md, translational)."""
    phi, theta, psi = euler_rad
    cphi, sphi = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(theta), math.sin(theta)
    cpsi, spsi = math.cos(psi), math.sin(psi)
    a = thrust_n / mass_kg
    return (-(cpsi * sth * cphi + spsi * sphi) * a, -(spsi * sth * cphi - cpsi * sphi) * a,
            gravity_m_s2 - cth * cphi * a)


class DisturbanceObserver:
    """Estimates the unmodelled acceleration (NED, m/s^2) per axis (module docstring).

    Args:
        bandwidth_rad_s: the observer's natural frequency w (rad/s, > 0).
        max_dt_s: the longest step integrated in one go (s); a longer gap (a pause) restarts the observer.
    """

    def __init__(self, bandwidth_rad_s: float, max_dt_s: float = 0.05) -> None:
        if not (math.isfinite(bandwidth_rad_s) and bandwidth_rad_s > 0):
            raise ValueError(f"bandwidth_rad_s = {bandwidth_rad_s!r} must be > 0")
        self.bandwidth_rad_s = bandwidth_rad_s
        self._l1 = 2.0 * ZETA * bandwidth_rad_s
        self._l2 = bandwidth_rad_s * bandwidth_rad_s
        self._max_dt = max_dt_s
        self.reset()

    def reset(self) -> None:
        """Forget everything: the next :meth:`update` starts from ``d_hat = 0``."""
        self._t: float | None = None
        self._v_hat = [0.0, 0.0, 0.0]
        #: the disturbance estimate, NED (m/s^2)
        self.d_hat_ned_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def update(self, t_s: float, vel_ned_m_s: Sequence[float],
               model_accel_ned_m_s2: Sequence[float]) -> tuple[float, float, float]:
        """Advance to ``t_s`` (s) given the estimated velocity (NED, m/s) and the model acceleration that acted
        since the previous update (NED, m/s^2, :func:`model_acceleration`); the disturbance estimate (NED, m/s^2).
        The first update (or one after a gap longer than ``max_dt_s``, or a step back in time) only initialises.
        Non-finite inputs leave the estimate as it is."""
        if not all(math.isfinite(c) for c in (t_s, *vel_ned_m_s, *model_accel_ned_m_s2)):
            return self.d_hat_ned_m_s2
        t_prev, self._t = self._t, t_s
        if t_prev is None or not 0.0 <= t_s - t_prev <= self._max_dt:
            self._v_hat = [float(c) for c in vel_ned_m_s]
            return self.d_hat_ned_m_s2
        dt = t_s - t_prev
        l1, l2, cap = self._l1, self._l2, MAX_DISTURBANCE_M_S2
        v_hat, d = self._v_hat, list(self.d_hat_ned_m_s2)
        for i in range(3):
            e = vel_ned_m_s[i] - v_hat[i]
            v_hat[i] += dt * (model_accel_ned_m_s2[i] + d[i] + l1 * e)
            d[i] = min(cap, max(-cap, d[i] + dt * l2 * e))
        self.d_hat_ned_m_s2 = (d[0], d[1], d[2])
        return self.d_hat_ned_m_s2
