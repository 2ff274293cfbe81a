"""Telemetry builders, in many vehicle states (idle, climbing, noisy, offboard with unset setpoint fields,
disarmed in the air): each builds its message from the frozen status alone, and the link's encoder packs it
exactly as pymavlink's encoder does."""

from __future__ import annotations

import math
from collections import Counter

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl.airframe import load_airframe
from sitl.autopilot import AttitudeTarget, PositionTarget
from sitl.mav import telemetry
from sitl.mav.codec import DatagramParser, Encoder
from sitl.mav.telemetry import BUILDERS
from sitl.vehicle import Mode, Vehicle, VehicleConfig
from sitl.vehicle_params import make_param_table

NAN3 = (math.nan, math.nan, math.nan)


def _states(airframe: str):
    """A vehicle walked through states that exercise every branch of the builders; yields at each."""
    af = load_airframe(airframe)
    params = make_param_table(af, sysid=3, seed=5)
    v = Vehicle(af, params, VehicleConfig(seed=5))
    params.on_change = v.on_param_change

    def run(s: float) -> None:
        for _ in range(round(s / v.plant.dt_s)):
            v.step()

    yield v  # at boot
    run(0.3)
    yield v  # idle on the ground
    params.set("SIM_POS_NOISE", 0.009)
    params.set("SIM_ATT_NOISE", 0.009)
    params.set("SIM_VEL_NOISE", 0.01)
    params.set("SIM_GYR_NOISE", 0.01)
    assert v.arm().ok and v.takeoff(3.0).ok
    run(1.5)
    yield v  # climbing, noisy
    run(4.0)
    yield v  # holding
    for t in (PositionTarget(1, (1.0, 2.0, -3.0), NAN3, NAN3, math.nan, 0.2),
              PositionTarget(1, NAN3, (0.5, 0.0, -0.1), (0.1, 0.0, 0.0), 0.4, math.nan)):
        v.offboard_setpoint(t)
        if v.mode != Mode.OFFBOARD:
            assert v.set_mode(6, 0).ok
        run(0.5)
        yield v  # offboard position / velocity control, some setpoint fields unset
    v.offboard_setpoint(AttitudeTarget((0.995, 0.0998, 0.0, 0.0), NAN3, 0.7))
    run(0.3)
    yield v  # offboard attitude control
    v.disarm(force=True)
    run(0.1)
    yield v  # disarmed, falling


@pytest.mark.parametrize("airframe", ["paper", "realistic"])
def test_every_builder_is_packed_as_pymavlink_packs_it(airframe):
    enc = Encoder(3, 1)
    enc.mav.seq = 200
    seen = Counter()
    for v in _states(airframe):
        status = v.status()
        for msg_id, build in BUILDERS.items():
            msg = build(status)
            ref = mavlink.MAVLink(None, srcSystem=3, srcComponent=1)
            ref.seq = enc.seq
            frame = enc.encode(msg)
            assert frame == msg.pack(ref), msg.get_type()
            (decoded,) = DatagramParser().parse(frame)
            assert decoded.get_msgId() == msg_id
            seen[msg_id] += 1
    assert set(seen) == set(BUILDERS) and len(set(seen.values())) == 1


def test_builders_read_the_status_and_nothing_else():
    """A status taken earlier still builds the same messages after the vehicle has moved on."""
    states = _states("paper")
    for _ in range(3):
        v = next(states)
    status = v.status()
    before = {i: Encoder(3, 1).encode(b(status)) for i, b in BUILDERS.items()}
    next(states)  # the vehicle flies on: offboard, new setpoints, new readings
    assert {i: Encoder(3, 1).encode(b(status)) for i, b in BUILDERS.items()} == before
    now = v.status()
    assert Encoder(3, 1).encode(telemetry.sim_state(now)) != before[108]


def test_telemetry_reports_the_status_it_was_built_from():
    states = _states("paper")
    for _ in range(4):
        v = next(states)  # holding after the takeoff, noisy
    s = v.status()
    lp = telemetry.local_position_ned(s)
    assert (lp.x, lp.y, lp.z) == s.readings.pos_ned_m.values
    assert lp.time_boot_ms == int(s.readings.pos_ned_m.t_s * 1e3 + 1e-6)
    truth = telemetry.odometry_truth(s)
    assert (truth.x, truth.y, truth.z) == s.truth.state.pos_ned_m  # ground truth, never noised
    gp = telemetry.global_position_int(s)
    lat = s.home.lat_deg + math.degrees(s.readings.pos_ned_m.values[0] / 6378137.0)
    assert gp.lat == round(lat * 1e7) and gp.relative_alt == round(-s.readings.pos_ned_m.values[2] * 1000)
    hb = telemetry.heartbeat(s)
    assert hb.custom_mode == Mode.LOITER.custom_mode and hb.base_mode & 128 and hb.system_status == 4


def test_messages_due_on_both_links_carry_the_same_payload_and_each_links_own_sequence():
    from sitl.mav.server import MavServer

    af = load_airframe("paper")
    v = Vehicle(af, make_param_table(af), VehicleConfig())
    sent: list[tuple[str, bytes]] = []
    server = MavServer(v, 1, {"gcs": ("127.0.0.1", 14550), "offboard": ("127.0.0.1", 14540)},
                       lambda link, frames, addr: sent.extend((link, f) for f in frames), lambda: 0.0)
    for msg_id in BUILDERS:  # every message on both links at 250 Hz
        for link in server.links.values():
            assert link.streams.set_interval(msg_id, 4000, 0.0)
    server.tick()
    for _ in range(100):
        v.step()
        server.tick()
    parser = DatagramParser()
    frames: dict[str, list] = {"gcs": [], "offboard": []}
    for link, data in sent:
        (msg,) = parser.parse(data)
        frames[link].append(msg)
    payloads: dict[str, dict[int, list[bytes]]] = {"gcs": {}, "offboard": {}}
    for link, msgs in frames.items():
        for m in msgs:
            payloads[link].setdefault(m.get_msgId(), []).append(bytes(m.get_payload()))
    assert len(frames["gcs"]) == len(frames["offboard"]) > 25 * len(BUILDERS)
    assert payloads["gcs"] == payloads["offboard"]
    for msgs in frames.values():
        assert [m.get_seq() for m in msgs] == [k % 256 for k in range(len(msgs))]
