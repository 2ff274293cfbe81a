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
