"""The fly view's commands over UDP: MAVSDK's do_orbit flown around its centre (the flown circle fitted on the
ground truth), and with pymavlink every other command answered (refusals said in STATUSTEXT), the virtual
joystick in POSCTL, the motor test on the ground, and the reboot that keeps parameters, plans and ports."""

from __future__ import annotations

import asyncio
import math
import time

import numpy as np
import pytest
from async_helpers import first
from mavutil_client import Gcs
from pymavlink.dialects.v20 import common as mavlink

from sitl.geodesy import Home
from sitl.status import Mode

try:  # MAVSDK is part of the test extra: without it this test fails, it is not skipped
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.action import OrbitYawBehavior
except ImportError as exc:
    raise ImportError(f"MAVSDK-Python 4.x is missing ({exc}): pip install -e '.[test]'") from exc

pytestmark = pytest.mark.integration

HOME = Home()
NAN = math.nan


def fit_circle(pts: np.ndarray) -> tuple[float, float, float]:
    """Least-squares circle (Kasa): centre north, east and radius of (N, 2) points."""
    a = np.column_stack([2 * pts[:, 0], 2 * pts[:, 1], np.ones(len(pts))])
    b = (pts ** 2).sum(axis=1)
    cn, ce, c = np.linalg.lstsq(a, b, rcond=None)[0]
    return cn, ce, math.sqrt(c + cn * cn + ce * ce)


def test_mavsdk_orbit_flies_the_commanded_circle(vehicle_factory):
    vp = vehicle_factory("--speedup", "3")
    centre, radius, speed = (10.0, 5.0), 8.0, 3.0
    truth = Gcs(vp.api_port)  # the ground truth (ODOMETRY) comes on the offboard link

    async def main():
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
            await sdk.add_any_connection(f"udpin://0.0.0.0:{vp.gcs_port}")
            drone = await sdk.first_autopilot(timeout_s=10)
            assert drone is not None
            action, tel = ActionAsync(drone), TelemetryAsync(drone)
            await first(tel.subscribe_health(), lambda h: h.is_armable and h.is_home_position_ok)
            await action.set_takeoff_altitude(5.0)
            await action.arm()
            await action.takeoff()
            await first(tel.subscribe_position(), lambda p: p.relative_altitude_m > 4.8)
            lat, lon, _ = HOME.to_geodetic((*centre, 0.0))
            await action.do_orbit(radius, speed, OrbitYawBehavior.HOLD_FRONT_TO_CIRCLE_CENTER, lat, lon,
                                  HOME.alt_amsl_m + 6.0)

    try:
        truth.heartbeat()
        asyncio.run(asyncio.wait_for(main(), 60))
        assert truth.wait_mode(Mode.ORBIT.custom_mode, 3), "the heartbeat never showed POSCTL.ORBIT"
        settle = time.monotonic() + 3.0  # approach and ramp up (simulated: 9 s); keep the socket drained
        while time.monotonic() < settle:
            truth.recv("ODOMETRY", 0.1)
        pts, yaw_err = [], []
        deadline = time.monotonic() + 4.0  # 12 s simulated: a lap is 2 pi 8 / 3 = 16.8 s
        while time.monotonic() < deadline:
            m = truth.recv("ODOMETRY", 0.5)
            if m is None:
                continue
            pts.append((m.x, m.y, m.z))
            w, x, y, z = m.q
            yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
            yaw_err.append(math.remainder(yaw - math.atan2(centre[1] - m.y, centre[0] - m.x), 2 * math.pi))
        p = np.array(pts)
        cn, ce, r = fit_circle(p[:, :2])
        assert math.hypot(cn - centre[0], ce - centre[1]) < 0.3 and abs(r - radius) < 0.3, (cn, ce, r)
        assert np.all(np.abs(p[:, 2] + 6.0) < 0.3)
        arc = np.unwrap(np.arctan2(p[:, 1] - ce, p[:, 0] - cn))
        assert arc[-1] - arc[0] > 0.6 * 12 * speed / radius  # clockwise (north towards east), most of the way
        assert np.percentile(np.abs(yaw_err), 90) < 0.15  # front to the centre
    finally:
        truth.close()


def test_fly_view_commands_joystick_motor_test_and_reboot(vehicle_factory):
    vp = vehicle_factory("--speedup", "4")
    g, watch = Gcs(vp.gcs_port), Gcs(vp.api_port)

    def said(words: str, timeout: float = 2.0) -> bool:
        deadline = time.monotonic() + timeout
        while words not in "".join(g.texts) and time.monotonic() < deadline:
            g.recv("STATUSTEXT", 0.2)
        return words in "".join(g.texts)

    def refused(cmd: int, *params: float, words: str, result: int = mavlink.MAV_RESULT_DENIED) -> None:
        g.texts.clear()
        ack = g.command(cmd, *params)
        assert ack is not None and ack.result == result, (cmd, ack)
        assert said(words), g.texts

    def wait(seconds: float) -> None:
        """Let time pass, reading both sockets dry (so the next message read is a fresh one)."""
        end = time.monotonic() + seconds
        while True:
            for c in (g, watch):
                for _ in range(5000):
                    if c.m.recv_match(blocking=False) is None:
                        break
            if time.monotonic() >= end:
                return
            time.sleep(0.005)

    def pos():
        wait(0.0)
        return watch.recv("ODOMETRY", 2)

    def at_rest(timeout: float = 15.0):
        """The first fresh ODOMETRY with the vehicle at rest (speed < 5 cm/s), whatever the machine's load."""
        wait(0.0)
        return watch.recv("ODOMETRY", timeout, cond=lambda m: math.sqrt(m.vx ** 2 + m.vy ** 2 + m.vz ** 2) < 0.05)

    try:
        g.heartbeat()
        watch.heartbeat()
        for msg_id in (30, 31, 32, 33, 36, 83, 85, 105, 108):  # the watcher reads ODOMETRY and actuator outputs only
            assert watch.command(511, msg_id, -1).result == 0
        assert g.param_set("MPC_XY_CRUISE", 4.0).param_value == pytest.approx(4.0)
        # on the ground: the motor test spins motor 2 alone; flying commands are refused
        assert g.command(209, 2, 0, 20, 2.0).result == 0
        out = watch.recv("ACTUATOR_OUTPUT_STATUS", 3, cond=lambda m: m.actuator[1] > 0.19)
        assert out is not None and max(out.actuator[0], out.actuator[2], out.actuator[3]) == 0.0
        assert abs(pos().z) < 0.05  # still on the ground
        assert watch.recv("ACTUATOR_OUTPUT_STATUS", 5, cond=lambda m: m.actuator[1] < 0.01) is not None  # timed out
        refused(34, 5, 2, 0, NAN, NAN, NAN, NAN, words="Orbit denied: not flying")
        refused(246, 2, words="Shutdown", result=mavlink.MAV_RESULT_UNSUPPORTED)
        assert g.command(400, 1).result == 0
        refused(209, 1, 0, 20, 1.0, words="Motor test denied: only disarmed on the ground")
        refused(246, 1, words="Reboot denied: disarm first")
        assert g.command(22, *[NAN] * 6, 4.0).result == 0
        assert watch.recv("ODOMETRY", 15, cond=lambda m: -m.z > 3.9) is not None
        assert g.wait_mode(Mode.LOITER.custom_mode, 5)
        # CONDITION_YAW absolute 90 deg
        assert g.command(115, 90, 30, 1, 0).result == 0
        att = g.recv("ATTITUDE", 8, cond=lambda a: abs(a.yaw - math.pi / 2) < 0.03)
        assert att is not None
        # DO_CHANGE_SPEED then a reposition 20 m north: flown at 2 m/s, paused (NaN position) half way
        lat, lon, _ = HOME.to_geodetic((20.0, 0.0, 0.0))
        g.m.mav.command_int_send(g.target, 1, 6, 192, 0, 0, -1, 0, 0, NAN, round(lat * 1e7), round(lon * 1e7), 4.0)
        assert g.recv("COMMAND_ACK", 2, cond=lambda a: a.command == 192).result == 0
        assert g.command(178, 1, 2.0, -1).result == 0
        moving = watch.recv("ODOMETRY", 10, cond=lambda m: m.x > 6.0)
        assert moving is not None and 1.8 < math.hypot(moving.vx, moving.vy) < 2.2
        assert g.command(192, -1, 0, 0, NAN, NAN, NAN, NAN).result == 0  # pause
        first = at_rest()  # (speed crosses zero at the brake's overshoot too: settle, then check the hold)
        assert first is not None and first.x < 12.0  # stopped short of 20 m
        wait(1.5)
        a = at_rest()
        wait(0.5)
        b = pos()
        assert a is not None and abs(a.x - first.x) < 0.5 and abs(b.x - a.x) < 0.05  # holding there
        # change altitude only (NaN lat/lon): climbs to 7 m where it is
        assert g.command(192, -1, 0, 0, NAN, NAN, NAN, HOME.alt_amsl_m + 7.0).result == 0
        up = watch.recv("ODOMETRY", 10, cond=lambda m: -m.z > 6.9)
        assert up is not None and abs(up.x - b.x) < 0.3
        # NAV_LOITER_UNLIM at home, 5 m
        assert g.command(17, 0, 0, 0, NAN, HOME.lat_deg, HOME.lon_deg, HOME.alt_amsl_m + 5.0).result == 0
        assert watch.recv("ODOMETRY", 15, cond=lambda m: math.hypot(m.x, m.y) < 0.2 and abs(m.z + 5) < 0.2)
        # DO_SET_HOME here (p1 = 1): HOME_POSITION follows, the local frame's origin does not
        assert g.command(179, 1).result == 0
        home = g.recv("HOME_POSITION", 5, cond=lambda h: h.z < -4.0)
        assert home is not None and abs(home.z + 5.0) < 0.2
        # the virtual joystick in POSCTL: stick forward (heading 90 deg: east) at half deflection
        assert g.command(176, 1, 3, 0).result == 0
        assert g.wait_mode(Mode.POSCTL.custom_mode, 3)
        start = pos()
        t_end = time.monotonic() + 8.0
        fast = start
        while time.monotonic() < t_end and fast.y - start.y < 8.0:  # sticks until 8 m east
            g.m.mav.manual_control_send(g.target, 500, 0, 500, 0, 0)
            wait(0.02)
            fast = pos()
        # east at 0.5 x MPC_VEL_MANUAL (ODOMETRY's velocity is in the body frame: forward)
        dy, dx = fast.y - start.y, fast.x - start.x
        assert dy > 6.0 and abs(dx) < 0.1 * dy and 4.5 < fast.vx < 5.5 and abs(fast.vy) < 0.3  # along the heading
        a = at_rest()  # sticks gone for COM_RC_LOSS_T: it brakes and holds
        wait(0.5)
        b = pos()
        assert a is not None and abs(b.y - a.y) < 0.05 and math.hypot(b.vx, b.vy) < 0.1
        # land, disarm, reboot: back at the origin, disarmed, Hold; parameters kept; same ports
        assert g.command(21).result == 0
        assert g.recv("HEARTBEAT", 30, cond=lambda h: not h.base_mode & 128) is not None
        assert math.hypot(pos().x, pos().y) > 5.0
        g.texts.clear()
        assert g.command(246, 1).result == 0
        assert said("Vehicle restarted")
        p = pos()
        assert math.hypot(p.x, p.y) < 0.01 and abs(p.z) < 0.05
        assert g.param_read("MPC_XY_CRUISE").param_value == pytest.approx(4.0)
        home = g.recv("HOME_POSITION", 5)
        assert home is not None and abs(home.z) < 1e-6
        assert g.wait_mode(Mode.LOITER.custom_mode, 2)
        assert g.command(400, 1).result == 0  # it flies again
    finally:
        g.close()
        watch.close()
