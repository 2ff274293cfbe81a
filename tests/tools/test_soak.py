"""The soak (tools/soak.py): a long lockstep flight in flat memory, its logs complete.

The default run flies ``QUAD_SOAK_S`` (default 15) simulated seconds of tracking on the in-memory link and
checks the RSS growth from 5 s into tracking to the end of the flight phase: under 1 MB (the batch scorer this
replaced grew ~10 MB per simulated minute at 250 Hz: ~1.7 MB over these 10 s). The slow test flies two
processes over UDP in lockstep (``QUAD_SOAK_S``, default 600 s) and checks both processes' RSS (< 10 MB), the
CPU per simulated second of each (last / first minutes < 1.5) and the logs (tlog, truth CSV, samples CSV) to
the end. The full
hour: ``QUAD_SOAK_S=3600 python -m pytest -m slow tests/tools/test_soak.py``, or ``python -m tools.soak``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from tools.soak import main


def test_a_lockstep_flight_in_memory_holds_flat_memory(tmp_path: Path) -> None:
    duration = os.environ.get("QUAD_SOAK_S", "15")
    code = main(["--link", "memory", "--duration", duration, "--warmup", "5", "--max-growth-mb", "1.0",
                 "--sample-every", "2", "--out", str(tmp_path)])  # fmt: skip
    figures = json.loads((tmp_path / "soak.json").read_text())
    assert code == 0, figures["problems"]
    assert figures["rss_growth_mb"]["process"] < 1.0
    cpu = figures["cpu"]["process"]  # CPU per simulated second, first vs last samples: the drift check's figure
    assert cpu["first_cpu_per_sim_s"] > 0 and cpu["last_cpu_per_sim_s"] > 0 and cpu["ratio"] <= 1.5, cpu
    rows = sum(1 for _ in (tmp_path / "samples.csv").open()) - 1
    assert rows >= 250 * float(duration)  # the CSV was written as the flight went, every truth sample


@pytest.mark.slow  # the in-memory soak above covers the flat memory in the default run
def test_a_long_lockstep_flight_over_udp_holds_flat_memory_and_timing_with_complete_logs(tmp_path: Path) -> None:
    duration = os.environ.get("QUAD_SOAK_S", "600")
    code = main(["--link", "udp", "--duration", duration, "--out", str(tmp_path)])
    figures = json.loads((tmp_path / "soak.json").read_text())
    assert code == 0, figures["problems"]
