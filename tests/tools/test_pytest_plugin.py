"""The pytest plugin as a user meets it: a test file of their own, in a directory of its own (no conftest of
ours), run by pytest, finding the fixtures through the ``pytest11`` entry point; flown with real MAVSDK."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]

USER_TEST = '''
import asyncio

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from pymavlink import mavutil


@pytest.fixture
def sitl_options():
    return {"speedup": 3, "params": {"MIS_TAKEOFF_ALT": 2.5}}


async def first(aiter, cond=lambda x: True):
    async for x in aiter:
        if cond(x):
            return x


def test_my_script_takes_off_and_lands(sitl_vehicle):
    async def fly():
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as sdk:
            await sdk.add_any_connection(sitl_vehicle.mavsdk_url)
            drone = await sdk.first_autopilot(timeout_s=10)
            assert drone is not None and await drone.get_system_id() == sitl_vehicle.sysid
            action, telemetry = ActionAsync(drone), TelemetryAsync(drone)
            await first(telemetry.subscribe_health_all_ok(), bool)
            await action.arm()
            await action.takeoff()
            pos = await first(telemetry.subscribe_position(), lambda p: p.relative_altitude_m > 2.3)
            assert pos.relative_altitude_m < 2.8
            await action.land()
            await first(telemetry.subscribe_armed(), lambda armed: not armed)

    asyncio.run(asyncio.wait_for(fly(), 90))


def test_lockstep_vehicle_answers_pymavlink(sitl_lockstep_vehicle):
    m = mavutil.mavlink_connection(sitl_lockstep_vehicle.mavutil_url("api"), source_system=255)
    hb = m.wait_heartbeat(timeout=5)
    assert hb is not None and hb.get_srcSystem() == sitl_lockstep_vehicle.sysid
    m.close()


def test_a_failure_shows_the_vehicle_log(sitl_launch):
    sitl_launch(sysid=42)
    assert False, "deliberately failing"
'''


def _entry_point_dir(tmp_path: Path) -> Path:
    """A distribution's metadata holding pyproject.toml's ``pytest11`` entry points, as pip installs them (the
    package under test is on PYTHONPATH; the installed one may predate the entry point)."""
    eps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["entry-points"]["pytest11"]
    site = tmp_path / "site"
    info = site / "quad_nlqt_sitl_probe-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: quad-nlqt-sitl-probe\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[pytest11]\n" + "".join(f"{k} = {v}\n" for k, v in eps.items()))
    return site


def test_a_users_test_file_uses_the_fixtures_with_real_mavsdk(tmp_path):
    user = tmp_path / "user_project"
    user.mkdir()
    (user / "pytest.ini").write_text("[pytest]\n")
    (user / "test_my_drone.py").write_text(USER_TEST)
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(_entry_point_dir(tmp_path)), str(ROOT), env.get("PYTHONPATH", "")])
    r = subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-rA"], cwd=user, env=env,
                       capture_output=True, text=True, timeout=240)
    out = r.stdout + r.stderr
    assert "1 failed, 2 passed" in out, out[-4000:]
    plugins = next(line for line in out.splitlines() if line.startswith("plugins:"))
    assert "quad-nlqt-sitl" in plugins  # found through the entry point (the probe's, or the installed package's)
    assert "PASSED test_my_drone.py::test_my_script_takes_off_and_lands" in out
    assert "PASSED test_my_drone.py::test_lockstep_vehicle_answers_pymavlink" in out
    # the failed test's report shows the vehicle's log
    assert "vehicle 42 log" in out and "offboard link: bound" in out, out[-4000:]
    assert "conftest" not in " ".join(p.name for p in user.iterdir())
