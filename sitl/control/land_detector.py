"""PX4-like multicopter land detector (pure): in_air -> ground_contact -> maybe_landed -> landed.

Conditions, evaluated every call (PX4's ``MulticopterLandDetector``, simplified):

* no vertical movement: ``|v_down| < LNDMC_Z_VEL_MAX``; no horizontal movement: ``|v_xy| < LNDMC_XY_VEL_MAX``;
* low thrust: ``thrust <= MPC_THR_MIN + 0.3 (MPC_THR_HOVER - MPC_THR_MIN)`` (normalised);
* not rotating: ``|rates| < LNDMC_ROT_MAX``;
* ground contact now: no movement and (low thrust or a descent commanded but not happening); when the
  plant's ground contact flag is given it must be True as well;
* maybe landed now: ground contact now and low thrust and not rotating.

Hysteresis: ``ground_contact`` after 0.35 s of "ground contact now", ``maybe_landed`` after 0.25 s of
"maybe landed now" (and ground contact), ``landed`` after ``LNDMC_TRIG_TIME`` of maybe landed. Any
condition failing drops the state at once (a takeoff is never delayed). The owner disarms on ``LANDED``.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence

from sitl.control.params import ControlParams

GROUND_CONTACT_TIME_S = 0.35
MAYBE_LANDED_TIME_S = 0.25


class LandedState(enum.IntEnum):
    """Values follow MAV_LANDED_STATE where one exists (1 on ground, 2 in air)."""

    IN_AIR = 2
    GROUND_CONTACT = 10
    MAYBE_LANDED = 11
    LANDED = 1

    @property
    def mav_landed_state(self) -> int:
        """MAV_LANDED_STATE for EXTENDED_SYS_STATE: 1 on ground (landed / maybe), 2 in air."""
        return 1 if self in (LandedState.LANDED, LandedState.MAYBE_LANDED) else 2


class LandDetector:
    """Land detector; ``landed`` is the initial state (True: the vehicle starts on the ground)."""

    def __init__(self, params: ControlParams, landed: bool = True) -> None:
        self.params = params
        self.reset(landed)

    def reset(self, landed: bool = True) -> None:
        """Restart in the landed (or in-air) state."""
        self._contact_since: float | None = -math.inf if landed else None
        self._maybe_since: float | None = -math.inf if landed else None
        self.state = LandedState.LANDED if landed else LandedState.IN_AIR

    def update(self, t_s: float, vel_ned_m_s: Sequence[float], thrust_norm: float,
               rate_frd_rad_s: Sequence[float] = (0.0, 0.0, 0.0), descent_commanded: bool = False,
               on_ground: bool | None = None) -> LandedState:
        """Evaluate at time ``t_s`` (s).

        Args:
            vel_ned_m_s: velocity estimate (m/s), shape (3,).
            thrust_norm: collective thrust setpoint, 0..1.
            rate_frd_rad_s: body rates (rad/s), shape (3,).
            descent_commanded: the flight task asks to go down (e.g. Land).
            on_ground: the plant's (or a sensor's) ground contact, if known.
        """
        p = self.params
        vals = (*vel_ned_m_s, thrust_norm, *rate_frd_rad_s)
        if not all(map(math.isfinite, vals)) or not math.isfinite(t_s):
            self._contact_since = self._maybe_since = None
            self.state = LandedState.IN_AIR  # unknown: never claim landed (no auto-disarm on bad data)
            return self.state
        vn, ve, vd = vel_ned_m_s
        still = abs(vd) < p.lndmc_z_vel_max and math.hypot(vn, ve) < p.lndmc_xy_vel_max
        low = thrust_norm <= p.mpc_thr_min + 0.3 * (p.mpc_thr_hover - p.mpc_thr_min)
        rot = math.radians(p.lndmc_rot_max)
        rotating = max(map(abs, rate_frd_rad_s)) > rot
        contact = still and (low or descent_commanded) and (on_ground is None or on_ground)
        maybe = contact and low and not rotating
        if not contact:
            self._contact_since = None
        elif self._contact_since is None:
            self._contact_since = t_s
        if not maybe:
            self._maybe_since = None
        elif self._maybe_since is None:
            self._maybe_since = t_s
        if self._maybe_since is not None and t_s - self._maybe_since >= p.lndmc_trig_time:
            self.state = LandedState.LANDED
        elif self._maybe_since is not None and t_s - self._maybe_since >= MAYBE_LANDED_TIME_S:
            self.state = LandedState.MAYBE_LANDED
        elif self._contact_since is not None and t_s - self._contact_since >= GROUND_CONTACT_TIME_S:
            self.state = LandedState.GROUND_CONTACT
        else:
            self.state = LandedState.IN_AIR
        return self.state

    @property
    def landed(self) -> bool:
        """True in the LANDED state."""
        return self.state is LandedState.LANDED
