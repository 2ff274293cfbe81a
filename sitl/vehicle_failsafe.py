"""The vehicle's failsafes and injected failures (a mixin of :class:`sitl.vehicle.Vehicle`, kept apart so each
module stays readable).

Every control tick the vehicle measures its conditions (offboard setpoints stale in OFFBOARD, no ground-station
heartbeat within COM_DL_LOSS_T, the battery level, the geofence at 10 Hz, the failure detector's attitude
check, a touchdown faster than a landing's, i.e. a crash); :class:`sitl.failsafe.Failsafe` arbitrates them by
PX4's rules, and this module flies the decision: Hold, Return, Land (mode changes a ground station sees in the
HEARTBEAT), Disarm or flight termination, each announced in STATUSTEXT. The user's mode commands reach the
arbitration through :meth:`FailsafeMixin._requested`. MAV_CMD_INJECT_FAILURE (:mod:`sitl.failure`) lands in
:meth:`FailsafeMixin.inject_failure`.
"""

from __future__ import annotations

import logging
import math
from typing import TYPE_CHECKING

from sitl.failsafe import (
    CRASH_IMPACT_M_S,
    GEOFENCE,
    Action,
    AttitudeDetector,
    Conditions,
    Context,
    Decision,
    Failsafe,
    battery_level,
)
from sitl.failure import CUT_LINK, Failures
from sitl.navigator.geofence import stopping_point
from sitl.status import DENIED, SEV_CRITICAL, SEV_INFO, SEV_WARNING, CommandResult, Mode

if TYPE_CHECKING:
    from sitl.dynamics import PlantState
    from sitl.vehicle import Vehicle

log = logging.getLogger("sitl.vehicle")

#: MAV_TYPE of a ground station's HEARTBEAT (only these keep the data link alive, as in PX4).
MAV_TYPE_GCS = 6
_CUT, _NOT_CUT = frozenset({CUT_LINK}), frozenset()


class FailsafeMixin:
    """Failsafes and failure injection of :class:`sitl.vehicle.Vehicle` (``self`` is the vehicle)."""

    def _failsafe_init(self: Vehicle) -> None:
        self.failsafe = Failsafe()
        self.failures = Failures(seed=self.config.seed)
        self.attitude_detector = AttitudeDetector()
        #: the mode the user (or the mission logic) chose: a failsafe flies another one without changing it
        self.user_mode = self.mode
        self._user_request = False
        self._gcs_heard_t_s = -math.inf
        self._gcs_lost_said = False
        self._fence_why = ""
        self._battery_level = 0  # the latest control tick's battery warning level
        self._air_down_m_s: float | None = None  # vertical speed at the previous tick while in the air
        #: links whose traffic is cut (an injected MAVLINK_SIGNAL failure); the MAVLink server reads it
        self.cut_links: frozenset[str] = frozenset()
        self._decision = Decision()

    # ------------------------------------------------------------------ inputs
    def heard_gcs(self: Vehicle) -> None:
        """A ground station's HEARTBEAT arrived (the data link is alive)."""
        if self._gcs_lost_said:
            self._gcs_lost_said = False
            self.say(SEV_INFO, "Data link regained")
        self._gcs_heard_t_s = self.t_s

    def gcs_lost(self: Vehicle) -> bool:
        """No ground-station heartbeat within COM_DL_LOSS_T (never heard counts as lost)."""
        return self.t_s - self._gcs_heard_t_s > self.params["COM_DL_LOSS_T"]

    def _requested(self: Vehicle, mode: Mode) -> None:
        """The user asked for ``mode`` (and got it): the arbitration sees a mode change."""
        self.user_mode = mode
        self._user_request = True

    @property
    def battery_warning(self: Vehicle) -> int:
        """0 none .. 3 emergency, from the remaining charge."""
        return battery_level(self.sim.battery_reading.remaining_frac, self.params)

    # ------------------------------------------------------------------ each control tick
    def _run_failsafes(self: Vehicle, state: PlantState, fence_due: bool) -> None:
        """Measure the conditions, arbitrate, fly the decision (at once back when nothing fails: every tick)."""
        p = self.params.values  # name -> value, read as a plain dict (every control tick)
        armed = self.armed
        if self.cut_links != (_CUT if self.failures.link_cut else _NOT_CUT):  # an injection since the last tick
            self.cut_links = _CUT if self.failures.link_cut else _NOT_CUT
        if fence_due:
            self._fence_why = self.fence_violation(predict=p["GF_PREDICT"] == 1) if armed and not self.landed else ""
        t = state.t_s
        gcs_lost = t - self._gcs_heard_t_s > p["COM_DL_LOSS_T"]
        if gcs_lost and not self._gcs_lost_said and self._gcs_heard_t_s > -math.inf:
            self._gcs_lost_said = True
            self.say(SEV_WARNING, "Connection to ground station lost")
        loss_t = p["COM_OF_LOSS_T"]
        offboard_lost = self.user_mode is Mode.OFFBOARD and t - self._last_setpoint_t_s > loss_t
        attitude_bad = armed and self.attitude_detector.update(t, state.quat_wxyz, p)
        impact = None
        if state.on_ground:
            if self._air_down_m_s is not None and self._air_down_m_s > CRASH_IMPACT_M_S:
                impact = self._air_down_m_s
            self._air_down_m_s = None
        else:
            self._air_down_m_s = state.vel_ned_m_s[2]
        level = self._battery_level = battery_level(self.sim.battery_reading.remaining_frac, p)
        gcs_failsafe = gcs_lost and armed and p["NAV_DLL_ACT"] != 0  # (0: reported above, no failsafe)
        if (not (offboard_lost or gcs_failsafe or level or self._fence_why or attitude_bad or impact is not None
                 or self._user_request) and self.failsafe.idle(armed)):
            return  # nothing failing, nothing active: the common case, every control tick
        cond = Conditions(loss_t if offboard_lost else None, gcs_failsafe, level, self._fence_why, attitude_bad,
                          impact)
        ctx = Context(self.armed, self.landed, self.user_mode, self._user_request,
                      self.t_s - self._armed_t_s if self.armed else 0.0)
        self._user_request = False
        decision = self.failsafe.update(ctx, cond, p)
        self._decision = decision
        if decision.said or decision.changed:
            self._fly_decision(decision, state)

    def _fly_decision(self: Vehicle, d: Decision, state: PlantState) -> None:
        for severity, text in d.said:
            self.count("failsafes")
            self.say(severity, text)
        if d.taken_over:
            self.say(SEV_INFO, f"Failsafe: user took over in {self.user_mode.label}")
        if not d.changed or not self.armed:
            return
        log.info("failsafe: %s (%s)", d.action.name, d.cause)
        if d.action == Action.HOLD:
            if d.cause == GEOFENCE:  # hold where the vehicle comes to rest braking now
                self._set_mode(Mode.LOITER, hold=False, failsafe=True)
                self.autopilot.hold(state, stopping_point(state.pos_ned_m, state.vel_ned_m_s,
                                                          self.params["MPC_ACC_HOR"], self.params["MPC_ACC_DOWN_MAX"]))
            else:
                self._set_mode(Mode.LOITER, failsafe=True)
        elif d.action == Action.RTL:
            self._set_mode(Mode.RTL, failsafe=True)
        elif d.action == Action.LAND:
            self._set_mode(Mode.LAND, failsafe=True)
        elif d.action == Action.DISARM:
            self.disarm(force=True, reason=f"failsafe ({d.cause})")
        elif d.action == Action.TERMINATE:
            self.terminate(d.cause)
        # NONE / WARN: the user's mode goes on (a takeover's command has already set it)

    # ------------------------------------------------------------------ failure injection
    def inject_failure(self: Vehicle, unit: int, ftype: int, instance: int) -> CommandResult:
        """MAV_CMD_INJECT_FAILURE: refused (DENIED) unless SYS_FAILURE_EN is 1."""
        if self.params["SYS_FAILURE_EN"] != 1:
            self.say(SEV_CRITICAL, "Failure injection denied: SYS_FAILURE_EN is 0")
            return CommandResult(DENIED, "SYS_FAILURE_EN is 0")
        out = self.failures.inject(unit, ftype, instance, self.sim.readings)
        self.say(SEV_WARNING if out.result == 0 else SEV_CRITICAL, out.text)
        return CommandResult(out.result, "" if out.result == 0 else out.text)
