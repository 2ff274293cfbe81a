"""Controller contract and the NLQT (translation) + LQT (attitude) controller wrapper.

The wrapper validates its inputs, clamps dt and fails safe: it never raises inside the loop. A non-finite
estimate or reference gives a level hover-thrust command with ``fallback=True``. With
``[controller] disturbance_bandwidth_rad_s`` > 0 a disturbance observer (:mod:`offboard.disturbance`) estimates
the unmodelled acceleration (wind, drag, mass error) and the NLQT cancels it. With a motor lag in the design
model the wrapper reconstructs the torque the rotors make now from its own commands through that lag (the
EKF's input model, :func:`offboard.ekf_model.lagged_input`) for the lag-aware attitude LQT (offboard.lqt).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from offboard.config import DesignModel, OffboardConfig, load_config
from offboard.disturbance import DisturbanceObserver, model_acceleration
from offboard.ekf_model import lagged_input
from offboard.frames import euler_to_quat
from offboard.lqt import AttitudeLqt, Mixer
from offboard.nlqt import NlqtTranslation
from offboard.reference import Trajectory

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)
_FLOAT64 = np.dtype(np.float64)  # (native float64 arrays share this descriptor; any other takes the general path)


class Estimate(NamedTuple):
    """Vehicle state as the controller sees it. All (3,): NED m, NED m/s, ZYX [phi, theta, psi] rad, FRD
    rad/s. (A NamedTuple: built every control tick, a third of a frozen dataclass's construction.)"""

    pos_ned_m: FloatArray
    vel_ned_m_s: FloatArray
    euler_rad: FloatArray
    rate_frd_rad_s: FloatArray
    #: what the NLQT cancels besides gravity (3,) (NED, m/s^2; the EKF's disturbance states and modelled drag)
    disturbance_ned_m_s2: FloatArray | None = None

    def is_finite(self) -> bool:
        """True if every component is a finite number and every vector has shape (3,)."""
        return self.floats() is not None

    def floats(self) -> list[list[float]] | None:
        """[pos, vel, euler, rate] as four 3-lists of Python floats; None unless every component is a finite
        number and every vector has shape (3,)."""
        out = []
        total = 0.0
        for v in (self.pos_ned_m, self.vel_ned_m_s, self.euler_rad, self.rate_frd_rad_s):
            if isinstance(v, np.ndarray) and v.dtype is _FLOAT64 and v.shape == (3,):
                f = v.tolist()
            else:
                try:
                    f = np.asarray(v, dtype=float).reshape(3).tolist()
                except (TypeError, ValueError):
                    return None
            total += f[0] + f[1] + f[2]  # nan / inf propagate (and inf - inf is nan)
            out.append(f)
        return out if math.isfinite(total) else None


class Command(NamedTuple):
    """Controller output (a NamedTuple, built every control tick).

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
    disturbance_ned_m_s2: tuple[float, float, float] | None = None  # the observer's estimate (offboard.disturbance)

    @classmethod
    def hover(cls, t_s: float, dm: DesignModel, yaw_rad: float = 0.0, dt_s: float = 0.0) -> Command:
        """The fail-safe command: hover thrust, no torque, level at ``yaw_rad``, ``fallback=True``."""
        return cls(t_s=t_s, thrust_n=dm.mass_kg * dm.gravity_m_s2, torque_frd_n_m=np.zeros(3),
                   euler_d_rad=np.array([0.0, 0.0, yaw_rad]), rate_d_frd_rad_s=np.zeros(3), fallback=True,
                   dt_s=dt_s)  # fmt: skip

    @property
    def attitude_d_wxyz(self) -> FloatArray:
        """Desired attitude (4,), unit quaternion [w, x, y, z] of ``euler_d_rad``."""
        return euler_to_quat(self.euler_d_rad)

    @property
    def u(self) -> list[float]:
        """[U1 N, U2, U3, U4 N m] as fed to the EKF process model."""
        return [self.thrust_n, *self.torque_frd_n_m.tolist()]


@runtime_checkable
class Controller(Protocol):
    """Every controller maps (time, estimate, reference) to a command. The contract (tests/offboard/
    test_extending.py checks it for every registered controller): it never raises for bad numbers (a non-finite
    estimate gives :meth:`Command.hover` with ``fallback=True``), and its command is finite and within the
    design model's thrust."""

    def update(self, t_s: float, estimate: Estimate, reference_trajectory: Trajectory) -> Command:
        """One control step at time t_s (s): the vehicle-time of the estimate; the reference previewed as needed."""
        ...


class NlqtController:
    """Translational NLQT (offboard.nlqt) + attitude LQT (offboard.lqt), with input validation.

    Args:
        config: offboard configuration; the packaged defaults if None.
    """

    def __init__(self, config: OffboardConfig | None = None) -> None:
        self.config = config if config is not None else load_config()
        self._nlqt = NlqtTranslation(self.config)
        self._att = AttitudeLqt(self.config)
        self._mixer = Mixer(self.config.design_model)
        self._t_prev: float | None = None
        self._h_z = 0.0
        self._yaw_hold = 0.0
        bw = self.config.controller.disturbance_bandwidth_rad_s
        #: the disturbance observer (None: off)
        self.disturbance = DisturbanceObserver(bw, self.config.controller.dt_max_s) if bw > 0 else None
        self._thrust_prev_n: float | None = None
        self._lag_s = self.config.design_model.motor_time_constant_s
        #: the last command [U1 N, U2, U3, U4 N m] (held until the next) and the lag state: what the rotors make
        #: now by the design model's motor lag (both all zero before the first command)
        self._u_cmd = [0.0] * 4
        self._u_now = [0.0] * 4

    def reset(self) -> None:
        """Forget the previous step (time, rotor momentum, disturbance estimate, lag state)."""
        self._t_prev = None
        self._h_z = 0.0
        self._thrust_prev_n = None
        self._u_cmd = [0.0] * 4
        self._u_now = [0.0] * 4
        if self.disturbance is not None:
            self.disturbance.reset()

    def _fallback(self, t_s: float, dt: float) -> Command:
        cmd = Command.hover(t_s, self.config.design_model, self._yaw_hold, dt)
        self._thrust_prev_n = cmd.thrust_n
        self._u_cmd = [cmd.thrust_n, 0.0, 0.0, 0.0]
        return cmd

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
        if self._lag_s > 0.0 and dt > 0.0:  # the lag state at t_s, the last command held since the last step
            self._u_now = lagged_input(self._u_cmd, self._u_now, dt, self._lag_s)[1]
        est = estimate.floats() if isinstance(estimate, Estimate) else None
        if est is None:
            logger.warning("controller: invalid estimate at t=%.3f s, fallback command", t_s)
            return self._fallback(t_s, dt)
        pos, vel, eul, rate = est
        d_hat = None
        if self.disturbance is not None and self._thrust_prev_n is not None:
            dm = self.config.design_model
            a_model = model_acceleration(eul, self._thrust_prev_n, dm.mass_kg, dm.gravity_m_s2)
            d_hat = self.disturbance.update(t_s, vel, a_model)
        elif isinstance(estimate, Estimate) and estimate.disturbance_ned_m_s2 is not None:  # the EKF's own states
            d = [float(c) for c in estimate.disturbance_ned_m_s2]
            d_hat = (d[0], d[1], d[2]) if math.isfinite(d[0] + d[1] + d[2]) else None
        try:
            nl = self._nlqt.step(t_s, pos, vel, eul, reference_trajectory, d_hat)
        except (ValueError, ArithmeticError) as exc:
            logger.warning("controller: reference/NLQT failed at t=%.3f s (%s), fallback command", t_s, exc)
            return self._fallback(t_s, dt)
        if not math.isfinite(nl.thrust_n + sum(nl.euler_acc_d_rad_s2)):
            logger.warning("controller: non-finite NLQT output at t=%.3f s, fallback command", t_s)
            return self._fallback(t_s, dt)
        self._yaw_hold = nl.euler_d_rad[2]
        att = self._att.torque(eul, rate, nl.euler_d_rad, nl.euler_rate_d_rad_s, nl.euler_acc_d_rad_s2, self._h_z,
                               self._u_now[1:] if self._lag_s > 0.0 else None)
        # saturation: keep U1 (the altitude loop's), shrink the torques (roll/pitch first, then yaw)
        wrench = self._mixer.desaturate(nl.thrust_n, att.torque_frd_n_m)
        self._h_z = self._mixer.rotor_momentum(list(map(math.sqrt, wrench.rotor_speed_sq)))
        self._thrust_prev_n = wrench.thrust_n
        if self._lag_s > 0.0:
            self._u_cmd = [wrench.thrust_n, *wrench.torque_frd_n_m]
        return Command(
            t_s=t_s,
            thrust_n=wrench.thrust_n,
            torque_frd_n_m=np.array(wrench.torque_frd_n_m),
            euler_d_rad=np.array(nl.euler_d_rad),
            rate_d_frd_rad_s=np.array(att.rate_d_frd_rad_s),
            saturated=wrench.saturated,
            tilt_clamped=nl.clamped,
            dt_s=dt,
            reference_flat=nl.reference_flat,
            disturbance_ned_m_s2=d_hat,
        )


#: name -> factory(config) of the controllers ``--controller`` can select (besides 'px4', which streams the
#: reference to the vehicle's own cascade). Add an entry to offer a new controller by name.
CONTROLLERS: dict[str, Callable[[OffboardConfig], Controller]] = {"nlqt": NlqtController}
