"""The lockstep reply fast path accepts exactly the peer's valid TIMESYNC reply to the awaited tick."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from sitl.airframe import load_airframe
from sitl.clock import LockstepClock
from sitl.runner import LinkPorts, VehicleRunner
from sitl.vehicle import Vehicle
from sitl.vehicle_params import make_param_table

PEER = ("127.0.0.1", 14541)


def _runner() -> VehicleRunner:
    af = load_airframe("paper")
    r = VehicleRunner(Vehicle(af, make_param_table(af)), 1, LinkPorts.for_instance(1), lockstep=True)
    r.clock = LockstepClock(1.0)
    assert r.register_peer(PEER, 4000)
    r._awaited_ns = 8_000_000
    return r


def _reply(tc1: int, ts1: int) -> bytes:
    codec = mavlink.MAVLink(None, srcSystem=2, srcComponent=191)
    return codec.timesync_encode(tc1, ts1).pack(codec)


def test_valid_reply_grants_the_next_tick():
    r = _runner()
    assert r.fast_lockstep_reply("offboard", PEER, _reply(8_000_001, 8_000_000))
    assert r.clock.granted_until_s == 0.008 + 0.004
    assert r._awaited_ns is None


def test_wrong_stamp_sender_link_request_or_crc_is_left_to_the_general_path():
    r = _runner()
    assert not r.fast_lockstep_reply("offboard", PEER, _reply(1, 4_000_000))  # not the awaited tick
    assert not r.fast_lockstep_reply("offboard", ("127.0.0.1", 9), _reply(1, 8_000_000))  # not the peer
    assert not r.fast_lockstep_reply("gcs", PEER, _reply(1, 8_000_000))
    assert not r.fast_lockstep_reply("offboard", PEER, _reply(0, 8_000_000))  # a request, not a reply
    bad = bytearray(_reply(8_000_001, 8_000_000))
    bad[-1] ^= 0xFF
    assert not r.fast_lockstep_reply("offboard", PEER, bytes(bad))
    assert not r.fast_lockstep_reply("offboard", PEER, _reply(8_000_001, 8_000_000) * 2)  # two frames
    assert r.clock.granted_until_s == 0.0 and r._awaited_ns == 8_000_000


def test_tick_request_is_pymavlinks_timesync_frame():
    r = _runner()
    for _ in range(300):  # past a sequence wrap
        r.vehicle.step()
    codec = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    link = r.server.links["offboard"]
    for _ in range(300):
        codec.seq = link.codec.seq
        target = r._request_tick()
        assert r._awaited_ns == round(r.vehicle.t_s * 1e9) and target == r.vehicle.t_s + r.tick_s
        ((key, frames),) = r._outbox.items()
        assert key == ("offboard", PEER)
        assert frames == [codec.timesync_encode(0, r._awaited_ns).pack(codec)]
        r._outbox.clear()
        r.vehicle.step()
