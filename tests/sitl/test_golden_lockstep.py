"""The golden lockstep scenario (golden_scenario.py): this tree sends exactly the recorded datagrams and flies
exactly the recorded states. A regression check against the code that recorded it, not a correctness oracle;
a change meant to alter the wire or the flight re-records it (``python tests/sitl/golden_scenario.py --record``)
and says why in its commit message."""

from __future__ import annotations

import pytest
from golden_scenario import AIRFRAMES, current_driver, load_expected, max_state_difference, run, summary


@pytest.fixture(scope="module")
def expected() -> dict:
    return load_expected()


@pytest.mark.parametrize("airframe", AIRFRAMES)
def test_the_vehicle_sends_and_flies_what_was_recorded(expected, airframe):
    got = summary(run(current_driver, airframe))
    want = expected[airframe]
    assert got["datagrams"] == want["datagrams"] and got["bytes"] == want["bytes"]
    first = next((i for i, (a, b) in enumerate(zip(got["digests"], want["digests"], strict=True)) if a != b), None)
    assert first is None, f"datagrams differ from tick {got['digests'][first].split(':')[0]} on"
    assert max_state_difference(got, want) == 0.0
