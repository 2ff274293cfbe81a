"""The connect phase as a sans-IO state machine: from the first datagram to a vehicle ready to fly.

:class:`Connector` is fed the bound vehicle's messages and the time (wall seconds: before the vehicle's clock
drives the offboard there is no other) and returns what to send. Its states:

1. ``HEARING``: until an autopilot HEARTBEAT makes a candidate (:class:`offboard.binding.VehicleBinding`);
   none within ``timeout_s`` -> EXIT_NO_VEHICLE.
2. ``PARAMETERS``: read :data:`PARAM_NAMES` by name (:class:`offboard.commands.ParamReader`, 3 s). The first
   answer binds the candidate; a candidate that does not answer is dropped and the state goes back to
   ``HEARING``. Without the actuator normalisation (SIM_THRUST_MAX, SIM_TRQ_*_MAX) the NLQT cannot fly:
   EXIT_FLIGHT_FAILED.
3. ``STREAMS``: SET_MESSAGE_INTERVAL, one after the other (:class:`offboard.commands.CommandSender`):
   ATTITUDE, LOCAL_POSITION_NED and ODOMETRY at the control rate, SIM_STATE (the scorer's truth only without
   ODOMETRY: at the control rate then; stopped when the vehicle accepts ODOMETRY, whose truth the scorer then
   takes for good), WIND_COV (the true wind, scorer only) at :data:`WIND_RATE_HZ`, HEARTBEAT at
   :data:`HEARTBEAT_RATE_HZ` (mode changes seen quickly), and the streams we never read stopped
   (:data:`UNUSED_STREAMS`, lighter lockstep ticks).
4. ``LOCKSTEP``: if SIM_LOCKSTEP = 1 (and not ``--no-lockstep``), register as the lockstep peer:
   SET_MESSAGE_INTERVAL(TIMESYNC, tick us). Ticks may come before its ACK (:attr:`Connector.lockstep` is set
   when it is sent); a refusal means real time.
5. ``READY`` (or ``FAILED`` with an exit code and a message).

The parameters also give the flight its actuator normalisation and the EKF its measurement variances
(:func:`actuator_scale`, :func:`estimator_config`).
"""

from __future__ import annotations

import dataclasses
import enum
import logging
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from offboard import messages as msgs
from offboard.binding import VehicleBinding
from offboard.commands import CommandSender, ParamReader
from offboard.config import OffboardConfig
from offboard.session import EXIT_FLIGHT_FAILED, EXIT_NO_VEHICLE

logger = logging.getLogger(__name__)

PARAM_NAMES_REQUIRED_ACTUATORS = ("SIM_THRUST_MAX", "SIM_TRQ_R_MAX", "SIM_TRQ_P_MAX", "SIM_TRQ_Y_MAX")
PARAM_NAMES_INFO = ("SIM_LOCKSTEP", "SIM_POS_NOISE", "SIM_ATT_NOISE", "SIM_VEL_NOISE", "SIM_GYR_NOISE",
                    "SIM_SEED", "SIM_POS_RATE", "SIM_ATT_RATE", "SYS_AUTOSTART", "COM_OF_LOSS_T",
                    "MAV_SYS_ID")  # fmt: skip
PARAM_NAMES = PARAM_NAMES_INFO + PARAM_NAMES_REQUIRED_ACTUATORS
PARAM_TIMEOUT_S = 3.0
HEARTBEAT_RATE_HZ = 10.0
WIND_RATE_HZ = 10.0  # WIND_COV, the true wind (scorer only; a vehicle without it refuses: a warning, no more)
#: Streams of the offboard link we never read: stopped (SET_MESSAGE_INTERVAL -1) to lighten the lockstep tick.
UNUSED_STREAMS = {"ATTITUDE_QUATERNION": 31, "GLOBAL_POSITION_INT": 33, "HIGHRES_IMU": 105,
                  "SERVO_OUTPUT_RAW": 36, "ACTUATOR_OUTPUT_STATUS": 375, "ATTITUDE_TARGET": 83,
                  "POSITION_TARGET_LOCAL_NED": 85, "VFR_HUD": 74, "ALTITUDE": 141, "GPS_RAW_INT": 24}  # fmt: skip
#: the EKF's measurement variances from the vehicle's noise params: param -> [ekf] field
NOISE_PARAMS = (("SIM_POS_NOISE", "pos_meas_var_m2"), ("SIM_VEL_NOISE", "vel_meas_var_m2_s2"),
                ("SIM_ATT_NOISE", "angle_meas_var_rad2"), ("SIM_GYR_NOISE", "rate_meas_var_rad2_s2"))  # fmt: skip
EKF_VAR_FLOOR = 1e-6


class ConnectState(enum.Enum):
    """The connect phase's states, in order."""

    HEARING = "hearing"
    PARAMETERS = "parameters"
    STREAMS = "streams"
    LOCKSTEP = "lockstep"
    READY = "ready"
    FAILED = "failed"


@dataclass(frozen=True)
class ConnectSettings:
    """What the connect phase needs to know: the control rate (Hz; also the telemetry rate and the lockstep
    tick), ``lockstep`` 'auto' (follow SIM_LOCKSTEP) or 'off', whether the flight needs the actuator
    normalisation (``controller`` not 'px4'; ``output`` 'actuators' needs the torque maxima too), and how long
    to wait for a vehicle (wall s)."""

    rate_hz: float = 250.0
    lockstep: str = "auto"
    controller: str = "nlqt"
    output: str = "actuators"
    timeout_s: float = 10.0
    where: str = ""  # the endpoint (and system id) listened to, for messages


def actuator_scale(params: dict[str, float]) -> msgs.ActuatorScale:
    """The normalisation of SET_ACTUATOR_CONTROL_TARGET / SET_ATTITUDE_TARGET from the vehicle's params (1.0
    where a param is missing: only used by ``--controller px4``, which sends no normalised setpoint)."""
    return msgs.ActuatorScale(params.get("SIM_THRUST_MAX", 1.0),
                              tuple(params.get(n, 1.0) for n in PARAM_NAMES_REQUIRED_ACTUATORS[1:]))  # type: ignore[arg-type]  # fmt: skip


def estimator_config(config: OffboardConfig, params: dict[str, float], ekf_noise: str, ekf_fuse: str) -> OffboardConfig:
    """The EKF's config: measurement variances from the vehicle's SIM_* noise params (``ekf_noise`` 'vehicle',
    the sensor datasheet of the simulation, each floored at EKF_VAR_FLOOR; a param the vehicle did not report
    keeps the TOML's value) or the TOML's ('config'); ``ekf_fuse`` 'paper' / 'all' overrides [ekf]
    fuse_velocity and fuse_rates ('config': the TOML's)."""
    ekf = config.ekf
    if ekf_noise == "vehicle":
        changes = {name: max(float(params[p]), EKF_VAR_FLOOR) for p, name in NOISE_PARAMS
                   if p in params and params[p] == params[p]}  # fmt: skip
        ekf = dataclasses.replace(ekf, **changes)
    if ekf_fuse in ("paper", "all"):
        full = ekf_fuse == "all"
        ekf = dataclasses.replace(ekf, fuse_velocity=full, fuse_rates=full)
    return dataclasses.replace(config, ekf=ekf)


class Connector:
    """The connect phase (module docstring).

    Args:
        settings: see :class:`ConnectSettings`.
        mav: pymavlink's MAVLink object, used only to build messages.
        binding: who our vehicle is (its candidate is taken by the caller's :meth:`VehicleBinding.accept`).
    """

    def __init__(self, settings: ConnectSettings, mav: mavlink.MAVLink, binding: VehicleBinding) -> None:
        self.settings = settings
        self.mav = mav
        self.binding = binding
        self.state = ConnectState.HEARING
        self.params = ParamReader(lambda name: msgs.param_request_read(mav, self.binding.sysid or 0, name))
        self.commands = CommandSender()
        self.stream_acks: dict[str, int] = {}
        self.lockstep = False
        self.exit_code = 0
        self.message = ""
        self._t0_s: float | None = None
        self._streams: deque[tuple[str, int, Callable[[], float | None]]] = deque()
        self._stream_pending: str | None = None
        self._stream_rates: dict[str, float] = {}

    @property
    def finished(self) -> bool:
        """READY or FAILED."""
        return self.state in (ConnectState.READY, ConnectState.FAILED)

    def on_message(self, msg: mavlink.MAVLink_message) -> None:
        """One message of our vehicle (the binding's choice)."""
        mtype = msg.get_type()
        if mtype == "PARAM_VALUE":
            name, value = msgs.decode_param_value(msg)
            self.params.on_value(name, value)
            self.binding.confirm()
        elif mtype == "COMMAND_ACK":
            self.commands.on_ack(msg.command, msg.result)

    def poll(self, now_s: float) -> list[mavlink.MAVLink_message]:
        """Advance at wall time now_s (s); the messages to send."""
        if self._t0_s is None:
            self._t0_s = now_s
        st = self.state
        if st == ConnectState.HEARING:
            if self.binding.sysid is not None:
                self.state = ConnectState.PARAMETERS
                self.params.start(PARAM_NAMES, now_s, PARAM_TIMEOUT_S)
            elif now_s - self._t0_s > self.settings.timeout_s:
                where = f" on {self.settings.where}" if self.settings.where else ""
                self._fail(EXIT_NO_VEHICLE, f"no vehicle heartbeat{where} within {self.settings.timeout_s:g} s (is "
                                            "the vehicle running? instance N streams to port 14540+N, 14549 "
                                            "from N = 10)")  # fmt: skip
                return []
        if self.state == ConnectState.PARAMETERS:
            if self.binding.check_candidate(now_s):
                self.state = ConnectState.HEARING
                return []
            out = self.params.poll(now_s)
            if self.params.done(now_s):
                self._parameters_done()
            return out
        if self.state in (ConnectState.STREAMS, ConnectState.LOCKSTEP):
            for result in self.commands.results():
                self._on_result(result.result)
            if self.state == ConnectState.STREAMS and not self.commands.busy:
                self._next_stream()
            return self.commands.poll(now_s)
        return []

    # ------------------------------------------------------------------ steps
    def _fail(self, code: int, message: str) -> None:
        self.state = ConnectState.FAILED
        self.exit_code, self.message = code, message

    def _parameters_done(self) -> None:
        s = self.settings
        missing = [n for n in PARAM_NAMES_REQUIRED_ACTUATORS if n not in self.params.values]
        if s.controller != "px4" and ("SIM_THRUST_MAX" in missing or (s.output == "actuators" and missing)):
            self._fail(EXIT_FLIGHT_FAILED, f"the vehicle did not report {', '.join(missing)} (the actuator "
                       "normalisation); use --controller px4 with a vehicle that lacks them")
            return
        self.state = ConnectState.STREAMS
        rate = s.rate_hz

        def sim_state_rate() -> float | None:  # (None: stopped; the scorer reads it only while no ODOMETRY came)
            return None if self.stream_acks.get("ODOMETRY") == msgs.RESULT_ACCEPTED else rate

        self._streams.extend([("ATTITUDE", msgs.MSG_ATTITUDE, lambda: rate),
                              ("LOCAL_POSITION_NED", msgs.MSG_LOCAL_POSITION_NED, lambda: rate),
                              ("ODOMETRY", msgs.MSG_ODOMETRY, lambda: rate),
                              ("SIM_STATE", msgs.MSG_SIM_STATE, sim_state_rate),
                              ("WIND_COV", msgs.MSG_WIND_COV, lambda: WIND_RATE_HZ),
                              ("HEARTBEAT", 0, lambda: HEARTBEAT_RATE_HZ)])  # fmt: skip
        self._streams.extend((name, mid, lambda: None) for name, mid in UNUSED_STREAMS.items())

    def _next_stream(self) -> None:
        if not self._streams:
            self._register_lockstep()
            return
        name, mid, rate_of = self._streams.popleft()
        rate = rate_of()
        interval = -1.0 if rate is None else 1e6 / rate
        tgt = self.binding.sysid or 0
        self._stream_pending = name
        self.commands.send(msgs.CMD_SET_MESSAGE_INTERVAL,
                           lambda c: msgs.command_long(self.mav, tgt, msgs.CMD_SET_MESSAGE_INTERVAL, float(mid),
                                                       interval, 0, 0, 0, 0, 0, confirmation=c),
                           f"SET_MESSAGE_INTERVAL {name}")  # fmt: skip
        if rate is not None:
            self._stream_rates[name] = rate

    def _on_result(self, result: int | None) -> None:
        if self.state == ConnectState.LOCKSTEP:
            if result != msgs.RESULT_ACCEPTED:
                self.lockstep = False
                logger.warning("lockstep registration refused (result %s): flying in real time", result)
            else:
                logger.info("lockstep peer registered, tick %d us", round(1e6 / self.settings.rate_hz))
            self.state = ConnectState.READY
            return
        name = self._stream_pending or "?"
        self.stream_acks[name] = -1 if result is None else result
        if result != msgs.RESULT_ACCEPTED and name in self._stream_rates:
            logger.warning("stream %s at %.0f Hz not accepted (result %s)", name, self._stream_rates[name], result)

    def _register_lockstep(self) -> None:
        s = self.settings
        if s.lockstep != "auto" or int(self.params.values.get("SIM_LOCKSTEP", 0)) != 1:
            self.state = ConnectState.READY
            return
        self.state = ConnectState.LOCKSTEP
        self.lockstep = True  # ticks may arrive before the ACK
        tick_us = round(1e6 / s.rate_hz)
        tgt = self.binding.sysid or 0
        self.commands.send(msgs.CMD_SET_MESSAGE_INTERVAL,
                           lambda c: msgs.command_long(self.mav, tgt, msgs.CMD_SET_MESSAGE_INTERVAL,
                                                       float(msgs.MSG_TIMESYNC), float(tick_us), 0, 0, 0, 0, 0,
                                                       confirmation=c), "lockstep registration")  # fmt: skip
