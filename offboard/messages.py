"""MAVLink message builders and decoders of the offboard (pure functions over pymavlink's codec object).

Everything the companion computer sends is built here, so the wire format lives in one place:
heartbeat, commands, parameter reads, stream-rate requests, the lockstep TIMESYNC reply and the three
setpoint kinds. Frames: NED / FRD, quaternions [w, x, y, z] (MAVLink's order), SI units.

The actuator normalisation is the vehicle's published one (read-only params, sitl/vehicle_params.py):
``controls[0..2] = U2, U3, U4 / SIM_TRQ_{R,P,Y}_MAX`` clamped to [-1, 1] and
``controls[3] = U1 / SIM_THRUST_MAX`` clamped to [0, 1].
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

# MAV_CMD
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_DO_SET_MODE = 176
CMD_COMPONENT_ARM_DISARM = 400
CMD_SET_MESSAGE_INTERVAL = 511
# MAV_RESULT
RESULT_ACCEPTED, RESULT_TEMPORARILY_REJECTED, RESULT_DENIED, RESULT_UNSUPPORTED, RESULT_FAILED = 0, 1, 2, 3, 4
RESULT_IN_PROGRESS = 5
# Message ids we ask for
MSG_ATTITUDE = 30
MSG_LOCAL_POSITION_NED = 32
MSG_SIM_STATE = 108
MSG_TIMESYNC = 111
MSG_ODOMETRY = 331
MSG_WIND_COV = 231
# MAV_FRAME
FRAME_LOCAL_NED = 1
FRAME_GLOBAL_RELATIVE_ALT_INT = 6
# HEARTBEAT
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4
MODE_FLAG_CUSTOM = 1
MODE_FLAG_ARMED = 128
# PX4 custom modes: (main << 16) | (sub << 24)
PX4_MAIN_AUTO, PX4_MAIN_OFFBOARD = 4, 6
PX4_SUB_TAKEOFF, PX4_SUB_LOITER, PX4_SUB_LAND = 2, 3, 6
MODE_TAKEOFF = (PX4_SUB_TAKEOFF << 24) | (PX4_MAIN_AUTO << 16)
MODE_LOITER = (PX4_SUB_LOITER << 24) | (PX4_MAIN_AUTO << 16)
MODE_LAND = (PX4_SUB_LAND << 24) | (PX4_MAIN_AUTO << 16)
MODE_OFFBOARD = PX4_MAIN_OFFBOARD << 16
MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32 = 6, 9

#: SET_ATTITUDE_TARGET type_mask: ignore the three body rates (attitude + thrust only).
ATT_MASK_IGNORE_RATES = 0x07
#: SET_POSITION_TARGET_LOCAL_NED type_mask: position + velocity + acceleration + yaw; yaw rate ignored.
POS_MASK_PVA_YAW = 1 << 11


def px4_mode_name(custom_mode: int) -> str:
    """PX4's mode label for a HEARTBEAT custom_mode (e.g. 0x03040000 -> 'AUTO.LOITER')."""
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    names = {
        (1, 0): "MANUAL", (2, 0): "ALTCTL", (3, 0): "POSCTL", (4, 2): "AUTO.TAKEOFF",
        (4, 3): "AUTO.LOITER", (4, 4): "AUTO.MISSION", (4, 5): "AUTO.RTL", (4, 6): "AUTO.LAND",
        (6, 0): "OFFBOARD", (7, 0): "STABILIZED",
    }  # fmt: skip
    return names.get((main, sub), f"0x{custom_mode:08x}")


@dataclass(frozen=True)
class ActuatorScale:
    """Normalisation of SET_ACTUATOR_CONTROL_TARGET / SET_ATTITUDE_TARGET thrust, from the vehicle's params.

    thrust_max_n: U1 at control 1.0 (SIM_THRUST_MAX), N; torque_max_n_m: U2, U3, U4 at control +-1.0
    (SIM_TRQ_R_MAX, SIM_TRQ_P_MAX, SIM_TRQ_Y_MAX), N m.
    """

    thrust_max_n: float
    torque_max_n_m: tuple[float, float, float]

    def __post_init__(self) -> None:
        vals = (self.thrust_max_n, *self.torque_max_n_m)
        if not all(math.isfinite(v) and v > 0.0 for v in vals):
            raise ValueError(f"actuator scale must be finite and > 0, got {vals}")

    def normalise(self, thrust_n: float, torque_frd_n_m: np.ndarray) -> tuple[list[float], bool]:
        """[roll, pitch, yaw, thrust] controls, clamped to [-1, 1] x 3 and [0, 1], and whether any was clamped.

        Args:
            thrust_n: U1, N. torque_frd_n_m: (3,) U2, U3, U4, N m.
        A non-finite component becomes 0 (and counts as clamped); the controller fails safe before this.
        """
        t1, t2, t3 = torque_frd_n_m.tolist() if isinstance(torque_frd_n_m, np.ndarray) else torque_frd_n_m
        m1, m2, m3 = self.torque_max_n_m
        out = [float(t1) / m1, float(t2) / m2, float(t3) / m3, float(thrust_n) / self.thrust_max_n]
        clamped = False
        for i in range(4):
            v = out[i]
            lo = 0.0 if i == 3 else -1.0
            if not lo <= v <= 1.0:  # outside, or nan
                out[i] = 0.0 if v != v or v in (math.inf, -math.inf) else (lo if v < lo else 1.0)
                clamped = True
        return out, clamped

    def thrust_norm(self, thrust_n: float) -> float:
        """U1 / SIM_THRUST_MAX clamped to [0, 1] (0 for a non-finite input)."""
        v = float(thrust_n) / self.thrust_max_n
        return min(1.0, max(0.0, v)) if math.isfinite(v) else 0.0


def decode_param_value(msg: mavlink.MAVLink_message) -> tuple[str, float]:
    """(name, value) of a PARAM_VALUE; INT32 is decoded bytewise (its bits carried in the float, as PX4)."""
    name = msg.param_id
    if isinstance(name, bytes):
        name = name.decode("utf-8", "replace")
    name = name.rstrip("\x00")
    value = float(msg.param_value)
    if msg.param_type == MAV_PARAM_TYPE_INT32:
        value = float(struct.unpack("<i", struct.pack("<f", msg.param_value))[0])
    return name, value


def heartbeat(mav: mavlink.MAVLink) -> mavlink.MAVLink_message:
    """Our 1 Hz HEARTBEAT: onboard controller, no autopilot."""
    return mav.heartbeat_encode(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE, 3)


def command_long(
    mav: mavlink.MAVLink, target: int, command: int, *params: float, confirmation: int = 0
) -> mavlink.MAVLink_message:
    """COMMAND_LONG to (target, 1); missing params are NaN (PX4 style)."""
    p = list(params) + [math.nan] * (7 - len(params))
    return mav.command_long_encode(target, 1, command, confirmation, *p[:7])


def takeoff_relative(mav: mavlink.MAVLink, target: int, alt_rel_m: float) -> mavlink.MAVLink_message:
    """NAV_TAKEOFF as COMMAND_INT in GLOBAL_RELATIVE_ALT_INT: ``alt_rel_m`` above home, never ambiguous.

    (The vehicle's COMMAND_LONG rule, sitl/mav/server.py ``_takeoff_alt``, guesses AMSL vs relative from the
    value; the frame of COMMAND_INT decides it explicitly.)
    """
    return mav.command_int_encode(
        target, 1, FRAME_GLOBAL_RELATIVE_ALT_INT, CMD_NAV_TAKEOFF, 0, 0,
        math.nan, math.nan, math.nan, math.nan, 0, 0, float(alt_rel_m),
    )  # fmt: skip


def param_request_read(mav: mavlink.MAVLink, target: int, name: str) -> mavlink.MAVLink_message:
    """PARAM_REQUEST_READ by name (index -1)."""
    return mav.param_request_read_encode(target, 1, name.encode(), -1)


def timesync_reply(mav: mavlink.MAVLink, tick_ns: int, ts1: int) -> mavlink.MAVLink_message:
    """The lockstep reply: tc1 = our time of the tick (ns, never 0), ts1 echoed."""
    return mav.timesync_encode(max(1, int(tick_ns)), int(ts1))


def timesync_request(mav: mavlink.MAVLink, ts1_ns: int) -> mavlink.MAVLink_message:
    """A TIMESYNC request (tc1 = 0, ts1 = our time, ns): the vehicle answers tc1 = its time, ts1 echoed."""
    return mav.timesync_encode(0, int(ts1_ns))


def actuator_target(
    mav: mavlink.MAVLink, target: int, t_s: float, controls: list[float]
) -> mavlink.MAVLink_message:
    """SET_ACTUATOR_CONTROL_TARGET group 0: [roll, pitch, yaw, thrust] normalised, stamped t_s (s)."""
    c = [*map(float, controls[:4]), 0.0, 0.0, 0.0, 0.0]
    return mav.set_actuator_control_target_encode(_us(t_s), 0, target, 1, c)


def attitude_target(
    mav: mavlink.MAVLink,
    target: int,
    t_s: float,
    quat_wxyz: np.ndarray,
    thrust_norm: float,
    rate_frd_rad_s: np.ndarray | None = None,
) -> mavlink.MAVLink_message:
    """SET_ATTITUDE_TARGET: quaternion [w, x, y, z] + thrust in [0, 1]; body rates (rad/s) as feedforward
    if given (type_mask 0), else ignored (type_mask 0x07)."""
    q = [float(v) for v in quat_wxyz]
    if rate_frd_rad_s is None:
        mask, r = ATT_MASK_IGNORE_RATES, (0.0, 0.0, 0.0)
    else:
        mask, r = 0, tuple(float(v) for v in rate_frd_rad_s)
    return mav.set_attitude_target_encode(_ms(t_s), target, 1, mask, q, r[0], r[1], r[2], float(thrust_norm))


def position_target(
    mav: mavlink.MAVLink,
    target: int,
    t_s: float,
    pos_ned_m: np.ndarray,
    vel_ned_m_s: np.ndarray,
    acc_ned_m_s2: np.ndarray,
    yaw_rad: float,
) -> mavlink.MAVLink_message:
    """SET_POSITION_TARGET_LOCAL_NED (frame LOCAL_NED): position, velocity, acceleration and yaw."""
    p, v, a = (np.asarray(x, dtype=float) for x in (pos_ned_m, vel_ned_m_s, acc_ned_m_s2))
    return mav.set_position_target_local_ned_encode(
        _ms(t_s), target, 1, FRAME_LOCAL_NED, POS_MASK_PVA_YAW,
        p[0], p[1], p[2], v[0], v[1], v[2], a[0], a[1], a[2], float(yaw_rad), 0.0,
    )  # fmt: skip


def _ms(t_s: float) -> int:
    return max(0, int(round(t_s * 1e3))) & 0xFFFFFFFF


def _us(t_s: float) -> int:
    return max(0, int(round(t_s * 1e6)))
