"""The simulated vehicle, sans-IO: plant, sensors, battery, autopilot, modes, arming and failsafes.

Nothing here knows about sockets or MAVLink framing: :mod:`sitl.mav.server` translates messages into the
calls below and builds telemetry from the attributes. Time is the plant's simulated time; the caller
steps the vehicle (:meth:`Vehicle.step`) at the physics rate.

Modes are PX4's (custom_mode = main << 16 | sub << 24): POSCTL, AUTO.TAKEOFF, AUTO.LOITER (Hold),
AUTO.MISSION, AUTO.RTL, AUTO.LAND, OFFBOARD. Without an RC link, POSCTL holds position like Hold.
"""

from __future__ import annotations

import enum
import functools
import logging
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from sitl.airframe import Airframe
from sitl.autopilot import ActuatorTarget, AttitudeTarget, Autopilot, PositionTarget
from sitl.battery import Battery, BatteryReading
from sitl.dynamics import PlantState, Quadrotor
from sitl.params import ParamTable
from sitl.sensors import SensorConfig, SensorSpec, SensorSuite

log = logging.getLogger(__name__)

# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
# MAV_SEVERITY
SEV_CRITICAL, SEV_ERROR, SEV_WARNING, SEV_NOTICE, SEV_INFO = 2, 3, 4, 5, 6
# MAV_LANDED_STATE
LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 1, 2, 3, 4


class Mode(enum.Enum):
    """PX4 flight modes as (main, sub) custom-mode pairs."""

    POSCTL = (3, 0)
    TAKEOFF = (4, 2)
    LOITER = (4, 3)
    MISSION = (4, 4)
    RTL = (4, 5)
    LAND = (4, 6)
    OFFBOARD = (6, 0)

    @property
    def custom_mode(self) -> int:
        """PX4 custom_mode for HEARTBEAT."""
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @classmethod
    def from_main_sub(cls, main: int, sub: int) -> Mode | None:
        """The mode for PX4 (main, sub); sub 0 of AUTO means Hold (PX4 treats it so)."""
        if main == 4 and sub == 0:
            sub = 3
        for m in cls:
            if m.value == (main, sub):
                return m
        return None

    @property
    def label(self) -> str:
        """PX4's name of the mode."""
        return {"POSCTL": "POSCTL", "TAKEOFF": "AUTO.TAKEOFF", "LOITER": "AUTO.LOITER", "MISSION": "AUTO.MISSION",
                "RTL": "AUTO.RTL", "LAND": "AUTO.LAND", "OFFBOARD": "OFFBOARD"}[self.name]


@dataclass(frozen=True)
class Home:
    """Home position: geodetic origin of the local NED frame."""

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_amsl_m: float = 488.0

    @functools.cached_property
    def _parallel_radius_m(self) -> float:
        """Radius of the circle of latitude through home (m): metres east per radian of longitude."""
        return 6378137.0 * math.cos(math.radians(self.lat_deg))

    def to_geodetic(self, pos_ned_m: tuple[float, float, float]) -> tuple[float, float, float]:
        """Local NED (m) -> (lat deg, lon deg, alt AMSL m), local tangent plane (flat earth)."""
        r_earth = 6378137.0
        n, e, d = pos_ned_m
        lat = self.lat_deg + math.degrees(n / r_earth)
        lon = self.lon_deg + math.degrees(e / self._parallel_radius_m)
        return lat, lon, self.alt_amsl_m - d

    def to_local(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt AMSL m) -> local NED (m)."""
        r_earth = 6378137.0
        n = math.radians(lat_deg - self.lat_deg) * r_earth
        e = math.radians(lon_deg - self.lon_deg) * r_earth * math.cos(math.radians(self.lat_deg))
        return n, e, self.alt_amsl_m - alt_amsl_m


@dataclass(frozen=True)
class CommandResult:
    """Outcome of a command: a MAV_RESULT and, for refusals, the reason a user reads in STATUSTEXT."""

    result: int
    reason: str = ""

    @property
    def ok(self) -> bool:
        """True when accepted."""
        return self.result == ACCEPTED


@dataclass
class Counters:
    """What the vehicle rejected or did, for tests and link statistics."""

    setpoints_accepted: int = 0
    setpoints_rejected: int = 0
    commands: int = 0
    failsafes: int = 0
    saturations: int = 0


@dataclass
class VehicleConfig:
    """Start-up configuration of one vehicle (not changeable over MAVLink; params are)."""

    home: Home = field(default_factory=Home)
    seed: int = 0
    physics_dt_s: float = 0.001
    control_rate_hz: float = 250.0


class Vehicle:
    """One simulated PX4-like quadrotor.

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
        self.rng = np.random.default_rng(self.config.seed)
        self.plant = Quadrotor(airframe, dt_s=self.config.physics_dt_s)
        self.sensors = SensorSuite(self._sensor_config(), self.rng)
        self.battery = Battery(airframe.battery)
        self.battery_reading: BatteryReading = self.battery.reading()
        self.autopilot = Autopilot(airframe, params)
        #: Latest noisy reading of each sensor: name -> (sample time s, values). Telemetry sends these,
        #: stamped with their sample time, so a stream faster than its sensor repeats a stamp.
        zero = (0.0, 0.0, 0.0)
        self.meas: dict[str, tuple[float, tuple[float, ...]]] = {
            "pos_ned_m": (0.0, zero), "vel_ned_m_s": (0.0, zero), "euler_rad": (0.0, zero),
            "rate_frd_rad_s": (0.0, zero), "accel_frd_m_s2": (0.0, (0.0, 0.0, -airframe.body.gravity_m_s2)),
            "gyro_frd_rad_s": (0.0, zero),
        }
        self.armed = False
        self.mode = Mode.LOITER
        self.landed_state = LANDED_ON_GROUND
        self.counters = Counters()
        self.statustext: deque[tuple[int, str]] = deque(maxlen=64)
        self._control_every = max(1, round(1.0 / (self.config.control_rate_hz * self.config.physics_dt_s)))
        self._step_count = 0
        self._last_setpoint_t_s = -math.inf
        self._armed_t_s = 0.0
        self._landed_since_s: float | None = 0.0
        self._takeoff_alt_m: float | None = None
        self.apply_sim_params()
        self.autopilot.hold(self.plant.snapshot())

    # ------------------------------------------------------------------ configuration
    def _sensor_config(self) -> SensorConfig:
        p = self.params
        pos_rate = p.get("SIM_POS_RATE", 250.0) or 250.0
        att_rate = p.get("SIM_ATT_RATE", 250.0) or 250.0
        imu_rate = p.get("SIM_IMU_RATE", 250.0) or 250.0
        return SensorConfig(
            position=SensorSpec(0.0, pos_rate), velocity=SensorSpec(0.0, pos_rate),
            attitude=SensorSpec(0.0, att_rate), rates=SensorSpec(0.0, att_rate),
            accel=SensorSpec(0.0, imu_rate), gyro=SensorSpec(0.0, imu_rate),
        )

    def apply_sim_params(self) -> None:
        """Push SIM_* noise parameters into the sensors (called after every param change)."""
        p = self.params
        s = self.sensors.sensors
        s["position"].set_variance(p.get("SIM_POS_NOISE", 0.0))
        s["attitude"].set_variance(p.get("SIM_ATT_NOISE", 0.0))
        s["velocity"].set_variance(p.get("SIM_VEL_NOISE", 0.0))
        s["rates"].set_variance(p.get("SIM_GYR_NOISE", 0.0))
        s["gyro"].set_variance(p.get("SIM_GYR_NOISE", 0.0))
        s["accel"].set_variance(p.get("SIM_ACC_NOISE", 0.0))
        for name, key in (("position", "SIM_POS_RATE"), ("velocity", "SIM_POS_RATE"), ("attitude", "SIM_ATT_RATE"),
                          ("rates", "SIM_ATT_RATE"), ("accel", "SIM_IMU_RATE"), ("gyro", "SIM_IMU_RATE")):
            s[name].period_s = 1.0 / (p.get(key, 250.0) or 250.0)
        self.sensors.next_due_s = self.t_s  # re-plan the schedule at the next step

    def on_param_change(self, name: str, value: float) -> None:
        """React to a changed parameter (noise, sensor rates, controller gains)."""
        if name.startswith("SIM_"):
            self.apply_sim_params()
        else:
            self.autopilot.reload_params()

    # ------------------------------------------------------------------ status
    @property
    def t_s(self) -> float:
        """Simulated time since boot (s)."""
        return self.plant.t_s

    @property
    def time_boot_ms(self) -> int:
        """Simulated time since boot (ms), for MAVLink."""
        return int(self.plant.t_s * 1000.0 + 1e-6)

    @property
    def landed(self) -> bool:
        """True when the land detector says the vehicle is on the ground."""
        return self.landed_state == LANDED_ON_GROUND

    def say(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT (max 50 characters are sent per chunk)."""
        log.info("STATUSTEXT[%d] %s", severity, text)
        self.statustext.append((severity, text))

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
        self.autopilot.reset()
        if self.mode in (Mode.LOITER, Mode.POSCTL):
            self.autopilot.hold(self.plant.snapshot())
        elif self.mode == Mode.TAKEOFF:
            self._start_takeoff()
        self.say(SEV_INFO, "Armed by external command")
        return CommandResult(ACCEPTED)

    def prearm_failure(self) -> str:
        """Why arming would be refused now ('' if it would not)."""
        if not self.landed:
            return "vehicle not landed"
        low = self.params.get("BAT_LOW_THR", 0.15) or 0.0
        if self.battery_reading.remaining_frac <= low:
            return "battery low"
        if self.mode == Mode.OFFBOARD and not self.offboard_fresh(self.params.get("COM_OF_LOSS_T", 1.0) or 1.0):
            return "no offboard signal"
        if self.mode == Mode.MISSION:
            return "no mission"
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
        if self.mode in (Mode.LAND, Mode.RTL, Mode.TAKEOFF):
            self._set_mode(Mode.LOITER)
        return CommandResult(ACCEPTED)

    def takeoff(self, alt_rel_m: float | None = None) -> CommandResult:
        """Switch to AUTO.TAKEOFF; climbs to ``alt_rel_m`` above home (None: MIS_TAKEOFF_ALT).

        Accepted armed or disarmed (QGC sends takeoff, then arms); the climb starts when armed.
        """
        if alt_rel_m is None or not math.isfinite(alt_rel_m):
            alt_rel_m = self.params.get("MIS_TAKEOFF_ALT", 2.5) or 2.5
        if not 0.1 <= alt_rel_m <= 1000.0:
            self.say(SEV_CRITICAL, f"Takeoff denied: altitude {alt_rel_m:.1f} m out of range")
            return CommandResult(DENIED, "altitude out of range")
        if not self.landed and self.mode != Mode.TAKEOFF:
            # PX4 accepts takeoff in the air by holding; keep it simple and explicit.
            self.say(SEV_WARNING, "Takeoff: already flying, holding position")
            self._set_mode(Mode.LOITER)
            return CommandResult(ACCEPTED)
        self._takeoff_alt_m = alt_rel_m
        self._set_mode(Mode.TAKEOFF)
        if self.armed:
            self._start_takeoff()
        return CommandResult(ACCEPTED)

    def _start_takeoff(self) -> None:
        alt = self._takeoff_alt_m or self.params.get("MIS_TAKEOFF_ALT", 2.5) or 2.5
        self.autopilot.takeoff(self.plant.snapshot(), alt)
        self.say(SEV_INFO, f"Takeoff to {alt:.1f} m above home")

    def land(self) -> CommandResult:
        """Switch to AUTO.LAND."""
        self._set_mode(Mode.LAND)
        return CommandResult(ACCEPTED)

    def return_to_launch(self) -> CommandResult:
        """Switch to AUTO.RTL."""
        self._set_mode(Mode.RTL)
        return CommandResult(ACCEPTED)

    def set_mode(self, main: int, sub: int) -> CommandResult:
        """DO_SET_MODE / SET_MODE with PX4 main and sub mode."""
        mode = Mode.from_main_sub(int(main), int(sub))
        if mode is None:
            self.say(SEV_CRITICAL, f"Mode change denied: unsupported mode {main}/{sub}")
            return CommandResult(UNSUPPORTED, "unsupported mode")
        if mode == self.mode:
            return CommandResult(ACCEPTED)
        if mode == Mode.OFFBOARD and not self.offboard_fresh(0.5):
            self.say(SEV_CRITICAL, "Switching to Offboard is currently not available: no setpoints")
            return CommandResult(DENIED, "no offboard setpoints")
        if mode == Mode.MISSION:
            self.say(SEV_CRITICAL, "Mission mode denied: no valid mission")
            return CommandResult(DENIED, "no mission")
        if mode == Mode.TAKEOFF:
            return self.takeoff(None)
        self._set_mode(mode)
        return CommandResult(ACCEPTED)

    def reposition(self, pos_ned_m: tuple[float, float, float], yaw_rad: float) -> CommandResult:
        """DO_REPOSITION: fly to a local position and hold there (Hold mode)."""
        if not self.armed or self.landed:
            self.say(SEV_CRITICAL, "Reposition denied: not flying")
            return CommandResult(DENIED, "not flying")
        self._set_mode(Mode.LOITER, hold=False)
        self.autopilot.goto(self.plant.snapshot(), pos_ned_m, yaw_rad)
        return CommandResult(ACCEPTED)

    def _set_mode(self, mode: Mode, hold: bool = True) -> None:
        if mode != self.mode:
            log.info("mode %s -> %s", self.mode.label, mode.label)
        self.mode = mode
        state = self.plant.snapshot()
        if mode in (Mode.LOITER, Mode.POSCTL) and hold:
            self.autopilot.hold(state)
        elif mode == Mode.LAND:
            self.autopilot.land(state)
        elif mode == Mode.RTL:
            alt = self.params.get("RTL_RETURN_ALT", 30.0) or 30.0
            self.autopilot.rtl(state, alt)
        elif mode == Mode.OFFBOARD:
            self.autopilot.offboard()

    # ------------------------------------------------------------------ offboard setpoints
    def offboard_setpoint(self, target: PositionTarget | AttitudeTarget | ActuatorTarget) -> bool:
        """Accept a validated offboard setpoint (the server has checked frames and finiteness)."""
        self._last_setpoint_t_s = self.t_s
        self.counters.setpoints_accepted += 1
        # Only a position target needs the state (its frame is resolved now); the others are taken as they are.
        self.autopilot.set_offboard_target(target, self.plant.snapshot() if isinstance(target, PositionTarget)
                                           else None)
        return True

    def reject_setpoint(self, why: str) -> None:
        """Count a refused setpoint and say why (rate-limited to one STATUSTEXT per second)."""
        self.counters.setpoints_rejected += 1
        if self.counters.setpoints_rejected == 1 or self.t_s - getattr(self, "_last_reject_say", -9.0) >= 1.0:
            self._last_reject_say = self.t_s
            self.say(SEV_WARNING, f"Offboard setpoint rejected: {why}")

    # ------------------------------------------------------------------ simulation
    def step(self) -> None:
        """Advance one physics step: control (at its rate), plant, sensors, battery, supervision."""
        self._step_count += 1
        n = self._step_count
        plant = self.plant
        dt = plant.dt_s
        if n % self._control_every == 0 or n == 1:
            self._control(dt * self._control_every)
        plant.step()
        if plant.t_s + 1e-9 >= self.sensors.next_due_s:
            self.sensors.sample_into(plant, self.meas)
        if n % 10 == 0:
            w = plant.rotor_speed_rad_s
            d = self.airframe.rotor.drag_coeff_n_m_s2
            power = d * sum(x * x * x for x in w)
            self.battery_reading = self.battery.update(dt * 10, power)

    def _control(self, dt_s: float) -> None:
        state = self.plant.snapshot()
        self._supervise(state)
        if not self.armed:
            self.plant.command_speeds((0.0, 0.0, 0.0, 0.0))
            return
        idle = self.landed and self.mode not in (Mode.TAKEOFF, Mode.OFFBOARD) and not self.autopilot.wants_climb
        out = self.autopilot.update(dt_s, state, idle=idle)
        if out.saturated:
            self.counters.saturations += 1
        self.plant.command_speeds(out.rotor_speed_cmd_rad_s)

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
            elif self.mode == Mode.LAND or (self.mode == Mode.RTL and self.autopilot.descending):
                self.landed_state = LANDED_LANDING
            else:
                self.landed_state = LANDED_IN_AIR
        if not self.armed:
            return
        # Auto-disarm after landing (COM_DISARM_LAND) and when never taking off (COM_DISARM_PRFLT).
        if self.landed and self._landed_since_s is not None:
            after_land = self.params.get("COM_DISARM_LAND", 2.0) or 0.0
            preflight = self.params.get("COM_DISARM_PRFLT", 10.0) or 0.0
            on_ground_s = t - self._landed_since_s
            armed_s = t - self._armed_t_s
            if self.mode in (Mode.LAND, Mode.RTL) and after_land > 0 and on_ground_s >= after_land and armed_s > 1:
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
        if self.mode == Mode.OFFBOARD:
            loss_t = self.params.get("COM_OF_LOSS_T", 1.0) or 1.0
            if not self.offboard_fresh(loss_t):
                self._offboard_failsafe(loss_t)

    def _offboard_failsafe(self, loss_t: float) -> None:
        action = int(self.params.get("COM_OBL_RC_ACT", 0) or 0)
        self.counters.failsafes += 1
        if action == 4 or (self.landed and action != 3):
            target, name = Mode.LAND, "Land"
        elif action == 3:
            target, name = Mode.RTL, "Return"
        else:
            target, name = Mode.LOITER, "Hold"
        self.say(SEV_CRITICAL, f"Failsafe: offboard lost {loss_t:.1f} s, switching to {name}")
        self._set_mode(target)

