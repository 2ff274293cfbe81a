"""MAVSDK-Python 4.x (the mission, mission_raw and geofence plugins) against the vehicle: upload, download
identical, start, progress to the end, return and land; a QGroundControl .plan imported with mission_raw and
uploaded with its fence and rally points; a geofence upload."""

from __future__ import annotations

import asyncio
import json
import math

import pytest
from async_helpers import first

from sitl.geodesy import Home

try:  # MAVSDK is part of the test extra: without it this test fails, it is not skipped
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.geofence import GeofenceAsync
    from mavsdk.asyncio.plugins.mission import MissionAsync
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync
    from mavsdk.plugins.geofence import Circle, FenceType, GeofenceData, Point, Polygon
    from mavsdk.plugins.mission import MissionItem, MissionPlan
    from mavsdk.plugins.mission_raw import MissionItem as RawItem
except ImportError as exc:
    raise ImportError(f"MAVSDK-Python 4.x is missing ({exc}): pip install -e '.[test]'") from exc

pytestmark = pytest.mark.integration

HOME = Home()


def at(north_m: float, east_m: float) -> tuple[float, float]:
    lat, lon, _ = HOME.to_geodetic((north_m, east_m, 0.0))
    return lat, lon


async def connect(port: int):
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await sdk.__aenter__()
    await sdk.add_any_connection(f"udpin://0.0.0.0:{port}")
    drone = await sdk.first_autopilot(timeout_s=10)
    assert drone is not None, "first_autopilot timed out"
    tel = TelemetryAsync(drone)
    await first(tel.subscribe_health(), lambda h: h.is_armable and h.is_home_position_ok)
    return sdk, drone


async def fly_back_home(action: ActionAsync, tel: TelemetryAsync) -> None:
    """After the mission: return, land at home, disarm."""
    await action.return_to_launch()
    assert await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.RETURN_TO_LAUNCH)
    assert await first(tel.subscribe_armed(), lambda a: not a, timeout=40) is False
    pos = await first(tel.subscribe_position_velocity_ned())
    assert math.hypot(pos.position.north_m, pos.position.east_m) < 0.5


def test_mavsdk_mission_plugin_uploads_downloads_flies_returns_and_lands(vehicle_factory):
    vp = vehicle_factory("--speedup", "3")

    def item(n: float, e: float, speed: float) -> MissionItem:
        lat, lon = at(n, e)
        return MissionItem(lat, lon, 5.0, speed, True, math.nan, math.nan, MissionItem.CameraAction.NONE, math.nan,
                           math.nan, 1.0, math.nan, math.nan, MissionItem.VehicleAction.NONE)

    plan = [item(15, 0, 5.0), item(15, 15, 3.0), item(0, 15, 5.0)]

    async def main():
        sdk, drone = await connect(vp.api_port)
        try:
            mission, action, tel = MissionAsync(drone), ActionAsync(drone), TelemetryAsync(drone)
            await action.set_return_to_launch_altitude(6.0)
            await mission.upload_mission(MissionPlan(plan))
            got = (await mission.download_mission()).mission_items
            assert len(got) == len(plan)
            for g, w in zip(got, plan, strict=True):
                assert (g.latitude_deg, g.longitude_deg) == pytest.approx((w.latitude_deg, w.longitude_deg), abs=1e-7)
                assert g.relative_altitude_m == pytest.approx(5.0) and g.speed_m_s == pytest.approx(w.speed_m_s)
                assert g.acceptance_radius_m == pytest.approx(1.0) and g.is_fly_through
            await action.arm()
            await mission.start_mission()
            assert await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.MISSION)
            seen = []
            async for prog in mission.subscribe_mission_progress():
                seen.append(prog.current)
                if prog.current == prog.total:
                    break
            assert seen[-1] == len(plan) and sorted(set(seen)) == sorted(set(seen), key=seen.index)
            assert await mission.is_mission_finished()
            await fly_back_home(action, tel)
        finally:
            await sdk.__aexit__(None, None, None)

    asyncio.run(asyncio.wait_for(main(), 120))


def raw(seq: int, command: int, n: float = 0.0, e: float = 0.0, alt: float = 5.0, frame: int = 6,
        p: tuple = (0.0, 1.0, 0.0, math.nan), mission_type: int = 0) -> RawItem:
    lat, lon = at(n, e)
    return RawItem(seq, frame, command, int(seq == 0), 1, *p, round(lat * 1e7), round(lon * 1e7), alt, mission_type)


RAW_FIELDS = ("seq", "frame", "command", "autocontinue", "param1", "param2", "param3", "x", "y", "z", "mission_type")


def same_raw(a: RawItem, b: RawItem) -> bool:
    return all(getattr(a, f) == getattr(b, f) for f in RAW_FIELDS) and (
        a.param4 == b.param4 or (math.isnan(a.param4) and math.isnan(b.param4)))


def test_mavsdk_mission_raw_uploads_downloads_identical_flies_to_the_end_and_returns(vehicle_factory):
    vp = vehicle_factory("--speedup", "3")
    items = [raw(0, 22, alt=4.0), raw(1, 16, 12, 0), raw(2, 178, frame=2, p=(1.0, 2.0, -1.0, 0.0)),
             raw(3, 16, 12, 8), raw(4, 20, frame=2, alt=0.0, p=(0.0, 0.0, 0.0, 0.0))]

    async def main():
        sdk, drone = await connect(vp.api_port)
        try:
            mr, action, tel = MissionRawAsync(drone), ActionAsync(drone), TelemetryAsync(drone)
            await ParamAsync(drone).set_param_float("RTL_RETURN_ALT", 6.0)
            await mr.upload_mission(items)
            got = await mr.download_mission()
            assert len(got) == len(items) and all(same_raw(g, w) for g, w in zip(got, items, strict=True))
            await action.arm()
            await mr.start_mission()
            seen = []
            async for prog in mr.subscribe_mission_progress():
                seen.append(prog.current)
                if prog.current == prog.total:
                    break
            assert seen[-1] == len(items) and await mr.is_mission_finished()
            # the last item returns: RTL, land at home, disarm
            assert await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.RETURN_TO_LAUNCH)
            assert await first(tel.subscribe_armed(), lambda a: not a, timeout=40) is False
            pos = await first(tel.subscribe_position_velocity_ned())
            assert math.hypot(pos.position.north_m, pos.position.east_m) < 0.5
        finally:
            await sdk.__aexit__(None, None, None)

    asyncio.run(asyncio.wait_for(main(), 120))


def qgc_plan() -> dict:
    """A QGroundControl .plan (version 1): takeoff, two waypoints, return; a polygon and a circle fence; two
    rally points."""
    def simple(seq, command, frame, params):
        return {"type": "SimpleItem", "autoContinue": True, "command": command, "doJumpId": seq + 1,
                "frame": frame, "params": params, "AMSLAltAboveTerrain": None, "Altitude": params[6],
                "AltitudeMode": 1}

    (la0, lo0), (la1, lo1), (la2, lo2) = at(0, 0), at(20, 0), at(20, 20)
    return {
        "fileType": "Plan", "groundStation": "QGroundControl", "version": 1,
        "mission": {"cruiseSpeed": 5, "hoverSpeed": 5, "firmwareType": 12, "vehicleType": 2, "version": 2,
                    "plannedHomePosition": [la0, lo0, 488],
                    "items": [simple(0, 22, 3, [0, 0, 0, None, la0, lo0, 5]),
                              simple(1, 16, 3, [0, 0, 0, None, la1, lo1, 5]),
                              simple(2, 16, 3, [0, 0, 0, None, la2, lo2, 5]),
                              simple(3, 20, 2, [0, 0, 0, 0, 0, 0, 0])]},
        "geoFence": {"version": 2, "circles": [{"circle": {"center": list(at(10, 10)), "radius": 80},
                                                "inclusion": True, "version": 1}],
                     "polygons": [{"inclusion": False, "version": 1,
                                   "polygon": [list(at(-40, -40)), list(at(-40, -30)), list(at(-30, -30))]}]},
        "rallyPoints": {"version": 2, "points": [[*at(30, 0), 10], [*at(0, 30), 10]]},
    }


def test_a_qgc_plan_imported_with_mission_raw_uploads_with_fence_and_rally_and_geofence_plugin(vehicle_factory,
                                                                                               tmp_path):
    vp = vehicle_factory()
    path = tmp_path / "survey.plan"
    path.write_text(json.dumps(qgc_plan()))

    async def main():
        sdk, drone = await connect(vp.api_port)
        try:
            mr = MissionRawAsync(drone)
            imported = await mr.import_qgroundcontrol_mission(str(path))
            assert [i.command for i in imported.mission_items] == [22, 16, 16, 20]
            assert len(imported.rally_items) == 2 and len(imported.geofence_items) == 4
            await mr.upload_geofence(imported.geofence_items)
            await mr.upload_rally_points(imported.rally_items)
            await mr.upload_mission(imported.mission_items)
            got = await mr.download_mission()
            assert all(same_raw(g, w) for g, w in zip(got, imported.mission_items, strict=True))
            rally = await mr.download_rallypoints()
            assert [(r.x, r.y, r.z) for r in rally] == [(r.x, r.y, r.z) for r in imported.rally_items]
            fence = await mr.download_geofence()
            assert all(same_raw(g, w) for g, w in zip(fence, imported.geofence_items, strict=True))
            # the geofence plugin: a polygon inclusion and a circle exclusion, downloaded back
            geo = GeofenceAsync(drone)
            square = Polygon([Point(*at(n, e)) for n, e in [(-50, -50), (-50, 50), (50, 50), (50, -50)]],
                             FenceType.INCLUSION)
            hole = Circle(Point(*at(20, 20)), 5.0, FenceType.EXCLUSION)
            await geo.upload_geofence(GeofenceData([square], [hole]))
            back = await geo.download_geofence()
            assert len(back.polygons) == 1 and len(back.polygons[0].points) == 4
            assert back.polygons[0].points[2].latitude_deg == pytest.approx(at(50, 50)[0], abs=1e-7)
            assert len(back.circles) == 1 and back.circles[0].radius == pytest.approx(5.0)
            assert back.circles[0].fence_type == FenceType.EXCLUSION
        finally:
            await sdk.__aexit__(None, None, None)

    asyncio.run(asyncio.wait_for(main(), 60))
