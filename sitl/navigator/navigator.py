"""The vehicle's navigator, pure: its three plans (mission, geofence, rally points), the mission's progress,
the fence monitor and the choice of the return destination.

It is the :class:`sitl.mav.mission_protocol.PlanStore` the mission protocol writes into: an upload replaces a
plan only if :func:`sitl.navigator.plan.check_plan` and the geofence accept it (every mission position inside
the fence), so a refused upload leaves the previous plan as it was. The vehicle (:mod:`sitl.vehicle`) asks it
for the mission task, the fence verdict and the RTL destination.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Sequence

from sitl.geodesy import Home
from sitl.navigator.geofence import Fence, predicted_breach_point
from sitl.navigator.mission import MissionRun
from sitl.navigator.plan import (
    DENIED,
    DO_SET_ROI_LOCATION,
    FENCE,
    MISSION,
    POSITIONAL,
    RALLY,
    PlanItem,
    Refusal,
    check_item,
    check_plan,
    has_position,
    local_position,
)
from sitl.status import MissionProgress

Vec3 = tuple[float, float, float]

# MISSION_STATE
STATE_NO_MISSION, STATE_NOT_STARTED, STATE_ACTIVE, STATE_PAUSED, STATE_COMPLETE = 1, 2, 3, 4, 5
#: MISSION_CURRENT without a mission (65535 items: none)
NO_MISSION = MissionProgress(0, 65535, STATE_NO_MISSION, 0)


class Navigator:
    """Plans and their use.

    Args:
        origin: the local frame's geodetic origin.
    """

    def __init__(self, origin: Home) -> None:
        self.origin = origin
        self.plans: dict[int, tuple[PlanItem, ...]] = {MISSION: (), FENCE: (), RALLY: ()}
        #: ("current" | "reached", seq) for MISSION_CURRENT / MISSION_ITEM_REACHED, drained by the MAVLink side
        self.reports: deque[tuple[str, int]] = deque()
        self.run = MissionRun(reports=self.reports)
        self.fence = Fence()
        self.rally_ned_m: tuple[Vec3, ...] = ()
        #: called with the mission_type after a plan changed
        self.on_change: Callable[[int], None] | None = None

    # ------------------------------------------------------------------ PlanStore
    def items(self, mission_type: int) -> Sequence[PlanItem]:
        """The stored plan."""
        return self.plans.get(mission_type, ())

    def current_seq(self) -> int:
        """The mission's current item."""
        return self.run.seq

    def check_item(self, mission_type: int, item: PlanItem) -> Refusal | None:
        """One item on its own (:func:`sitl.navigator.plan.check_item`)."""
        return check_item(mission_type, item)

    def commit(self, mission_type: int, items: list[PlanItem]) -> Refusal | None:
        """Replace a plan by ``items`` unless the plan or the fence refuses it."""
        refusal = check_plan(mission_type, items, self.origin)
        if refusal is not None:
            return refusal
        if mission_type == MISSION:
            for it in items:
                if it.command in POSITIONAL and it.command != DO_SET_ROI_LOCATION and has_position(it):
                    pos = local_position(it, self.origin, (0.0, 0.0, 0.0))
                    why = self.fence.violation(pos, (0.0, 0.0, 0.0), 0.0, 0.0)
                    if why:
                        return Refusal(DENIED, f"mission item {it.seq}: {why} of the geofence")
            self.run = MissionRun(reports=self.reports)
            self.reports.append(("current", 0))
        elif mission_type == FENCE:
            self.fence = Fence.from_items(items, self.origin)
        elif mission_type == RALLY:
            self.rally_ned_m = tuple(local_position(it, self.origin, (0.0, 0.0, 0.0)) for it in items)
        self.plans[mission_type] = tuple(items)
        if self.on_change is not None:
            self.on_change(mission_type)
        return None

    # ------------------------------------------------------------------ mission
    @property
    def mission(self) -> tuple[PlanItem, ...]:
        """The stored mission."""
        return self.plans[MISSION]

    def locate(self, item: PlanItem, here_ned_m: Vec3) -> Vec3:
        """An item's local position (the missing parts of it are ``here``'s)."""
        return local_position(item, self.origin, here_ned_m)

    def set_current(self, seq: int, reset: bool = False) -> bool:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT; False if ``seq`` is not in the mission."""
        if not 0 <= seq < len(self.mission):
            return False
        self.run.set_current(seq, reset)
        return True

    def progress(self, in_mission_mode: bool) -> MissionProgress:
        """MISSION_CURRENT's fields: current item, total (65535: no mission), MISSION_STATE, mission mode."""
        n = len(self.mission)
        if n == 0:
            return NO_MISSION
        r = self.run
        if r.finished:
            state = STATE_COMPLETE
        elif not r.started:
            state = STATE_NOT_STARTED
        else:
            state = STATE_ACTIVE if in_mission_mode else STATE_PAUSED
        return MissionProgress(min(r.seq, n - 1), n, state, 1 if in_mission_mode else 2)

    # ------------------------------------------------------------------ fence, rally
    def fence_violation(self, pos_ned_m: Vec3, vel_ned_m_s: Vec3, home_ned_m: Vec3, max_hor_m: float,
                        max_ver_m: float, predict: bool, acc_hor_m_s2: float, acc_ver_m_s2: float) -> str:
        """Why the vehicle breaches (or, with ``predict``, is about to breach) the fence; '' if it does not."""
        if predict:
            pos_ned_m = predicted_breach_point(pos_ned_m, vel_ned_m_s, acc_hor_m_s2, acc_ver_m_s2)
        return self.fence.violation(pos_ned_m, home_ned_m, max_hor_m, max_ver_m)

    def return_destination(self, pos_ned_m: Vec3, home_ned_m: Vec3) -> Vec3:
        """Home or the closest rally point, whichever is closer horizontally (on the ground: down = home's)."""
        best, best_d = home_ned_m, math.hypot(pos_ned_m[0] - home_ned_m[0], pos_ned_m[1] - home_ned_m[1])
        for r in self.rally_ned_m:
            d = math.hypot(pos_ned_m[0] - r[0], pos_ned_m[1] - r[1])
            if d < best_d:
                best, best_d = (r[0], r[1], home_ned_m[2]), d
        return best
