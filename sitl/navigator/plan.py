"""Plans as the vehicle stores them (mission, geofence, rally points) and the checks an upload must pass.

A :class:`PlanItem` is one MISSION_ITEM(_INT) in natural units: ``x``/``y`` are degrees in the global frames,
metres in LOCAL_NED, the raw param5/param6 otherwise; so an item uploaded as MISSION_ITEM_INT downloads
bit-identical (:func:`scale` converts). :func:`check_item` refuses an item on its own (unsupported command or
frame, NaN or out-of-range values), :func:`check_plan` a whole plan (DO_JUMP targets, polygon vertex counts,
distance from home); each refusal carries the MAV_MISSION_RESULT and a text that names the item
(docs/mavlink.md, "Missions"). Pure: no I/O, no vehicle.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

from sitl.geodesy import Home

MISSION, FENCE, RALLY, ALL = 0, 1, 2, 255
PLAN_NAMES = {MISSION: "mission", FENCE: "geofence", RALLY: "rally points"}

# MAV_MISSION_RESULT
ACCEPTED, ERROR, UNSUPPORTED_FRAME, UNSUPPORTED, NO_SPACE, INVALID = 0, 1, 2, 3, 4, 5
INVALID_PARAM1, INVALID_PARAM2, INVALID_PARAM4 = 6, 7, 9
INVALID_PARAM5_X, INVALID_PARAM6_Y, INVALID_PARAM7, INVALID_SEQUENCE, DENIED, CANCELLED = 10, 11, 12, 13, 14, 15

# MAV_FRAME
FRAME_GLOBAL, FRAME_LOCAL_NED, FRAME_MISSION, FRAME_GLOBAL_REL = 0, 1, 2, 3
FRAME_GLOBAL_INT, FRAME_GLOBAL_REL_INT = 5, 6
GLOBAL_FRAMES = frozenset({FRAME_GLOBAL, FRAME_GLOBAL_REL, FRAME_GLOBAL_INT, FRAME_GLOBAL_REL_INT})
RELATIVE_FRAMES = frozenset({FRAME_GLOBAL_REL, FRAME_GLOBAL_REL_INT})

# MAV_CMD
NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TIME, NAV_RTL, NAV_LAND, NAV_TAKEOFF = 16, 17, 19, 20, 21, 22
DO_JUMP, DO_CHANGE_SPEED, DO_SET_ROI_LOCATION, DO_SET_ROI_NONE = 177, 178, 195, 197
FENCE_POLYGON_INCLUSION, FENCE_POLYGON_EXCLUSION = 5001, 5002
FENCE_CIRCLE_INCLUSION, FENCE_CIRCLE_EXCLUSION = 5003, 5004
FENCE_RETURN_POINT, RALLY_POINT = 5000, 5100

#: The commands each plan type may hold (everything else is MAV_MISSION_UNSUPPORTED).
SUPPORTED: dict[int, frozenset[int]] = {
    MISSION: frozenset({NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TIME, NAV_RTL, NAV_LAND, NAV_TAKEOFF, DO_JUMP,
                        DO_CHANGE_SPEED, DO_SET_ROI_LOCATION, DO_SET_ROI_NONE}),
    FENCE: frozenset({FENCE_POLYGON_INCLUSION, FENCE_POLYGON_EXCLUSION, FENCE_CIRCLE_INCLUSION,
                      FENCE_CIRCLE_EXCLUSION, FENCE_RETURN_POINT}),
    RALLY: frozenset({RALLY_POINT}),
}
#: Commands whose x/y/z are a position.
POSITIONAL = frozenset({NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TIME, NAV_LAND, NAV_TAKEOFF, DO_SET_ROI_LOCATION,
                        *SUPPORTED[FENCE], RALLY_POINT})
#: Positional commands whose lat/lon may be left out (NaN, or 0/0): "here".
POSITION_OPTIONAL = frozenset({NAV_TAKEOFF, NAV_LAND, NAV_LOITER_UNLIM, NAV_LOITER_TIME})
#: Most items per plan type (ours; PX4's depend on its storage).
MAX_COUNT = {MISSION: 1000, FENCE: 64, RALLY: 16}
#: A position further than this from home (m) is refused (a 0/0 lat/lon, a wrong hemisphere).
MAX_DISTANCE_M = 100_000.0


class PlanItem(NamedTuple):
    """One item of a plan (MISSION_ITEM_INT's fields; ``x``, ``y`` in natural units, see the module doc)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: float
    y: float
    z: float
    mission_type: int


class Refusal(NamedTuple):
    """Why an upload is refused: the MAV_MISSION_RESULT for its MISSION_ACK and the STATUSTEXT."""

    result: int
    text: str


def scale(frame: int) -> float:
    """MISSION_ITEM_INT's x/y per natural unit in ``frame``: 1e7 per degree, 1e4 per metre (local), 1."""
    if frame in GLOBAL_FRAMES:
        return 1e7
    return 1e4 if frame == FRAME_LOCAL_NED else 1.0


def item_from_message(msg: object, is_int: bool) -> PlanItem:
    """A MISSION_ITEM or MISSION_ITEM_INT (any object with its fields) as a :class:`PlanItem`."""
    k = scale(msg.frame) if is_int else 1.0  # type: ignore[attr-defined]
    m = msg
    return PlanItem(m.seq, m.frame, m.command, m.current, m.autocontinue, m.param1, m.param2,  # type: ignore[attr-defined]
                    m.param3, m.param4, m.x / k, m.y / k, m.z, m.mission_type)  # type: ignore[attr-defined]


def int_xy(item: PlanItem) -> tuple[int, int]:
    """``x``, ``y`` as MISSION_ITEM_INT carries them (clipped to int32; NaN as 0)."""
    k = scale(item.frame)

    def one(v: float) -> int:
        return 0 if not math.isfinite(v) else max(-2**31, min(2**31 - 1, round(v * k)))

    return one(item.x), one(item.y)


def command_name(command: int) -> str:
    """``NAV_WAYPOINT (16)`` style name of a MAV_CMD."""
    from sitl.mav.codec import MAV  # the dialect's names only

    e = MAV.enums["MAV_CMD"].get(command)
    return f"{e.name.removeprefix('MAV_CMD_')} ({command})" if e is not None else f"command {command}"


def has_position(item: PlanItem) -> bool:
    """The item names a horizontal position (not NaN, not the 0/0 "here" of optional ones)."""
    if not (math.isfinite(item.x) and math.isfinite(item.y)):
        return False
    return not (item.command in POSITION_OPTIONAL and item.frame in GLOBAL_FRAMES and item.x == 0 and item.y == 0)


def check_item(mission_type: int, item: PlanItem) -> Refusal | None:
    """The item alone: supported command and frame, numbers where numbers are needed."""
    name = f"{PLAN_NAMES.get(mission_type, 'plan')} item {item.seq}"
    cmd = item.command
    if cmd not in SUPPORTED.get(mission_type, ()):
        return Refusal(UNSUPPORTED, f"{name}: {command_name(cmd)} not supported in a {PLAN_NAMES[mission_type]}")
    if cmd in POSITIONAL:
        frames = GLOBAL_FRAMES if mission_type != MISSION else GLOBAL_FRAMES | {FRAME_LOCAL_NED}
        if item.frame not in frames:
            return Refusal(UNSUPPORTED_FRAME, f"{name}: frame {item.frame} not supported")
        if cmd not in POSITION_OPTIONAL or math.isfinite(item.x) or math.isfinite(item.y):
            if not math.isfinite(item.x):
                return Refusal(INVALID_PARAM5_X, f"{name}: latitude/x is not a number")
            if not math.isfinite(item.y):
                return Refusal(INVALID_PARAM6_Y, f"{name}: longitude/y is not a number")
        if item.frame in GLOBAL_FRAMES and math.isfinite(item.x) and not (-90 <= item.x <= 90):
            return Refusal(INVALID_PARAM5_X, f"{name}: latitude {item.x:g} out of range")
        if item.frame in GLOBAL_FRAMES and math.isfinite(item.y) and not (-180 <= item.y <= 180):
            return Refusal(INVALID_PARAM6_Y, f"{name}: longitude {item.y:g} out of range")
        if not math.isfinite(item.z) and cmd not in (NAV_LAND, *SUPPORTED[FENCE], RALLY_POINT):
            return Refusal(INVALID_PARAM7, f"{name}: altitude is not a number")
    if cmd in (NAV_WAYPOINT, NAV_LOITER_TIME) and not (math.isfinite(item.param1) and item.param1 >= 0):
        return Refusal(INVALID_PARAM1, f"{name}: hold/loiter time must be a number >= 0 s")
    if cmd == NAV_WAYPOINT and math.isfinite(item.param2) and item.param2 < 0:
        return Refusal(INVALID_PARAM2, f"{name}: acceptance radius must be >= 0 m")
    if cmd == DO_JUMP and not (math.isfinite(item.param1) and item.param1 >= 0 and math.isfinite(item.param2)):
        return Refusal(INVALID_PARAM1, f"{name}: DO_JUMP needs a target item and a repeat count")
    if cmd == DO_CHANGE_SPEED and not math.isfinite(item.param2):
        return Refusal(INVALID_PARAM2, f"{name}: DO_CHANGE_SPEED needs a speed (-1: unchanged)")
    if cmd in (FENCE_POLYGON_INCLUSION, FENCE_POLYGON_EXCLUSION) and not (
            math.isfinite(item.param1) and item.param1 >= 3 and item.param1 == int(item.param1)):
        return Refusal(INVALID_PARAM1, f"{name}: a polygon needs a vertex count of at least 3")
    if cmd in (FENCE_CIRCLE_INCLUSION, FENCE_CIRCLE_EXCLUSION) and not (
            math.isfinite(item.param1) and item.param1 > 0):
        return Refusal(INVALID_PARAM1, f"{name}: a circle needs a radius > 0 m")
    return None


def check_plan(mission_type: int, items: Sequence[PlanItem], home: Home) -> Refusal | None:
    """The whole plan: sequence numbers, DO_JUMP targets, polygon groups, every position within
    :data:`MAX_DISTANCE_M` of home."""
    kind = PLAN_NAMES.get(mission_type, "plan")
    for i, item in enumerate(items):
        if item.seq != i:
            return Refusal(INVALID_SEQUENCE, f"{kind} item {i}: sequence number {item.seq}")
        if item.command == DO_JUMP and not (int(item.param1) < len(items) and int(item.param1) != i):
            return Refusal(INVALID_PARAM1, f"{kind} item {i}: DO_JUMP to item {int(item.param1)} of {len(items)}")
        if item.command in POSITIONAL and has_position(item) and item.frame in GLOBAL_FRAMES:
            n, e, _ = home.to_local(item.x, item.y, home.alt_amsl_m)
            if math.hypot(n, e) > MAX_DISTANCE_M:
                return Refusal(INVALID_PARAM5_X, f"{kind} item {i}: {math.hypot(n, e) / 1000:.0f} km from home")
    if mission_type == FENCE:
        i = 0
        while i < len(items):
            item = items[i]
            if item.command in (FENCE_POLYGON_INCLUSION, FENCE_POLYGON_EXCLUSION):
                n = int(item.param1)
                group = items[i:i + n]
                if len(group) < n or any(g.command != item.command or int(g.param1) != n for g in group):
                    return Refusal(INVALID, f"geofence item {i}: polygon of {n} vertices is incomplete")
                i += n
            else:
                i += 1
    return None


def local_position(item: PlanItem, home: Home, here_ned_m: tuple[float, float, float]) -> tuple[float, float, float]:
    """The item's position in the local NED frame whose origin is ``home`` (m); a missing horizontal position
    (NaN, 0/0 of optional items) is ``here``'s, a NaN altitude ``here``'s. Relative frames are above home."""
    if item.frame == FRAME_LOCAL_NED:
        n = item.x if math.isfinite(item.x) else here_ned_m[0]
        e = item.y if math.isfinite(item.y) else here_ned_m[1]
        d = item.z if math.isfinite(item.z) else here_ned_m[2]
        return n, e, d
    if has_position(item):
        n, e, _ = home.to_local(item.x, item.y, home.alt_amsl_m)
    else:
        n, e = here_ned_m[0], here_ned_m[1]
    if not math.isfinite(item.z):
        d = here_ned_m[2]
    elif item.frame in RELATIVE_FRAMES:
        d = -item.z
    else:
        d = home.alt_amsl_m - item.z
    return n, e, d
