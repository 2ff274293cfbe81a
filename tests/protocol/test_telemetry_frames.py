"""Every telemetry builder packs exactly what pymavlink's encoder packs for the same values, in many vehicle
states (idle, climbing, noisy, offboard with unset setpoint fields, disarmed in the air)."""

from __future__ import annotations

import math
from collections import Counter

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl.airframe import load_airframe
from sitl.autopilot import AttitudeTarget, PositionTarget
from sitl.mav import telemetry
from sitl.mav.codec import FastFrame, new_codec, resequence
from sitl.mav.telemetry import BUILDERS
from sitl.vehicle import Mode, Vehicle, VehicleConfig
from sitl.vehicle_params import make_param_table

NAN3 = (math.nan, math.nan, math.nan)


@pytest.fixture
def checked(monkeypatch) -> Counter:
    """Make every FastFrame of the telemetry module also pack with pymavlink and compare; counts the checks."""
    counts: Counter = Counter()
    frames = [f for f in vars(telemetry).values() if isinstance(f, FastFrame)]
    for frame in frames:
        cls = mavlink.mavlink_map[frame.msg_id]

        def pack(codec: mavlink.MAVLink, *values: object, _frame=frame, _cls=cls) -> bytes:
            ref = mavlink.MAVLink(None, srcSystem=codec.srcSystem, srcComponent=codec.srcComponent)
            ref.seq = codec.seq
            expected = _cls(*values).pack(ref)
            ours = FastFrame.pack(_frame, codec, *values)
            assert ours == expected, _cls.msgname
            counts[_cls.msgname] += 1
            return ours

        monkeypatch.setattr(frame, "pack", pack)
    return counts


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
def test_every_builder_matches_pymavlink(checked, airframe):
    codec = new_codec(3, 1)
    codec.seq = 200
    for v in _states(airframe):
        for msg_id, build in BUILDERS.items():
            seq = codec.seq
            frame = build(v, codec)
            assert codec.seq == (seq + 1) % 256
            (decoded,) = new_codec().parse_buffer(frame)
            assert decoded.get_msgId() == msg_id
    assert set(checked) == {mavlink.mavlink_map[i].msgname for i in BUILDERS}  # every builder is a FastFrame


def test_a_frame_resequenced_for_another_link_is_what_that_link_would_build():
    """The server builds a message due on both links in one tick once, and re-stamps it for the second link."""
    first, second, fresh = new_codec(3, 1), new_codec(3, 1), new_codec(3, 1)
    first.seq = 17
    for v in _states("paper"):
        for build in BUILDERS.values():
            second.seq = fresh.seq = (second.seq + 101) % 256
            expected = build(v, fresh)
            assert resequence(build(v, first), second) == expected
            assert second.seq == fresh.seq


def test_resequence_refuses_signed_or_mavlink1_frames():
    codec = new_codec(1, 1)
    frame = bytearray(telemetry.attitude(next(_states("paper")), codec))
    frame[2] |= 1  # signed
    with pytest.raises(ValueError):
        resequence(bytes(frame), codec)
    with pytest.raises(ValueError):
        resequence(codec.heartbeat_encode(2, 12, 0, 0, 3, 3).pack(codec, force_mavlink1=True), codec)


def test_messages_due_on_both_links_carry_the_same_payload_and_each_links_own_sequence():
    from sitl.mav.server import MavServer

    af = load_airframe("paper")
    v = Vehicle(af, make_param_table(af), VehicleConfig())
    sent: list[tuple[str, bytes]] = []
    server = MavServer(v, 1, {"gcs": ("127.0.0.1", 14550), "offboard": ("127.0.0.1", 14540)},
                       lambda link, data, addr: sent.append((link, data)), lambda: 0.0)
    for msg_id in BUILDERS:  # every message on both links at 250 Hz
        for link in server.links.values():
            assert link.streams.set_interval(msg_id, 4000, 0.0)
    server.tick()
    for _ in range(100):
        v.step()
        server.tick()
    parser = new_codec()
    frames: dict[str, list] = {"gcs": [], "offboard": []}
    for link, data in sent:
        (msg,) = parser.parse_buffer(data)
        frames[link].append(msg)
    payloads: dict[str, dict[int, list[bytes]]] = {"gcs": {}, "offboard": {}}
    for link, msgs in frames.items():
        for m in msgs:
            payloads[link].setdefault(m.get_msgId(), []).append(bytes(m.get_payload()))
    assert len(frames["gcs"]) == len(frames["offboard"]) > 25 * len(BUILDERS)
    assert payloads["gcs"] == payloads["offboard"]
    for msgs in frames.values():
        assert [m.get_seq() for m in msgs] == [k % 256 for k in range(len(msgs))]
