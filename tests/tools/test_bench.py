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
