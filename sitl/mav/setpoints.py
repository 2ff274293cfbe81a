"""The offboard setpoint microservice: SET_POSITION_TARGET_LOCAL_NED, SET_POSITION_TARGET_GLOBAL_INT,
SET_ATTITUDE_TARGET, SET_ACTUATOR_CONTROL_TARGET -> validated targets for the vehicle, read as PX4 reads them.

Each parser is pure: it returns the target the autopilot tracks, or a string saying why the message is
rejected (NaN/inf where the type_mask says "use", values beyond sane limits, unsupported frames or groups).
:class:`SetpointService` hands the target to the vehicle, or the reason (counted, said once a second);
the vehicle keeps its last good command.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from sitl.autopilot import ActuatorTarget, AttitudeTarget, PositionTarget
from sitl.geodesy import Home
from sitl.mav.links import Handler, Link, Peer, Send
from sitl.vehicle import Vehicle

FRAME_LOCAL_NED, FRAME_BODY_NED, FRAME_LOCAL_OFFSET_NED, FRAME_BODY_OFFSET_NED = 1, 8, 7, 9
LOCAL_FRAMES = (FRAME_LOCAL_NED, FRAME_LOCAL_OFFSET_NED, FRAME_BODY_NED, FRAME_BODY_OFFSET_NED)
#: SET_POSITION_TARGET_GLOBAL_INT frames -> the altitude's reference: PX4's *_INT frames (5, 6, 11) and the
#: canonical frames MAVLink now names for the message (0, 3, 10), which mean the same
GLOBAL_FRAMES = {0: "amsl", 5: "amsl", 3: "home", 6: "home", 10: "terrain", 11: "terrain"}
MAX_POSITION_M = 1e5
MAX_VELOCITY_M_S = 100.0
MAX_ACCEL_M_S2 = 100.0
MAX_RATE_RAD_S = 50.0
#: POSITION_TARGET_TYPEMASK bits
FORCE_SET, YAW_IGNORE, YAW_RATE_IGNORE = 1 << 9, 1 << 10, 1 << 11
#: ATTITUDE_TARGET_TYPEMASK bits (THRUST_BODY_SET: MAVLink's bit 5, "use thrust_body[3], not thrust")
RATES_IGNORE, THRUST_BODY_SET, THRUST_IGNORE, ATTITUDE_IGNORE = 0b111, 1 << 5, 1 << 6, 1 << 7
_THRUST_BODY = struct.Struct("<3f")
_THRUST_BODY_OFFSET = 39  # bytes: SET_ATTITUDE_TARGET's base payload; thrust_body[3] is its extension

Parsed = PositionTarget | AttitudeTarget | ActuatorTarget | str
Vec3 = tuple[float, float, float]
NAN3 = (math.nan, math.nan, math.nan)


def _within(v: tuple[float, ...], limit: float) -> bool:
    """All of ``v`` finite and at most ``limit`` in magnitude."""
    return all(math.isfinite(x) and abs(x) <= limit for x in v)


def _axes(mask: int, shift: int, vec: Vec3, name: str, limit: float) -> Vec3 | str:
    """One vector of a position target, each axis NaN where its ignore bit (``shift`` + axis) is set, as PX4
    reads it; a used axis must be finite and within ``limit``."""
    out = []
    for axis in range(3):
        if mask & (1 << (shift + axis)):
            out.append(math.nan)
        elif not (math.isfinite(vec[axis]) and abs(vec[axis]) <= limit):
            return f"{name} not finite or beyond {limit:g}"
        else:
            out.append(float(vec[axis]))
    return out[0], out[1], out[2]


def _target(frame: int, mask: int, pos: Vec3 | str, vel: Vec3, acc: Vec3, yaw: float, yaw_rate: float,
            what: str) -> Parsed:
    """The checks PX4 makes once the vectors are read (``what``: the message, for the reasons)."""
    for v in (pos, vel, acc):
        if isinstance(v, str):
            return v
    vel_v = _axes(mask, 3, vel, "velocity", MAX_VELOCITY_M_S)
    acc_v = _axes(mask, 6, acc, "acceleration", MAX_ACCEL_M_S2)
    for v in (vel_v, acc_v):
        if isinstance(v, str):
            return v
    used = [any(x == x for x in v) for v in (pos, vel_v, acc_v)]  # type: ignore[union-attr]
    if used[2] and mask & FORCE_SET:  # bit 9 only changes what the accelerations mean: refused only if used
        return f"{what}: force setpoints are not supported (type_mask bit 9 with accelerations used)"
    if not any(used):
        return f"{what} invalid: the type_mask uses no position, velocity or acceleration"
    yaw_v = math.nan if mask & YAW_IGNORE else yaw
    rate_v = math.nan if mask & YAW_RATE_IGNORE else yaw_rate
    if not mask & YAW_IGNORE and not (math.isfinite(yaw_v) and abs(yaw_v) <= 4 * math.pi):
        return "yaw not finite"
    if not mask & YAW_RATE_IGNORE and not (math.isfinite(rate_v) and abs(rate_v) <= MAX_RATE_RAD_S):
        return "yaw rate not finite or too large"
    return PositionTarget(frame=frame, pos_ned_m=pos, vel_ned_m_s=vel_v, acc_ned_m_s2=acc_v,  # type: ignore[arg-type]
                          yaw_rad=yaw_v, yaw_rate_rad_s=rate_v)


def position_target(msg: mavlink.MAVLink_message) -> Parsed:
    """SET_POSITION_TARGET_LOCAL_NED as PX4 reads it (docs/mavlink.md "Offboard setpoints").

    Each axis of position, velocity and acceleration is used unless its own type_mask bit says ignore (a
    partly ignored vector leaves those axes free: an axis with nothing set holds zero velocity). Frames
    LOCAL_NED, LOCAL_OFFSET_NED (position relative to the vehicle's), BODY_NED and BODY_OFFSET_NED (relative to
    the vehicle's position, rotated by its heading; velocity and acceleration rotated by the heading); the
    vehicle resolves them when the target arrives. Refused as PX4 refuses: another frame; the force bit (9)
    while accelerations are used (bit 9 with accelerations ignored, e.g. 0x0FF8 position-only as ROS/MAVROS
    send it, is accepted); a type_mask that uses no position, velocity or acceleration (yaw alone). Refused
    beyond PX4: non-finite or absurd values in a used field.
    """
    frame = msg.coordinate_frame
    if frame not in LOCAL_FRAMES:
        return f"unsupported frame {frame}"  # (LOCAL_NED 1, LOCAL_OFFSET_NED 7, BODY_NED 8, BODY_OFFSET_NED 9)
    mask = msg.type_mask
    pos = _axes(mask, 0, (msg.x, msg.y, msg.z), "position", MAX_POSITION_M)
    return _target(frame, mask, pos, (msg.vx, msg.vy, msg.vz), (msg.afx, msg.afy, msg.afz), msg.yaw,
                   msg.yaw_rate, "SET_POSITION_TARGET_LOCAL_NED")


def global_position_target(msg: mavlink.MAVLink_message, home: Home) -> Parsed:
    """SET_POSITION_TARGET_GLOBAL_INT (86) as PX4 reads it, resolved to a LOCAL_NED target about ``home``.

    Position (lat/lon in 1e-7 deg) is used only if none of its three ignore bits is set (PX4 reads it whole);
    its altitude is AMSL (GLOBAL, GLOBAL_INT), above home (GLOBAL_RELATIVE_ALT, GLOBAL_RELATIVE_ALT_INT) or
    above the terrain (GLOBAL_TERRAIN_ALT, GLOBAL_TERRAIN_ALT_INT: the simulated ground is flat at home's
    altitude). Velocity and acceleration are NED, per axis as in the local message. Other frames are refused.
    """
    frame = msg.coordinate_frame
    ref = GLOBAL_FRAMES.get(frame)
    if ref is None:
        return f"SET_POSITION_TARGET_GLOBAL_INT: invalid coordinate frame {frame} (GLOBAL_INT 5 or 0, " \
               f"GLOBAL_RELATIVE_ALT_INT 6 or 3, GLOBAL_TERRAIN_ALT_INT 11 or 10)"
    mask = msg.type_mask
    pos: Vec3 | str = NAN3
    if not mask & 0b111:
        lat, lon = msg.lat_int * 1e-7, msg.lon_int * 1e-7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and math.isfinite(msg.alt)):
            pos = "position: latitude/longitude out of range or altitude not finite"
        else:
            amsl = msg.alt if ref == "amsl" else home.alt_amsl_m + msg.alt
            pos = home.to_local(lat, lon, amsl)
            if not _within(pos, MAX_POSITION_M):
                pos = f"position beyond {MAX_POSITION_M:g} m of home"
    return _target(FRAME_LOCAL_NED, mask, pos, (msg.vx, msg.vy, msg.vz), (msg.afx, msg.afy, msg.afz), msg.yaw,
                   msg.yaw_rate, "SET_POSITION_TARGET_GLOBAL_INT")


def thrust_body(msg: mavlink.MAVLink_message) -> Vec3:
    """SET_ATTITUDE_TARGET's ``thrust_body[3]`` extension (normalised, FRD), read from the received payload
    (pymavlink's dialect predates the field; a sender that omits it sends zeros, MAVLink 2 truncation)."""
    buf = msg.get_msgbuf()
    if not buf or buf[0] != 0xFD:
        return 0.0, 0.0, 0.0
    payload = bytes(buf[10:10 + buf[1]]).ljust(_THRUST_BODY_OFFSET + _THRUST_BODY.size, b"\0")
    return _THRUST_BODY.unpack_from(payload, _THRUST_BODY_OFFSET)


def attitude_target(msg: mavlink.MAVLink_message) -> Parsed:
    """SET_ATTITUDE_TARGET as PX4 reads it: the attitude quaternion (unit within 10 %) if its ignore bit (7)
    is clear, with the body yaw rate as a yaw-speed feedforward unless its bit (2) is set (PX4's
    ``yaw_sp_move_rate``; the roll and pitch rates are not used then); else the body rates (an ignored axis:
    zero rate); neither is refused. Thrust from ``thrust`` (0..1), or with type_mask bit 5 (THRUST_BODY_SET)
    from ``thrust_body``: a multicopter uses its z component (up is negative, so thrust = -thrust_body[2]; x
    and y are not available to it and are ignored, as PX4's multicopter controller does). A thrust that is
    ignored (bit 6, without bit 5) is refused: the vehicle needs one."""
    mask = msg.type_mask
    use_att = not mask & ATTITUDE_IGNORE
    use_rates = (mask & RATES_IGNORE) != RATES_IGNORE
    if mask & THRUST_BODY_SET:
        tb = thrust_body(msg)
        if not _within(tb, 1.0):
            return "thrust_body not finite or beyond 1"
        thrust = -tb[2]
    elif mask & THRUST_IGNORE:
        return "thrust ignored (type_mask bit 6): a thrust must be given, in thrust or thrust_body (bit 5)"
    else:
        thrust = msg.thrust
    if not (math.isfinite(thrust) and 0.0 <= thrust <= 1.0):
        return "thrust must be given, finite and in [0, 1]"  # (thrust_body z in [-1, 0])
    if not use_att and not use_rates:
        return "type_mask ignores attitude and rates"
    q = tuple(msg.q)
    if use_att:
        n = math.sqrt(sum(x * x for x in q)) if all(map(math.isfinite, q)) else math.nan
        if not (0.9 <= n <= 1.1):
            return "attitude quaternion not finite or not unit"
        q = tuple(x / n for x in q)
    rates = tuple(0.0 if mask & (1 << axis) else float(r) for axis, r in
                  enumerate((msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)))
    if use_rates and not _within(rates, MAX_RATE_RAD_S):
        return "body rates not finite or too large"
    return AttitudeTarget(quat_wxyz=q if use_att else (math.nan,) * 4,  # type: ignore[arg-type]
                          rate_frd_rad_s=rates if use_rates else NAN3, thrust_norm=thrust)  # type: ignore[arg-type]


def actuator_target(msg: mavlink.MAVLink_message) -> Parsed:
    """SET_ACTUATOR_CONTROL_TARGET group 0: roll, pitch, yaw torque -1..1 and thrust 0..1 (controls 0..3)."""
    if msg.group_mlx != 0:
        return f"actuator group {msg.group_mlx} not supported (only 0)"
    roll, pitch, yaw, thrust = msg.controls[:4]
    if not (math.isfinite(roll) and math.isfinite(pitch) and math.isfinite(yaw) and math.isfinite(thrust)):
        return "actuator controls not finite"
    if not (-1.0 <= roll <= 1.0 and -1.0 <= pitch <= 1.0 and -1.0 <= yaw <= 1.0 and 0.0 <= thrust <= 1.0):
        return "actuator controls out of range (roll/pitch/yaw -1..1, thrust 0..1)"
    return ActuatorTarget(roll, pitch, yaw, thrust)


SETPOINT_PARSERS: dict[str, Callable[[mavlink.MAVLink_message], Parsed]] = {
    "SET_POSITION_TARGET_LOCAL_NED": position_target,
    "SET_ATTITUDE_TARGET": attitude_target,
    "SET_ACTUATOR_CONTROL_TARGET": actuator_target,
}


class SetpointService:
    """Offboard setpoints for one vehicle (SET_POSITION_TARGET_GLOBAL_INT resolved about its home)."""

    def __init__(self, vehicle: Vehicle) -> None:
        self.vehicle = vehicle
        self.parsers = dict(SETPOINT_PARSERS)
        self.parsers["SET_POSITION_TARGET_GLOBAL_INT"] = lambda msg: global_position_target(msg, vehicle.home)
        self.handlers: dict[str, Handler] = {name: self.on_setpoint for name in self.parsers}

    def on_setpoint(self, link: Link, peer: Peer, msg: mavlink.MAVLink_message) -> list[Send]:
        target = self.parsers[msg.get_type()](msg)
        if isinstance(target, str):
            self.vehicle.reject_setpoint(target)
        else:
            self.vehicle.offboard_setpoint(target)
        return []
