"""The streams microservice: what each link streams at what rate (in simulated time), message intervals and
messages on request.

A link's schedule is its :class:`sitl.mav.links.StreamTable`. :class:`StreamService` answers the commands about it:
SET_MESSAGE_INTERVAL (511), GET_MESSAGE_INTERVAL (510), and the requests for one message: REQUEST_MESSAGE
(512; ACK first, then the message), REQUEST_AUTOPILOT_CAPABILITIES (520), REQUEST_PROTOCOL_VERSION (519),
GET_HOME_POSITION (410). A message id with a hook of its own (TIMESYNC: the lockstep registration) is handed
to that hook instead of the table.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

from sitl.mav.codec import MAV, Outgoing
from sitl.mav.links import Command, CommandHandler, Outcome, refuse
from sitl.status import ACCEPTED, DENIED, TEMPORARILY_REJECTED, UNSUPPORTED, VehicleStatus

# Message ids (common dialect).
HEARTBEAT = 0
SYS_STATUS = 1
GPS_RAW_INT = 24
ATTITUDE = 30
ATTITUDE_QUATERNION = 31
LOCAL_POSITION_NED = 32
GLOBAL_POSITION_INT = 33
SERVO_OUTPUT_RAW = 36
VFR_HUD = 74
ATTITUDE_TARGET = 83
POSITION_TARGET_LOCAL_NED = 85
HIGHRES_IMU = 105
TIMESYNC = 111
SIM_STATE = 108
AUTOPILOT_VERSION = 148
ALTITUDE = 141
BATTERY_STATUS = 147
HOME_POSITION = 242
EXTENDED_SYS_STATE = 245
ODOMETRY = 331
ACTUATOR_OUTPUT_STATUS = 375
PROTOCOL_VERSION = 300
MISSION_CURRENT = 42
WIND_COV = 231

#: Default rates (Hz) per link, docs/mavlink.md's telemetry table. WIND_COV (the true wind) is streamed only
#: on request (SET_MESSAGE_INTERVAL; quad-offboard asks for it). ODOMETRY on the offboard link carries the
#: ground truth with float32 local position (SIM_STATE's lat/lon cannot resolve millimetres).
DEFAULT_RATES_HZ: dict[str, dict[int, float]] = {
    "gcs": {
        HEARTBEAT: 1, SYS_STATUS: 1, ATTITUDE: 50, ATTITUDE_QUATERNION: 50, LOCAL_POSITION_NED: 50,
        GLOBAL_POSITION_INT: 50, GPS_RAW_INT: 5, VFR_HUD: 4, ALTITUDE: 1, EXTENDED_SYS_STATE: 1,
        BATTERY_STATUS: 0.5, HOME_POSITION: 0.5, ATTITUDE_TARGET: 2, POSITION_TARGET_LOCAL_NED: 2,
        SERVO_OUTPUT_RAW: 1, MISSION_CURRENT: 1,
    },
    "offboard": {
        HEARTBEAT: 1, SYS_STATUS: 5, ATTITUDE: 250, ATTITUDE_QUATERNION: 50, LOCAL_POSITION_NED: 250,
        GLOBAL_POSITION_INT: 50, GPS_RAW_INT: 5, VFR_HUD: 10, ALTITUDE: 10, EXTENDED_SYS_STATE: 5,
        BATTERY_STATUS: 0.5, HOME_POSITION: 0.5, HIGHRES_IMU: 50, SIM_STATE: 50, ODOMETRY: 50,
        ATTITUDE_TARGET: 10, POSITION_TARGET_LOCAL_NED: 10, SERVO_OUTPUT_RAW: 10, ACTUATOR_OUTPUT_STATUS: 10,
        MISSION_CURRENT: 1,
    },
}

#: ``build(status) -> message``: one message of the vehicle's state.
Builder = Callable[[VehicleStatus], Outgoing | None]  # None: nothing to send now (its sensor is off)
#: ``hook(cmd, interval_us) -> outcome``: SET_MESSAGE_INTERVAL for a message id that is not a stream.
IntervalHook = Callable[[Command, float], Outcome]


class StreamService:
    """Message intervals and one-off messages.

    Args:
        requestable: message id -> builder, for every message a client may request (streams included).
        status: the vehicle's status now (:meth:`sitl.vehicle.Vehicle.status`).
        now: the vehicle's simulated time (s).
        say: the vehicle's STATUSTEXT.
        interval_hooks: message id -> hook for SET_MESSAGE_INTERVAL of a message that is not a stream.
    """

    def __init__(self, requestable: Mapping[int, Builder], status: Callable[[], VehicleStatus],
                 now: Callable[[], float], say: Callable[[int, str], None],
                 interval_hooks: Mapping[int, IntervalHook]) -> None:
        self.requestable = dict(requestable)
        self.status = status
        self.now = now
        self.say = say
        self.interval_hooks = dict(interval_hooks)
        self.commands: dict[int, CommandHandler] = {
            511: self.set_message_interval,
            510: self.get_message_interval,
            512: self.request_message,
            520: lambda cmd: self.request(AUTOPILOT_VERSION),  # REQUEST_AUTOPILOT_CAPABILITIES
            519: lambda cmd: self.request(PROTOCOL_VERSION),  # REQUEST_PROTOCOL_VERSION
            410: lambda cmd: self.request(HOME_POSITION),  # GET_HOME_POSITION
        }

    def set_message_interval(self, cmd: Command) -> Outcome:
        """p1 message id, p2 interval (us; 0 default rate, -1 stop)."""
        msg_id, interval_us = cmd.params[0], cmd.params[1]
        if not (math.isfinite(msg_id) and math.isfinite(interval_us)):
            return refuse(self.say, "Set message interval refused: NaN id or interval")
        hook = self.interval_hooks.get(int(msg_id))
        if hook is not None:
            return hook(cmd, interval_us)
        streams = cmd.link.streams
        if streams.set_interval(int(msg_id), interval_us, self.now()):
            return Outcome(ACCEPTED)
        return Outcome(UNSUPPORTED, f"message {int(msg_id)}")

    def get_message_interval(self, cmd: Command) -> Outcome:
        """p1 message id -> MESSAGE_INTERVAL (sent before the ACK)."""
        if not math.isfinite(cmd.params[0]):
            return Outcome(DENIED, "NaN id")
        mid = int(cmd.params[0])
        reply = MAV.MAVLink_message_interval_message(message_id=mid, interval_us=cmd.link.streams.interval_us(mid))
        return Outcome(ACCEPTED, replies=(reply,), replies_first=True)

    def request_message(self, cmd: Command) -> Outcome:
        """p1 message id."""
        if not math.isfinite(cmd.params[0]):
            return Outcome(DENIED, "NaN id")
        return self.request(int(cmd.params[0]))

    def request(self, msg_id: int) -> Outcome:
        """ACK, then the message ``msg_id`` of the vehicle now; UNSUPPORTED for one this vehicle does not send."""
        build = self.requestable.get(msg_id)
        if build is None:
            return Outcome(UNSUPPORTED, f"message {msg_id} not available")
        msg = build(self.status())
        if msg is None:  # its sensor is off (an injected failure)
            return Outcome(TEMPORARILY_REJECTED, f"message {msg_id} not available: its sensor is off")
        return Outcome(ACCEPTED, replies=(msg,))
