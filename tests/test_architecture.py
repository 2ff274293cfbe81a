"""Architecture rules: sitl/ and offboard/ never import each other; physics is pure."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize(("package", "forbidden"), [("sitl", "offboard"), ("offboard", "sitl")])
def test_vehicle_and_companion_never_import_each_other(package, forbidden):
    files = list((ROOT / package).rglob("*.py"))
    assert files
    offenders = [str(p.relative_to(ROOT)) for p in files if forbidden in _imports(p)]
    assert offenders == []


@pytest.mark.parametrize("module", ["dynamics.py", "mixer.py", "airframe.py", "sensors.py", "battery.py"])
def test_physics_core_touches_no_sockets_clocks_or_asyncio(module):
    used = _imports(ROOT / "sitl" / module)
    assert not used & {"socket", "asyncio", "time", "pymavlink", "threading"}


#: the offboard's I/O edges: the asyncio runtime, the socket adapter, the command line
OFFBOARD_ADAPTERS = {"flight.py", "link.py", "cli.py", "bench_cycle.py"}


OFFBOARD_CORES = sorted(p.name for p in (ROOT / "offboard").glob("*.py") if p.name not in OFFBOARD_ADAPTERS)


@pytest.mark.parametrize("path", OFFBOARD_CORES)
def test_offboard_cores_are_sans_io(path):
    """Everything but the adapters is driven by messages and times: a flight runs without an event loop."""
    used = _imports(ROOT / "offboard" / path)
    assert not used & {"socket", "asyncio", "selectors", "threading", "subprocess"}, used


@pytest.mark.parametrize("path", ["scripted_vehicle.py", "quad_plant.py", "offboard_process/test_offproc_core.py"])
def test_the_in_memory_flight_flies_without_the_vehicle_package(path):
    """The in-memory flight's vehicle is the tests' own: neither it nor the test imports sitl."""
    assert "sitl" not in _imports(ROOT / "tests" / path)
