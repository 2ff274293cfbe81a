"""The offboard setpoint microservice: SET_POSITION_TARGET_LOCAL_NED, SET_ATTITUDE_TARGET,
SET_ACTUATOR_CONTROL_TARGET -> validated targets for the vehicle.

Each parser is pure: it returns the target the autopilot tracks, or a string saying why the message is
rejected (NaN/inf where the type_mask says "use", values beyond sane limits, unsupported frames or groups).
:class:`SetpointService` hands the target to the vehicle, or the reason (counted, said once a second);
the vehicle keeps its last good command.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from sitl.autopilot import ActuatorTarget, AttitudeTarget, PositionTarget
from sitl.mav.links import Handler, Link, Peer, Send
from sitl.vehicle import Vehicle

FRAME_LOCAL_NED, FRAME_BODY_NED, FRAME_LOCAL_OFFSET_NED, FRAME_BODY_OFFSET_NED = 1, 8, 7, 9
MAX_POSITION_M = 1e5
MAX_VELOCITY_M_S = 100.0
MAX_ACCEL_M_S2 = 100.0
MAX_RATE_RAD_S = 50.0

Parsed = PositionTarget | AttitudeTarget | ActuatorTarget | str


def _within(v: tuple[float, float, float], limit: float) -> bool:
    """All of ``v`` finite and at most ``limit`` in magnitude."""
    return all(math.isfinite(x) and abs(x) <= limit for x in v)


def position_target(msg: mavlink.MAVLink_message) -> Parsed:
    """SET_POSITION_TARGET_LOCAL_NED (frames LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED)."""
    frame = msg.coordinate_frame
    if frame not in (FRAME_LOCAL_NED, FRAME_BODY_NED, FRAME_LOCAL_OFFSET_NED, FRAME_BODY_OFFSET_NED):
        return f"unsupported frame {frame}"
    mask = msg.type_mask
    groups = [("position", (msg.x, msg.y, msg.z), 0b111, MAX_POSITION_M),
              ("velocity", (msg.vx, msg.vy, msg.vz), 0b111 << 3, MAX_VELOCITY_M_S),
              ("acceleration", (msg.afx, msg.afy, msg.afz), 0b111 << 6, MAX_ACCEL_M_S2)]
    vals: list[tuple[float, float, float]] = []
    for name, vec, bits, limit in groups:
        if mask & bits == bits:
            vals.append((math.nan, math.nan, math.nan))
            continue
        if mask & bits:
            return f"{name} must be used or ignored as a whole (type_mask {mask})"
        if not _within(vec, limit):
            return f"{name} not finite or beyond {limit:g}"
        vals.append(vec)
    if mask & (1 << 9):
        return "force setpoints are not supported"
    yaw = math.nan if mask & (1 << 10) else msg.yaw
    yaw_rate = math.nan if mask & (1 << 11) else msg.yaw_rate
    if not (mask & (1 << 10)) and not (math.isfinite(yaw) and abs(yaw) <= 4 * math.pi):
        return "yaw not finite"
    if not (mask & (1 << 11)) and not (math.isfinite(yaw_rate) and abs(yaw_rate) <= MAX_RATE_RAD_S):
        return "yaw rate not finite or too large"
    if all(math.isnan(x[0]) for x in vals) and math.isnan(yaw) and math.isnan(yaw_rate):
        return "type_mask ignores everything"
    return PositionTarget(frame=frame, pos_ned_m=vals[0], vel_ned_m_s=vals[1], acc_ned_m_s2=vals[2],
                          yaw_rad=yaw, yaw_rate_rad_s=yaw_rate)


def attitude_target(msg: mavlink.MAVLink_message) -> Parsed:
    """SET_ATTITUDE_TARGET: quaternion (unit within 10 %) or body rates, and thrust 0..1."""
    mask = msg.type_mask
    use_rates = (mask & 0b111) != 0b111
    use_att = not mask & (1 << 7)
    use_thrust = not mask & (1 << 6)
    q = tuple(msg.q)
    rates = (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)
    if not use_thrust or not (math.isfinite(msg.thrust) and 0.0 <= msg.thrust <= 1.0):
        return "thrust must be given, finite and in [0, 1]"
    if use_att:
        n = math.sqrt(sum(x * x for x in q)) if all(math.isfinite(x) for x in q) else math.nan
        if not (0.9 <= n <= 1.1):
            return "attitude quaternion not finite or not unit"
        q = tuple(x / n for x in q)
    if use_rates and not _within(rates, MAX_RATE_RAD_S):
        return "body rates not finite or too large"
    if not use_att and not use_rates:
        return "type_mask ignores attitude and rates"
    nan3 = (math.nan, math.nan, math.nan)
    return AttitudeTarget(quat_wxyz=q if use_att else (math.nan,) * 4,  # type: ignore[arg-type]
                          rate_frd_rad_s=rates if use_rates else nan3, thrust_norm=msg.thrust)


def actuator_target(msg: mavlink.MAVLink_message) -> Parsed:
    """SET_ACTUATOR_CONTROL_TARGET group 0: roll, pitch, yaw torque -1..1 and thrust 0..1 (controls 0..3)."""
    if msg.group_mlx != 0:
        return f"actuator group {msg.group_mlx} not supported (only 0)"
    c = tuple(msg.controls[:4])
    if not all(math.isfinite(x) for x in c):
        return "actuator controls not finite"
    if not (all(-1.0 <= x <= 1.0 for x in c[:3]) and 0.0 <= c[3] <= 1.0):
        return "actuator controls out of range (roll/pitch/yaw -1..1, thrust 0..1)"
    return ActuatorTarget(roll=c[0], pitch=c[1], yaw=c[2], thrust=c[3])


SETPOINT_PARSERS: dict[str, Callable[[mavlink.MAVLink_message], Parsed]] = {
    "SET_POSITION_TARGET_LOCAL_NED": position_target,
    "SET_ATTITUDE_TARGET": attitude_target,
    "SET_ACTUATOR_CONTROL_TARGET": actuator_target,
}


class SetpointService:
    """Offboard setpoints for one vehicle."""

    def __init__(self, vehicle: Vehicle) -> None:
        self.vehicle = vehicle
        self.handlers: dict[str, Handler] = {name: self.on_setpoint for name in SETPOINT_PARSERS}

    def on_setpoint(self, link: Link, peer: Peer, msg: mavlink.MAVLink_message) -> list[Send]:
        target = SETPOINT_PARSERS[msg.get_type()](msg)
        if isinstance(target, str):
            self.vehicle.reject_setpoint(target)
        else:
            self.vehicle.offboard_setpoint(target)
        return []
