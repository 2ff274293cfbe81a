"""The offboard's fast packer is byte-identical to pymavlink's pack (every tick's messages)."""

from __future__ import annotations

import random

from pymavlink.dialects.v20 import common as mavlink

from offboard import messages as msgs
from offboard.link import MavCodec


def test_fast_packed_setpoints_are_byte_identical_to_pymavlink() -> None:
    rng = random.Random(3)
    codec = MavCodec()
    codec.set_identity(7)
    ref = mavlink.MAVLink(None, srcSystem=7, srcComponent=codec.mav.srcComponent)
    for i in range(600):
        t = i * 0.004
        kind = i % 4
        ctl = [0.0, 0.0, 0.0, 0.0] if i % 11 == 0 else [rng.uniform(-1, 1) for _ in range(3)] + [rng.random()]
        q = [1.0, 0.0, 0.0, 0.0] if i % 13 == 0 else [rng.uniform(-1, 1) for _ in range(4)]
        pos, vel, acc = ([rng.uniform(-3, 3) for _ in range(3)] for _ in range(3))
        ns = 0 if i % 17 == 0 else rng.randrange(1, 2**62)  # (tc1 = 1, ts1 = 0: the payload trimmed to one byte)
        def build(mav, kind=kind, t=t, ctl=ctl, q=q, pos=pos, vel=vel, acc=acc, rates=i % 2, ns=ns):
            if kind == 0:
                return msgs.actuator_target(mav, 8, t, ctl)
            if kind == 1:
                return msgs.attitude_target(mav, 8, t, q, ctl[3], ctl[:3] if rates else None)
            if kind == 2:
                return msgs.position_target(mav, 8, t, pos, vel, acc, ctl[0])
            return msgs.timesync_reply(mav, ns, ns)

        fast = codec.encode(build(codec.mav))
        slow = build(ref).pack(ref)
        ref.seq = (ref.seq + 1) % 256
        assert fast == slow, (i, kind)
        assert codec.decode(fast)[0].get_type() == build(ref).get_type()
