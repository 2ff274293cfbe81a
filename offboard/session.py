"""The offboard flight as a sans-IO state machine, driven by vehicle time.

:class:`FlightSession` is fed the bound vehicle's messages (:meth:`FlightSession.on_message`) and one call per
control tick (:meth:`FlightSession.tick`, vehicle time in s), and returns the messages to send. It never
touches a socket or a clock; the offboard core (:mod:`offboard.core`) calls it from the lockstep TIMESYNC
(every tick of simulated time) or from a real-time timer. Every time-out here is in vehicle time, so in
lockstep the whole flight runs on simulated time. Commands go through :class:`offboard.commands.CommandSender`
(the one retry rule).

Phases: WAIT_DATA -> ARM -> TAKEOFF (the vehicle's AUTO.TAKEOFF to the reference's start altitude, then it
holds) -> OFFBOARD (stream setpoints at the hover point, then DO_SET_MODE OFFBOARD, as a PX4 user does) ->
FLY (:class:`offboard.plan.FlightPlan`: hold, smooth transfer to the reference start, track, smooth stop)
-> LAND (NAV_LAND, wait for disarm) -> DONE; or FAILED with a message. :meth:`request_land` (Ctrl-C) jumps to
LAND when airborne, and so does a lost or stuck position or attitude stream in OFFBOARD or FLY
(:mod:`offboard.sensor_health`; the flight then ends FAILED, landed).

Data flow (the separation the tests check): LOCAL_POSITION_NED / ATTITUDE -> estimator -> controller
(:class:`offboard.setpoint.SetpointCycle`) -> setpoint; ODOMETRY / SIM_STATE -> :class:`offboard.scoring.Scorer`
only.

(About 540 lines, over the project's 400-line guide: the phases, the message intake and the sensor and link
checks are one state machine whose transitions read each other's fields; split, each half would reach into
the other.)
"""

from __future__ import annotations

import enum
import logging
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from offboard import messages as msgs
from offboard.commands import CommandResult, CommandSender
from offboard.config import OffboardConfig
from offboard.controller import CONTROLLERS, Controller
from offboard.estimation import Estimator
from offboard.loop_stats import ControlStats
from offboard.plan import FlightPlan, HoldReference
from offboard.reference import Trajectory
from offboard.scoring import RowsSink, Scorer, ScoreWindow, reference_rows
from offboard.sensor_health import SensorHealth
from offboard.setpoint import SetpointCycle

logger = logging.getLogger(__name__)

#: no message of any kind for this long (s): the link is quiet, so a silent sensor stream is not judged lost
LINK_QUIET_S = 0.2

EXIT_OK, EXIT_FLIGHT_FAILED, EXIT_USAGE, EXIT_NO_VEHICLE, EXIT_LINK_LOST = 0, 1, 2, 3, 4
EXIT_INTERRUPTED = 130


class Phase(enum.Enum):
    """Flight phases in order."""

    WAIT_DATA = "wait_data"
    ARM = "arm"
    TAKEOFF = "takeoff"
    OFFBOARD = "offboard"
    FLY = "fly"
    LAND = "land"
    DONE = "done"
    FAILED = "failed"


@dataclass(frozen=True)
class SessionSettings:
    """How to fly. Times in vehicle seconds.

    controller: 'px4' (stream the reference to the vehicle's own cascade) or a key of
    :data:`offboard.controller.CONTROLLERS` ('nlqt'); output: 'actuators' or 'attitude' (our controllers only);
    track_duration_s: the tracking phase; attitude_rates: send the desired body rates as feedforward with
    --output attitude; end: 'land' (NAV_LAND, then wait for the disarm) or 'hover' (finish when the plan ends,
    the vehicle left holding its last setpoint in OFFBOARD: for sweeps, which score only the tracking window).
    input_from_mode_command: the estimator models our setpoints as the vehicle's input from the tick that sends
    DO_SET_MODE OFFBOARD (the vehicle switches when the command arrives, one uplink later: when that tick's
    setpoint acts), not from the command's ACK. Over a lossy link a lost ACK costs a retry (0.5 s) in which the
    vehicle flies our actuator setpoints while the estimator, told "input unknown", follows the delayed gyro
    alone; behind 20 +- 10 ms each way the 30 rad/s attitude loop then went into a limit cycle (body rates to
    14 rad/s for 5 s) in 9 of 40 seeded flights (``python -m tools.netem_memory``), none with this on
    (tests/offboard_process/test_offproc_rt_lossy_entry.py). Off: from the ACK, as before.
    """

    controller: str = "nlqt"
    output: str = "actuators"
    track_duration_s: float = 15.0
    attitude_rates: bool = False
    data_timeout_s: float = 5.0
    takeoff_timeout_s: float = 30.0
    offboard_stream_s: float = 0.2
    settle_after_s: float = 0.5
    land_timeout_s: float = 60.0
    hold_s: float = 0.5
    end: str = "land"
    input_from_mode_command: bool = True


@dataclass
class VehicleView:
    """What the vehicle told us (heartbeat, acks, texts): no truth here."""

    custom_mode: int | None = None
    armed: bool = False
    landed_state: int | None = None
    heartbeats: int = 0
    statustext: deque = field(default_factory=lambda: deque(maxlen=32))
    acks: dict[int, int] = field(default_factory=dict)  # command -> latest result

    @property
    def mode_name(self) -> str:
        """PX4 mode label ('?' before the first heartbeat)."""
        return "?" if self.custom_mode is None else msgs.px4_mode_name(self.custom_mode)


class FlightSession:
    """The flight (module docstring).

    Args:
        mav: pymavlink codec object used only to build messages.
        vehicle_sysid: the vehicle's system id (targets; only its messages are fed in).
        config: offboard configuration (design model for hover thrust, gravity).
        trajectory: the reference to track (own time from 0).
        estimator: the estimator front-end (telemetry only).
        scale: actuator / thrust normalisation from the vehicle's SIM_* params.
        settings: see :class:`SessionSettings`.
        controller: the controller (built from config by CONTROLLERS[settings.controller] if None; unused with
            controller 'px4').
        samples_sink: gets the scored per-sample rows as they are scored (:class:`offboard.scoring.Scorer`).
    """

    def __init__(
        self,
        mav: mavlink.MAVLink,
        vehicle_sysid: int,
        config: OffboardConfig,
        trajectory: Trajectory,
        estimator: Estimator,
        scale: msgs.ActuatorScale,
        settings: SessionSettings,
        controller: Controller | None = None,
        samples_sink: RowsSink | None = None,
    ) -> None:
        if settings.controller != "px4" and settings.controller not in CONTROLLERS:
            raise ValueError(f"controller {settings.controller!r}: choose px4 or one of {sorted(CONTROLLERS)}")
        if settings.output not in ("actuators", "attitude"):
            raise ValueError(f"output {settings.output!r}: choose actuators or attitude")
        self.mav = mav
        self.target = vehicle_sysid
        self.config = config
        self.trajectory = trajectory
        self.estimator = estimator
        self.scale = scale
        self.settings = settings
        if controller is None and settings.controller != "px4":
            controller = CONTROLLERS[settings.controller](config)
        self.controller = controller
        dm = config.design_model
        self._gravity = dm.gravity_m_s2
        self.vehicle = VehicleView()
        self.scorer = Scorer(rows_sink=samples_sink)
        self.control = ControlStats()
        self.setpoints = SetpointCycle(mav, vehicle_sysid, estimator, controller, scale, settings.output,
                                       settings.attitude_rates, [dm.mass_kg * dm.gravity_m_s2, 0.0, 0.0, 0.0],
                                       dm.gravity_m_s2, self.scorer, self.control)  # fmt: skip
        self.phase = Phase.WAIT_DATA
        self.phase_t_s = math.nan
        self.phase_log: list[tuple[float, str]] = []
        self.plan: FlightPlan | None = None
        self.hold_ref: HoldReference | None = None
        self.result_message = ""
        self.exit_code = EXIT_OK
        self.interrupted = False
        self.offboard_active = False
        self.commands = CommandSender()
        self._denied: tuple[int, int] | None = None
        self._acked: int | None = None
        self._timed_out: int | None = None
        self._mode_sent = False
        self._land_sent = False
        self._denied_t_s: float | None = None
        self._saw_takeoff_mode = False
        self._takeoff_alt_m = 0.0
        self._t_last: float | None = None
        self._heard_t_s = -math.inf  # tick time of the last message from the vehicle, any kind
        self.link_gaps: list[tuple[float, float]] = []  # (vehicle t_s when it came back, outage wall s)
        self._land_code: int | None = None  # the exit code a landing ends with, when not the usual one
        self.ticks = 0
        self.setpoints_sent = 0
        self.crash_report: str | None = None  # a crash STATUSTEXT of the vehicle (severity CRITICAL or worse)
        #: the vehicle disarmed itself in flight (its crash or attitude-failure check): an outcome of the flight,
        #: not a fault of the run (a sweep records it as 'crashed' and does not fly it again)
        self.crashed = False
        self.last_setpoint: mavlink.MAVLink_message | None = None
        self.sensor_health = SensorHealth()

    # ------------------------------------------------------------------ inputs
    @property
    def finished(self) -> bool:
        """True in DONE or FAILED."""
        return self.phase in (Phase.DONE, Phase.FAILED)

    def on_message(self, msg: mavlink.MAVLink_message, t_vehicle_s: float | None = None) -> None:
        """One message from our vehicle (the caller's binding passes no other). Never raises for bad content
        (counted by the estimator/scorer).

        Args:
            t_vehicle_s: the caller's estimate of vehicle time at arrival (stamps SIM_STATE, which has none).
        """
        if self._t_last is not None:  # (tick time: a silent link is an outage, not a sensor fault)
            self._heard_t_s = self._t_last
        mtype = msg.get_type()
        if mtype == "LOCAL_POSITION_NED":
            self.estimator.on_position(msg.time_boot_ms * 1e-3, (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz))
            self.sensor_health.on_sample("position", msg.time_boot_ms * 1e-3,
                                         (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz))
        elif mtype == "ATTITUDE":
            self.sensor_health.on_sample("attitude", msg.time_boot_ms * 1e-3, (
                msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed, msg.yawspeed))
            self.estimator.on_attitude(
                msg.time_boot_ms * 1e-3,
                (msg.roll, msg.pitch, msg.yaw),
                (msg.rollspeed, msg.pitchspeed, msg.yawspeed),
            )
        elif mtype == "ODOMETRY":  # ground truth: scorer only
            if msg.frame_id == msgs.FRAME_LOCAL_NED:
                self.scorer.add_odometry(msg.time_usec * 1e-6, (msg.x, msg.y, msg.z), tuple(msg.q))
        elif mtype == "WIND_COV":  # the true wind (the vehicle's ground truth): scorer only
            self.scorer.add_wind(msg.time_usec * 1e-6, (msg.wind_x, msg.wind_y, msg.wind_z))
        elif mtype == "SIM_STATE":  # ground truth: scorer only
            if t_vehicle_s is not None:
                self.scorer.add_sim_state(t_vehicle_s, (msg.roll, msg.pitch, msg.yaw))
        elif mtype == "HEARTBEAT":
            self._on_heartbeat(msg)
        elif mtype == "COMMAND_ACK":
            self.vehicle.acks[msg.command] = msg.result
            self.commands.on_ack(msg.command, msg.result)
        elif mtype == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode("utf-8", "replace")
            text = text.rstrip("\x00")
            self.vehicle.statustext.append((msg.severity, text))
            if msg.severity <= mavlink.MAV_SEVERITY_CRITICAL and "crash" in text.lower():
                self.crash_report = text  # the vehicle's crash check disarmed it: the flight did not land
            (logger.warning if msg.severity <= 4 else logger.info)("vehicle: %s", text)
        elif mtype == "EXTENDED_SYS_STATE":
            self.vehicle.landed_state = msg.landed_state

    def on_link_gap(self, gap_s: float) -> None:
        """The link was down for ``gap_s`` wall seconds and is back (the core saw the vehicle again). The flight
        goes on; if the vehicle failed safe meanwhile (it left OFFBOARD: COM_OF_LOSS_T), the offboard lands it
        and the run ends with EXIT_LINK_LOST."""
        self.link_gaps.append((self._t_last if self._t_last is not None else 0.0, gap_s))
        logger.warning("link back after %.2f s (phase %s)", gap_s, self.phase.value)

    def _on_heartbeat(self, msg: mavlink.MAVLink_message) -> None:
        v = self.vehicle
        if v.custom_mode != msg.custom_mode:
            logger.info("vehicle mode %s", msgs.px4_mode_name(msg.custom_mode))
        v.custom_mode = msg.custom_mode
        v.armed = bool(msg.base_mode & msgs.MODE_FLAG_ARMED)
        v.heartbeats += 1
        if msg.custom_mode == msgs.MODE_TAKEOFF:
            self._saw_takeoff_mode = True

    def _on_result(self, r: CommandResult, t_s: float) -> None:
        """A command of this phase ended: accepted, refused (the reason follows in a STATUSTEXT) or no answer."""
        if r.result is None:
            self._timed_out = r.command
        elif r.accepted:
            self._acked = r.command
        else:
            self._denied = (r.command, r.result)
            self._denied_t_s = t_s

    def request_land(self, reason: str = "interrupted") -> None:
        """Ctrl-C / SIGTERM: land first if airborne (or armed), else finish now."""
        if self.finished or self.phase == Phase.LAND:
            return
        self.interrupted = True
        logger.warning("%s: %s", reason, "landing first" if self.vehicle.armed else "stopping")
        if self.vehicle.armed or self.phase in (Phase.TAKEOFF, Phase.OFFBOARD, Phase.FLY):
            self._enter(Phase.LAND, self._t_last or 0.0)
        else:
            self._finish(Phase.FAILED, EXIT_INTERRUPTED, f"{reason} before take-off")

    # ------------------------------------------------------------------ tick
    def tick(self, t_s: float) -> list[mavlink.MAVLink_message]:
        """One control cycle at vehicle time t_s (s): phase logic + setpoint. Returns messages to send."""
        out: list[mavlink.MAVLink_message] = []
        if self._t_last is not None and t_s < self._t_last:
            t_s = self._t_last  # never run time backwards
        self._t_last = t_s
        self.ticks += 1
        if math.isnan(self.phase_t_s):
            self._enter(self.phase, t_s)
        if self.finished:
            return out
        try:
            for result in self.commands.results():
                self._on_result(result, t_s)
            self._phase_logic(t_s)
            self._check_sensors(t_s)
            out.extend(self.commands.poll(t_s))
            streaming = self._streaming()
            if self.phase == Phase.LAND:
                self.offboard_active = streaming  # our setpoints fly it until it has left OFFBOARD
            if streaming and self.estimator.ready():
                out.extend(self._control_cycle(t_s))
            elif self.estimator.ready():  # the vehicle's own controller flies (take-off, landing): input unknown
                self.estimator.set_input(t_s, self.setpoints.hover_u, thrust_known=False, torques_known=False)
                self.estimator.estimate(t_s)  # keep the filter moving
        except Exception as exc:  # a bug must not leave the vehicle without setpoints silently
            logger.exception("control tick failed at t=%.3f s", t_s)
            if self.phase in (Phase.OFFBOARD, Phase.FLY):
                self.result_message = f"internal error in the control tick: {exc}"
                self._enter(Phase.LAND, t_s)
        return out

    def _streaming(self) -> bool:
        """Whether this tick sends a setpoint: in OFFBOARD and FLY, and in LAND for as long as the vehicle is
        still armed in OFFBOARD (its NAV_LAND or the ACK lost: a PX4 user streams until the mode change is
        seen, or the vehicle would hold the last actuator setpoint open loop until COM_OF_LOSS_T)."""
        if self.phase in (Phase.OFFBOARD, Phase.FLY):
            return True
        return (self.phase == Phase.LAND and self.vehicle.armed
                and self.vehicle.custom_mode == msgs.MODE_OFFBOARD)  # fmt: skip

    def _enter(self, phase: Phase, t_s: float) -> None:
        if phase != self.phase or math.isnan(self.phase_t_s):
            self.phase_log.append((t_s, phase.value))
            logger.info("t=%.3f s: phase %s", t_s, phase.value)
        self.phase = phase
        self.phase_t_s = t_s
        self.commands.cancel()
        self._denied = None
        self._acked = None
        self._timed_out = None
        self._mode_sent = False
        self._denied_t_s = None
        if phase == Phase.LAND:
            self.offboard_active = False
        if phase == Phase.OFFBOARD:
            self.sensor_health.restart(t_s)  # judged from the climb-out on (not on the ground, not before)

    def _check_sensors(self, t_s: float) -> None:
        """In OFFBOARD and FLY: a lost or stuck measurement stream ends the flight by landing (the vehicle's
        AUTO.LAND flies on its own estimate; the exit code says the flight failed, and why)."""
        if self.phase not in (Phase.OFFBOARD, Phase.FLY):
            return
        if t_s - self._heard_t_s > LINK_QUIET_S:  # nothing at all arrives: the link watchdog's business, and the
            return  # flight rides the outage out on the prediction (offboard/core.py)
        fault = self.sensor_health.check(t_s)
        if fault:
            self.abort_flight(fault)

    def in_offboard_flight(self) -> bool:
        """Whether our setpoints fly the vehicle (phases OFFBOARD and FLY)."""
        return self.phase in (Phase.OFFBOARD, Phase.FLY)

    def abort_flight(self, reason: str) -> None:
        """In OFFBOARD or FLY: end the flight by landing on the vehicle's own controller (AUTO.LAND, on its own
        estimate); the exit code says the flight failed, and ``reason`` why."""
        if self.in_offboard_flight():
            logger.error("%s: landing", reason)
            self.result_message = f"{reason}: landing"
            self._enter(Phase.LAND, self._t_last or 0.0)

    def _finish(self, phase: Phase, code: int, message: str) -> None:
        if not self.finished:
            self.phase_log.append((self._t_last or 0.0, phase.value))
        self.phase = phase
        self.exit_code = code
        self.result_message = message
        (logger.info if code == EXIT_OK else logger.error)("%s", message)

    def _command_long(self, command: int, *params: float) -> None:
        self.commands.send(command, lambda c: msgs.command_long(self.mav, self.target, command, *params,
                                                                confirmation=c))  # fmt: skip

    def _denial_reason(self, keyword: str) -> str:
        for _, text in reversed(self.vehicle.statustext):
            if keyword.lower() in text.lower():
                return text
        return ""

    def _phase_logic(self, t_s: float) -> None:
        s = self.settings
        age = t_s - self.phase_t_s
        attempts = self.commands.rule.attempts
        if self.phase == Phase.WAIT_DATA:
            if self.estimator.ready():
                self._enter(Phase.ARM, t_s)
                self._command_long(msgs.CMD_COMPONENT_ARM_DISARM, 1.0)
            elif age > s.data_timeout_s:
                self._finish(Phase.FAILED, EXIT_FLIGHT_FAILED,
                             f"no position/attitude telemetry for {s.data_timeout_s:.0f} s")  # fmt: skip
        elif self.phase == Phase.ARM:
            if self._refused(t_s, "arm", "Arming refused by the vehicle"):
                return
            if self._acked == msgs.CMD_COMPONENT_ARM_DISARM or (not self.commands.busy and self.vehicle.armed):
                self._start_takeoff(t_s)
            elif self._timed_out is not None:
                self._finish(Phase.FAILED, EXIT_FLIGHT_FAILED, f"no answer to the arm command after {attempts} tries")
        elif self.phase == Phase.TAKEOFF:
            if self._refused(t_s, "takeoff", "Takeoff refused by the vehicle"):
                return
            if self._timed_out is not None:
                self._finish(Phase.FAILED, EXIT_FLIGHT_FAILED, "no answer to the takeoff command")
                return
            est = self.estimator.estimate(t_s)
            near = abs(-float(est.pos_ned_m[2]) - self._takeoff_alt_m) < 0.15
            holding = self.vehicle.custom_mode == msgs.MODE_LOITER
            if not self.commands.busy and holding and (self._saw_takeoff_mode or near) and age > 0.5:
                self._enter(Phase.OFFBOARD, t_s)
                self.hold_ref = HoldReference(est.pos_ned_m, float(est.euler_rad[2]))
            elif age > s.takeoff_timeout_s:
                self._finish(Phase.FAILED, EXIT_FLIGHT_FAILED,
                             f"takeoff not complete after {s.takeoff_timeout_s:.0f} s "
                             f"(mode {self.vehicle.mode_name})")  # fmt: skip
        elif self.phase == Phase.OFFBOARD:
            if self._refused(t_s, "offboard", "OFFBOARD refused by the vehicle"):
                return
            # The ACK, or the vehicle's heartbeat in OFFBOARD after we asked (the ACK may be lost; the mode is the
            # vehicle's word either way, as MAVSDK's flight-mode checks take it)
            if self._acked == msgs.CMD_DO_SET_MODE or (self._mode_sent
                                                       and self.vehicle.custom_mode == msgs.MODE_OFFBOARD):
                self.offboard_active = True
                assert self.hold_ref is not None
                self.plan = FlightPlan(self.trajectory, t_s, self.hold_ref.pos_ned_m, self.hold_ref.yaw_rad,
                                       s.track_duration_s, hold_s=s.hold_s)  # fmt: skip
                self.scorer.set_window(ScoreWindow(self.reference_rows, self.plan.t0_s, self.plan.t_track_start_s,
                                                   self.plan.t_track_end_s))  # fmt: skip
                logger.info("OFFBOARD at t=%.3f s; tracking %.3f..%.3f s", t_s, self.plan.t_track_start_s,
                            self.plan.t_track_end_s)  # fmt: skip
                self._enter(Phase.FLY, t_s)
            elif not self._mode_sent and age >= s.offboard_stream_s:  # setpoints have streamed: ask for OFFBOARD
                self._mode_sent = True
                self.offboard_active = s.input_from_mode_command  # (SessionSettings: from here our input flies)
                self._command_long(msgs.CMD_DO_SET_MODE, 1.0, float(msgs.PX4_MAIN_OFFBOARD), 0.0)
            elif self._timed_out is not None:
                self._finish(Phase.FAILED, EXIT_FLIGHT_FAILED, "no answer to the OFFBOARD mode command")
        elif self.phase == Phase.FLY:
            assert self.plan is not None
            if age > 0.5 and not self.vehicle.armed:  # its crash check or a kill switch: nothing left to fly
                self.offboard_active = False
                self.crashed = True
                why = self.crash_report or "no reason given"
                self._finish(Phase.FAILED, EXIT_FLIGHT_FAILED,
                             f"the vehicle disarmed in flight at t={t_s:.2f} s: {why}")  # fmt: skip
                return
            mode = self.vehicle.custom_mode
            if age > 1.5 and mode is not None and mode != msgs.MODE_OFFBOARD:
                self.offboard_active = False
                gaps = [g for t, g in self.link_gaps if t >= self.phase_t_s]
                if gaps:  # it failed safe while it did not hear us: land it (it is in Hold or landing already)
                    self.result_message = (f"the link was down {max(gaps):.2f} s in flight; the vehicle failed "
                                           f"safe (now {self.vehicle.mode_name}): landed")  # fmt: skip
                    self._land_code = EXIT_LINK_LOST
                    self._enter(Phase.LAND, t_s)
                    return
                self._finish(Phase.FAILED, EXIT_FLIGHT_FAILED,
                             f"the vehicle left OFFBOARD (now {self.vehicle.mode_name}) at t={t_s:.2f} s; "
                             "not fighting it")  # fmt: skip
            elif t_s >= self.plan.t_end_s + s.settle_after_s:
                if s.end == "hover":
                    self._finish(Phase.DONE, EXIT_OK, "flight complete: tracking done, left hovering (--end hover)")
                else:
                    self._enter(Phase.LAND, t_s)
        elif self.phase == Phase.LAND:
            if not self._land_sent:
                self._land_sent = True
                self._command_long(msgs.CMD_NAV_LAND)
                return
            if self._denied is not None:
                self._finish(Phase.FAILED, EXIT_FLIGHT_FAILED, "Land refused by the vehicle")
                return
            if not self.vehicle.armed and age > 0.5:  # (an unanswered NAV_LAND: wait for the disarm anyway)
                if self.crash_report is not None and not self.result_message:
                    self.crashed = True
                    self.result_message = f"the vehicle reported a crash: {self.crash_report}"
                code = EXIT_INTERRUPTED if self.interrupted else (
                    self._land_code if self._land_code is not None else
                    EXIT_FLIGHT_FAILED if self.result_message else EXIT_OK)  # fmt: skip
                msg = self.result_message or ("interrupted: landed and disarmed" if self.interrupted
                                              else "flight complete: landed and disarmed")  # fmt: skip
                self._finish(Phase.DONE if code == EXIT_OK else Phase.FAILED, code, msg)
            elif age > s.land_timeout_s:
                self._finish(Phase.FAILED, EXIT_FLIGHT_FAILED,
                             f"landing not complete after {s.land_timeout_s:.0f} s (mode "
                             f"{self.vehicle.mode_name}, armed {self.vehicle.armed})")  # fmt: skip

    def _refused(self, t_s: float, what: str, prefix: str) -> bool:
        """After a non-ACCEPTED ACK, wait briefly for the vehicle's STATUSTEXT, then fail with it."""
        if self._denied is None:
            return False
        keyword = {"arm": "arm", "takeoff": "takeoff", "offboard": "offboard"}[what]
        reason = self._denial_reason(keyword)
        if reason or t_s - (self._denied_t_s or t_s) >= 0.3:
            cmd, result = self._denied
            self._finish(Phase.FAILED, EXIT_FLIGHT_FAILED,
                         f"{prefix} (command {cmd}, result {result}): {reason or 'no reason given'}")  # fmt: skip
        return True

    def _start_takeoff(self, t_s: float) -> None:
        start = self.trajectory.sample(0.0)
        self._takeoff_alt_m = max(0.5, -float(start.pos_ned_m[2]))
        self._saw_takeoff_mode = False
        self._enter(Phase.TAKEOFF, t_s)
        alt = self._takeoff_alt_m
        self.commands.send(msgs.CMD_NAV_TAKEOFF, lambda c: msgs.takeoff_relative(self.mav, self.target, alt))
        logger.info("takeoff to %.2f m above home", alt)

    # ------------------------------------------------------------------ control
    def reference(self):
        """The reference in force: the plan once OFFBOARD is confirmed, else the hover hold."""
        return self.plan if self.plan is not None else self.hold_ref

    def _control_cycle(self, t_s: float) -> list[mavlink.MAVLink_message]:
        ref_traj = self.reference()
        if ref_traj is None:
            return []
        tracking = self.plan is not None and self.plan.phase_at(t_s) == "track"
        msg = self.setpoints.run(t_s, ref_traj, tracking, self.plan is not None, self.offboard_active)
        self.setpoints_sent += 1
        self.last_setpoint = msg
        return [msg]

    def reference_rows(self, t: np.ndarray) -> np.ndarray:
        """Reference rows (N, 6) [x, y, z, roll, pitch, yaw] of the plan at vehicle times t (N,) (the scorer's)."""
        return reference_rows(self.plan, t, self._gravity)

    def scores(self) -> dict:
        """Scorer summary over the tracking window (empty scores if tracking never started; the samples still
        pending are scored first)."""
        return self.scorer.summary()
