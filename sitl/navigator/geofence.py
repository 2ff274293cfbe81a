"""The geofence, pure: inclusion/exclusion polygons and circles from the fence plan, plus GF_MAX_HOR_DIST and
GF_MAX_VER_DIST, tested in the local NED frame (m).

PX4's rules (its navigator's geofence): a position is inside when it lies in at least one inclusion area (if there
is any) and in no exclusion area, no further than ``GF_MAX_HOR_DIST`` from home and no higher than
``GF_MAX_VER_DIST`` above it (0: no limit). With ``GF_PREDICT`` the breach is predicted: the position tested is
where the vehicle would come to rest braking at ``MPC_ACC_HOR`` (horizontally) and ``MPC_ACC_DOWN_MAX``
(climbing), looking :data:`PREDICT_LEAD_S` ahead, so the action starts before the line is crossed; without
it, on crossing. A Hold for a breach stops at :func:`stopping_point`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from sitl.geodesy import Home
from sitl.navigator.plan import (
    FENCE_CIRCLE_EXCLUSION,
    FENCE_CIRCLE_INCLUSION,
    FENCE_POLYGON_EXCLUSION,
    FENCE_POLYGON_INCLUSION,
    PlanItem,
)

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]

# GF_ACTION (PX4)
GF_NONE, GF_WARN, GF_HOLD, GF_RETURN, GF_TERMINATE, GF_LAND = 0, 1, 2, 3, 4, 5


def point_in_polygon(p: Vec2, vertices: Sequence[Vec2]) -> bool:
    """Even-odd rule (ray cast along +east) for the point ``p`` = (north, east) and a simple polygon."""
    n, e = p
    inside = False
    j = len(vertices) - 1
    for i in range(len(vertices)):
        ni, ei = vertices[i]
        nj, ej = vertices[j]
        if (ni > n) != (nj > n):
            e_cross = ei + (n - ni) * (ej - ei) / (nj - ni)
            if e < e_cross:
                inside = not inside
        j = i
    return inside


@dataclass(frozen=True)
class Area:
    """One fence area: a polygon (``vertices``) or a circle (``centre``, ``radius_m``), inclusion or not."""

    inclusion: bool
    vertices: tuple[Vec2, ...] = ()
    centre: Vec2 = (0.0, 0.0)
    radius_m: float = 0.0

    def contains(self, p: Vec2) -> bool:
        """``p`` (north, east; m) lies inside the area."""
        if self.vertices:
            return point_in_polygon(p, self.vertices)
        return math.hypot(p[0] - self.centre[0], p[1] - self.centre[1]) <= self.radius_m


@dataclass(frozen=True)
class Fence:
    """The areas of a fence plan (empty: no area constraint)."""

    areas: tuple[Area, ...] = ()

    @classmethod
    def from_items(cls, items: Sequence[PlanItem], home: Home) -> Fence:
        """The areas of a checked fence plan (:func:`sitl.navigator.plan.check_plan`); ``home`` is the local
        frame's origin. Return points are ignored."""
        areas: list[Area] = []
        i = 0
        while i < len(items):
            it = items[i]
            if it.command in (FENCE_POLYGON_INCLUSION, FENCE_POLYGON_EXCLUSION):
                k = int(it.param1)
                verts = tuple(home.to_local(v.x, v.y, home.alt_amsl_m)[:2] for v in items[i:i + k])
                areas.append(Area(it.command == FENCE_POLYGON_INCLUSION, vertices=verts))
                i += k
                continue
            if it.command in (FENCE_CIRCLE_INCLUSION, FENCE_CIRCLE_EXCLUSION):
                c = home.to_local(it.x, it.y, home.alt_amsl_m)[:2]
                areas.append(Area(it.command == FENCE_CIRCLE_INCLUSION, centre=c, radius_m=it.param1))
            i += 1
        return cls(tuple(areas))

    @property
    def has_inclusion(self) -> bool:
        """At least one inclusion area."""
        return any(a.inclusion for a in self.areas)

    def violation(self, pos_ned_m: Vec3, home_ned_m: Vec3, max_hor_m: float, max_ver_m: float) -> str:
        """Why ``pos_ned_m`` is outside the fence ('' if it is inside)."""
        p = (pos_ned_m[0], pos_ned_m[1])
        if max_hor_m > 0 and math.hypot(p[0] - home_ned_m[0], p[1] - home_ned_m[1]) > max_hor_m:
            return f"more than {max_hor_m:g} m from home"
        if max_ver_m > 0 and home_ned_m[2] - pos_ned_m[2] > max_ver_m:
            return f"more than {max_ver_m:g} m above home"
        for a in self.areas:
            if not a.inclusion and a.contains(p):
                return "inside an exclusion area"
        if self.has_inclusion and not any(a.inclusion and a.contains(p) for a in self.areas):
            return "outside the inclusion area"
        return ""


#: The prediction looks this much further ahead (s): the check interval and the controller's lag, so that the
#: vehicle, braking at once, comes to rest inside the fence.
PREDICT_LEAD_S = 0.5


def predicted_breach_point(pos_ned_m: Vec3, vel_ned_m_s: Vec3, acc_hor_m_s2: float, acc_ver_m_s2: float) -> Vec3:
    """The position GF_PREDICT tests: the stopping point of :data:`PREDICT_LEAD_S` from now."""
    ahead = tuple(p + v * PREDICT_LEAD_S for p, v in zip(pos_ned_m, vel_ned_m_s, strict=True))
    return stopping_point(ahead, vel_ned_m_s, acc_hor_m_s2, acc_ver_m_s2)  # type: ignore[arg-type]


def stopping_point(pos_ned_m: Vec3, vel_ned_m_s: Vec3, acc_hor_m_s2: float, acc_ver_m_s2: float) -> Vec3:
    """Where the vehicle comes to rest braking at constant deceleration (m): ``p + v |v| / (2 a)``, the
    vertical only while climbing (a descent is never a GF_MAX_VER_DIST breach)."""
    vn, ve, vd = vel_ned_m_s
    speed = math.hypot(vn, ve)
    k = speed / (2.0 * acc_hor_m_s2) if acc_hor_m_s2 > 0 else 0.0
    dz = -vd * vd / (2.0 * acc_ver_m_s2) if vd < 0 and acc_ver_m_s2 > 0 else 0.0
    return pos_ned_m[0] + vn * k, pos_ned_m[1] + ve * k, pos_ned_m[2] + dz
