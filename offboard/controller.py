"""Controller contract and the NLQT (translation) + LQT (attitude) controller wrapper.

The wrapper validates its inputs, clamps dt and fails safe: it never raises inside the loop. A non-finite
estimate or reference gives a level hover-thrust command with ``fallback=True``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from offboard.config import OffboardConfig, load_config
from offboard.frames import euler_to_quat
from offboard.lqt import SPIN_DIRECTION, AttitudeLqt, desaturate_floats, mixing_matrix
from offboard.nlqt import NlqtTranslation
from offboard.trajectories import Trajectory

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Estimate:
    """Vehicle state as the controller sees it. All (3,): NED m, NED m/s, ZYX [phi, theta, psi] rad, FRD
    rad/s."""

    pos_ned_m: FloatArray
    vel_ned_m_s: FloatArray
    euler_rad: FloatArray
    rate_frd_rad_s: FloatArray

    def is_finite(self) -> bool:
        """True if every component is a finite number and every vector has shape (3,)."""
        return self.floats() is not None

    def floats(self) -> list[list[float]] | None:
        """[pos, vel, euler, rate] as four 3-lists of Python floats; None unless every component is a finite
        number and every vector has shape (3,)."""
        out = []
        total = 0.0
        for v in (self.pos_ned_m, self.vel_ned_m_s, self.euler_rad, self.rate_frd_rad_s):
            if isinstance(v, np.ndarray) and v.shape == (3,) and v.dtype == np.float64:
                f = v.tolist()
            else:
                try:
                    f = np.asarray(v, dtype=float).reshape(3).tolist()
                except (TypeError, ValueError):
                    return None
            total += f[0] + f[1] + f[2]  # nan / inf propagate (and inf - inf is nan)
            out.append(f)
        return out if math.isfinite(total) else None


@dataclass(frozen=True)
class Command:
    """Controller output.

    For the torque path: ``thrust_n`` (U1, N, after rotor-limit clamping) and ``torque_frd_n_m`` (U2, U3,
    U4 N m).
    For the attitude-output path (SET_ATTITUDE_TARGET): ``attitude_d_wxyz`` (4,), ``euler_d_rad`` (3,),
    ``rate_d_frd_rad_s`` (3,) and ``thrust_n``.
    """

    t_s: float
    thrust_n: float
    torque_frd_n_m: FloatArray
    euler_d_rad: FloatArray
    rate_d_frd_rad_s: FloatArray
    saturated: bool = False  # rotor speeds (hence U1..U4) clamped to the design model's limits
    tilt_clamped: bool = False  # desired acceleration exceeded the tilt / vertical-thrust limits
    fallback: bool = False  # invalid input: safe hover-ish command
    dt_s: float = 0.0  # step used (clamped), s
    reference_flat: FloatArray | None = None  # (4, 4) flat outputs of the reference at t_s the step tracked

    @property
    def attitude_d_wxyz(self) -> FloatArray:
        """Desired attitude (4,), unit quaternion [w, x, y, z] of ``euler_d_rad``."""
        return euler_to_quat(self.euler_d_rad)

    @property
    def u(self) -> FloatArray:
        """[U1, U2, U3, U4] (4,) as fed to the EKF process model."""
        return np.array(self.u_list)

    @property
    def u_list(self) -> list[float]:
        """:attr:`u` as a list of Python floats."""
        return [self.thrust_n, *self.torque_frd_n_m.tolist()]


@runtime_checkable
class Controller(Protocol):
    """Every controller maps (time, estimate, reference) to a command."""

    def update(self, t_s: float, estimate: Estimate, reference_trajectory: Trajectory) -> Command:
        """One control step at time t_s (s)."""
        ...


class NlqtController:
    """Translational NLQT (offboard.nlqt) + attitude LQT (offboard.lqt), with input validation.

    Args:
        config: offboard configuration; the packaged defaults if None.
    """

    def __init__(self, config: OffboardConfig | None = None) -> None:
        self.config = config if config is not None else load_config()
        dm = self.config.design_model
        self._nlqt = NlqtTranslation(self.config)
        self._att = AttitudeLqt(self.config)
        self._inv_mix = np.linalg.inv(
            mixing_matrix(dm.arm_length_m, dm.thrust_coeff_n_s2, dm.drag_coeff_n_m_s2)
        )
        self._inv_mix_rows = self._inv_mix.tolist()
        self._rotor_inertia = dm.rotor_inertia_kg_m2
        self._mix = mixing_matrix(dm.arm_length_m, dm.thrust_coeff_n_s2, dm.drag_coeff_n_m_s2)
        self._t_prev: float | None = None
        self._h_z = 0.0
        self._yaw_hold = 0.0

    def reset(self) -> None:
        """Forget the previous step (time, rotor momentum)."""
        self._t_prev = None
        self._h_z = 0.0

    def _fallback(self, t_s: float, dt: float) -> Command:
        dm = self.config.design_model
        eul = np.array([0.0, 0.0, self._yaw_hold])
        return Command(
            t_s=t_s,
            thrust_n=dm.mass_kg * dm.gravity_m_s2,
            torque_frd_n_m=np.zeros(3),
            euler_d_rad=eul,
            rate_d_frd_rad_s=np.zeros(3),
            fallback=True,
            dt_s=dt,
        )

    def update(self, t_s: float, estimate: Estimate, reference_trajectory: Trajectory) -> Command:
        """One step. Never raises for bad numbers: returns a fallback command instead (logged)."""
        t_s = float(t_s) if isinstance(t_s, (int, float)) else math.nan
        if not math.isfinite(t_s):
            logger.warning("controller: non-finite time %r, fallback command", t_s)
            return self._fallback(0.0 if self._t_prev is None else self._t_prev, 0.0)
        if self._t_prev is None or t_s < self._t_prev:
            dt = 0.0
        else:
            dt = min(t_s - self._t_prev, self.config.controller.dt_max_s)
        self._t_prev = t_s
        est = estimate.floats() if isinstance(estimate, Estimate) else None
        if est is None:
            logger.warning("controller: invalid estimate at t=%.3f s, fallback command", t_s)
            return self._fallback(t_s, dt)
        pos, vel, eul, rate = est
        try:
            _, thrust_n, eul_d, rate_d, acc_d, _, tilt_clamped, ref0 = self._nlqt.step_floats(
                t_s, pos, vel, eul, reference_trajectory
            )
        except (ValueError, ArithmeticError) as exc:
            logger.warning("controller: reference/NLQT failed at t=%.3f s (%s), fallback command", t_s, exc)
            return self._fallback(t_s, dt)
        if not math.isfinite(thrust_n + acc_d[0] + acc_d[1] + acc_d[2]):
            logger.warning("controller: non-finite NLQT output at t=%.3f s, fallback command", t_s)
            return self._fallback(t_s, dt)
        self._yaw_hold = eul_d[2]
        tau, w_d = self._att.torque_floats(eul, rate, eul_d, rate_d, acc_d, self._h_z)
        # saturation: keep U1 (the altitude loop's), shrink the torques (roll/pitch first, then yaw)
        thrust, torque, w2, saturated = desaturate_floats(thrust_n, tau, self.config.design_model,
                                                          self._inv_mix_rows)  # fmt: skip
        # h_z = Jr sum_i s_i Om_i (rotor_momentum_z on plain floats)
        sq = math.sqrt
        self._h_z = self._rotor_inertia * (
            SPIN_DIRECTION[0] * sq(w2[0]) + SPIN_DIRECTION[1] * sq(w2[1])
            + SPIN_DIRECTION[2] * sq(w2[2]) + SPIN_DIRECTION[3] * sq(w2[3])
        )  # fmt: skip
        return Command(
            t_s=t_s,
            thrust_n=thrust,
            torque_frd_n_m=np.array(torque),
            euler_d_rad=np.array(eul_d),
            rate_d_frd_rad_s=np.array(w_d),
            saturated=saturated,
            tilt_clamped=tilt_clamped,
            dt_s=dt,
            reference_flat=ref0,
        )
