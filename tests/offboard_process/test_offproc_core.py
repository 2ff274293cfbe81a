"""The whole offboard (offboard.core.OffboardCore, sans-IO) flown in memory against a scripted vehicle: connect,
parameters, streams, lockstep, arm, take off, track S2, land, by feeding it datagrams and times; and its
vehicle binding against strangers, impostors, a second autopilot with our system id and a restart."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink
from scripted_vehicle import MODE_LOITER, ScriptedVehicle, fly

from offboard.binding import BIND_CONFIRM_S, RESTART_SILENCE_S
from offboard.config import load_config
from offboard.core import LINK_LOSS_S, MAX_RESTARTS, OffboardCore, RunOptions
from offboard.link import Endpoint
from offboard.session import EXIT_LINK_LOST, EXIT_OK, SessionSettings
from offboard.trajectories import make_trajectory

CFG = load_config()
#: the paper's Table 2, variance 0 (docs/paper.md): x, y, z RMS tracking error, m
PAPER_NOISE_FREE = (0.0055, 0.0053, 0.0091)


def _core(track_s: float = 15.0, sysid: int | None = None) -> OffboardCore:
    opts = RunOptions(Endpoint("udpin", "0.0.0.0", 14540), CFG, make_trajectory("circle"),
                      SessionSettings(track_duration_s=track_s), sysid=sysid)  # fmt: skip
    return OffboardCore(opts, cpu_clock=lambda: 0.0)


def test_the_whole_s2_flight_in_memory():
    """No socket: the core connects (heartbeat, parameters, streams, lockstep registration), arms, takes off,
    tracks the S2 circle for 15 s and lands, and tracks better than the paper's noise-free Table 2 cells."""
    veh = ScriptedVehicle(CFG.design_model)
    core = _core()
    sent = fly(core, [veh])
    out = core.outcome()
    assert out.exit_code == EXIT_OK, out.message
    assert [p for _, p in out.session.phase_log] == ["wait_data", "arm", "takeoff", "offboard", "fly", "land", "done"]
    assert list(sent) == [veh.address]  # everything went to the vehicle
    assert out.lockstep and out.vehicle_sysid == 1
    assert out.params["SIM_THRUST_MAX"] == pytest.approx(veh.params["SIM_THRUST_MAX"], rel=1e-7)  # (float32)
    assert out.stream_acks["ATTITUDE"] == 0 and out.stream_acks["ODOMETRY"] == 0
    intervals = {int(m.param1): m.param2 for m in veh.received if m.get_type() == "COMMAND_LONG" and m.command == 511}
    assert intervals[mavlink.MAVLINK_MSG_ID_ODOMETRY] == 4000.0  # the truth at the control rate, and so the
    assert intervals[mavlink.MAVLINK_MSG_ID_SIM_STATE] == -1.0  # scorer's SIM_STATE fallback is stopped
    kinds = [m.get_type() for m in veh.received]
    assert kinds.count("PARAM_REQUEST_READ") >= 15 and kinds.count("SET_ACTUATOR_CONTROL_TARGET") > 15 * 250
    commands = [m.command for m in veh.received if m.get_type() in ("COMMAND_LONG", "COMMAND_INT") and m.command != 511]
    assert commands == [400, 22, 176, 21]
    rmse = out.session.scores()["tracking_rmse"]
    assert rmse["x"] < PAPER_NOISE_FREE[0] and rmse["y"] < PAPER_NOISE_FREE[1] and rmse["z"] < PAPER_NOISE_FREE[2]
    assert out.binding["bound"] and out.binding["strangers"] == []


# ------------------------------------------------------------------ strangers
def _stranger_traffic(rng: np.random.Generator, our_sysid: int) -> Callable[[float], list]:
    """~2000 datagrams per (test) wall second from three strangers: well-formed telemetry, heartbeats, acks and
    parameter values of system 77; the same from a second autopilot that claims our system id; garbage."""
    other = mavlink.MAVLink(None, srcSystem=77, srcComponent=1)
    twin = mavlink.MAVLink(None, srcSystem=our_sysid, srcComponent=1)

    def burst(mav: mavlink.MAVLink, k: int) -> bytes:
        ms = k * 4
        msgs = [mav.heartbeat_encode(2, 12, 129, 0x00060000, 4),
                mav.local_position_ned_encode(ms, 5.0, -5.0, -3.0, 1.0, 0.0, 0.0),
                mav.attitude_encode(ms, 0.3, -0.2, 1.0, 0.0, 0.0, 0.0),
                mav.command_ack_encode([400, 22, 176, 21, 511][k % 5], 2, 0, 0, 0, 0),
                mav.param_value_encode(b"SIM_THRUST_MAX", 1.0, 9, 10, 1),
                mav.timesync_encode(0, ms * 1_000_000)]  # fmt: skip
        return b"".join(m.pack(mav) for m in msgs)

    count = [0]

    def extra(wall: float) -> list:
        count[0] += 1
        k = count[0]
        return [(burst(other, k), ("10.0.0.9", 5000)), (burst(twin, k), ("10.0.0.8", 5001)),
                (rng.bytes(int(rng.integers(1, 200))), ("10.0.0.7", 5002))][k % 3:][:2]  # fmt: skip

    return extra


def test_a_flood_of_strangers_changes_nothing_the_offboard_does():
    """The same flight, clean and flooded (well-formed telemetry, heartbeats, acks, parameters and ticks of
    another system and of a second autopilot with our system id, and garbage): every datagram the offboard sent
    is the same, nothing went to a stranger, and each stranger is reported once by (system id, address)."""
    runs = []
    for flood in (False, True):
        veh = ScriptedVehicle(CFG.design_model)
        core = _core(track_s=3.0)
        sent = fly(core, [veh], extra=_stranger_traffic(np.random.default_rng(1), veh.sysid) if flood else None)
        runs.append((core.outcome(), sent, veh))
    (clean, sent_clean, _), (flooded, sent_flooded, _) = runs
    assert clean.exit_code == flooded.exit_code == EXIT_OK, flooded.message
    assert list(sent_flooded) == [("10.0.0.1", 14581)]
    # the flight, message for message (heartbeats go out on the wall clock: compared apart)
    def flight(sent):
        parser = mavlink.MAVLink(None)
        return [bytes(m.get_msgbuf()[6:]) for d in sent for m in parser.parse_buffer(d) or []
                if m.get_type() != "HEARTBEAT"]  # fmt: skip
    assert flight(sent_flooded[("10.0.0.1", 14581)]) == flight(sent_clean[("10.0.0.1", 14581)])
    assert flooded.session.scores()["tracking_rmse"] == clean.session.scores()["tracking_rmse"]
    strangers = {(s["sysid"], s["address"]): s for s in flooded.binding["strangers"]}
    assert set(strangers) == {(77, "10.0.0.9:5000"), (1, "10.0.0.8:5001"), (None, "10.0.0.7:5002")}
    assert "another address" in strangers[(1, "10.0.0.8:5001")]["reason"]
    assert strangers[(77, "10.0.0.9:5000")]["by_type"]["LOCAL_POSITION_NED"] > 100
    assert strangers[(None, "10.0.0.7:5002")]["bad_datagrams"] > 100
    assert flooded.binding["restarts"] == 0 and flooded.binding["vehicle_address"] == "10.0.0.1:14581"


def test_an_impostor_that_does_not_answer_is_dropped_and_the_vehicle_bound():
    """The first autopilot heartbeat comes from an impostor that never answers a parameter request: after
    BIND_CONFIRM_S it is dropped (reported) and the real vehicle, heard later, is bound."""
    impostor = mavlink.MAVLink(None, srcSystem=5, srcComponent=1)
    hb = impostor.heartbeat_encode(2, 12, 1, MODE_LOITER, 4).pack(impostor)

    class Late(ScriptedVehicle):  # the real vehicle is heard from 0.2 s on
        def poll(self, wall):
            return super().poll(wall) if wall >= 0.2 else []

    veh = Late(CFG.design_model, sysid=3)
    core = _core(track_s=1.0)
    fly(core, [veh], extra=lambda wall: [(hb, ("10.0.0.5", 6000))] if wall < 0.1 else [],
        stop=lambda wall: core.binding.bound)  # fmt: skip
    assert core.binding.bound and core.binding.sysid == 3 and core.binding.address == veh.address
    report = core.binding.report()
    assert any(s["sysid"] == 5 and "no answer" in s["reason"] for s in report["strangers"])
    assert core._now_s >= BIND_CONFIRM_S


def test_sysid_binds_only_that_vehicle():
    a = ScriptedVehicle(CFG.design_model, sysid=1, address=("10.0.0.1", 1))
    b = ScriptedVehicle(CFG.design_model, sysid=2, address=("10.0.0.2", 2))
    core = _core(track_s=1.0, sysid=2)
    sent = fly(core, [a, b], stop=lambda wall: core.binding.bound)
    assert core.binding.sysid == 2 and core.binding.address == ("10.0.0.2", 2)
    assert set(sent) == {("10.0.0.2", 2)}  # nothing ever went to vehicle 1
    assert any(s["sysid"] == 1 and "--sysid" in s["reason"] for s in core.binding.report()["strangers"])


class Restarting(ScriptedVehicle):
    """Silent from wall_at on; from wall_at + RESTART_SILENCE_S + 0.2 a fresh vehicle (a new process: new state)
    with the same system id answers at new_address."""

    def __init__(self, wall_at: float, new_address: tuple[str, int]) -> None:
        super().__init__(CFG.design_model)
        self.wall_at, self.new_address = wall_at, new_address
        self.fresh: ScriptedVehicle | None = None

    def poll(self, wall: float) -> list[bytes]:
        if wall < self.wall_at:
            return super().poll(wall)
        if wall < self.wall_at + RESTART_SILENCE_S + 0.2:
            return []
        if self.fresh is None:
            self.fresh = ScriptedVehicle(CFG.design_model, address=self.new_address)
            self.address = self.new_address
        return self.fresh.poll(wall)

    def receive(self, data: bytes) -> None:
        if self.fresh is not None:
            self.fresh.receive(data)
        else:
            super().receive(data)


@pytest.mark.parametrize("new_address", [("10.0.0.1", 20000), ("10.0.0.1", 14581)], ids=["new-address", "same-address"])
def test_a_restart_mid_flight_is_detected_within_1_s_connected_again_and_flown_again(new_address):
    """The vehicle goes silent at wall 3.0 s (mid-flight) and a fresh one (clock from 0, on the ground) answers
    from wall 4.2 s, on a new address or on the same one (a process restarted on its ports): the outage is
    logged within 1 s of the silence, the restart on the new vehicle's first message (its heartbeat from a new
    address, or its clock jumping back), the offboard connects again from scratch (parameters, streams, lockstep
    registration) and flies the whole flight again."""
    veh = Restarting(3.0, new_address)
    core = _core(track_s=8.0)
    fly(core, [veh])
    out = core.outcome()
    assert out.exit_code == EXIT_OK, out.message
    assert out.restarts == 1 and out.binding["restarts"] == 1
    assert out.binding["vehicle_address"] == f"{new_address[0]}:{new_address[1]}"
    ev = {e["event"]: e for e in out.events}
    assert 3.0 < ev["link down"]["wall_s"] <= 3.0 + 1.0 and ev["link down"]["phase"] == "fly"
    assert 4.2 <= ev["vehicle restart"]["wall_s"] <= 4.2 + 1.0
    kinds = [m.get_type() for m in veh.fresh.received]
    assert kinds.count("PARAM_REQUEST_READ") >= 15  # connected again from scratch
    assert any(m.get_type() == "COMMAND_LONG" and m.command == 511 and m.param1 == 111 for m in veh.fresh.received)
    assert [p for _, p in out.session.phase_log][-3:] == ["fly", "land", "done"]  # the new vehicle's flight


def test_more_restarts_than_max_end_the_run():
    class Flapping(ScriptedVehicle):  # a fresh vehicle every 3.6 wall seconds (each after a 1.2 s silence)
        def __init__(self):
            super().__init__(CFG.design_model)
            self.current, self.born = ScriptedVehicle(CFG.design_model), 0.0

        def poll(self, wall):
            if wall - self.born > 3.6:
                self.current, self.born = ScriptedVehicle(CFG.design_model), wall
            return [] if wall - self.born > 2.4 else self.current.poll(wall - self.born)

        def receive(self, data):
            self.current.receive(data)

    core = _core(track_s=15.0)
    fly(core, [Flapping()])
    out = core.outcome()
    assert out.exit_code == EXIT_LINK_LOST and "restarted 4 times" in out.message, out.message
    assert out.restarts == MAX_RESTARTS + 1


def test_a_restart_before_the_flight_is_connected_again_and_flown():
    veh = Restarting(0.01, ("10.0.0.1", 20000))  # dies right after its first heartbeat
    core = _core(track_s=1.0)
    sent = fly(core, [veh])
    out = core.outcome()
    assert out.exit_code == EXIT_OK, out.message
    assert out.binding["restarts"] == 1 and out.binding["vehicle_address"] == "10.0.0.1:20000"
    assert len(sent[("10.0.0.1", 20000)]) > 1000


def test_silence_without_a_restart_is_link_loss():
    class Dies(ScriptedVehicle):
        def poll(self, wall):
            return super().poll(wall) if wall < 3.0 else []

    core = _core(track_s=15.0)
    fly(core, [Dies(CFG.design_model)])
    out = core.outcome()
    assert out.exit_code == EXIT_LINK_LOST and "link lost" in out.message
    assert core._now_s == pytest.approx(3.0 + LINK_LOSS_S, abs=0.05)
    assert [e["event"] for e in out.events] == ["link down"]


def test_a_second_autopilot_with_our_sysid_is_never_used():
    """Two vehicles claim system 1 at two addresses; the one heard first is flown to the end, the other's
    traffic is counted as a stranger (reported) and nothing is sent to it."""
    a = ScriptedVehicle(CFG.design_model, sysid=1, address=("10.0.0.1", 1))
    b = ScriptedVehicle(CFG.design_model, sysid=1, address=("10.0.0.2", 2))
    core = _core(track_s=2.0)
    sent = fly(core, [a, b])
    out = core.outcome()
    assert out.exit_code == EXIT_OK, out.message
    assert set(sent) == {("10.0.0.1", 1)}
    twin = [s for s in out.binding["strangers"] if s["address"] == "10.0.0.2:2"]
    assert twin and twin[0]["sysid"] == 1 and twin[0]["messages"] > 0 and "another address" in twin[0]["reason"]


class _AskingTwiceVehicle(ScriptedVehicle):
    """A scripted vehicle that sends each lockstep tick request a second time in a datagram of its own, as the
    SITL vehicle does when no reply came within sitl.mav.lockstep.RESEND_S (the request or the reply lost)."""

    def poll(self, wall_s: float) -> list[bytes]:
        out = super().poll(wall_s)
        parser = mavlink.MAVLink(None)
        again = [m.ts1 for d in out for m in parser.parse_buffer(d) or [] if m.get_type() == "TIMESYNC" and m.tc1 == 0]
        return out + [self.mav.timesync_encode(0, ts1).pack(self.mav) for ts1 in again]


def test_a_repeated_tick_request_gets_the_same_answer_without_another_cycle():
    runs = []
    for vehicle in (ScriptedVehicle, _AskingTwiceVehicle):
        veh = vehicle(CFG.design_model)
        core = _core(track_s=1.0)
        sent = fly(core, [veh])
        runs.append((core.outcome(), sent[veh.address]))
    (clean, sent_clean), (doubled, sent_doubled) = runs
    assert clean.exit_code == doubled.exit_code == EXIT_OK, doubled.message
    assert doubled.session.ticks == clean.session.ticks  # one control cycle per tick, not per request
    assert doubled.session.scores()["tracking_rmse"] == clean.session.scores()["tracking_rmse"]

    def answers(sent):  # the lockstep answers (setpoint + TIMESYNC reply: ids and payloads), in order
        parser = mavlink.MAVLink(None)
        return [tuple((m.get_msgId(), bytes(m.get_payload())) for m in ms) for d in sent
                if (ms := parser.parse_buffer(d) or []) and ms[-1].get_type() == "TIMESYNC" and ms[-1].tc1 != 0]

    a_clean, a_doubled = answers(sent_clean), answers(sent_doubled)
    assert len(a_clean) > 250 and a_doubled[::2] == a_clean and a_doubled[1::2] == a_clean  # each one sent twice
