"""Shared fixtures: real vehicle processes on loopback, each on free explicit ports of its own.

The vehicles come from the package's pytest plugin (:mod:`sitl.pytest_plugin`, built on
:func:`sitl.testing.start`): their links bind port 0, and the ports they stream to are held by this process
(:mod:`sitl.ports`) until a test asks for one (``vp.api_port``, ``vp.gcs_port``, ``vp.mavsdk_url``: asking
hands the port over, for the client the test is about to start). So any number of test runs go side by side.
"""

from __future__ import annotations

from collections.abc import Callable

import pytest

from sitl.testing import LaunchedVehicle


def pytest_configure(config: pytest.Config) -> None:
    """The plugin, also where the package's entry point is not installed (an older editable install)."""
    if not config.pluginmanager.has_plugin("sitl.pytest_plugin"):
        config.pluginmanager.import_plugin("sitl.pytest_plugin")


@pytest.fixture
def vehicle_factory(sitl_launch: Callable[..., LaunchedVehicle]) -> Callable[..., LaunchedVehicle]:
    """``vehicle_factory(*quad_sitl_args, **launch_kwargs)`` starts a vehicle; all are stopped at teardown."""

    def make(*args: str, **kwargs) -> LaunchedVehicle:
        return sitl_launch(args=args, **kwargs)

    return make
