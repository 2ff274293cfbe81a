"""quad-bench runs and writes its JSON contract (numbers are reported, not asserted: no timed tests)."""

from __future__ import annotations

import json
import math
import subprocess
import sys


def test_quick_bench_writes_the_keys_as_finite_numbers(tmp_path):
    out = tmp_path / "bench.json"
    r = subprocess.run([sys.executable, "-m", "tools.bench", "--quick", "--only", "plant,vehicle,offboard",
                        "--json", str(out)], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    doc = json.loads(out.read_text())
    for key in ("plant_step_us", "physics_rtf", "telemetry_encode_us", "offboard_cycle_us"):
        assert isinstance(doc[key], float) and math.isfinite(doc[key]) and doc[key] > 0
    assert {"offboard_ekf_us", "offboard_control_us", "offboard_encode_us"} <= set(doc["details"])
    assert doc["machine"]["cpus"] >= 1 and doc["date"].startswith("20")
    assert "plant_step_us" in r.stdout  # the table


def test_every_target_operator_is_judged_as_written() -> None:
    """'<' targets were judged as '>=' (the fleet's 0.52 % worst missed deadlines printed NO against < 1 %)."""
    from tools.bench import TARGETS, _ok

    assert _ok("fleet_worst_missed_pct", 0.52) == "yes" and _ok("fleet_worst_missed_pct", 1.0) == "NO"
    for key, (target, op, _, _) in TARGETS.items():
        if op and target == target:  # (NaN: no target)
            below, above = target * 0.5 if target > 0 else target - 1, target * 2 if target > 0 else target + 1
            assert _ok(key, below if "<" in op else above) == "yes", key
            assert _ok(key, above if "<" in op else below) == "NO", key
