"""FlightSession (sans-IO) when the vehicle's position stream stops or sticks mid-flight (as after an injected
GPS failure): the session's measurement watch flags it, the flight lands (NAV_LAND) and ends FAILED with the
reason. The same over UDP with quad-sitl and quad-offboard is tests/integration/test_offboard_sensor_failure.py
(slow)."""

from __future__ import annotations

import pytest
from test_offproc_session import ScriptedVehicle, fly

from offboard import messages as msgs
from offboard.sensor_health import LOST_AFTER_S, STUCK_AFTER_S
from offboard.session import EXIT_FLIGHT_FAILED


class FailingGps(ScriptedVehicle):
    """The scripted vehicle whose position stops (``stuck=False``) or freezes 1 s into OFFBOARD."""

    def __init__(self, stuck: bool) -> None:
        super().__init__()
        self.stuck = stuck
        self.offboard_t: float | None = None
        self.fail_t: float | None = None
        self.frozen = None

    def telemetry(self, t: float) -> list:
        if self.mode == msgs.MODE_OFFBOARD and self.offboard_t is None:
            self.offboard_t = t
        out = super().telemetry(t)
        if self.offboard_t is None or t < self.offboard_t + 1.0 or self.mode != msgs.MODE_OFFBOARD:
            return out
        if self.fail_t is None:
            self.fail_t = t
        kept = []
        for m in out:
            if m.get_type() == "LOCAL_POSITION_NED":
                if not self.stuck:
                    continue
                if self.frozen is None:
                    self.frozen = (m.x, m.y, m.z, 0.3, 0.0, 0.0)
                m = self.mav.local_position_ned_encode(m.time_boot_ms, *self.frozen)
            kept.append(m)
        return kept


def _land_sent_t(sent: list, s) -> float:
    return next(t for t, p in s.phase_log if p == "land")


def test_lost_position_lands_and_fails_with_the_reason():
    v = FailingGps(stuck=False)
    s, sent = fly(v)
    phases = [p for _, p in s.phase_log]
    assert phases[-3:] == ["fly", "land", "failed"], phases
    assert s.exit_code == EXIT_FLIGHT_FAILED and s.result_message.startswith("position measurements lost")
    assert 21 in [m.command for m in sent if m.get_type() == "COMMAND_LONG"]  # NAV_LAND
    assert LOST_AFTER_S - 0.005 <= _land_sent_t(sent, s) - v.fail_t <= LOST_AFTER_S + 0.01  # from the last sample


@pytest.mark.slow  # a second whole session flight (~7 s); covered in the default run by
# tests/offboard/test_sensor_health.py::test_identical_values_with_moving_stamps_are_stuck (the detection) and
# test_lost_position_lands_and_fails_with_the_reason above (the session's landing on a sensor fault)
def test_stuck_position_lands_and_fails_with_the_reason():
    v = FailingGps(stuck=True)
    s, _ = fly(v)
    assert s.exit_code == EXIT_FLIGHT_FAILED and s.result_message.startswith("position measurements stuck")
    assert STUCK_AFTER_S <= _land_sent_t([], s) - v.fail_t <= STUCK_AFTER_S + 0.01
