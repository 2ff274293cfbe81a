"""The whole vehicle without asyncio or sockets (sitl.core): bytes in, bytes out, wall time injected."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from sitl.airframe import load_airframe
from sitl.core import MAX_DATAGRAM, VehicleCore
from sitl.mav.lockstep import WaitKind
from sitl.vehicle import Vehicle, VehicleConfig
from sitl.vehicle_params import make_param_table

PEER = ("127.0.0.1", 14540)
GCS = ("127.0.0.1", 14550)


class Wall:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def _core(wall: Wall, lockstep: bool = True, seed: int = 0) -> VehicleCore:
    af = load_airframe("paper")
    params = make_param_table(af, lockstep=lockstep, seed=seed)
    params.set("SIM_POS_NOISE", 0.001)
    v = Vehicle(af, params, VehicleConfig(seed=seed))
    params.on_change = v.on_param_change
    return VehicleCore(v, 1, {"gcs": GCS, "offboard": PEER}, lockstep=lockstep, wall=wall)


def _parse(datagrams: list[tuple[str, tuple, bytes]], link: str = "offboard") -> list:
    parser = mavlink.MAVLink(None)
    return [m for ln, _, d in datagrams if ln == link for m in parser.parse_buffer(d) or []]


def _lockstep_flight(ticks: int, seed: int = 0) -> tuple[list[bytes], list, VehicleCore]:
    """An in-memory peer registers and answers every tick with an actuator setpoint and its TIMESYNC reply."""
    wall = Wall()
    core = _core(wall, seed=seed)
    peer = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    sent: list[bytes] = []
    seen: list = []

    def deliver(*msgs: mavlink.MAVLink_message) -> None:
        data = b""
        for m in msgs:
            data += m.pack(peer)
            peer.seq = (peer.seq + 1) % 256
        core.receive("offboard", PEER, data)

    def out() -> list:
        datagrams = core.datagrams()
        sent.extend(d for _, _, d in datagrams)
        msgs = _parse(datagrams)
        seen.extend(msgs)
        return msgs

    core.start()
    out()
    deliver(peer.command_long_encode(1, 1, 511, 0, 111, 4000, 0, 0, 0, 0, 0))
    deliver(peer.command_long_encode(1, 1, 400, 0, 1, 21196, 0, 0, 0, 0, 0))  # forced arm
    out()
    for k in range(ticks):
        target = core.request_tick()
        requests = [m for m in out() if m.get_type() == "TIMESYNC" and m.tc1 == 0]
        assert [m.ts1 for m in requests] == [round(k * 4e6)]  # one request per tick, stamped with its time
        assert core.lockstep.next_wait(target).kind is WaitKind.GRANT  # nothing moves before the reply
        setpoint = peer.set_actuator_control_target_encode(0, 0, 1, 1, [0.0, 0.0, 0.0, 0.45, 0, 0, 0, 0])
        deliver(setpoint, peer.timesync_encode(requests[0].ts1 + 1, requests[0].ts1))
        assert core.lockstep.next_wait(target).kind is WaitKind.ADVANCE
        core.lockstep.advanced(target)
        core.advance_to(target)
        wall.t += 0.0001  # wall time barely moves: the peer, not the wall, drives the clock
    return sent, seen, core


def test_an_in_memory_peer_drives_the_vehicle_one_tick_per_reply():
    _, seen, core = _lockstep_flight(250)
    assert abs(core.vehicle.t_s - 1.0) < 1e-9
    attitude = [m for m in seen if m.get_type() == "ATTITUDE"]
    assert len(attitude) == 250 and attitude[-1].time_boot_ms == 996  # 250 Hz, sent with the next tick's request
    assert core.vehicle.counters.setpoints_accepted == 250 and core.vehicle.armed


def test_the_same_inputs_give_the_same_bytes():
    a, _, _ = _lockstep_flight(120)
    b, _, _ = _lockstep_flight(120)
    c, _, _ = _lockstep_flight(120, seed=1)
    assert a == b and a != c  # repeatable bit for bit; the noise seed matters


def test_heartbeat_floor_holds_while_time_stands_still_and_yields_to_a_lockstep_peer():
    wall = Wall()
    core = _core(wall)
    core.start()
    first = [m for m in _parse(core.datagrams(), "gcs") if m.get_type() == "HEARTBEAT"]
    assert len(first) == 1  # the t = 0 telemetry
    beats = 0
    for _ in range(40):  # 4 s of wall time, simulated time held at 0 (no peer yet)
        wall.t += 0.1
        core.heartbeat_floor()
        beats += sum(m.get_type() == "HEARTBEAT" for m in _parse(core.datagrams(), "gcs"))
    assert beats == 4 and core.vehicle.t_s == 0.0
    core.lockstep.grant(0.004)  # a peer replies: its ticks carry the heartbeats now
    wall.t += 2.0
    core.lockstep.grant(0.004)
    core.heartbeat_floor()
    assert _parse(core.datagrams(), "gcs") == []


def test_datagrams_carry_whole_frames_up_to_the_mtu_budget():
    wall = Wall()
    core = _core(wall, lockstep=False)
    core.start()
    core.datagrams()
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    core.receive("gcs", GCS, gcs.param_request_list_encode(1, 1).pack(gcs))
    core.advance_to(0.004)  # a tick paces out 25 PARAM_VALUEs with the telemetry
    datagrams = [d for link, addr, d in core.datagrams() if link == "gcs" and addr == GCS]
    assert len(datagrams) >= 2 and all(len(d) <= MAX_DATAGRAM for d in datagrams)
    parser = mavlink.MAVLink(None)
    for d in datagrams:  # each datagram parses on its own into whole frames
        msgs = parser.parse_buffer(d) or []
        assert msgs and not parser.buf[parser.buf_index:]
    values = [m for m in _parse([("gcs", GCS, d) for d in datagrams], "gcs") if m.get_type() == "PARAM_VALUE"]
    assert [m.param_index for m in values] == list(range(len(values)))
