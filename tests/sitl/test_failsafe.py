"""The failsafe arbitration alone (sitl/failsafe.py, no vehicle, no sockets): each cause maps its PX4 parameter
to the action PX4 takes, the more severe action wins when failsafes meet, entries clear as PX4 clears them, a
user's mode change takes over, Land is not turned into a Return, battery levels only escalate, and the
attitude failure detector's timing."""

from __future__ import annotations

import math

import pytest

from sitl.dynamics import quat_from_euler
from sitl.failsafe import (
    BAT_CRITICAL,
    BAT_EMERGENCY,
    BAT_LOW,
    BAT_NONE,
    Action,
    AttitudeDetector,
    Conditions,
    Context,
    Failsafe,
    battery_level,
)
from sitl.status import Mode

#: PX4's defaults for the parameters the arbitration reads (independent of sitl/vehicle_params.py, on purpose)
PX4_DEFAULTS = {"COM_OBL_RC_ACT": 0, "NAV_DLL_ACT": 0, "COM_DLL_EXCEPT": 0, "COM_LOW_BAT_ACT": 0, "GF_ACTION": 2,
                "COM_SPOOLUP_TIME": 1.0, "CBRK_FLIGHTTERM": 0, "BAT_LOW_THR": 0.15, "BAT_CRIT_THR": 0.07,
                "BAT_EMERGEN_THR": 0.05, "FD_FAIL_R": 60, "FD_FAIL_P": 60, "FD_FAIL_R_TTRI": 0.3,
                "FD_FAIL_P_TTRI": 0.3}
FLYING = Context(armed=True, landed=False, user_mode=Mode.LOITER, armed_for_s=30.0)


def _params(**kw: float) -> dict[str, float]:
    return {**PX4_DEFAULTS, **kw}


def _armed(fs: Failsafe, params: dict[str, float], ctx: Context = FLYING) -> None:
    """Arm with nothing failing (so nothing is 'already failing at arming')."""
    fs.update(ctx, Conditions(), params)


@pytest.mark.parametrize(("nav_dll_act", "action"), [
    (0, Action.NONE), (1, Action.HOLD), (2, Action.RTL), (3, Action.LAND), (4, Action.NONE),
    (5, Action.TERMINATE), (6, Action.DISARM)])
def test_gcs_loss_takes_nav_dll_act_and_zero_means_nothing(nav_dll_act, action):
    p = _params(NAV_DLL_ACT=nav_dll_act)
    fs = Failsafe()
    _armed(fs, p)
    d = fs.update(FLYING, Conditions(gcs_lost=True), p)
    assert d.action == action
    assert d.changed == (action != Action.NONE)
    assert bool(d.said) == (action != Action.NONE)
    if d.said:
        assert "ground station lost" in d.said[0][1] and action.label in d.said[0][1]


@pytest.mark.parametrize(("mode", "mask", "ignored"), [
    (Mode.LAND, 0, True),  # landing already: never interrupted
    (Mode.MISSION, 1, True), (Mode.MISSION, 2, False), (Mode.LOITER, 2, True), (Mode.RTL, 2, True),
    (Mode.OFFBOARD, 4, True), (Mode.OFFBOARD, 3, False), (Mode.POSCTL, 7, False)])
def test_gcs_loss_exceptions(mode, mask, ignored):
    p = _params(NAV_DLL_ACT=2, COM_DLL_EXCEPT=mask)
    ctx = Context(armed=True, landed=False, user_mode=mode, armed_for_s=30.0)
    fs = Failsafe()
    _armed(fs, p, ctx)
    d = fs.update(ctx, Conditions(gcs_lost=True), p)
    assert (d.action in (Action.NONE, Action.WARN)) == ignored


def test_gcs_loss_is_ignored_disarmed():
    p = _params(NAV_DLL_ACT=3)
    d = Failsafe().update(Context(armed=False, landed=True, user_mode=Mode.LOITER), Conditions(gcs_lost=True), p)
    assert d.action == Action.NONE and not d.said


@pytest.mark.parametrize(("act", "critical", "emergency"), [
    (0, Action.WARN, Action.WARN), (1, Action.RTL, Action.RTL), (2, Action.LAND, Action.LAND),
    (3, Action.RTL, Action.LAND)])
def test_battery_levels_escalate_per_com_low_bat_act(act, critical, emergency):
    p = _params(COM_LOW_BAT_ACT=act)
    fs = Failsafe()
    _armed(fs, p)
    low = fs.update(FLYING, Conditions(battery_warning=BAT_LOW), p)
    assert low.action == Action.WARN and low.said[0][1] == "Low battery level, return advised"
    crit = fs.update(FLYING, Conditions(battery_warning=BAT_CRITICAL), p)
    assert crit.action == critical and crit.said[0][1].startswith("Critical battery level, land now")
    emer = fs.update(FLYING, Conditions(battery_warning=BAT_EMERGENCY), p)
    assert emer.action == emergency and emer.said[0][1].startswith("Emergency battery level, land immediately")
    assert emer.changed == (emergency != critical)
    # the level never goes back (a reading bouncing above the threshold keeps the action)
    again = fs.update(FLYING, Conditions(battery_warning=BAT_LOW), p)
    assert again.action == emergency and not again.said


def test_a_battery_level_present_at_arming_only_warns():
    p = _params(COM_LOW_BAT_ACT=2)
    fs = Failsafe()
    d = fs.update(FLYING, Conditions(battery_warning=BAT_CRITICAL), p)  # armed with a critical battery
    assert d.action == Action.WARN
    d = fs.update(FLYING, Conditions(battery_warning=BAT_EMERGENCY), p)  # worse than at arming: acts
    assert d.action == Action.LAND


def test_battery_thresholds():
    p = _params()
    assert [battery_level(f, p) for f in (0.5, 0.15, 0.10, 0.07, 0.06, 0.05, 0.0)] == [
        BAT_NONE, BAT_LOW, BAT_LOW, BAT_CRITICAL, BAT_CRITICAL, BAT_EMERGENCY, BAT_EMERGENCY]


def test_the_more_severe_action_wins_whatever_the_order():
    p = _params(NAV_DLL_ACT=1, COM_LOW_BAT_ACT=2, GF_ACTION=3)
    fs = Failsafe()
    _armed(fs, p)
    d = fs.update(FLYING, Conditions(gcs_lost=True), p)
    assert d.action == Action.HOLD and d.cause == "gcs"
    d = fs.update(FLYING, Conditions(gcs_lost=True, geofence="more than 15 m from home"), p)
    assert d.action == Action.RTL and d.cause == "geofence" and d.changed
    d = fs.update(FLYING, Conditions(gcs_lost=True, geofence="x", battery_warning=BAT_CRITICAL), p)
    assert d.action == Action.LAND and d.cause == "battery critical"  # Land beats Return
    # the other way round: Land first, then a Hold and a Return arrive and change nothing
    fs = Failsafe()
    _armed(fs, p)
    assert fs.update(FLYING, Conditions(battery_warning=BAT_CRITICAL), p).action == Action.LAND
    d = fs.update(FLYING, Conditions(battery_warning=BAT_CRITICAL, gcs_lost=True, geofence="x"), p)
    assert d.action == Action.LAND and not d.changed
    assert len(d.said) == 2  # both new conditions are still announced


def test_a_cleared_condition_keeps_its_action_until_a_mode_change_or_disarm():
    p = _params(NAV_DLL_ACT=2)
    fs = Failsafe()
    _armed(fs, p)
    assert fs.update(FLYING, Conditions(gcs_lost=True), p).action == Action.RTL
    d = fs.update(FLYING, Conditions(), p)  # the link is back: the Return goes on
    assert d.action == Action.RTL and not d.changed
    d = fs.update(Context(True, False, Mode.LOITER, user_request=True, armed_for_s=31.0), Conditions(), p)
    assert d.action == Action.NONE and d.changed  # the user chose a mode: the entry is gone
    assert not fs.entries
    # disarming clears too
    fs.update(FLYING, Conditions(gcs_lost=True), p)
    fs.update(FLYING, Conditions(), p)
    d = fs.update(Context(armed=False, landed=True, user_mode=Mode.LOITER), Conditions(), p)
    assert d.action == Action.NONE and not fs.entries


def test_a_user_mode_change_takes_over_until_a_new_condition_asks_for_more():
    p = _params(NAV_DLL_ACT=3, GF_ACTION=3, COM_LOW_BAT_ACT=2)
    fs = Failsafe()
    _armed(fs, p)
    assert fs.update(FLYING, Conditions(gcs_lost=True), p).action == Action.LAND
    user = Context(True, False, Mode.POSCTL, user_request=True, armed_for_s=31.0)
    d = fs.update(user, Conditions(gcs_lost=True), p)  # still lost, but the user flies
    assert d.action == Action.WARN and d.taken_over and d.changed
    d = fs.update(Context(True, False, Mode.POSCTL, armed_for_s=32.0), Conditions(gcs_lost=True), p)
    assert d.action == Action.WARN and not d.taken_over
    # a new Hold-or-worse condition ends the takeover: the most severe of all entries is flown again
    d = fs.update(Context(True, False, Mode.POSCTL, armed_for_s=33.0), Conditions(gcs_lost=True, geofence="x"), p)
    assert d.action == Action.LAND and d.changed
    # Disarm and Terminate cannot be taken over
    fs = Failsafe()
    p6 = _params(NAV_DLL_ACT=6)
    _armed(fs, p6)
    assert fs.update(FLYING, Conditions(gcs_lost=True), p6).action == Action.DISARM
    assert fs.update(user, Conditions(gcs_lost=True), p6).action == Action.DISARM


def test_landing_already_a_return_is_only_a_warning():
    p = _params(NAV_DLL_ACT=2, GF_ACTION=3)
    landing = Context(True, False, Mode.LAND, armed_for_s=30.0)
    fs = Failsafe()
    _armed(fs, p, landing)
    d = fs.update(landing, Conditions(geofence="x"), p)
    assert d.action == Action.WARN and d.said  # told, but the landing goes on
    returning = Context(True, False, Mode.RTL, armed_for_s=30.0)
    fs = Failsafe()
    _armed(fs, p, returning)
    assert fs.update(returning, Conditions(geofence="x"), p).action == Action.WARN


@pytest.mark.parametrize(("act", "landed", "action"), [
    (0, False, Action.HOLD), (1, False, Action.HOLD), (3, False, Action.RTL), (4, False, Action.LAND),
    (5, False, Action.HOLD), (6, False, Action.TERMINATE), (7, False, Action.DISARM),
    (0, True, Action.LAND), (3, True, Action.RTL)])
def test_offboard_loss_per_com_obl_rc_act(act, landed, action):
    p = _params(COM_OBL_RC_ACT=act)
    ctx = Context(True, landed, Mode.OFFBOARD, armed_for_s=30.0)
    fs = Failsafe()
    _armed(fs, p, ctx)
    d = fs.update(ctx, Conditions(offboard_lost_s=1.0), p)
    assert d.action == action and d.said[0][1] == f"Failsafe: offboard lost 1.0 s, switching to {action.label}"


@pytest.mark.parametrize(("armed_for_s", "breaker", "action"), [
    (2.0, 0, Action.DISARM),  # within COM_SPOOLUP_TIME + 3 s of arming: disarm
    (10.0, 0, Action.TERMINATE),  # later: flight termination
    (10.0, 121212, Action.WARN)])  # PX4's circuit breaker: warn only
def test_attitude_failure(armed_for_s, breaker, action):
    p = _params(CBRK_FLIGHTTERM=breaker)
    ctx = Context(True, False, Mode.OFFBOARD, armed_for_s=armed_for_s)
    fs = Failsafe()
    _armed(fs, p, ctx)
    d = fs.update(ctx, Conditions(attitude_failure=True), p)
    assert d.action == action and "attitude failure" in d.said[0][1]


def test_attitude_detector_needs_the_limit_exceeded_for_its_trigger_time():
    p = _params()
    det = AttitudeDetector()
    level, tilted = quat_from_euler(0.0, 0.0, 0.3), quat_from_euler(math.radians(61), 0.0, 0.3)
    assert not det.update(0.0, level, p)
    assert not det.update(0.1, tilted, p)
    assert not det.update(0.39, tilted, p)  # 0.29 s beyond 60 deg
    assert det.update(0.41, tilted, p)  # 0.31 s
    assert not det.update(0.5, level, p)
    assert not det.update(0.6, quat_from_euler(math.radians(59), math.radians(59), 0.0), p)  # inside both
    upside_down = quat_from_euler(0.0, math.radians(80), 0.0)
    assert not det.update(1.0, upside_down, p) and det.update(1.31, upside_down, p)
    off = _params(FD_FAIL_R=0, FD_FAIL_P=0)  # 0 disables an axis
    det = AttitudeDetector()
    assert not det.update(0.0, tilted, off) and not det.update(5.0, tilted, off)
