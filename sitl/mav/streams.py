"""The streams microservice: what each link streams at what rate (in simulated time), message intervals and
messages on request.

:class:`StreamTable` is one link's schedule. :class:`StreamService` answers the commands about it:
SET_MESSAGE_INTERVAL (511), GET_MESSAGE_INTERVAL (510), and the requests for one message: REQUEST_MESSAGE
(512; ACK first, then the message), REQUEST_AUTOPILOT_CAPABILITIES (520), REQUEST_PROTOCOL_VERSION (519),
GET_HOME_POSITION (410). A message id with a hook of its own (TIMESYNC: the lockstep registration) is handed
to that hook instead of the table.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from sitl.mav.codec import MAV, Message
from sitl.mav.commands import Command, CommandHandler, Outcome, refuse
from sitl.status import ACCEPTED, DENIED, UNSUPPORTED, VehicleStatus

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

#: Default rates (Hz) per link, docs/mavlink.md's telemetry table. ODOMETRY on the offboard link carries the
#: ground truth with float32 local position (SIM_STATE's lat/lon cannot resolve millimetres).
DEFAULT_RATES_HZ: dict[str, dict[int, float]] = {
    "gcs": {
        HEARTBEAT: 1, SYS_STATUS: 1, ATTITUDE: 50, ATTITUDE_QUATERNION: 50, LOCAL_POSITION_NED: 50,
        GLOBAL_POSITION_INT: 50, GPS_RAW_INT: 5, VFR_HUD: 4, ALTITUDE: 1, EXTENDED_SYS_STATE: 1,
        BATTERY_STATUS: 0.5, HOME_POSITION: 0.5, ATTITUDE_TARGET: 2, POSITION_TARGET_LOCAL_NED: 2,
        SERVO_OUTPUT_RAW: 1,
    },
    "offboard": {
        HEARTBEAT: 1, SYS_STATUS: 5, ATTITUDE: 250, ATTITUDE_QUATERNION: 50, LOCAL_POSITION_NED: 250,
        GLOBAL_POSITION_INT: 50, GPS_RAW_INT: 5, VFR_HUD: 10, ALTITUDE: 10, EXTENDED_SYS_STATE: 5,
        BATTERY_STATUS: 0.5, HOME_POSITION: 0.5, HIGHRES_IMU: 50, SIM_STATE: 50, ODOMETRY: 50,
        ATTITUDE_TARGET: 10, POSITION_TARGET_LOCAL_NED: 10, SERVO_OUTPUT_RAW: 10, ACTUATOR_OUTPUT_STATUS: 10,
    },
}

#: Highest rate a client may ask for (Hz); the physics runs at 1 kHz.
MAX_RATE_HZ = 1000.0


@dataclass
class _Stream:
    interval_s: float
    next_t_s: float = 0.0


class StreamTable:
    """The streams of one link.

    Args:
        defaults_hz: message id -> default rate (Hz).
        supported: every message id this vehicle can stream (a client may enable any of them).
    """

    def __init__(self, defaults_hz: dict[int, float], supported: set[int]) -> None:
        self.defaults_hz = dict(defaults_hz)
        self.supported = set(supported) | set(defaults_hz)
        self.streams: dict[int, _Stream] = {}
        for msg_id, hz in self.defaults_hz.items():
            self.streams[msg_id] = _Stream(1.0 / hz)
        #: Earliest time any stream is due (s): lets the caller skip :meth:`due` cheaply.
        self.next_due_s = 0.0

    def set_interval(self, msg_id: int, interval_us: float, now_s: float) -> bool:
        """SET_MESSAGE_INTERVAL semantics: >0 interval (us), 0 default rate, -1 stop. False if unsupported."""
        if msg_id not in self.supported or not math.isfinite(interval_us):
            return False
        if interval_us == -1:
            self.streams.pop(msg_id, None)
        elif interval_us == 0:
            if msg_id in self.defaults_hz:
                self.streams[msg_id] = _Stream(1.0 / self.defaults_hz[msg_id], now_s)
            else:
                self.streams.pop(msg_id, None)
        elif interval_us > 0:
            interval_s = max(interval_us * 1e-6, 1.0 / MAX_RATE_HZ)
            self.streams[msg_id] = _Stream(interval_s, now_s)
        else:
            return False
        self.next_due_s = min(self.next_due_s, now_s)
        return True

    def interval_us(self, msg_id: int) -> int:
        """GET_MESSAGE_INTERVAL: the interval (us), -1 if not streamed, 0 if unsupported."""
        if msg_id not in self.supported:
            return 0
        s = self.streams.get(msg_id)
        return -1 if s is None else round(s.interval_s * 1e6)

    def due(self, now_s: float) -> list[int]:
        """Message ids due at ``now_s`` (each stream keeps a fixed grid; missed slots are skipped)."""
        out = []
        if now_s + 1e-9 < self.next_due_s:
            return out
        nxt = math.inf
        for msg_id, s in self.streams.items():
            if now_s + 1e-9 >= s.next_t_s:
                out.append(msg_id)
                s.next_t_s += s.interval_s
                if s.next_t_s <= now_s:
                    s.next_t_s = now_s + s.interval_s
            if s.next_t_s < nxt:
                nxt = s.next_t_s
        self.next_due_s = nxt
        return out


#: ``build(status) -> message``: one message of the vehicle's state.
Builder = Callable[[VehicleStatus], Message]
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
        return Outcome(ACCEPTED, replies=(build(self.status()),))
