"""pytest fixtures for testing your own MAVLink programs against the simulated vehicle.

Installed with the package (the ``pytest11`` entry point ``sitl.pytest_plugin``): no conftest needed.

* ``sitl_vehicle``: a real-time vehicle (:class:`sitl.testing.LaunchedVehicle`) on free ports of its own;
* ``sitl_lockstep_vehicle``: the same in lockstep (simulated time advances only as its lockstep peer, e.g.
  ``quad-offboard``, keeps up);
* ``sitl_launch``: a factory, ``sitl_launch(**kwargs)`` (:func:`sitl.testing.start`'s arguments), for several
  vehicles or other settings;
* ``sitl_options``: override it to set every launch's arguments (e.g. ``{"speedup": 3, "airframe":
  "realistic", "params": {"MIS_TAKEOFF_ALT": 3.0}}``).

Each vehicle's log goes to the test's ``tmp_path``; every vehicle a test started is stopped at its teardown,
and the end of each one's log is shown in the report of a test that failed. Example::

    async def test_takeoff(sitl_vehicle):
        drone = System()
        await drone.connect(system_address=sitl_vehicle.mavsdk_url)
        ...
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from sitl.testing import LaunchedVehicle, start

_STARTED = pytest.StashKey[list]()


@pytest.fixture
def sitl_options() -> dict[str, Any]:
    """Arguments of every launch in the test (:func:`sitl.testing.start`'s); override to change them."""
    return {}


@pytest.fixture
def sitl_launch(request: pytest.FixtureRequest, tmp_path: Path,
                sitl_options: dict[str, Any]) -> Iterator[Callable[..., LaunchedVehicle]]:
    """``sitl_launch(**kwargs)`` starts a vehicle (``sitl_options`` overridden by ``kwargs``); all are stopped
    at teardown."""
    started: list[LaunchedVehicle] = request.node.stash.setdefault(_STARTED, [])

    def launch(**kwargs: Any) -> LaunchedVehicle:
        opts = {**sitl_options, **kwargs}
        opts.setdefault("log_path", tmp_path / f"sitl-{len(started)}-sysid{opts.get('sysid', 1)}.log")
        vehicle = start(**opts)
        started.append(vehicle)
        return vehicle

    yield launch
    for vehicle in started:
        vehicle.stop()


@pytest.fixture
def sitl_vehicle(sitl_launch: Callable[..., LaunchedVehicle]) -> LaunchedVehicle:
    """A real-time vehicle (``sitl_options`` apply)."""
    return sitl_launch()


@pytest.fixture
def sitl_lockstep_vehicle(sitl_launch: Callable[..., LaunchedVehicle]) -> LaunchedVehicle:
    """A lockstep vehicle (``sitl_options`` apply)."""
    return sitl_launch(lockstep=True)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo) -> Iterator[None]:
    """A failed test's report shows the end of every vehicle's log it started."""
    report = yield
    if report.failed:
        for vehicle in item.stash.get(_STARTED, []):
            report.sections.append((f"vehicle {vehicle.sysid} log ({vehicle.log_path})", vehicle.log_tail()))
    return report
