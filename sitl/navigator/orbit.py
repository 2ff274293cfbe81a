"""DO_ORBIT's flight task (PX4's orbit: POSCTL.ORBIT), pure: approach the circle, then fly around its centre.

The task first flies (shaped, like a reposition) to the point of the circle nearest the vehicle at the orbit's
altitude, then moves a reference around the circle: angle rate ``v / r``, the tangential speed ramped up at
``MPC_ACC_HOR``, with the circle's velocity and centripetal acceleration ``v^2 / r`` as feedforward, so the
vehicle tracks the circle itself. Positive speed is clockwise seen from above (north towards east). The speed is
limited to ``MPC_XY_VEL_MAX`` and to ``sqrt(MPC_ACC_HOR r)`` (the centripetal acceleration the autonomous modes
allow). Yaw per MAV_CMD_DO_ORBIT's ORBIT_YAW_BEHAVIOUR: 0 front to the centre, 1 the initial heading, 2 and 4
uncontrolled (held), 3 tangent to the circle.
"""

from __future__ import annotations

import math

from sitl.control.cascade import Setpoint, StateLike
from sitl.control.flight_tasks import TaskOutput, _Task
from sitl.control.params import ControlParams

YAW_TO_CENTRE, YAW_INITIAL, YAW_UNCONTROLLED, YAW_TANGENT, YAW_RC = 0, 1, 2, 3, 4
#: The circle counts as reached (the orbit proper begins) this close to its nearest point (m).
APPROACH_TOL_M = 0.3


def orbit_speed_limit(params: ControlParams, radius_m: float) -> float:
    """The fastest tangential speed flown on a circle of ``radius_m`` (m/s)."""
    return min(params.mpc_xy_vel_max, math.sqrt(params.mpc_acc_hor * radius_m))


class OrbitTask(_Task):
    """Orbit ``centre_ne_m`` at ``radius_m`` and ``down_m``, ``speed_m_s`` (signed: + clockwise)."""

    def __init__(self, params: ControlParams, state: StateLike, centre_ne_m: tuple[float, float], radius_m: float,
                 speed_m_s: float, down_m: float, yaw_behaviour: int) -> None:
        super().__init__(params, state)
        self.centre = centre_ne_m
        self.radius_m = radius_m
        limit = orbit_speed_limit(params, radius_m)
        self.speed_m_s = math.copysign(min(abs(speed_m_s), limit), speed_m_s)
        self.down_m = down_m
        self.yaw_behaviour = yaw_behaviour
        n, e = state.pos_ned_m[0] - centre_ne_m[0], state.pos_ned_m[1] - centre_ne_m[1]
        self.angle = math.atan2(e, n) if math.hypot(n, e) > 1e-6 else 0.0
        self.circling = False
        self._v = 0.0  # the reference's tangential speed, ramped up

    def _on_circle(self, angle: float) -> tuple[float, float, float]:
        return (self.centre[0] + self.radius_m * math.cos(angle), self.centre[1] + self.radius_m * math.sin(angle),
                self.down_m)

    def update(self, dt_s: float, state: StateLike, ground_contact: bool = False) -> TaskOutput:
        """Approach, then circle."""
        p = self.params
        pos = state.pos_ned_m
        if not self.circling:
            target = self._on_circle(self.angle)
            self.yaw_rad = self._yaw(pos, self.angle)
            sp = self._goto(dt_s, target, p.mpc_xy_cruise, p.mpc_z_v_auto_up, p.mpc_z_v_auto_dn)
            self.circling = self.shaper.at(target, 0.05) and math.dist(pos, target) < APPROACH_TOL_M
            return TaskOutput(sp)
        v_goal = self.speed_m_s
        dv = max(-p.mpc_acc_hor * dt_s, min(p.mpc_acc_hor * dt_s, v_goal - self._v))
        self._v += dv
        r, v = self.radius_m, self._v
        self.angle += v / r * dt_s
        c, s = math.cos(self.angle), math.sin(self.angle)
        pos_sp = self._on_circle(self.angle)
        vel = (-s * v, c * v, 0.0)
        a_t = dv / dt_s
        acc = (-c * v * v / r - s * a_t, -s * v * v / r + c * a_t, 0.0)
        self.yaw_rad = self._yaw(pos, self.angle)
        return TaskOutput(Setpoint(pos_ned_m=pos_sp, vel_ned_m_s=vel, acc_ned_m_s2=acc, yaw_rad=self.yaw_rad))

    def _yaw(self, pos, angle: float) -> float:
        b = self.yaw_behaviour
        if b == YAW_TO_CENTRE:
            return math.atan2(self.centre[1] - pos[1], self.centre[0] - pos[0])
        if b == YAW_TANGENT:
            return angle + math.copysign(math.pi / 2, self.speed_m_s or 1.0)
        return self.yaw_rad
