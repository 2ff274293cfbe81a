"""The lockstep handshake as a sans-IO state machine: real MAVLink messages in, time injected, no sockets."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl.mav.codec import Encoder
from sitl.mav.links import Command, Link, Peer, StreamTable
from sitl.mav.lockstep import RESEND_S, Lockstep, WaitKind

PEER = ("127.0.0.1", 14541)
OTHER = ("127.0.0.1", 9999)


class Clocks:
    def __init__(self) -> None:
        self.wall = 50.0
        self.sim = 0.0
        self.texts: list[str] = []


def _link(name: str) -> Link:
    return Link(name, ("127.0.0.1", 14540), StreamTable({}, set()), Encoder(1, 1))


def _lockstep(enabled: bool = True) -> tuple[Lockstep, Clocks, dict[str, Link]]:
    c = Clocks()
    ls = Lockstep(enabled, lambda: c.sim, lambda: c.wall, lambda sev, text: c.texts.append(text))
    ls.start()
    return ls, c, {"offboard": _link("offboard"), "gcs": _link("gcs")}


def _register(ls: Lockstep, link: Link, addr=PEER, interval_us: float = 4000.0) -> int:
    return ls.set_interval(Command(511, (111.0, interval_us, 0, 0, 0, 0, 0), None, link, Peer(addr, 0.0)),
                           interval_us).result


def _reply(ls: Lockstep, link: Link, ts1: int, tc1: int | None = None, addr=PEER) -> list:
    msg = mavlink.MAVLink_timesync_message(tc1=ts1 + 1 if tc1 is None else tc1, ts1=ts1)
    return ls.on_timesync(link, Peer(addr, 0.0), msg)


def test_registration_needs_lockstep_the_offboard_link_and_a_sane_tick():
    ls, c, links = _lockstep(enabled=False)
    assert _register(ls, links["offboard"]) == mavlink.MAV_RESULT_DENIED
    ls, c, links = _lockstep()
    assert _register(ls, links["gcs"]) == mavlink.MAV_RESULT_DENIED
    assert _register(ls, links["offboard"], interval_us=500) == mavlink.MAV_RESULT_DENIED
    assert ls.peer is None and len(c.texts) == 2 and "--lockstep" in c.texts[0]
    assert _register(ls, links["offboard"], interval_us=2500.4) == mavlink.MAV_RESULT_ACCEPTED
    assert ls.peer == PEER and ls.tick_s == pytest.approx(0.0025)


def test_time_is_held_for_a_peer_then_runs_in_real_time():
    ls, c, _ = _lockstep()
    assert ls.holding()
    w = ls.next_wait(0.004)
    assert w.kind is WaitKind.GRANT and w.until_wall_s == pytest.approx(60.0)  # WAIT_S = 10 s from start
    c.wall = 60.5
    assert not ls.holding()
    w = ls.next_wait(0.004)
    assert w.kind is WaitKind.REAL_TIME and w.reanchor_at_s == 0.0 and ls.in_fallback
    ls.advanced(0.004)
    assert math.isnan(ls.next_wait(0.008).reanchor_at_s)  # still the same real-time run


def test_each_reply_to_the_awaited_request_grants_exactly_one_tick():
    ls, c, links = _lockstep()
    off = links["offboard"]
    assert _register(ls, off) == mavlink.MAV_RESULT_ACCEPTED
    for k in range(5):
        msg, target = ls.request(c.sim)
        assert (msg.tc1, msg.ts1) == (0, round(c.sim * 1e9)) and target == pytest.approx(c.sim + 0.004)
        ours = Encoder(1, 1)
        ours.mav.seq = k
        ref = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        ref.seq = k
        assert ours.encode(msg) == ref.timesync_encode(0, msg.ts1).pack(ref)  # the frame pymavlink sends
        assert ls.next_wait(target).kind is WaitKind.GRANT
        # Not a grant: a stale stamp, another sender, the other link, a request (tc1 = 0).
        assert _reply(ls, off, msg.ts1 - 4_000_000) == []
        _reply(ls, off, msg.ts1, addr=OTHER)
        _reply(ls, links["gcs"], msg.ts1)
        answer = _reply(ls, off, msg.ts1, tc1=0)
        assert ls.next_wait(target).kind is WaitKind.GRANT
        assert answer[0].msg.tc1 == round(c.sim * 1e9) and answer[0].to == PEER  # a request is answered
        _reply(ls, off, msg.ts1)
        assert ls.next_wait(target).kind is WaitKind.ADVANCE
        _reply(ls, off, msg.ts1)  # a duplicate reply grants nothing more
        assert ls.granted_until_s == pytest.approx(target)
        ls.advanced(target)
        c.sim = target
        c.wall += 0.001


def test_without_replies_it_falls_back_to_real_time_and_a_reply_hands_the_clock_back():
    ls, c, links = _lockstep()
    off = links["offboard"]
    _register(ls, off)
    msg, target = ls.request(0.0)
    _reply(ls, off, msg.ts1)
    ls.advanced(target)
    msg, target2 = ls.request(target)
    c.wall += 0.5 * ls.timeout_s
    w = ls.next_wait(target2)
    assert w.kind is WaitKind.GRANT and w.until_wall_s < c.wall  # the request is overdue: send it again now
    assert ls.resend() is not None
    w = ls.next_wait(target2)
    assert w.kind is WaitKind.GRANT and w.until_wall_s == pytest.approx(c.wall + RESEND_S)  # (before the time-out)
    c.wall += 0.4 * ls.timeout_s
    while ls.resend() is not None:  # a peer that never answers: re-sent every RESEND_S, to the time-out
        pass
    w = ls.next_wait(target2)
    assert w.kind is WaitKind.GRANT and w.until_wall_s == pytest.approx(min(c.wall + RESEND_S, 50.0 + ls.timeout_s))
    assert ls.peer_active()
    c.wall += 0.2 * ls.timeout_s  # (1.1 time-outs since the last reply)
    w = ls.next_wait(target2)
    assert w.kind is WaitKind.REAL_TIME and w.reanchor_at_s == pytest.approx(target) and ls.in_fallback
    assert not ls.peer_active()
    ls.advanced(target2)
    msg, target3 = ls.request(target2)  # the vehicle keeps asking while it runs in real time
    _reply(ls, off, msg.ts1)
    assert ls.next_wait(target3).kind is WaitKind.ADVANCE and ls.peer_active()
    msg, target4 = ls.request(target3)
    assert ls.next_wait(target4).kind is WaitKind.GRANT and not ls.in_fallback  # lockstep again


def test_a_new_registration_makes_its_sender_the_peer():
    ls, c, links = _lockstep()
    off = links["offboard"]
    _register(ls, off)
    _register(ls, off, addr=OTHER, interval_us=10000)
    assert ls.peer == OTHER and ls.tick_s == pytest.approx(0.01)
    msg, target = ls.request(0.0)
    _reply(ls, off, msg.ts1)  # from the old peer: ignored
    assert ls.next_wait(target).kind is WaitKind.GRANT
    _reply(ls, off, msg.ts1, addr=OTHER)
    assert ls.next_wait(target).kind is WaitKind.ADVANCE


def test_an_unanswered_tick_request_goes_out_again_after_resend_s():
    ls, c, links = _lockstep()
    assert _register(ls, links["offboard"]) == mavlink.MAV_RESULT_ACCEPTED
    _reply(ls, links["offboard"], 0)  # the first reply: the clock is the peer's
    msg, target = ls.request(0.004)
    assert ls.resend() is None  # just sent
    w = ls.next_wait(target)
    assert w.kind is WaitKind.GRANT and w.until_wall_s == pytest.approx(c.wall + RESEND_S)  # wakes to re-send
    c.wall += RESEND_S
    again = ls.resend()
    assert again is not None and (again.tc1, again.ts1) == (0, msg.ts1) and ls.resends == 1
    assert ls.resend() is None  # not again until another RESEND_S
    _reply(ls, links["offboard"], msg.ts1)  # the answer to either copy
    assert ls.next_wait(target).kind is WaitKind.ADVANCE
    ls.advanced(target)
    assert ls.resend() is None  # nothing awaited any more
    c.wall += 10 * RESEND_S
    assert ls.resend() is None


def test_a_lost_request_at_the_registration_is_sent_again_before_the_hold_ends():
    ls, c, links = _lockstep()
    _register(ls, links["offboard"])
    msg, target = ls.request(0.0)
    w = ls.next_wait(target)
    assert w.kind is WaitKind.GRANT and w.until_wall_s == pytest.approx(c.wall + RESEND_S)
