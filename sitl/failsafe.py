"""The commander's failsafe arbitration, pure: what is failing now in, one action out.

The rules are PX4's failsafe framework's (its commander's ``failsafe/`` module), learnt from its behaviour:

* Every failing condition adds an *entry*: an :class:`Action` (ordered by severity: None < Warn < Hold < RTL <
  Land < Disarm < Terminate), a :class:`Clear` condition and whether a user may take over. The action flown is
  the most severe of all entries: when failsafes meet, the worse one wins (Land beats Return beats Hold).
* An entry whose condition ends is removed at once (``WHEN_CLEARS``), or kept until the user changes mode or
  the vehicle disarms (``ON_MODE_CHANGE_OR_DISARM``, the usual choice: a Return does not turn back because the
  link came back for a moment), or never (``NEVER``). Arming and disarming clear every entry that may clear.
* A user's mode change while a failsafe flies Hold, Return or Land takes over: the vehicle flies the user's
  mode and the failsafe only warns, until a *new* condition asks for Hold or worse. Disarm and Terminate allow
  no takeover.
* Already landing, a Return is not started (it would climb): it becomes a warning. Already returning, a Return
  is not restarted.
* The data-link-loss failsafe is ignored while disarmed, while landing (the user's mode is Land), and in the
  modes COM_DLL_EXCEPT exempts (bit 0 mission, bit 1 auto modes, bit 2 offboard).
* Battery warnings only escalate: a level already reached when arming only warns (PX4's rule, so a vehicle
  armed with a low battery is not forced home at once).

What PX4 also has and this vehicle does not: COM_FAIL_ACT_T's delay (a Hold before the action; here the action
is immediate, as PX4 with COM_FAIL_ACT_T = 0), deferring failsafes, the RC-loss failsafe (no RC in SITL) and
the mode fallbacks for a lost estimate (the onboard control flies on the true state).

:class:`Failsafe` is the state machine (:meth:`Failsafe.update` once per control tick: the caller applies the
:class:`Decision`); the functions ``*_rule`` map PX4's parameters to entries. Nothing here knows about the
vehicle, MAVLink or time sources: time is an argument (simulated seconds). The module is a little over 400
lines so that the whole arbitration, its rules and the parameters' meanings read in one place.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from sitl.status import SEV_CRITICAL, SEV_EMERGENCY, SEV_INFO, SEV_WARNING, Mode


class Action(enum.IntEnum):
    """What a failsafe does, in increasing severity (the most severe active one is flown)."""

    NONE = 0
    WARN = 1
    HOLD = 2
    RTL = 3
    LAND = 4
    DISARM = 5
    TERMINATE = 6

    @property
    def label(self) -> str:
        """How STATUSTEXT names the action."""
        return {"NONE": "none", "WARN": "warning", "HOLD": "Hold", "RTL": "Return", "LAND": "Land",
                "DISARM": "Disarm", "TERMINATE": "flight termination"}[self.name]


class Clear(enum.Enum):
    """When an entry whose condition has ended is removed."""

    WHEN_CLEARS = "when the condition clears"
    ON_MODE_CHANGE_OR_DISARM = "on a mode change or disarm"
    NEVER = "never (until disarmed)"


#: The actions a user's mode change may take over (Disarm and Terminate are final).
TAKEOVER_ACTIONS = (Action.HOLD, Action.RTL, Action.LAND)

# Causes (the keys of the entries).
OFFBOARD_LOSS, GCS_LOSS, GEOFENCE, ATTITUDE, CRASH = "offboard", "gcs", "geofence", "attitude", "crash"
#: one cause per battery level (a new level's entry replaces the previous one's, which clears)
BATTERY_CAUSES = ("", "battery low", "battery critical", "battery emergency")

# Battery warning levels (PX4's battery_status warning).
BAT_NONE, BAT_LOW, BAT_CRITICAL, BAT_EMERGENCY = 0, 1, 2, 3
# COM_LOW_BAT_ACT (PX4): 0 warning, 1 Return, 2 Land, 3 Return at critical, Land at emergency.
LOW_BAT_WARN, LOW_BAT_RETURN, LOW_BAT_LAND, LOW_BAT_RETURN_THEN_LAND = 0, 1, 2, 3
# NAV_DLL_ACT (PX4): 0 off, 1 Hold, 2 Return, 3 Land, 5 terminate, 6 disarm (lockdown); anything else off.
DLL_OFF, DLL_HOLD, DLL_RETURN, DLL_LAND, DLL_TERMINATE, DLL_DISARM = 0, 1, 2, 3, 5, 6
# COM_DLL_EXCEPT bits.
DLL_EXCEPT_MISSION, DLL_EXCEPT_AUTO, DLL_EXCEPT_OFFBOARD = 1, 2, 4
# COM_OBL_RC_ACT (PX4): 3 Return, 4 Land, 6 terminate, 7 disarm; 0 Position, 1 Altitude, 2 Manual and 5 Hold
# are Hold without RC.
OBL_RETURN, OBL_LAND, OBL_TERMINATE, OBL_DISARM = 3, 4, 6, 7
# GF_ACTION (PX4): 0 none, 1 warning, 2 Hold, 3 Return, 4 terminate, 5 Land.
_GF_ACTIONS = {0: Action.NONE, 1: Action.WARN, 2: Action.HOLD, 3: Action.RTL, 4: Action.TERMINATE, 5: Action.LAND}
#: CBRK_FLIGHTTERM's value that disables flight termination by the failure detector (PX4's circuit breaker).
CBRK_FLIGHTTERM_KEY = 121212
#: A touchdown faster than this (m/s, down) is a crash: the vehicle disarms. Not a PX4 check (PX4 relies on the
#: attitude check; a plus-frame quadrotor that loses one rotor here yaws down without flipping and hits the
#: ground at 3.5 m/s from 3 m, 6-8 m/s from 10 m, where a landing touches down at MPC_LAND_SPEED, ~0.3 m/s).
CRASH_IMPACT_M_S = 2.0
#: The failure detector disarms (rather than terminates) this long after arming plus COM_SPOOLUP_TIME (s).
EARLY_TAKEOFF_S = 3.0
_AUTO_MODES = (Mode.LOITER, Mode.TAKEOFF, Mode.LAND, Mode.RTL, Mode.ORBIT)


@dataclass(frozen=True)
class Rule:
    """One cause's entry: its action, when it clears, and what the user is told when it starts."""

    action: Action
    clear: Clear = Clear.ON_MODE_CHANGE_OR_DISARM
    text: str = ""
    severity: int = SEV_CRITICAL


@dataclass(frozen=True)
class Conditions:
    """What is failing at one instant (each a condition the vehicle measured).

    Attributes:
        offboard_lost_s: the offboard setpoints stopped this long ago while OFFBOARD is the user's mode
            (None: not lost, or not in OFFBOARD).
        gcs_lost: no ground-station heartbeat within COM_DL_LOSS_T.
        battery_warning: BAT_NONE .. BAT_EMERGENCY from the remaining charge.
        geofence: why the vehicle is (about to be) outside the geofence ('' inside).
        attitude_failure: the failure detector's verdict (roll or pitch beyond FD_FAIL_R / FD_FAIL_P long
            enough).
        crash_impact_m_s: the vehicle hit the ground at this speed (m/s, above :data:`CRASH_IMPACT_M_S`) in this
            update; None otherwise.
    """

    offboard_lost_s: float | None = None
    gcs_lost: bool = False
    battery_warning: int = BAT_NONE
    geofence: str = ""
    attitude_failure: bool = False
    crash_impact_m_s: float | None = None

    @property
    def any(self) -> bool:
        """Something is failing."""
        return (self.offboard_lost_s is not None or self.gcs_lost or self.battery_warning != BAT_NONE
                or bool(self.geofence) or self.attitude_failure or self.crash_impact_m_s is not None)


@dataclass(frozen=True)
class Context:
    """The vehicle around the conditions.

    Attributes:
        armed: armed now.
        landed: the land detector says on the ground.
        user_mode: the mode the user (or the mission logic) chose last, not the one a failsafe imposes.
        user_request: the user asked for a mode (a mode, land, return, takeoff or reposition command) since the
            previous update.
        armed_for_s: seconds since arming (0 disarmed).
    """

    armed: bool
    landed: bool
    user_mode: Mode
    user_request: bool = False
    armed_for_s: float = 0.0


@dataclass(frozen=True)
class Decision:
    """The arbitration's result.

    Attributes:
        action: the action to fly now (NONE or WARN: the user's mode).
        cause: the cause of ``action`` ('' for NONE).
        changed: ``action`` differs from the previous decision's (the caller applies it then).
        said: STATUSTEXTs (severity, text) to send now.
        taken_over: a user's mode change took over from a failsafe in this update.
    """

    action: Action = Action.NONE
    cause: str = ""
    changed: bool = False
    said: tuple[tuple[int, str], ...] = ()
    taken_over: bool = False

    @property
    def active(self) -> bool:
        """A failsafe flies the vehicle (Hold or worse)."""
        return self.action > Action.WARN


@dataclass
class _Entry:
    rule: Rule
    failing: bool = True


def offboard_rule(param: int, lost_s: float, landed: bool) -> Rule:
    """COM_OBL_RC_ACT's entry; on the ground every action but Return lands (it disarms there)."""
    if param == OBL_TERMINATE:
        action = Action.TERMINATE
    elif param == OBL_DISARM:
        action = Action.DISARM
    elif param == OBL_LAND or (landed and param != OBL_RETURN):
        action = Action.LAND
    elif param == OBL_RETURN:
        action = Action.RTL
    else:
        action = Action.HOLD
    return Rule(action, text=f"Failsafe: offboard lost {lost_s:.1f} s, switching to {action.label}")


def gcs_rule(param: int) -> Rule | None:
    """NAV_DLL_ACT's entry (None: the failsafe is off)."""
    action = {DLL_HOLD: Action.HOLD, DLL_RETURN: Action.RTL, DLL_LAND: Action.LAND,
              DLL_TERMINATE: Action.TERMINATE, DLL_DISARM: Action.DISARM}.get(param)
    if action is None:
        return None
    return Rule(action, Clear.NEVER if action == Action.TERMINATE else Clear.ON_MODE_CHANGE_OR_DISARM,
                text=f"Failsafe: connection to ground station lost, switching to {action.label}")


def battery_rule(param: int, level: int) -> Rule:
    """COM_LOW_BAT_ACT's entry for a battery warning level (PX4's texts)."""
    if level == BAT_LOW:
        return Rule(Action.WARN, Clear.WHEN_CLEARS, "Low battery level, return advised", SEV_WARNING)
    if level == BAT_CRITICAL:
        action = {LOW_BAT_RETURN: Action.RTL, LOW_BAT_LAND: Action.LAND,
                  LOW_BAT_RETURN_THEN_LAND: Action.RTL}.get(param, Action.WARN)
        what = "Critical battery level, land now"
        return Rule(action, Clear.WHEN_CLEARS, what if action == Action.WARN else f"{what}: {action.label}")
    action = {LOW_BAT_RETURN: Action.RTL, LOW_BAT_LAND: Action.LAND,
              LOW_BAT_RETURN_THEN_LAND: Action.LAND}.get(param, Action.WARN)
    what = "Emergency battery level, land immediately"
    return Rule(action, Clear.WHEN_CLEARS, what if action == Action.WARN else f"{what}: {action.label}",
                SEV_EMERGENCY)


def geofence_rule(param: int, why: str) -> Rule:
    """GF_ACTION's entry (unknown values: Hold)."""
    action = _GF_ACTIONS.get(param, Action.HOLD)
    clear = Clear.NEVER if action == Action.TERMINATE else Clear.ON_MODE_CHANGE_OR_DISARM
    return Rule(action, clear, f"Geofence breached ({why}): {action.label}",
                SEV_WARNING if action == Action.WARN else SEV_CRITICAL)


def attitude_rule(armed_for_s: float, spoolup_s: float, breaker: int) -> Rule:
    """The failure detector's entry: Disarm early in a takeoff, else flight termination (a warning only when
    CBRK_FLIGHTTERM disables termination)."""
    if armed_for_s < spoolup_s + EARLY_TAKEOFF_S:
        action = Action.DISARM
    elif breaker != CBRK_FLIGHTTERM_KEY:
        action = Action.TERMINATE
    else:
        action = Action.WARN
    return Rule(action, Clear.NEVER, f"Failsafe: attitude failure (flip or crash), {action.label}", SEV_CRITICAL)


def battery_level(remaining_frac: float, params: Mapping[str, float]) -> int:
    """BAT_NONE .. BAT_EMERGENCY for a state of charge (BAT_LOW_THR, BAT_CRIT_THR, BAT_EMERGEN_THR)."""
    if remaining_frac <= params["BAT_EMERGEN_THR"]:
        return BAT_EMERGENCY
    if remaining_frac <= params["BAT_CRIT_THR"]:
        return BAT_CRITICAL
    if remaining_frac <= params["BAT_LOW_THR"]:
        return BAT_LOW
    return BAT_NONE


def dll_exempt(user_mode: Mode, except_mask: int) -> bool:
    """COM_DLL_EXCEPT exempts ``user_mode`` from the data-link-loss failsafe."""
    if user_mode == Mode.MISSION:
        return bool(except_mask & DLL_EXCEPT_MISSION)
    if user_mode in _AUTO_MODES:
        return bool(except_mask & DLL_EXCEPT_AUTO)
    if user_mode == Mode.OFFBOARD:
        return bool(except_mask & DLL_EXCEPT_OFFBOARD)
    return False


class AttitudeDetector:
    """PX4's attitude failure detector: roll beyond FD_FAIL_R or pitch beyond FD_FAIL_P (deg; 0 disables the
    axis) for FD_FAIL_R_TTRI / FD_FAIL_P_TTRI seconds. Fed the attitude quaternion [w, x, y, z]."""

    def __init__(self) -> None:
        self._roll_since_s: float | None = None
        self._pitch_since_s: float | None = None

    def reset(self) -> None:
        """Forget the timers (on arming)."""
        self._roll_since_s = self._pitch_since_s = None

    def update(self, t_s: float, quat_wxyz: tuple[float, float, float, float], params: Mapping[str, float]) -> bool:
        """True while the attitude has been beyond a limit long enough."""
        w, x, y, z = quat_wxyz
        roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
        max_r, max_p = params["FD_FAIL_R"], params["FD_FAIL_P"]
        r_bad = max_r > 0 and abs(roll) > math.radians(max_r)
        p_bad = max_p > 0 and abs(pitch) > math.radians(max_p)
        self._roll_since_s = (self._roll_since_s if self._roll_since_s is not None else t_s) if r_bad else None
        self._pitch_since_s = (self._pitch_since_s if self._pitch_since_s is not None else t_s) if p_bad else None
        return ((self._roll_since_s is not None and t_s - self._roll_since_s >= params["FD_FAIL_R_TTRI"])
                or (self._pitch_since_s is not None and t_s - self._pitch_since_s >= params["FD_FAIL_P_TTRI"]))


@dataclass
class Failsafe:
    """The arbitration's state: the active entries, the user's takeover, the battery level at arming."""

    entries: dict[str, _Entry] = field(default_factory=dict)
    selected: Action = Action.NONE
    cause: str = ""
    takeover: bool = False
    _was_armed: bool = False
    _battery_at_arming: int = BAT_NONE
    _battery_max: int = BAT_NONE

    def idle(self, armed: bool) -> bool:
        """Nothing is active and the arming state is the last update's: an update without a failing condition
        or a user request would change nothing."""
        return not self.entries and self.selected == Action.NONE and armed == self._was_armed

    def update(self, ctx: Context, cond: Conditions, params: Mapping[str, float]) -> Decision:
        """One arbitration step: the entries updated from ``cond``, the most severe action selected."""
        if (not cond.any and not self.entries and not ctx.user_request and ctx.armed == self._was_armed
                and self.selected == Action.NONE):
            return _IDLE  # the common case: nothing failing, nothing active
        said: list[tuple[int, str]] = []
        if ctx.armed != self._was_armed:  # arming or disarming clears what may clear
            self._remove_cleared(Clear.ON_MODE_CHANGE_OR_DISARM, Clear.NEVER)
            self.takeover = False
            self._battery_max = BAT_NONE
            self._battery_at_arming = cond.battery_warning if ctx.armed else BAT_NONE
        self._was_armed = ctx.armed
        if ctx.user_request:
            self._remove_cleared(Clear.ON_MODE_CHANGE_OR_DISARM)
        added_severe = False
        for cause, rule in self._rules(ctx, cond, params):
            entry = self.entries.get(cause)
            if rule is None:  # not failing (or ignored)
                if entry is not None:
                    if entry.rule.clear == Clear.WHEN_CLEARS:
                        del self.entries[cause]
                    else:
                        entry.failing = False
                continue
            if entry is None or entry.rule.action != rule.action:
                if rule.action != Action.NONE:
                    said.append((rule.severity, rule.text))
                added_severe = added_severe or rule.action >= Action.HOLD
            if entry is None:
                self.entries[cause] = _Entry(rule)
            else:
                entry.rule = Rule(rule.action, entry.rule.clear, entry.rule.text, entry.rule.severity)
                entry.failing = True
        if added_severe:
            self.takeover = False  # a new Hold or worse ends a takeover
        action, cause = Action.NONE, ""
        if ctx.armed:
            for c, e in self.entries.items():
                if e.rule.action > action:
                    action, cause = e.rule.action, c
        taken_over = False
        if action in TAKEOVER_ACTIONS and ctx.user_request and self.selected > Action.WARN:
            self.takeover = taken_over = True
        if self.takeover and action in TAKEOVER_ACTIONS:
            action = Action.WARN
        # Already landing: no Return (it would climb); already returning: no new Return.
        if action == Action.RTL and ctx.user_mode in (Mode.LAND, Mode.RTL):
            action = Action.WARN
        changed = action != self.selected
        if taken_over:
            said.append((SEV_INFO, f"Failsafe: user took over in {ctx.user_mode.label}"))
        self.selected, self.cause = action, (cause if action != Action.NONE else "")
        return Decision(action, self.cause, changed, tuple(said), taken_over)

    def _rules(self, ctx: Context, cond: Conditions, params: Mapping[str, float]):
        """(cause, rule or None) for every cause, in PX4's order."""
        p = params
        yield OFFBOARD_LOSS, (None if cond.offboard_lost_s is None or not ctx.armed
                              else offboard_rule(int(p["COM_OBL_RC_ACT"]), cond.offboard_lost_s, ctx.landed))
        dll_ignored = (not ctx.armed or ctx.user_mode == Mode.LAND
                       or dll_exempt(ctx.user_mode, int(p["COM_DLL_EXCEPT"])))
        yield GCS_LOSS, (gcs_rule(int(p["NAV_DLL_ACT"])) if cond.gcs_lost and not dll_ignored else None)
        yield GEOFENCE, (geofence_rule(int(p["GF_ACTION"]), cond.geofence) if cond.geofence and ctx.armed
                         and not ctx.landed else None)
        level = max(self._battery_max, cond.battery_warning) if ctx.armed else BAT_NONE
        self._battery_max = level
        act = int(p["COM_LOW_BAT_ACT"]) if level > self._battery_at_arming else LOW_BAT_WARN
        for lv in (BAT_LOW, BAT_CRITICAL, BAT_EMERGENCY):
            yield BATTERY_CAUSES[lv], battery_rule(act, lv) if lv == level else None
        yield CRASH, (Rule(Action.DISARM, Clear.NEVER, f"Failsafe: crash detected (ground hit at "
                                f"{cond.crash_impact_m_s:.1f} m/s), Disarm") if cond.crash_impact_m_s is not None
                      and ctx.armed else None)
        yield ATTITUDE, (attitude_rule(ctx.armed_for_s, p["COM_SPOOLUP_TIME"], int(p["CBRK_FLIGHTTERM"]))
                         if cond.attitude_failure and ctx.armed else None)

    def _remove_cleared(self, *clears: Clear) -> None:
        """Remove the entries whose condition has ended and whose clear condition is one of ``clears``."""
        for cause in [c for c, e in self.entries.items() if not e.failing and e.rule.clear in clears]:
            del self.entries[cause]

    def reset(self) -> None:
        """Forget everything (a reboot)."""
        self.entries.clear()
        self.selected, self.cause, self.takeover = Action.NONE, "", False
        self._was_armed = False
        self._battery_at_arming = self._battery_max = BAT_NONE


_IDLE = Decision()
