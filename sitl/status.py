"""The vehicle's vocabulary (modes, landed states, command results) and its frozen per-tick status.

:class:`VehicleStatus` is everything a reader outside the vehicle may know about it at one instant: the true
state with its views (:class:`sitl.dynamics.TrueState`), the noisy sensor readings the telemetry sends, mode,
armed, landed state, pre-arm verdict, battery, the controller's targets, counters and home. The MAVLink
telemetry builders read nothing else. :meth:`sitl.vehicle.Vehicle.status` makes one; the server asks for it
once per tick in which a message is due, and for each message requested on demand.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import NamedTuple

from sitl.battery import BatteryReading
from sitl.control.cascade import ControlOutput, Setpoint
from sitl.dynamics import TrueState
from sitl.geodesy import Home
from sitl.sensors import SensorReadings

# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
# MAV_SEVERITY
SEV_EMERGENCY, SEV_CRITICAL, SEV_ERROR, SEV_WARNING, SEV_NOTICE, SEV_INFO = 0, 2, 3, 4, 5, 6
# MAV_LANDED_STATE
LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 1, 2, 3, 4


class Mode(enum.Enum):
    """PX4 flight modes as (main, sub) custom-mode pairs."""

    POSCTL = (3, 0)
    ORBIT = (3, 1)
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
        return {"POSCTL": "POSCTL", "ORBIT": "POSCTL.ORBIT", "TAKEOFF": "AUTO.TAKEOFF", "LOITER": "AUTO.LOITER",
                "MISSION": "AUTO.MISSION",
                "RTL": "AUTO.RTL", "LAND": "AUTO.LAND", "OFFBOARD": "OFFBOARD"}[self.name]


@dataclass(frozen=True)
class CommandResult:
    """Outcome of a command: a MAV_RESULT and, for refusals, the reason a user reads in STATUSTEXT."""

    result: int
    reason: str = ""

    @property
    def ok(self) -> bool:
        """True when accepted."""
        return self.result == ACCEPTED


class Counters(NamedTuple):
    """What the vehicle rejected or did, for tests and link statistics (a new value at every change)."""

    setpoints_accepted: int = 0
    setpoints_rejected: int = 0
    commands: int = 0
    failsafes: int = 0
    saturations: int = 0


class MissionProgress(NamedTuple):
    """MISSION_CURRENT's fields: the current item, the number of items (65535: no mission), MISSION_STATE and
    mission_mode (1 in AUTO.MISSION, 2 suspended)."""

    seq: int = 0
    total: int = 65535
    state: int = 1
    mode: int = 0


class VehicleStatus(NamedTuple):
    """The vehicle at one instant, as the outside world may see it (a NamedTuple: one is built every tick).

    Attributes:
        truth: the true (never noised) state and its views, at ``truth.state.t_s``.
        readings: the latest noisy sensor readings, each with its own sample time.
        home: the geodetic origin of the local frame.
        mode, armed, landed_state: the commander's state (``landed_state`` a MAV_LANDED_STATE).
        prearm_failure: why arming would be refused now ('' if it would not, and so while armed: arming again is
            accepted).
        battery: the latest battery reading.
        battery_low, battery_critical: the remaining charge is at or below BAT_LOW_THR / BAT_CRIT_THR.
        control: the controller's latest output (its attitude, rate and thrust targets).
        collective_norm: the collective thrust target, 0..1 of SIM_THRUST_MAX.
        position_target: the trajectory setpoint tracked last (NaN where unset).
        rotor_speed_max_rad_s: the airframe's rotor speed limit (outputs are reported as fractions of it).
        counters: the vehicle's counters.
        mission: the mission's progress.
        home_ned_m: home in the local frame (m; DO_SET_HOME moves it, the frame's origin stays).
        failsafe: a failsafe flies the vehicle (Hold or worse; HEARTBEAT's system_status is CRITICAL).
        battery_warning: 0 none, 1 low, 2 critical, 3 emergency (BAT_LOW_THR, BAT_CRIT_THR, BAT_EMERGEN_THR).
        unhealthy: MAV_SYS_STATUS_SENSOR bits to clear in SYS_STATUS's health (failed sensors, motors, fence).
        silent: names of the injected-off sensors (``gps``, ``gyro``, ``accel``): their messages are not sent.
    """

    truth: TrueState
    readings: SensorReadings
    home: Home
    mode: Mode
    armed: bool
    landed_state: int
    prearm_failure: str
    battery: BatteryReading
    battery_low: bool
    battery_critical: bool
    control: ControlOutput
    collective_norm: float
    position_target: Setpoint
    rotor_speed_max_rad_s: float
    counters: Counters
    mission: MissionProgress = MissionProgress()
    home_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    failsafe: bool = False
    battery_warning: int = 0
    unhealthy: int = 0
    silent: frozenset[str] = frozenset()

    @property
    def t_s(self) -> float:
        """Simulated time since boot (s)."""
        return self.truth.state.t_s

    @property
    def time_boot_ms(self) -> int:
        """Simulated time since boot (ms), for MAVLink."""
        return int(self.truth.state.t_s * 1000.0 + 1e-6)

    @property
    def landed(self) -> bool:
        """On the ground (the land detector's verdict)."""
        return self.landed_state == LANDED_ON_GROUND
