"""FlightSession (sans-IO) against a scripted in-memory vehicle: phase sequence, refusal with the vehicle's
reason, bad telemetry, and truth isolation (different ODOMETRY -> identical setpoints, different scores)."""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from offboard import messages as msgs
from offboard.config import load_config
from offboard.estimation import RawEstimator, make_estimator
from offboard.link import MavCodec
from offboard.session import EXIT_FLIGHT_FAILED, EXIT_OK, FlightSession, Phase, SessionSettings
from offboard.trajectories import make_trajectory

CFG = load_config()
SCALE = msgs.ActuatorScale(12.94, (0.75, 0.75, 0.44))
DT = 0.004


class ScriptedVehicle:
    """Answers commands like the SITL vehicle and streams telemetry from a scripted (not simulated) path."""

    def __init__(self, deny_arm: bool = False, truth_offset_m: float = 0.0, nan_every: int = 0,
                 lose_lands: int = 0, crash_on_land: bool = False, crash_at_s: float = math.inf) -> None:  # fmt: skip
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.mode = msgs.MODE_LOITER
        self.armed = False
        self.deny_arm = deny_arm
        self.truth_offset = truth_offset_m
        self.nan_every = nan_every
        self.alt = 0.0
        self.pending: list = []
        self.k = 0
        self.lose_lands = lose_lands  # this many NAV_LAND commands are lost on the way (no mode change, no ACK)
        self.crash_on_land = crash_on_land  # the crash check disarms it as it lands
        self.lost: list[float] = []  # when each lost NAV_LAND was sent
        self.crash_at_s = crash_at_s  # in OFFBOARD from then on: the crash check disarms it (the mode stays)

    def pos(self, t: float) -> tuple[float, float, float]:
        return (0.01 * math.sin(t), 0.01 * math.cos(t), -self.alt)

    def handle(self, sent: list, t: float) -> None:
        for m in sent:
            if m.get_type() in ("COMMAND_LONG", "COMMAND_INT"):
                res = msgs.RESULT_ACCEPTED
                if m.command == msgs.CMD_COMPONENT_ARM_DISARM:
                    if self.deny_arm:
                        res = msgs.RESULT_DENIED
                        self.pending.append(self.mav.statustext_encode(2, b"Arming denied: battery low"))
                    else:
                        self.armed = True
                elif m.command == msgs.CMD_NAV_TAKEOFF:
                    self.mode = msgs.MODE_TAKEOFF
                elif m.command == msgs.CMD_DO_SET_MODE:
                    self.mode = msgs.MODE_OFFBOARD
                elif m.command == msgs.CMD_NAV_LAND:
                    if self.lose_lands > 0:
                        self.lose_lands -= 1
                        self.lost.append(t)
                        continue
                    self.mode = msgs.MODE_LAND
                self.pending.insert(0, self.mav.command_ack_encode(m.command, res, 0, 0, 1, 191))

    def telemetry(self, t: float) -> list:
        self.k += 1
        if self.mode == msgs.MODE_TAKEOFF:
            self.alt = min(1.0, self.alt + 0.01)
            if self.alt >= 1.0:
                self.mode = msgs.MODE_LOITER
        if self.mode == msgs.MODE_LAND:
            self.alt = max(0.0, self.alt - 0.01)
            if self.alt == 0.0:
                self.armed = False
                if self.crash_on_land:
                    self.pending.append(self.mav.statustext_encode(
                        2, b"Failsafe: crash detected (ground hit at 2.5 m/s), Disarm"))
        if self.mode == msgs.MODE_OFFBOARD and self.armed and t >= self.crash_at_s:
            self.armed = False
            self.pending.append(self.mav.statustext_encode(2, b"Failsafe: crash detected (ground hit at 4 m/s)"))
        ms = int(round(t * 1000))
        p = self.pos(t)
        if self.nan_every and self.k % self.nan_every == 0:
            p = (math.nan, p[1], p[2])
        out = [*self.pending,
               self.mav.heartbeat_encode(2, 12, 1 | (128 if self.armed else 0), self.mode, 4),
               self.mav.local_position_ned_encode(ms, *p, 0.0, 0.0, 0.0),
               self.mav.attitude_encode(ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
               self.mav.odometry_encode(int(round(t * 1e6)), 1, 12, p[0] + self.truth_offset, p[1], p[2],
                                        [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [math.nan] + [0.0] * 20,
                                        [math.nan] + [0.0] * 20, 0, 6, 100)]  # fmt: skip
        self.pending = []
        return out


def fly(vehicle: ScriptedVehicle, estimator: str = "none", seconds: float = 20.0, end: str = "land"):
    """Run a session against the scripted vehicle; returns (session, every message the session sent)."""
    codec = MavCodec()
    traj = make_trajectory("circle")
    est = RawEstimator() if estimator == "none" else make_estimator(estimator, CFG)
    s = FlightSession(codec.mav, 1, CFG, traj, est, SCALE, SessionSettings(track_duration_s=2.0, end=end))
    sent_all: list = []
    t = 0.0
    for _ in range(int(seconds / DT)):
        for m in vehicle.telemetry(t):  # telemetry arrives (over the wire) before the tick
            s.on_message(_wire(m), t)
        sent = s.tick(t)
        sent_all.extend(sent)
        vehicle.handle(sent, t)
        if s.finished:
            break
        t = round(t + DT, 9)
    return s, sent_all


_VEH = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)


def _wire(m: mavlink.MAVLink_message) -> mavlink.MAVLink_message:
    """Through real bytes, so the session sees decoded messages with their source ids."""
    return MavCodec().decode(m.pack(_VEH)).messages[0]


def test_whole_flight_phase_sequence():
    s, sent = fly(ScriptedVehicle())
    phases = [p for _, p in s.phase_log]
    assert phases == ["wait_data", "arm", "takeoff", "offboard", "fly", "land", "done"], phases
    assert s.exit_code == EXIT_OK
    kinds = [m.get_type() for m in sent]
    assert "SET_ACTUATOR_CONTROL_TARGET" in kinds
    cmds = [m.command for m in sent if m.get_type() in ("COMMAND_LONG", "COMMAND_INT")]
    assert cmds == [400, 22, 176, 21]
    # setpoints stream before DO_SET_MODE OFFBOARD (the vehicle refuses OFFBOARD otherwise)
    i_mode = next(i for i, m in enumerate(sent) if getattr(m, "command", None) == 176)
    assert any(m.get_type() == "SET_ACTUATOR_CONTROL_TARGET" for m in sent[:i_mode])


def test_end_hover_finishes_after_tracking_without_landing():
    """--end hover (a sweep's default): done once the plan and its settle time are over, no NAV_LAND sent,
    the vehicle still armed in OFFBOARD."""
    vehicle = ScriptedVehicle()
    s, sent = fly(vehicle, end="hover")
    assert [p for _, p in s.phase_log] == ["wait_data", "arm", "takeoff", "offboard", "fly", "done"]
    assert s.exit_code == EXIT_OK
    cmds = [m.command for m in sent if m.get_type() in ("COMMAND_LONG", "COMMAND_INT")]
    assert cmds == [400, 22, 176]
    assert vehicle.armed and vehicle.mode == msgs.MODE_OFFBOARD
    assert s.phase_log[-1][0] >= s.plan.t_end_s + s.settings.settle_after_s


def test_arming_denied_fails_with_the_vehicles_reason():
    s, _ = fly(ScriptedVehicle(deny_arm=True), seconds=3.0)
    assert s.phase == Phase.FAILED and s.exit_code == EXIT_FLIGHT_FAILED
    assert "battery low" in s.result_message


def test_nan_telemetry_never_crashes_and_is_counted():
    s, _ = fly(ScriptedVehicle(nan_every=7), estimator="ekf")
    assert s.exit_code == EXIT_OK
    assert s.estimator.stats_dict()["non_finite"] > 0


def test_truth_changes_scores_only():
    a, sent_a = fly(ScriptedVehicle(truth_offset_m=0.0), estimator="ekf")
    b, sent_b = fly(ScriptedVehicle(truth_offset_m=0.05), estimator="ekf")
    wire = lambda ms: [bytes(m.pack(_VEH)) for m in ms]  # noqa: E731
    assert wire(sent_a) == wire(sent_b)  # the flight (every message sent) is identical
    sa, sb = a.scores(), b.scores()
    assert sa["tracking_rmse"]["x"] != sb["tracking_rmse"]["x"]
    assert abs(sb["estimate_rmse"]["x"] - sa["estimate_rmse"]["x"]) > 0.01
    assert a.control.summary(DT) == b.control.summary(DT)
    np.testing.assert_equal(a.estimator.stats_dict(), b.estimator.stats_dict())


def _setpoint_times(sent_with_t: list) -> list[float]:
    return [t for t, m in sent_with_t if m.get_type() == "SET_ACTUATOR_CONTROL_TARGET"]


def test_setpoints_stream_in_land_until_the_vehicle_leaves_offboard():
    """Two NAV_LANDs lost on the way (a lossy link): the session keeps streaming setpoints while the vehicle is
    still armed in OFFBOARD, so no gap reaches COM_OF_LOSS_T (1 s) and the vehicle never holds a stale actuator
    setpoint; once it is in AUTO.LAND the setpoints stop. (Before: they stopped on entering LAND, and the
    vehicle flew the last torques open loop for a second, then failed safe: tests/integration/test_lossy_link.py
    crashed so at 20 % loss.)"""
    vehicle = ScriptedVehicle(lose_lands=2)
    log: list = []
    original = vehicle.handle

    def handle(sent: list, t: float) -> None:
        log.extend((t, m) for m in sent)
        original(sent, t)

    vehicle.handle = handle
    s, _ = fly(vehicle)
    assert s.exit_code == EXIT_OK, s.result_message
    assert len(vehicle.lost) == 2
    t_land = next(t for t, p in s.phase_log if p == "land")
    lands = [t for t, m in log if getattr(m, "command", None) == msgs.CMD_NAV_LAND]
    assert len(lands) == 3 and lands[1] - lands[0] >= 0.4  # resent by the retry rule
    sp = _setpoint_times(log)
    in_land = [t for t in sp if t >= t_land]
    assert in_land, "no setpoint after entering LAND"
    gaps = np.diff([t for t in sp if t >= t_land - 0.1])
    assert gaps.max() < 0.05, gaps.max()  # one per tick while the vehicle is still in OFFBOARD
    assert max(in_land) >= lands[-1]  # streamed up to the NAV_LAND that got through
    assert max(in_land) < lands[-1] + 0.1  # ... and stopped once the vehicle was in AUTO.LAND


def test_a_crash_reported_while_landing_fails_the_flight():
    """The vehicle's crash check disarmed it (STATUSTEXT CRITICAL "crash detected"): the flight did not land,
    so the session does not report "landed and disarmed" with exit 0."""
    s, _ = fly(ScriptedVehicle(crash_on_land=True))
    assert s.exit_code == EXIT_FLIGHT_FAILED
    assert "crash" in s.result_message


def test_a_vehicle_disarmed_in_flight_ends_the_flight_at_once():
    """The crash check disarmed the vehicle in OFFBOARD (the mode stays OFFBOARD, as PX4's does): the session
    fails within about a second with the vehicle's reason instead of flying the plan on."""
    vehicle = ScriptedVehicle(crash_at_s=3.0)  # FLY runs from about 0.7 s to 8.7 s
    s, _ = fly(vehicle, seconds=30.0)
    assert s.exit_code == EXIT_FLIGHT_FAILED
    assert "disarmed in flight" in s.result_message and "crash detected" in s.result_message, s.result_message
    t_end = s.phase_log[-1][0]
    assert t_end < 4.0, (t_end, s.phase_log)
