"""The vehicle's navigation and fly-view behaviours (a mixin of :class:`sitl.vehicle.Vehicle`, kept apart so
each module stays readable): the mission mode, the geofence's test (its actions are failsafes:
:mod:`sitl.vehicle_failsafe`), flight termination, DO_ORBIT, DO_SET_HOME, CONDITION_YAW, speed changes, the
virtual joystick (MANUAL_CONTROL in POSCTL), the motor test on the ground and the reboot. Sans-IO like the
vehicle; :mod:`sitl.mav.flyview` translates the commands.
"""

from __future__ import annotations

import logging
import math
from typing import TYPE_CHECKING

import numpy as np

from sitl.autopilot import Autopilot
from sitl.control.flight_tasks import HoldTask, ManualTask, PositionTask
from sitl.navigator.mission import MissionRun
from sitl.navigator.orbit import OrbitTask
from sitl.navigator.plan import MISSION
from sitl.simulation import Simulation
from sitl.status import (
    ACCEPTED,
    DENIED,
    LANDED_ON_GROUND,
    SEV_CRITICAL,
    SEV_ERROR,
    SEV_INFO,
    SEV_WARNING,
    CommandResult,
    Mode,
)

if TYPE_CHECKING:
    from sitl.vehicle import Vehicle

log = logging.getLogger("sitl.vehicle")

#: Longest motor test (s); PX4 bounds it too.
MOTOR_TEST_MAX_S = 3.0


class NavigationMixin:
    """Behaviours of :class:`sitl.vehicle.Vehicle` (``self`` is the vehicle)."""

    def fence_violation(self, predict: bool) -> str:
        """Why the vehicle is (``predict``: is about to be) outside the geofence; '' if it is inside."""
        p = self.params.values  # name -> value (the pre-arm check reads it every tick)
        if not self.navigator.fence.areas and p["GF_MAX_HOR_DIST"] <= 0 and p["GF_MAX_VER_DIST"] <= 0:
            return ""  # no fence and no distance limit: nothing to breach
        st = self.plant.snapshot()
        return self.navigator.fence_violation(
            st.pos_ned_m, st.vel_ned_m_s, self.home_ned_m, p["GF_MAX_HOR_DIST"], p["GF_MAX_VER_DIST"], predict,
            p["MPC_ACC_HOR"], p["MPC_ACC_DOWN_MAX"])

    def _start_mission(self) -> None:
        nav = self.navigator
        self.autopilot.mission(self.plant.snapshot(), nav.mission, nav.run, nav.locate, self.landed)
        self.say(SEV_INFO, f"Mission: flying item {nav.run.seq} of {len(nav.mission)}")

    def _plan_changed(self, mission_type: int) -> None:
        """A new plan: a new mission replaces the one being flown (from its first item), an empty one holds."""
        if mission_type != MISSION or self.mode != Mode.MISSION:
            return
        if not self.navigator.mission:
            self.say(SEV_WARNING, "Mission cleared: holding")
            self._set_mode(Mode.LOITER)
        elif self.armed:
            self._start_mission()

    def terminate(self, why: str) -> CommandResult:
        """Flight termination: the motors stop at once and the vehicle disarms (it falls)."""
        self.say(SEV_ERROR, f"Flight termination ({why})")
        self.disarm(force=True, reason=f"flight termination ({why})")
        return CommandResult(ACCEPTED)


    # ------------------------------------------------------------------ fly view
    def _denied(self: Vehicle, text: str) -> CommandResult:
        self.say(SEV_CRITICAL, text)
        return CommandResult(DENIED, text)

    @property
    def flying(self: Vehicle) -> bool:
        """Armed and off the ground."""
        return self.armed and not self.landed

    def orbit(self: Vehicle, centre_ne_m: tuple[float, float], radius_m: float, speed_m_s: float, down_m: float,
              yaw_behaviour: int) -> CommandResult:
        """DO_ORBIT: circle ``centre_ne_m`` (POSCTL.ORBIT); ``speed_m_s`` signed, + clockwise."""
        if not self.flying:
            return self._denied("Orbit denied: not flying")
        if not 1.0 <= radius_m <= self.params["MC_ORBIT_RAD_MAX"]:
            return self._denied(f"Orbit denied: radius {radius_m:g} m outside [1, {self.params['MC_ORBIT_RAD_MAX']:g}]")
        self._set_mode(Mode.ORBIT, hold=False)
        self._requested(Mode.ORBIT)
        st = self.plant.snapshot()
        task = OrbitTask(self.autopilot.cp, st, centre_ne_m, radius_m, speed_m_s, down_m, yaw_behaviour)
        self.autopilot._task(task)
        if abs(task.speed_m_s) < abs(speed_m_s):
            self.say(SEV_WARNING, f"Orbit: speed limited to {abs(task.speed_m_s):.1f} m/s")
        return CommandResult(ACCEPTED)

    def set_home(self: Vehicle, pos_ned_m: tuple[float, float, float]) -> CommandResult:
        """DO_SET_HOME: home (RTL's destination, HOME_POSITION) moves; the local frame's origin stays."""
        self.home_ned_m = (float(pos_ned_m[0]), float(pos_ned_m[1]), float(pos_ned_m[2]))
        self.say(SEV_INFO, "Home position set")
        return CommandResult(ACCEPTED)

    def condition_yaw(self: Vehicle, yaw_rad: float) -> CommandResult:
        """CONDITION_YAW: the heading held in Hold (and after a reposition)."""
        task = self.autopilot.task
        if not self.flying or not isinstance(task, HoldTask | PositionTask):
            return self._denied("Yaw command denied: only while holding or repositioning in the air")
        task.yaw_rad = math.remainder(yaw_rad, 2 * math.pi)
        return CommandResult(ACCEPTED)

    def change_speed(self: Vehicle, speed_m_s: float) -> CommandResult:
        """DO_CHANGE_SPEED: the horizontal speed of the current reposition and of the mission's legs."""
        p = self.params
        if not speed_m_s > 0:
            return self._denied("Speed change denied: speed must be > 0 m/s")
        v = min(speed_m_s, p["MPC_XY_VEL_MAX"])
        self.navigator.run.speed_m_s = v
        if isinstance(self.autopilot.task, PositionTask):
            self.autopilot.task.speed_m_s = v
        return CommandResult(ACCEPTED)

    def manual_input(self: Vehicle, forward: float, right: float, throttle: float, yaw: float) -> None:
        """MANUAL_CONTROL (normalised sticks): flies the vehicle in POSCTL; ignored in the other modes."""
        self._manual_t_s = self.t_s
        if self.mode != Mode.POSCTL or not self.armed:
            return
        task = self.autopilot.task
        if not isinstance(task, ManualTask):
            task = ManualTask(self.autopilot.cp, self.plant.snapshot())
            self.autopilot._task(task)
        task.set_sticks(forward, right, throttle, yaw)

    def _manual_watchdog(self: Vehicle) -> None:
        """Sticks lost for COM_RC_LOSS_T: centred (the vehicle holds)."""
        task = self.autopilot.task
        if isinstance(task, ManualTask) and self.t_s - self._manual_t_s > self.params["COM_RC_LOSS_T"]:
            task.set_sticks(0.0, 0.0, 0.5, 0.0)

    def motor_test(self: Vehicle, motor: int, fraction: float, duration_s: float) -> CommandResult:
        """DO_MOTOR_TEST: spin rotor ``motor`` (1..4) at ``fraction`` of full speed for ``duration_s``, only
        disarmed on the ground."""
        if self.params["COM_MOT_TEST_EN"] != 1:
            return self._denied("Motor test denied: COM_MOT_TEST_EN is 0")
        if self.armed or not self.landed:
            return self._denied("Motor test denied: only disarmed on the ground")
        if not (1 <= motor <= 4 and 0.0 <= fraction <= 1.0 and duration_s > 0):
            return self._denied("Motor test denied: motor 1..4, throttle 0..100 %, timeout > 0 s")
        self._motor_test = (motor - 1, fraction, self.t_s + min(duration_s, MOTOR_TEST_MAX_S))
        self.say(SEV_INFO, f"Motor test: motor {motor} at {fraction * 100:.0f} %")
        return CommandResult(ACCEPTED)

    def _motor_test_speeds(self: Vehicle) -> tuple[float, float, float, float]:
        test = self._motor_test
        if test is None or self.t_s >= test[2] or self.armed:
            self._motor_test = None
            return (0.0, 0.0, 0.0, 0.0)
        speeds = [0.0, 0.0, 0.0, 0.0]
        speeds[test[0]] = test[1] * self.airframe.rotor.speed_max_rad_s
        return tuple(speeds)  # type: ignore[return-value]

    def reboot(self: Vehicle) -> CommandResult:
        """PREFLIGHT_REBOOT_SHUTDOWN: the vehicle starts again (on the ground at the origin, disarmed, Hold,
        fresh battery and controllers), keeping its parameters and its plans (PX4 keeps both in storage).
        Simulated time goes on (the wall-clock pacing and the lockstep peer stay consistent)."""
        if self.armed:
            return self._denied("Reboot denied: disarm first")
        t = self.t_s
        self.say(SEV_INFO, "Rebooting")
        self.sim = Simulation(self.airframe, self.params, np.random.default_rng(self.config.seed),
                              self.config.physics_dt_s)
        self.plant = self.sim.plant
        self.plant.t_s = t
        self.sim.sensors.next_due_s = t
        self.autopilot = Autopilot(self.airframe, self.params)
        self.mode = Mode.LOITER
        self.landed_state = LANDED_ON_GROUND
        self.reset_counters()
        self._armed_t_s, self._landed_since_s, self._takeoff_alt_m = t, t, None
        self._last_setpoint_t_s = -math.inf
        self._motor_test = None
        self._failsafe_init()
        self.home_ned_m = (0.0, 0.0, 0.0)
        self.navigator.run = MissionRun(reports=self.navigator.reports)
        self.autopilot.hold(self.plant.snapshot())
        self.boots += 1
        self.say(SEV_INFO, "Vehicle restarted (parameters and plans kept)")
        return CommandResult(ACCEPTED)
