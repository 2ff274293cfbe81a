"""Acceptance 2 of the vehicle issue: MAVSDK-Python 4.x on the offboard/API link, unchanged."""

from __future__ import annotations

import asyncio
import math

import pytest
from async_helpers import first

try:  # MAVSDK is part of the test extra: without it this test fails, it is not skipped
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync
except ImportError as exc:
    raise ImportError(f"MAVSDK-Python 4.x is missing ({exc}): pip install -e '.[test]'") from exc

pytestmark = pytest.mark.integration


def test_mavsdk_connects_arms_takes_off_reads_telemetry_and_lands(vehicle_factory):
    vp = vehicle_factory("--speedup", "3")

    async def main():
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as sdk:
            await sdk.add_any_connection(f"udpin://0.0.0.0:{vp.api_port}")
            drone = await sdk.first_autopilot(timeout_s=10)
            assert drone is not None, "first_autopilot timed out"
            action, tel = ActionAsync(drone), TelemetryAsync(drone)
            health = await first(tel.subscribe_health(), lambda h: h.is_armable and h.is_home_position_ok)
            assert health.is_gyrometer_calibration_ok and health.is_accelerometer_calibration_ok
            assert health.is_global_position_ok and health.is_local_position_ok
            assert await first(tel.subscribe_health_all_ok(), bool)
            home = await first(tel.subscribe_home())
            assert home.latitude_deg == pytest.approx(47.397742, abs=1e-6)
            assert home.absolute_altitude_m == pytest.approx(488.0, abs=0.01)
            assert await first(tel.subscribe_flight_mode()) == FlightMode.HOLD
            assert await first(tel.subscribe_landed_state()) == LandedState.ON_GROUND
            await action.set_takeoff_altitude(3.0)
            assert await action.get_takeoff_altitude() == pytest.approx(3.0)
            await action.arm()
            assert await first(tel.subscribe_armed(), bool)
            await action.takeoff()
            assert await first(tel.subscribe_in_air(), bool)
            pos = await first(tel.subscribe_position(), lambda p: p.relative_altitude_m > 2.9)
            assert pos.latitude_deg == pytest.approx(47.397742, abs=2e-6)
            assert pos.absolute_altitude_m == pytest.approx(491.0, abs=0.2)
            assert await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD) == FlightMode.HOLD
            att = await first(tel.subscribe_attitude_euler())
            assert abs(att.roll_deg) < 2 and abs(att.pitch_deg) < 2
            vel = await first(tel.subscribe_velocity_ned())
            assert math.hypot(vel.north_m_s, vel.east_m_s, vel.down_m_s) < 0.3
            assert await first(tel.subscribe_landed_state()) == LandedState.IN_AIR
            bat = await first(tel.subscribe_battery())
            assert 9.0 < bat.voltage_v < 12.7 and 0 < bat.remaining_percent <= 100
            await action.land()
            assert await first(tel.subscribe_landed_state(), lambda s: s == LandedState.LANDING)
            assert await first(tel.subscribe_armed(), lambda a: not a, timeout=30) is False
            assert await first(tel.subscribe_landed_state()) == LandedState.ON_GROUND

    asyncio.run(asyncio.wait_for(main(), 90))
