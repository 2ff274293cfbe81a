"""The vehicle's datagram parser (sitl.mav.codec.DatagramParser, pymavlink's parser per datagram): every datagram
decodes on its own, exactly as a fresh pymavlink parser decodes it; garbage, bad CRCs, truncated frames and
unknown ids are counted, never raised, and never swallow a later good frame. The lockstep's fast path,
read_timesync, takes only a datagram of one unsigned TIMESYNC and reads it as pymavlink does."""

from __future__ import annotations

import math
import struct

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from sitl.mav import codec as codec_mod
from sitl.mav.codec import DatagramParser, read_timesync


def _canon(x: object) -> object:
    """A comparable form of a message's attributes (NaN-aware: floats by their bits)."""
    if isinstance(x, float):
        return ("f", struct.pack("<d", x))
    if isinstance(x, list | tuple):
        return tuple(_canon(v) for v in x)
    if isinstance(x, bytearray | bytes):
        return (type(x).__name__, bytes(x))
    if isinstance(x, mavlink.MAVLink_header):
        return ("header", _canon(sorted(vars(x).items())))
    return x


def _same(a: mavlink.MAVLink_message, b: mavlink.MAVLink_message) -> bool:
    return type(a) is type(b) and _canon(sorted(vars(a).items())) == _canon(sorted(vars(b).items()))


def _pymavlink(data: bytes) -> list:
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    return [m for m in parser.parse_buffer(data) or []  # what a client can use: not bad data, not unknown ids
            if not isinstance(m, mavlink.MAVLink_bad_data | mavlink.MAVLink_unknown)]


def _oversized_frame() -> bytes:
    """A TIMESYNC carrying two bytes more than this dialect knows (a newer extension): pymavlink ignores them."""
    payload = struct.pack("<qqBB", 5, 6, 7, 1) + b"\x09\x09"
    head = struct.pack("<BBBBBBHB", len(payload), 0, 0, 3, 1, 191, 111, 0)
    return b"\xfd" + head + payload + struct.pack("<H", codec_mod.crc16(head + payload + bytes([34])))


def _with_crc(frame: bytes, incompat: int) -> bytes:
    """``frame`` (a TIMESYNC) with other incompat_flags and its CRC made right again."""
    out = bytearray(frame)
    out[2] = incompat
    out[-2:] = codec_mod.crc16(bytes(out[1:-2]) + bytes([34])).to_bytes(2, "little")
    return bytes(out)


def _zoo() -> list[bytes]:
    """Datagrams the fast path must leave to the general parser, and some it takes."""
    c = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    act = c.set_actuator_control_target_encode(1, 0, 7, 1, [0.1, 0, 0, 0.4, 0, 0, 0, 0]).pack(c)
    ts = c.timesync_encode(5, 4).pack(c)
    hb = c.heartbeat_encode(6, 8, 0, 0, 0).pack(c)
    bad_crc = bytearray(act)
    bad_crc[-1] ^= 0x5A
    v1 = c.timesync_encode(5, 4).pack(c, force_mavlink1=True)
    signed = _with_crc(ts, incompat=1)  # "signed" without a signature: the general parser decides
    unknown_incompat = _with_crc(ts, incompat=2)
    unknown_id = bytearray(ts)
    unknown_id[7:10] = (0x39, 0x30, 0)  # 12345
    return [act + ts, act, ts, act + hb, hb + ts, bytes(bad_crc) + ts, act + bytes(bad_crc), act[:-1] + ts,
            (act + ts)[:-3], b"\x00garbage" + act, act + b"\x00", b"", b"\xfd", bytes(signed), bytes(unknown_incompat),
            bytes(unknown_id), ts + bytes(unknown_id), v1, act + v1, act + act + ts, _oversized_frame(),
            c.set_attitude_target_encode(1, 7, 1, 7, [1, 0, 0, 0], 0, 0, 0, math.nan).pack(c),
            c.set_position_target_local_ned_encode(1, 9, 1, 6, 2552, math.inf, 0, -2, 0, 0, 0, 0, 0, 0, 0, 0).pack(c),
            c.param_set_encode(1, 1, b"MPC_XY_VEL_MAX", 5.0, 9).pack(c)
            + c.param_request_read_encode(1, 1, b"", 3).pack(c),
            c.statustext_encode(4, b"a text", 7, 2).pack(c) + ts]


def test_every_datagram_decodes_as_a_fresh_pymavlink_parser_decodes_it():
    parser = DatagramParser()
    total = 0
    for data in _zoo():
        got = parser.parse(data)
        expected = _pymavlink(data)
        assert len(got) == len(expected) and all(_same(a, b) for a, b in zip(got, expected, strict=True))
        total += len(got)
    s = parser.stats
    assert s.messages == total and s.datagrams == len(_zoo())
    assert s.bad_data > 0 and s.truncated > 0 and s.unknown_ids > 0


def test_a_truncated_frame_never_swallows_the_next_datagram():
    c = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    good = c.timesync_encode(5, 4).pack(c)
    parser = DatagramParser()
    assert parser.parse(good[:-3]) == [] and parser.stats.truncated == 1
    (msg,) = parser.parse(good)
    assert (msg.tc1, msg.ts1) == (5, 4)


def _everything(data: bytes) -> list:
    """Everything a fresh robust pymavlink parser makes of ``data``, bad data and unknown ids included."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    out = list(parser.parse_buffer(data) or [])
    if len(parser.buf) - parser.buf_index:
        out.append("unfinished")
    return out


def _read_as_pymavlink_reads(data: bytes) -> bool:
    """read_timesync(data) is None, or pymavlink makes exactly that one TIMESYNC of the datagram (sender, fields)
    and nothing else; True when it took the datagram."""
    frame = read_timesync(data)
    if frame is None:
        return False
    (msg,) = _everything(data)
    assert msg.get_type() == "TIMESYNC" and not msg._signed
    assert (frame.src_system, frame.src_component, frame.msg.tc1, frame.msg.ts1) == (
        msg.get_srcSystem(), msg.get_srcComponent(), msg.tc1, msg.ts1)
    return True


def test_read_timesync_takes_only_a_datagram_of_one_unsigned_timesync_and_reads_it_as_pymavlink():
    c = mavlink.MAVLink(None, srcSystem=3, srcComponent=191)
    singles = [c.timesync_encode(tc1, ts1).pack(c) for tc1, ts1 in
               ((5, 4), (0, 4_000_000), (1, 0), (0, 0), (-1, 2**63 - 1), (2**62, -(2**63)))]
    assert all(_read_as_pymavlink_reads(d) for d in singles)  # every payload length, zeros trimmed or not
    ts = singles[0]
    signed = mavlink.MAVLink(None, srcSystem=3, srcComponent=191)
    signed.signing.secret_key, signed.signing.sign_outgoing = bytes(32), True
    refused = [ts + ts, ts[:-1], ts + b"\x00", ts[:-1] + bytes([ts[-1] ^ 1]), _oversized_frame(),
               _with_crc(ts, incompat=1), _with_crc(ts, incompat=2),
               c.timesync_encode(5, 4).pack(c, force_mavlink1=True),
               c.heartbeat_encode(6, 8, 0, 0, 0).pack(c), c.timesync_encode(5, 4).pack(signed)]
    assert [read_timesync(d) for d in refused] == [None] * len(refused)
    assert sum(_read_as_pymavlink_reads(d) for d in _zoo()) == 1  # the zoo's lone TIMESYNC


@settings(max_examples=300, deadline=None)
@given(tc1=st.integers(-(2**63), 2**63 - 1), ts1=st.integers(-(2**63), 2**63 - 1),
       sysid=st.integers(0, 255), compid=st.integers(0, 255), seq=st.integers(0, 255),
       flip=st.none() | st.tuples(st.integers(0, 40), st.integers(1, 255)))  # fmt: skip
def test_read_timesync_agrees_with_pymavlink_on_any_timesync_and_any_corruption_of_it(tc1, ts1, sysid, compid,
                                                                                       seq, flip):
    c = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    c.seq = seq
    data = bytearray(c.timesync_encode(tc1, ts1).pack(c))
    if flip is not None and flip[0] < len(data):
        data[flip[0]] ^= flip[1]  # any byte of the frame changed: header, payload or CRC
    took = _read_as_pymavlink_reads(bytes(data))
    assert took or flip is not None  # an intact one is always taken
