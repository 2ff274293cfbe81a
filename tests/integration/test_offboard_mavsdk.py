"""Offboard issue, MAVSDK part: OFFBOARD rules and position, velocity and attitude setpoints."""

from __future__ import annotations

import asyncio
import math

import pytest
from async_helpers import first

pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import (  # noqa: E402
    Attitude,
    OffboardAsync,
    OffboardError,
    PositionNedYaw,
    VelocityNedYaw,
)
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync  # noqa: E402

pytestmark = pytest.mark.integration




async def connect(port: int):
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await sdk.__aenter__()
    await sdk.add_any_connection(f"udpin://0.0.0.0:{port}")
    drone = await sdk.first_autopilot(timeout_s=10)
    assert drone is not None
    return sdk, ActionAsync(drone), TelemetryAsync(drone), OffboardAsync(drone)


async def airborne(action, tel, alt_m: float = 2.0) -> None:
    await first(tel.subscribe_health(), lambda h: h.is_armable and h.is_home_position_ok)
    await action.set_takeoff_altitude(alt_m)
    await action.arm()
    await action.takeoff()
    await first(tel.subscribe_position_velocity_ned(), lambda p: -p.position.down_m > alt_m - 0.1, timeout=30)
    await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD)


def test_position_square_velocity_attitude_and_stop(vehicle_factory):
    vp = vehicle_factory("--speedup", "2")

    async def main():
        sdk, action, tel, off = await connect(vp.api_port)
        try:
            with pytest.raises(OffboardError):
                await off.start()  # no setpoint yet: refused
            await airborne(action, tel, 2.0)
            await off.set_position_ned(PositionNedYaw(0.0, 0.0, -2.0, 0.0))
            await off.start()
            assert await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD)
            corners = [(2.0, 0.0), (2.0, 2.0), (0.0, 2.0), (0.0, 0.0)]
            for n, e in corners:
                await off.set_position_ned(PositionNedYaw(n, e, -2.0, 0.0))

                def near(p, n=n, e=e):
                    pos = p.position
                    return math.dist((pos.north_m, pos.east_m, pos.down_m), (n, e, -2.0)) < 0.1

                assert await first(tel.subscribe_position_velocity_ned(), near, timeout=30), (n, e)
            # Velocity setpoint: steady speed within 5 % of the command.
            await off.set_velocity_ned(VelocityNedYaw(1.0, 0.5, 0.0, 0.0))
            await asyncio.sleep(6.0)  # 12 s simulated: past the velocity integrator's transient
            speeds = []
            async for p in tel.subscribe_position_velocity_ned():
                speeds.append(math.hypot(p.velocity.north_m_s, p.velocity.east_m_s))
                if len(speeds) >= 50:
                    break
            commanded = math.hypot(1.0, 0.5)
            assert abs(sum(speeds) / len(speeds) / commanded - 1.0) < 0.05
            # Attitude setpoint: 8 deg roll at about hover thrust tilts the vehicle as commanded.
            await off.set_attitude(Attitude(8.0, 0.0, 0.0, 0.41))
            att = await first(tel.subscribe_attitude_euler(), lambda a: abs(a.roll_deg - 8.0) < 0.5, timeout=10)
            assert att is not None and abs(att.pitch_deg) < 1.0
            await off.set_position_ned(PositionNedYaw(0.0, 0.0, -2.0, 0.0))
            await asyncio.sleep(2.0)
            await off.stop()
            assert await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD)
        finally:
            await sdk.__aexit__(None, None, None)

    asyncio.run(asyncio.wait_for(main(), 150))
