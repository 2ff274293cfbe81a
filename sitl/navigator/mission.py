"""AUTO.MISSION's item sequencer, a flight task the autopilot runs like any other (pure; time is an argument).

:class:`MissionTask` flies the stored mission from :attr:`MissionRun.seq` on; its progress lives in the
:class:`MissionRun` it is given, so a mission paused (another mode) resumes where it was. Items, as PX4's
navigator flies them on a multicopter:

==================  ======================================================================================
NAV_TAKEOFF         climb vertically to its altitude; reached within ``NAV_MC_ALT_RAD``
NAV_WAYPOINT        fly there at the mission speed; reached within the acceptance radius (param2, else
                    ``NAV_ACC_RAD``) horizontally and ``NAV_MC_ALT_RAD`` vertically; then hold param1 s
                    (0: pass through, the next leg starts at once); yaw param4 (NaN: toward the waypoint)
NAV_LOITER_TIME     as a waypoint held for param1 s
NAV_LOITER_UNLIM    fly there and hold for ever (reached on arrival)
NAV_LAND            fly there (within :data:`LAND_APPROACH_M`), descend and land (AUTO.LAND's profile); the
                    vehicle disarms after landing
NAV_RETURN_TO_LAUNCH  reached at once, the mission complete; the vehicle switches to AUTO.RTL
                    (:attr:`MissionTask.wants_rtl`)
DO_CHANGE_SPEED     param2 m/s (-1: unchanged) for the following legs
DO_JUMP             to item param1, param2 times (its counter kept in :attr:`MissionRun.jumps`)
DO_SET_ROI_LOCATION / DO_SET_ROI_NONE   yaw toward the location until cleared
==================  ======================================================================================

Every item, DO items included, is reported reached once done (MISSION_ITEM_REACHED; a jump's target again each
time it is jumped to), and every new current item as such (MISSION_CURRENT). Started on the ground, the task
first climbs vertically to the first position's altitude (at least ``MIS_TAKEOFF_ALT``), as PX4 does. After the
last item the vehicle holds where it is (the mission is complete) unless it landed.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from sitl.control.attitude import yaw_of
from sitl.control.cascade import NAN, StateLike
from sitl.control.flight_tasks import LandTask, TaskOutput, _Task
from sitl.control.params import ControlParams
from sitl.navigator.plan import (
    DO_CHANGE_SPEED,
    DO_JUMP,
    DO_SET_ROI_LOCATION,
    DO_SET_ROI_NONE,
    NAV_LAND,
    NAV_LOITER_TIME,
    NAV_LOITER_UNLIM,
    NAV_RTL,
    NAV_TAKEOFF,
    NAV_WAYPOINT,
    PlanItem,
)

Vec3 = tuple[float, float, float]
#: item -> its local NED position, given where the vehicle is (see :func:`sitl.navigator.plan.local_position`)
Locate = Callable[[PlanItem, Vec3], Vec3]
#: NAV_LAND descends once this close to its position horizontally (m; ours: PX4 lands exactly there too).
LAND_APPROACH_M = 0.5
#: DO commands chained without a navigation item in between, at most (a DO_JUMP loop guard).
MAX_DO_CHAIN = 1000


@dataclass
class MissionRun:
    """A mission's progress, kept across pauses: current item, jump counters, speed, ROI, reports."""

    seq: int = 0
    started: bool = False
    finished: bool = False
    jumps: dict[int, int] = field(default_factory=dict)
    speed_m_s: float = NAN
    roi_ned_m: Vec3 | None = None
    #: ("current" | "reached", seq) in the order they happened; the vehicle's MAVLink side drains it.
    reports: deque[tuple[str, int]] = field(default_factory=deque)

    def set_current(self, seq: int, reset: bool = False) -> None:
        """Make ``seq`` the current item (MISSION_SET_CURRENT); ``reset`` also forgets jumps and completion."""
        self.seq = seq
        self.finished = False
        if reset:
            self.jumps.clear()
            self.started = False
        self.reports.append(("current", seq))


class MissionTask(_Task):
    """Fly ``items`` from ``run.seq`` on.

    Args:
        params: the controller's parameters.
        state: the vehicle state at mode entry.
        items: the mission.
        run: its progress (updated in place).
        locate: an item's local position.
        landed: the vehicle is on the ground (climb first).
    """

    def __init__(self, params: ControlParams, state: StateLike, items: Sequence[PlanItem], run: MissionRun,
                 locate: Locate, landed: bool) -> None:
        super().__init__(params, state)
        self.items = items
        self.run = run
        self.locate = locate
        self.wants_rtl = False
        self.landing: LandTask | None = None
        self._hold_left_s = 0.0
        self._arrived = False
        self._target: Vec3 = tuple(state.pos_ned_m)  # type: ignore[assignment]
        self._item_yaw = NAN
        self._climb: Vec3 | None = None
        run.started = True
        if run.seq >= len(items) or run.finished:
            run.finished, run.seq = False, 0
            run.jumps.clear()
        self._start(state, run.seq)
        if landed and not self.run.finished and self._current().command != NAV_TAKEOFF:
            alt = max(params.mis_takeoff_alt, -self._target[2])
            self._climb = (state.pos_ned_m[0], state.pos_ned_m[1], -alt)

    # ------------------------------------------------------------------ what the vehicle asks
    @property
    def wants_climb(self) -> bool:
        """The vehicle must leave the ground (anything but a finished mission or a landing)."""
        return not self.run.finished and self.landing is None

    @property
    def descending(self) -> bool:
        """Landing (a NAV_LAND item's descent)."""
        return self.landing is not None

    def _current(self) -> PlanItem:
        return self.items[self.run.seq]

    # ------------------------------------------------------------------ sequencing
    def _start(self, state: StateLike, seq: int) -> None:
        """Make ``seq`` current: DO items act and are reached at once; stop at the next navigation item."""
        run = self.run
        for _ in range(MAX_DO_CHAIN):
            if seq >= len(self.items):
                self._finish(state)
                return
            if run.seq != seq or not run.reports or run.reports[-1] != ("current", seq):
                run.seq = seq
                run.reports.append(("current", seq))
            item = self.items[seq]
            cmd = item.command
            if cmd == DO_JUMP:
                left = run.jumps.setdefault(seq, int(item.param2))
                run.reports.append(("reached", seq))
                if left > 0:
                    run.jumps[seq] = left - 1
                    seq = int(item.param1)
                else:
                    seq += 1
                continue
            if cmd in (DO_CHANGE_SPEED, DO_SET_ROI_LOCATION, DO_SET_ROI_NONE):
                if cmd == DO_CHANGE_SPEED and item.param2 > 0:
                    run.speed_m_s = min(item.param2, self.params.mpc_xy_vel_max)
                elif cmd == DO_SET_ROI_LOCATION:
                    run.roi_ned_m = self.locate(item, tuple(state.pos_ned_m))  # type: ignore[arg-type]
                elif cmd == DO_SET_ROI_NONE:
                    run.roi_ned_m = None
                run.reports.append(("reached", seq))
                seq += 1
                continue
            self._arrived = False
            self._hold_left_s = item.param1 if cmd in (NAV_WAYPOINT, NAV_LOITER_TIME) else 0.0
            self._item_yaw = math.radians(item.param4) if cmd == NAV_WAYPOINT and math.isfinite(item.param4) else NAN
            here = tuple(state.pos_ned_m)
            if cmd == NAV_RTL:  # the mission ends in AUTO.RTL (complete: the vehicle lands at home)
                run.reports.append(("reached", seq))
                run.finished = True
                self.wants_rtl = True
                self._target = here  # type: ignore[assignment]
                return
            target = self.locate(item, here)  # type: ignore[arg-type]
            if cmd == NAV_TAKEOFF:
                target = (here[0], here[1], min(target[2], here[2]))
            elif cmd == NAV_LAND:
                target = (target[0], target[1], here[2])  # fly there at this altitude, then descend
            self._target = target
            return
        self._finish(state)  # a DO_JUMP loop without a navigation item

    def _finish(self, state: StateLike) -> None:
        run = self.run
        run.finished = True
        run.seq = max(0, len(self.items) - 1)
        if self.landing is None:
            self._target = tuple(self.shaper.pf)  # type: ignore[assignment]

    def _reached(self, state: StateLike) -> None:
        self.run.reports.append(("reached", self.run.seq))
        self._start(state, self.run.seq + 1)

    # ------------------------------------------------------------------ control tick
    def update(self, dt_s: float, state: StateLike, ground_contact: bool = False) -> TaskOutput:
        """This tick's setpoint; the sequencer advances as items are reached."""
        p = self.params
        if self.landing is not None:
            return self.landing.update(dt_s, state, ground_contact)
        speed = self.run.speed_m_s if math.isfinite(self.run.speed_m_s) else p.mpc_xy_cruise
        if self._climb is not None:
            sp = self._goto(dt_s, self._climb, speed, p.mpc_tko_speed, p.mpc_z_v_auto_dn)
            if abs(state.pos_ned_m[2] - self._climb[2]) < p.nav_mc_alt_rad:
                self._climb = None
            return TaskOutput(sp)
        self.yaw_rad = self._yaw(state)
        item = self._current()
        v_up = p.mpc_tko_speed if item.command == NAV_TAKEOFF else p.mpc_z_v_auto_up
        sp = self._goto(dt_s, self._target, speed, v_up, p.mpc_z_v_auto_dn)
        if self.run.finished or self.wants_rtl:
            return TaskOutput(sp)
        if not self._arrived and self._is_at(item, state):
            self._arrived = True
            if item.command == NAV_LAND:
                self.landing = LandTask(p, state, ground_down_m=0.0, xy_ned_m=(self._target[0], self._target[1]))
                self.landing.shaper = self.shaper
                self.landing.yaw_rad = self.yaw_rad
            if item.command in (NAV_LOITER_UNLIM, NAV_LAND):
                self.run.reports.append(("reached", self.run.seq))
                return TaskOutput(sp)
        if self._arrived and item.command not in (NAV_LOITER_UNLIM, NAV_LAND):
            self._hold_left_s -= dt_s
            if self._hold_left_s <= 0.0:
                self._reached(state)
        return TaskOutput(sp)

    def landed(self, state: StateLike) -> None:
        """The land detector says the NAV_LAND item is done: the mission is complete."""
        if self.landing is not None and not self.run.finished:
            self.run.finished = True

    def _is_at(self, item: PlanItem, state: StateLike) -> bool:
        p = self.params
        t, pos = self._target, state.pos_ned_m
        if item.command == NAV_TAKEOFF:
            return abs(pos[2] - t[2]) < p.nav_mc_alt_rad
        if item.command == NAV_LAND:
            radius = LAND_APPROACH_M
        else:
            radius = item.param2 if item.command == NAV_WAYPOINT and item.param2 > 0 else p.nav_acc_rad
        return math.hypot(pos[0] - t[0], pos[1] - t[1]) < radius and abs(pos[2] - t[2]) < p.nav_mc_alt_rad

    def _yaw(self, state: StateLike) -> float:
        """Toward the ROI, else the item's yaw, else toward the target while more than 2 m away, else held."""
        pos = state.pos_ned_m
        roi = self.run.roi_ned_m
        if roi is not None and math.hypot(roi[0] - pos[0], roi[1] - pos[1]) > 1.0:
            return math.atan2(roi[1] - pos[1], roi[0] - pos[0])
        if math.isfinite(self._item_yaw):
            return self._item_yaw
        t = self._target
        if math.hypot(t[0] - pos[0], t[1] - pos[1]) > 2.0:
            return math.atan2(t[1] - pos[1], t[0] - pos[0])
        return self.yaw_rad if math.isfinite(self.yaw_rad) else yaw_of(tuple(state.quat_wxyz))  # type: ignore[arg-type]

