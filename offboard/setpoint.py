"""One control tick's setpoint: the estimate, the controller (or the reference itself with ``--controller
px4``), the setpoint message, the input the estimator propagates with, the effort statistics and the
scorer's row. Pure: the session (:mod:`offboard.session`) calls :meth:`SetpointCycle.run` every tick of the
OFFBOARD and FLY phases.

Setpoints (docs/mavlink.md): ``--output actuators`` SET_ACTUATOR_CONTROL_TARGET (U1..U4 normalised by the
vehicle's SIM_THRUST_MAX, SIM_TRQ_*_MAX); ``--output attitude`` SET_ATTITUDE_TARGET (quaternion, thrust, and the
desired body rates with ``--attitude-rates``); ``--controller px4`` SET_POSITION_TARGET_LOCAL_NED (position,
velocity, acceleration, yaw of the reference: the vehicle's own cascade flies).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from offboard import messages as msgs
from offboard.controller import Command, Controller
from offboard.estimation import Estimator
from offboard.frames import wrap_pi
from offboard.loop_stats import ControlStats
from offboard.reference import Trajectory
from offboard.scoring import Scorer, reference_attitude


@dataclass
class SetpointCycle:
    """What a tick needs to make its setpoint (the session's parts; see the module docstring)."""

    mav: mavlink.MAVLink
    target: int
    estimator: Estimator
    controller: Controller | None  # None: 'px4'
    scale: msgs.ActuatorScale
    output: str  # 'actuators' | 'attitude'
    attitude_rates: bool
    hover_u: list[float]  # [m g, 0, 0, 0]: what the vehicle's own controller is modelled to apply
    gravity_m_s2: float
    scorer: Scorer
    control: ControlStats

    def run(self, t_s: float, reference: Trajectory, tracking: bool, scoring: bool,
            offboard_active: bool) -> mavlink.MAVLink_message:  # fmt: skip
        """The setpoint at vehicle time t_s on ``reference``; ``tracking``: count the effort (the scored phase);
        ``scoring``: give the scorer this tick's reference and estimate; ``offboard_active``: the vehicle
        applies our commands (else its own controller flies)."""
        est = self.estimator.estimate(t_s)
        cmd: Command | None = None
        if self.controller is None:
            r = reference.sample(t_s)
            msg = msgs.position_target(self.mav, self.target, t_s, r.pos_ned_m, r.vel_ned_m_s, r.acc_ned_m_s2,
                                       r.yaw_rad)  # fmt: skip
            self.estimator.set_input(t_s, self.hover_u, thrust_known=False, torques_known=False)
            if tracking:
                self.control.add(math.nan, np.full(3, math.nan), False, False, False, False)
        else:
            cmd = self.controller.update(t_s, est, reference)
            if self.output == "actuators":
                controls, clamped = self.scale.normalise(cmd.thrust_n, cmd.torque_frd_n_m)
                msg = msgs.actuator_target(self.mav, self.target, t_s, controls)
            else:
                thrust = self.scale.thrust_norm(cmd.thrust_n)
                clamped = thrust != cmd.thrust_n / self.scale.thrust_max_n
                msg = msgs.attitude_target(self.mav, self.target, t_s, cmd.attitude_d_wxyz, thrust,
                                           cmd.rate_d_frd_rad_s if self.attitude_rates else None)  # fmt: skip
            if cmd.disturbance_ned_m_s2 is not None and hasattr(self.estimator, "set_disturbance"):
                # the EKF's process model then knows what the NLQT cancels (offboard.disturbance)
                self.estimator.set_disturbance(cmd.disturbance_ned_m_s2 if offboard_active else None)
            self.estimator.set_input(t_s, *self._estimator_input(cmd, offboard_active))
            if tracking:
                self.control.add(cmd.thrust_n, cmd.torque_frd_n_m, cmd.saturated, clamped, cmd.tilt_clamped,
                                 cmd.fallback)  # fmt: skip
        if scoring:
            d = cmd.reference_flat if cmd is not None else None
            if d is not None:  # the reference the controller previewed at t_s: no second sampling
                pos, acc, yaw = d[0, :3].tolist(), d[2, :3].tolist(), wrap_pi(float(d[0, 3]))
            else:
                r = reference.sample(t_s)
                pos, acc, yaw = r.pos_ned_m.tolist(), r.acc_ned_m_s2.tolist(), r.yaw_rad
            self.scorer.add_tick(t_s, [*pos, *reference_attitude(acc, yaw, self.gravity_m_s2)],
                                 [*est.pos_ned_m.tolist(), *est.euler_rad.tolist()])  # fmt: skip
        return msg

    def _estimator_input(self, cmd: Command, offboard_active: bool) -> tuple[list[float], bool, bool]:
        """(u, thrust known, torques known): the input the vehicle really applies, as far as we know it. Our
        U1..U4 with --output actuators; with --output attitude only U1 (the vehicle's own attitude loop makes
        the torques: modelled as 0, feeding our LQT's torques instead made the EKF diverge); before OFFBOARD
        hover, and neither known (the vehicle's controller flies)."""
        if not offboard_active:
            return self.hover_u, False, False
        if self.output == "actuators":
            return cmd.u, True, True
        return [cmd.thrust_n, 0.0, 0.0, 0.0], True, False
