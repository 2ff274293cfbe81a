"""The navigator without MAVLink: the mission sequencer flown by the vehicle in memory (DO_JUMP counters, speed,
ROI yaw, hold and loiter times, land and disarm), rally points used by RTL, and the geofence's geometry against
independent references (shapely's polygons; constant-deceleration kinematics)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import Point, Polygon
from test_vehicle import _vehicle as vehicle

from sitl.control.attitude import yaw_of
from sitl.geodesy import Home
from sitl.navigator.geofence import Area, Fence, point_in_polygon, stopping_point
from sitl.navigator.plan import MISSION, RALLY, PlanItem
from sitl.vehicle import Mode, Vehicle

HOME = Home()
NAN = math.nan


def item(seq: int, command: int, n: float = NAN, e: float = NAN, alt: float = 5.0, p1: float = 0.0, p2: float = 1.0,
         p4: float = NAN, frame: int = 6, mission_type: int = MISSION) -> PlanItem:
    if math.isnan(n):
        return PlanItem(seq, 2, command, 0, 1, p1, p2, 0.0, p4, 0.0, 0.0, alt, mission_type)
    lat, lon, _ = HOME.to_geodetic((n, e, 0.0))
    return PlanItem(seq, frame, command, 0, 1, p1, p2, 0.0, p4, lat, lon, alt, mission_type)


def fly(v: Vehicle, seconds: float, until=lambda v: False, each=None) -> bool:
    for _ in range(round(seconds / v.plant.dt_s)):
        v.step()
        if each is not None:
            each(v)
        if until(v):
            return True
    return False


def drain(v: Vehicle) -> list[tuple[str, int]]:
    out = list(v.navigator.reports)
    v.navigator.reports.clear()
    return out


def test_a_mission_with_speed_jump_hold_roi_and_land_is_flown_in_order_and_disarms():
    v = vehicle(NAV_ACC_RAD=0.5)
    items = [item(0, 22, 0, 0, alt=4.0),
             item(1, 178, p1=1, p2=2.0),  # DO_CHANGE_SPEED 2 m/s
             item(2, 16, 10, 0, p1=1.0),  # waypoint held 1 s
             item(3, 16, 10, 6),
             item(4, 177, p1=2, p2=1),  # DO_JUMP to 2, once
             item(5, 195, 0, 20, alt=0.0),  # ROI 20 m east of home
             item(6, 19, 0, 0, alt=4.0, p1=2.0),  # loiter 2 s at home, facing the ROI
             item(7, 21, 0, 0, alt=0.0)]  # land
    assert v.navigator.commit(MISSION, items) is None
    drain(v)
    assert v.arm().ok and v.set_mode(*Mode.MISSION.value).ok
    speeds, yaw_at_loiter = [], []

    def watch(v: Vehicle) -> None:
        st = v.plant.snapshot()
        speeds.append(math.hypot(st.vel_ned_m_s[0], st.vel_ned_m_s[1]))
        if v.navigator.run.seq == 6 and math.hypot(*st.pos_ned_m[:2]) < 0.3:
            yaw_at_loiter.append(yaw_of(st.quat_wxyz))

    assert fly(v, 90, until=lambda v: not v.armed, each=watch), "the land item never disarmed"
    reached = [s for k, s in drain(v) if k == "reached"]
    assert reached == [0, 1, 2, 3, 4, 2, 3, 4, 5, 6, 7], reached
    # DO_CHANGE_SPEED held: the legs at 2 m/s (cruise is 5), corners flown through a little faster
    moving = [s for s in speeds if s > 0.5]
    assert abs(np.percentile(moving, 75) - 2.0) < 0.15 and max(speeds) < 2.6
    assert yaw_at_loiter and abs(math.remainder(np.median(yaw_at_loiter) - math.pi / 2, 2 * math.pi)) < 0.1
    assert v.mode == Mode.LOITER and v.landed
    st = v.plant.snapshot()
    assert math.hypot(*st.pos_ned_m[:2]) < 0.3
    assert v.navigator.progress(False).state == 5  # MISSION_STATE_COMPLETE


def test_hold_time_and_pause_resume_keep_the_current_item():
    v = vehicle()
    items = [item(0, 22, 0, 0, alt=3.0), item(1, 16, 8, 0, p1=3.0), item(2, 16, 0, 0)]
    v.navigator.commit(MISSION, items)
    drain(v)
    v.arm()
    v.set_mode(*Mode.MISSION.value)
    arrived: list[float] = []

    def watch(v: Vehicle) -> None:
        n, e, _ = v.plant.snapshot().pos_ned_m
        if not arrived and math.hypot(n - 8.0, e) < 1.0:
            arrived.append(v.t_s)

    assert fly(v, 30, until=lambda v: ("reached", 1) in v.navigator.reports, each=watch)
    assert v.t_s - arrived[0] == pytest.approx(3.0, abs=0.02)  # held 3 s from arrival within its 1 m radius
    assert v.navigator.run.seq == 2
    assert v.set_mode(*Mode.LOITER.value).ok
    assert v.navigator.progress(False).state == 4  # PAUSED
    fly(v, 1)
    assert v.set_mode(*Mode.MISSION.value).ok and v.navigator.run.seq == 2
    assert fly(v, 20, until=lambda v: v.navigator.run.finished)


def test_rtl_goes_to_the_closest_rally_point_and_lands_there():
    v = vehicle(RTL_RETURN_ALT=5.0)
    v.navigator.commit(RALLY, [item(0, 5100, 25, 5, alt=10.0, mission_type=RALLY)])
    v.takeoff(4.0)
    v.arm()
    assert fly(v, 15, until=lambda v: v.mode == Mode.LOITER)
    v.reposition((30.0, 0.0, -4.0), NAN)
    assert fly(v, 30, until=lambda v: v.plant.snapshot().pos_ned_m[0] > 29.5)
    v.return_to_launch()
    assert fly(v, 60, until=lambda v: not v.armed)
    n, e, _ = v.plant.snapshot().pos_ned_m
    assert math.hypot(n - 25.0, e - 5.0) < 0.5, (n, e)
    # closer to home than to the rally point: home
    v2 = vehicle(RTL_RETURN_ALT=5.0)
    v2.navigator.commit(RALLY, [item(0, 5100, 25, 5, alt=10.0, mission_type=RALLY)])
    assert v2.navigator.return_destination((3.0, 0.0, -4.0), (0.0, 0.0, 0.0)) == (0.0, 0.0, 0.0)


def test_point_in_polygon_agrees_with_shapely_and_circles_with_the_distance():
    rng = np.random.default_rng(3)
    for _ in range(30):
        k = int(rng.integers(3, 9))
        angles = np.sort(rng.uniform(0, 2 * math.pi, k))
        radii = rng.uniform(5, 50, k)  # star-shaped, so simple
        verts = [(r * math.cos(a), r * math.sin(a)) for r, a in zip(radii, angles, strict=True)]
        poly = Polygon(verts)
        for p in rng.uniform(-60, 60, (60, 2)):
            if poly.exterior.distance(Point(p)) < 1e-6:
                continue
            assert point_in_polygon((p[0], p[1]), verts) == poly.contains(Point(p))
    c = Area(True, centre=(10.0, -5.0), radius_m=7.0)
    assert c.contains((10.0, 1.9)) and not c.contains((10.0, 2.1))
    fence = Fence((Area(True, vertices=((0, 0), (0, 50), (50, 50), (50, 0))), Area(False, centre=(25, 25),
                                                                                       radius_m=5)))
    assert fence.violation((10, 10, -5), (0, 0, 0), 0, 0) == ""
    assert fence.violation((25, 27, -5), (0, 0, 0), 0, 0) == "inside an exclusion area"
    assert fence.violation((60, 10, -5), (0, 0, 0), 0, 0) == "outside the inclusion area"
    assert fence.violation((10, 10, -31), (0, 0, 0), 0, 30) == "more than 30 m above home"


@pytest.mark.parametrize("v0", [(4.0, 0.0, 0.0), (3.0, -4.0, -2.0), (0.0, 0.0, 1.0)])
def test_the_stopping_point_is_where_constant_deceleration_stops(v0):
    a_h, a_v = 3.0, 2.0
    dt = 1e-4
    p, v = np.zeros(3), np.array(v0, dtype=float)
    speed = math.hypot(v[0], v[1])
    dirn = v[:2] / speed if speed else np.zeros(2)
    h = speed
    while h > 0 or v[2] < 0:  # brake each axis to rest at constant deceleration, as the prediction assumes
        h = max(0.0, h - a_h * dt)
        v[:2] = dirn * h
        v[2] = min(0.0, v[2] + a_v * dt) if v[2] < 0 else 0.0
        p += v * dt
    want = stopping_point((0.0, 0.0, 0.0), v0, a_h, a_v)
    assert want == pytest.approx(tuple(p), abs=2e-3)
