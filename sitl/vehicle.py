"""The simulated vehicle's commander, sans-IO: modes, arming, takeoff/land/RTL, offboard, failsafes.

The physical side (plant, sensors, battery) is :class:`sitl.simulation.Simulation`; the onboard control is
:class:`sitl.autopilot.Autopilot`. The vehicle decides what to fly and when it is safe to, and tells the
world about itself through :meth:`Vehicle.status` (a frozen :class:`sitl.status.VehicleStatus`) and
:attr:`Vehicle.statustext`. Nothing here knows about sockets or MAVLink framing: :mod:`sitl.mav` translates
messages into the calls below. Time is the plant's simulated time; the caller steps the vehicle
(:meth:`Vehicle.step`) at the physics rate.

Modes are PX4's (custom_mode = main << 16 | sub << 24): POSCTL, AUTO.TAKEOFF, AUTO.LOITER (Hold),
AUTO.MISSION, AUTO.RTL, AUTO.LAND, OFFBOARD. Without an RC link, POSCTL holds position like Hold.
Parameters are read as declared (their table holds every one; 0 is a value like any other).
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from sitl.airframe import Airframe
from sitl.autopilot import ActuatorTarget, AttitudeTarget, Autopilot, PositionTarget
from sitl.dynamics import PlantState, Quadrotor
from sitl.geodesy import Home
from sitl.navigator.mission import MissionTask
from sitl.navigator.navigator import Navigator
from sitl.params import ParamTable
from sitl.simulation import Simulation
from sitl.status import (
    ACCEPTED,
    DENIED,
    LANDED_IN_AIR,
    LANDED_LANDING,
    LANDED_ON_GROUND,
    LANDED_TAKEOFF,
    SEV_CRITICAL,
    SEV_INFO,
    SEV_WARNING,
    UNSUPPORTED,
    CommandResult,
    Counters,
    Mode,
    VehicleStatus,
)
from sitl.vehicle_failsafe import FailsafeMixin
from sitl.vehicle_nav import NavigationMixin

log = logging.getLogger(__name__)

#: Offboard setpoints must have arrived this recently (s) to enter OFFBOARD (PX4's and MAVSDK's rule).
OFFBOARD_ENTRY_S = 0.5
#: Takeoff altitudes (m above home) the vehicle accepts.
TAKEOFF_ALT_RANGE_M = (0.1, 1000.0)
#: The geofence is checked every this many control ticks (10 Hz at 250 Hz).
FENCE_EVERY = 25
#: MAV_SYS_STATUS_SENSOR_GEOFENCE: cleared in SYS_STATUS's health during a breach
GEOFENCE_BIT = 1 << 20


@dataclass
class VehicleConfig:
    """Start-up configuration of one vehicle (not changeable over MAVLink; params are)."""

    home: Home = field(default_factory=Home)
    seed: int = 0
    physics_dt_s: float = 0.001
    control_rate_hz: float = 250.0


class Vehicle(NavigationMixin, FailsafeMixin):
    """One simulated PX4-like quadrotor (its mission, geofence and fly-view behaviours: :mod:`sitl.vehicle_nav`;
    its failsafes and injected failures: :mod:`sitl.vehicle_failsafe`).

    Args:
        airframe: the plant's airframe.
        params: the parameter table (see :func:`sitl.vehicle_params.make_param_table`).
        config: start-up configuration.
    """

    def __init__(self, airframe: Airframe, params: ParamTable, config: VehicleConfig | None = None) -> None:
        self.airframe = airframe
        self.params = params
        self.config = config or VehicleConfig()
        self.home = self.config.home
        self.sim = Simulation(airframe, params, np.random.default_rng(self.config.seed), self.config.physics_dt_s)
        self.plant: Quadrotor = self.sim.plant
        self.autopilot = Autopilot(airframe, params)
        self.armed = False
        self.mode = Mode.LOITER
        self.landed_state = LANDED_ON_GROUND
        self._counts = dict.fromkeys(Counters._fields, 0)  # counter name -> count (count() adds to it)
        self._counters: Counters | None = Counters()  # their frozen value, built again after a count
        self.statustext: deque[tuple[int, str]] = deque(maxlen=64)
        self._control_every = max(1, round(1.0 / (self.config.control_rate_hz * self.config.physics_dt_s)))
        self._step_count = 0
        self._last_setpoint_t_s = -math.inf
        self._last_reject_say_t_s = -math.inf
        self._armed_t_s = 0.0
        self._landed_since_s: float | None = 0.0
        self._takeoff_alt_m: float | None = None
        #: the plans (kept across a reboot, as PX4 keeps them in its storage)
        self.navigator = Navigator(self.home)
        self.navigator.on_change = self._plan_changed
        #: home in the local frame (DO_SET_HOME moves it; the frame's origin, ``home``, stays)
        self.home_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._manual_t_s = -math.inf
        self._motor_test: tuple[int, float, float] | None = None  # (rotor index, speed fraction, until t)
        self.boots = 1
        self._failsafe_init()
        self.autopilot.hold(self.plant.snapshot())

    def on_param_change(self, name: str, value: float) -> None:
        """React to a changed parameter (noise, sensor rates, controller gains)."""
        if name.startswith("SIM_"):
            self.sim.apply_params()
        else:
            self.autopilot.reload_params()

    # ------------------------------------------------------------------ status
    @property
    def t_s(self) -> float:
        """Simulated time since boot (s)."""
        return self.plant.t_s

    @property
    def landed(self) -> bool:
        """True when the land detector says the vehicle is on the ground."""
        return self.landed_state == LANDED_ON_GROUND

    def status(self) -> VehicleStatus:
        """The vehicle now, as a frozen value (see :mod:`sitl.status`)."""
        p = self.params.values  # name -> value (a plain dict read: a status is built about once a tick)
        battery = self.sim.battery_reading
        ap = self.autopilot
        failures = self.failures
        readings = failures.readings(self.sim.readings) if failures.sensors else self.sim.readings
        unhealthy = failures.unhealthy | (GEOFENCE_BIT if self._fence_why else 0)
        return VehicleStatus(
            truth=self.sim.truth(), readings=readings, home=self.home, mode=self.mode, armed=self.armed,
            landed_state=self.landed_state, prearm_failure="" if self.armed else self.prearm_failure(), battery=battery,
            battery_low=battery.remaining_frac <= p["BAT_LOW_THR"],
            battery_critical=battery.remaining_frac <= p["BAT_CRIT_THR"], control=ap.last_output,
            collective_norm=ap.collective_norm(), position_target=ap.last_position_sp,
            rotor_speed_max_rad_s=self.airframe.rotor.speed_max_rad_s, counters=self.counters,
            mission=self.navigator.progress(self.mode == Mode.MISSION), home_ned_m=self.home_ned_m,
            failsafe=self.armed and self._decision.active, battery_warning=self._battery_level,
            unhealthy=unhealthy, silent=failures.silent)

    def say(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT (max 50 characters are sent per chunk)."""
        log.info("STATUSTEXT[%d] %s", severity, text)
        self.statustext.append((severity, text))

    @property
    def counters(self) -> Counters:
        """What the vehicle rejected or did, as a frozen value (one new value after any number of counts: a
        flying vehicle counts a setpoint every tick, and its status is read about once a tick)."""
        c = self._counters
        if c is None:
            c = self._counters = Counters._make(self._counts.values())  # the dict holds them in field order
        return c

    def count(self, name: str) -> None:
        """Add one to counter ``name`` (a field of :class:`sitl.status.Counters`)."""
        self._counts[name] += 1
        self._counters = None

    def reset_counters(self) -> None:
        """Every counter back to 0 (a reboot)."""
        self._counts = dict.fromkeys(Counters._fields, 0)
        self._counters = Counters()

    def offboard_fresh(self, within_s: float) -> bool:
        """True when an offboard setpoint arrived within ``within_s`` seconds."""
        return self.t_s - self._last_setpoint_t_s <= within_s

    # ------------------------------------------------------------------ commands
    def arm(self, force: bool = False) -> CommandResult:
        """Arm after pre-arm checks (landed, battery, mode); ``force`` skips them."""
        if self.armed:
            return CommandResult(ACCEPTED)
        if not force:
            reason = self.prearm_failure()
            if reason:
                self.say(SEV_CRITICAL, f"Arming denied: {reason}")
                return CommandResult(DENIED, reason)
        self.armed = True
        self._armed_t_s = self.t_s
        self.attitude_detector.reset()
        self.autopilot.reset()
        if self.mode in (Mode.LOITER, Mode.POSCTL):
            self.autopilot.hold(self.plant.snapshot())
        elif self.mode == Mode.TAKEOFF:
            self._start_takeoff()
        elif self.mode == Mode.MISSION:
            self._start_mission()
        self.say(SEV_INFO, "Armed by external command")
        return CommandResult(ACCEPTED)

    def prearm_failure(self) -> str:
        """Why arming would be refused now ('' if it would not)."""
        if not self.landed:
            return "vehicle not landed"
        p = self.params.values  # name -> value (the status asks this every tick)
        if self.sim.battery_reading.remaining_frac <= p["BAT_LOW_THR"]:
            return "battery low"
        if self.mode == Mode.OFFBOARD and not self.offboard_fresh(p["COM_OF_LOSS_T"]):
            return "no offboard signal"
        if self.mode == Mode.MISSION and not self.navigator.mission:
            return "no mission"
        fence = self.fence_violation(predict=False)
        if fence:
            return f"geofence: {fence}"
        if p["NAV_DLL_ACT"] != 0 and self.gcs_lost():
            return "no connection to the ground station (NAV_DLL_ACT is set)"
        if self.failures.any:
            return "injected failure in force (restore it with FAILURE_TYPE_OK)"
        return ""

    def disarm(self, force: bool = False, reason: str = "external command") -> CommandResult:
        """Disarm; refused in the air unless forced."""
        if not self.armed:
            return CommandResult(ACCEPTED)
        if not force and not self.landed:
            self.say(SEV_CRITICAL, "Disarming denied: not landed")
            return CommandResult(DENIED, "not landed")
        self.armed = False
        self.plant.command_speeds((0.0, 0.0, 0.0, 0.0))
        self.say(SEV_INFO, f"Disarmed by {reason}")
        if self.mode in (Mode.LAND, Mode.RTL, Mode.TAKEOFF) or (self.mode == Mode.MISSION
                                                                and self.autopilot.descending):
            self._set_mode(Mode.LOITER)
        self.user_mode = self.mode  # a failsafe's mode stays the mode once disarmed
        return CommandResult(ACCEPTED)

    def takeoff(self, alt_rel_m: float | None = None) -> CommandResult:
        """Switch to AUTO.TAKEOFF; climbs to ``alt_rel_m`` above home (None or NaN: MIS_TAKEOFF_ALT).

        Accepted armed or disarmed (QGC sends takeoff, then arms); the climb starts when armed.
        """
        if alt_rel_m is None or not math.isfinite(alt_rel_m):
            alt_rel_m = self.params["MIS_TAKEOFF_ALT"]
        lo, hi = TAKEOFF_ALT_RANGE_M
        if not lo <= alt_rel_m <= hi:
            self.say(SEV_CRITICAL, f"Takeoff denied: altitude {alt_rel_m:.1f} m out of range")
            return CommandResult(DENIED, "altitude out of range")
        if not self.landed and self.mode != Mode.TAKEOFF:
            # PX4 accepts takeoff in the air by holding; keep it simple and explicit.
            self.say(SEV_WARNING, "Takeoff: already flying, holding position")
            self._set_mode(Mode.LOITER)
            self._requested(Mode.LOITER)
            return CommandResult(ACCEPTED)
        self._takeoff_alt_m = alt_rel_m
        self._set_mode(Mode.TAKEOFF)
        self._requested(Mode.TAKEOFF)
        if self.armed:
            self._start_takeoff()
        return CommandResult(ACCEPTED)

    def _start_takeoff(self) -> None:
        alt = self._takeoff_alt_m if self._takeoff_alt_m is not None else self.params["MIS_TAKEOFF_ALT"]
        self.autopilot.takeoff(self.plant.snapshot(), alt)
        self.say(SEV_INFO, f"Takeoff to {alt:.1f} m above home")

    def land(self) -> CommandResult:
        """Switch to AUTO.LAND."""
        self._set_mode(Mode.LAND)
        self._requested(Mode.LAND)
        return CommandResult(ACCEPTED)

    def return_to_launch(self) -> CommandResult:
        """Switch to AUTO.RTL."""
        self._set_mode(Mode.RTL)
        self._requested(Mode.RTL)
        return CommandResult(ACCEPTED)

    def set_mode(self, main: int, sub: int) -> CommandResult:
        """DO_SET_MODE / SET_MODE with PX4 main and sub mode."""
        mode = Mode.from_main_sub(int(main), int(sub))
        if mode is None:
            self.say(SEV_CRITICAL, f"Mode change denied: unsupported mode {main}/{sub}")
            return CommandResult(UNSUPPORTED, "unsupported mode")
        if mode == self.mode:
            self._requested(mode)
            return CommandResult(ACCEPTED)
        if mode == Mode.OFFBOARD and not self.offboard_fresh(OFFBOARD_ENTRY_S):
            self.say(SEV_CRITICAL, "Switching to Offboard is currently not available: no setpoints")
            return CommandResult(DENIED, "no offboard setpoints")
        if mode == Mode.MISSION and not self.navigator.mission:
            self.say(SEV_CRITICAL, "Mission mode denied: no valid mission")
            return CommandResult(DENIED, "no mission")
        if mode == Mode.TAKEOFF:
            return self.takeoff(None)
        if mode == Mode.ORBIT:
            self.say(SEV_CRITICAL, "Orbit mode: use DO_ORBIT (it needs a centre and a radius)")
            return CommandResult(DENIED, "orbit needs DO_ORBIT")
        self._set_mode(mode)
        self._requested(mode)
        return CommandResult(ACCEPTED)

    def reposition(self, pos_ned_m: tuple[float, float, float], yaw_rad: float) -> CommandResult:
        """DO_REPOSITION: fly to a local position and hold there (Hold mode)."""
        if not self.armed or self.landed:
            self.say(SEV_CRITICAL, "Reposition denied: not flying")
            return CommandResult(DENIED, "not flying")
        self._set_mode(Mode.LOITER, hold=False)
        self._requested(Mode.LOITER)
        self.autopilot.goto(self.plant.snapshot(), pos_ned_m, yaw_rad)
        return CommandResult(ACCEPTED)

    def _set_mode(self, mode: Mode, hold: bool = True, failsafe: bool = False) -> None:
        """Fly ``mode``; unless a failsafe sets it or flies the vehicle, it becomes the user's mode too."""
        if mode != self.mode:
            log.info("mode %s -> %s", self.mode.label, mode.label)
        self.mode = mode
        if not failsafe and not self._decision.active:
            self.user_mode = mode
        state = self.plant.snapshot()
        if mode in (Mode.LOITER, Mode.POSCTL) and hold:
            self.autopilot.hold(state)
        elif mode == Mode.LAND:
            self.autopilot.land(state)
        elif mode == Mode.RTL:
            dest = self.navigator.return_destination(state.pos_ned_m, self.home_ned_m)
            if dest != self.home_ned_m:
                self.say(SEV_INFO, "Return: to the closest rally point")
            self.autopilot.rtl(state, self.params["RTL_RETURN_ALT"], dest)
        elif mode == Mode.MISSION and self.armed:
            self._start_mission()
        elif mode == Mode.OFFBOARD:
            self.autopilot.offboard()

    # ------------------------------------------------------------------ offboard setpoints
    def offboard_setpoint(self, target: PositionTarget | AttitudeTarget | ActuatorTarget) -> None:
        """Accept a validated offboard setpoint (:mod:`sitl.mav.setpoints` has checked frames and finiteness)."""
        self._last_setpoint_t_s = self.t_s
        self.count("setpoints_accepted")
        # Only a position target needs the state (its frame is resolved now); the others are taken as they are.
        self.autopilot.set_offboard_target(target, self.plant.snapshot() if isinstance(target, PositionTarget)
                                           else None)

    def reject_setpoint(self, why: str) -> None:
        """Count a refused setpoint and say why (rate-limited to one STATUSTEXT per second)."""
        self.count("setpoints_rejected")
        if self.counters.setpoints_rejected == 1 or self.t_s - self._last_reject_say_t_s >= 1.0:
            self._last_reject_say_t_s = self.t_s
            self.say(SEV_WARNING, f"Offboard setpoint rejected: {why}")

    # ------------------------------------------------------------------ simulation
    def step(self) -> None:
        """Advance one physics step: control (at its rate, on the state before the step), then the simulation."""
        self._step_count += 1
        n = self._step_count
        if n % self._control_every == 0 or n == 1:
            self._control(self.plant.dt_s * self._control_every)
        self.sim.step()

    def _control(self, dt_s: float) -> None:
        state = self.plant.snapshot()
        self._supervise(state)
        if not self.armed:
            if self._motor_test:
                self.plant.command_speeds(self._motor_test_speeds())
            else:
                self.plant.stop_rotors()
            return
        idle = self.landed and self.mode not in (Mode.TAKEOFF, Mode.OFFBOARD) and not self.autopilot.wants_climb
        out = self.autopilot.update(dt_s, state, idle=idle)
        if out.saturated:
            self.count("saturations")
        speeds = out.rotor_speed_cmd_rad_s
        self.plant.command_speeds(self.failures.rotor_commands(speeds) if self.failures.motors_off else speeds)

    def _supervise(self, state: PlantState) -> None:
        """Land detection, auto-disarm, takeoff completion, offboard loss."""
        t = self.t_s
        landed_now = self.autopilot.land_detector_landed(state, self.armed)
        if landed_now:
            if self._landed_since_s is None:
                self._landed_since_s = t
            if self.landed_state != LANDED_ON_GROUND:
                self.landed_state = LANDED_ON_GROUND
                self.say(SEV_INFO, "Landing detected")
        else:
            self._landed_since_s = None
            if self.mode == Mode.TAKEOFF and self.armed:
                self.landed_state = LANDED_TAKEOFF
            elif self.mode == Mode.LAND or (self.mode in (Mode.RTL, Mode.MISSION) and self.autopilot.descending):
                self.landed_state = LANDED_LANDING
            else:
                self.landed_state = LANDED_IN_AIR
        fence_due = self._step_count // self._control_every % FENCE_EVERY == 0
        self._run_failsafes(state, fence_due)
        if not self.armed:
            return
        # Auto-disarm after landing (COM_DISARM_LAND) and when never taking off (COM_DISARM_PRFLT); <= 0: off.
        if self.landed and self._landed_since_s is not None:
            after_land = self.params["COM_DISARM_LAND"]
            preflight = self.params["COM_DISARM_PRFLT"]
            on_ground_s = t - self._landed_since_s
            armed_s = t - self._armed_t_s
            landing = self.mode in (Mode.LAND, Mode.RTL) or (self.mode == Mode.MISSION and self.autopilot.descending)
            if landing and after_land > 0 and on_ground_s >= after_land and armed_s > 1:
                self.disarm(force=True, reason="auto disarm on land")
                return
            if (self.mode not in (Mode.TAKEOFF, Mode.OFFBOARD) and not self.autopilot.wants_climb
                    and preflight > 0 and armed_s >= preflight and on_ground_s >= preflight):
                self.disarm(force=True, reason="auto disarm: no takeoff")
                return
        if self.mode == Mode.TAKEOFF and self.autopilot.task_done:
            self.say(SEV_INFO, "Takeoff complete, holding")
            self._set_mode(Mode.LOITER)
        elif self.mode == Mode.RTL and self.autopilot.task_done and self.landed:
            self._set_mode(Mode.LOITER)
        elif self.mode == Mode.MISSION and isinstance(self.autopilot.task, MissionTask):
            task = self.autopilot.task
            if task.wants_rtl:
                self.say(SEV_INFO, "Mission: return to launch")
                self._set_mode(Mode.RTL)
            elif task.descending and self.landed:
                task.landed(state)
        if self.mode == Mode.POSCTL:
            self._manual_watchdog()
