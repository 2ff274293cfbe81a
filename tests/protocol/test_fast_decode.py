"""The per-tick fast decoder (sitl.mav.codec) gives exactly what pymavlink's parser gives, and leaves everything
else to it."""

from __future__ import annotations

import math
import random
import struct

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl.mav import codec as codec_mod
from sitl.mav.codec import FAST_DECODED, DatagramParser, FastDecoder, fast_decode

SPECIAL = [0.0, -0.0, 1.0, -1.5, 1e-30, 3.4e38, math.nan, math.inf, -math.inf]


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
    return parser.parse_buffer(data) or []


def _random_values(cls: type, rng: random.Random) -> list:
    """Arguments for ``cls``'s constructor (definition order): numbers of every kind, many zero (trimmed)."""
    values = []
    for name in cls.fieldnames:
        ftype = cls.fieldtypes[cls.fieldnames.index(name)]
        n = cls.array_lengths[cls.ordered_fieldnames.index(name)]

        def one(ftype: str = ftype) -> float | int:
            if ftype == "float":
                return rng.choice(SPECIAL + [rng.uniform(-10, 10)] * 4)
            bits = int("".join(c for c in ftype if c.isdigit()))
            if rng.random() < 0.4:
                return 0
            lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if ftype.startswith("int") else (0, (1 << bits) - 1)
            return rng.randint(lo, hi)

        values.append([one() for _ in range(n)] if n else one())
    return values


@pytest.mark.parametrize("msg_id", sorted(FAST_DECODED))
def test_decoded_messages_are_pymavlinks_objects(msg_id):
    cls = mavlink.mavlink_map[msg_id]
    rng = random.Random(msg_id)
    for k in range(300):
        sender = mavlink.MAVLink(None, srcSystem=rng.randint(0, 255), srcComponent=rng.randint(0, 255))
        sender.seq = rng.randint(0, 255)
        frame = cls(*_random_values(cls, rng)).pack(sender)
        if k % 5 == 0:  # a compat flag pymavlink accepts as it is
            frame = bytearray(frame)
            frame[3] = 1
            frame[-2:] = codec_mod.crc16(bytes(frame[1:-2]) + bytes([cls.crc_extra])).to_bytes(2, "little")
            frame = bytes(frame)
        (expected,) = _pymavlink(frame)
        (got,) = fast_decode(frame)
        assert _same(got, expected), (got, expected)
        assert got.get_srcSystem() == expected.get_srcSystem() and got.get_seq() == expected.get_seq()


def test_a_setpoint_and_timesync_datagram_decodes_both_in_order():
    c = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    data = (c.set_actuator_control_target_encode(4000, 0, 7, 1, [0.1, -0.2, 0.0, 0.4, 0, 0, 0, 0]).pack(c)
            + c.timesync_encode(8_000_001, 8_000_000).pack(c))
    got = fast_decode(data)
    expected = _pymavlink(data)
    assert [m.get_type() for m in got] == ["SET_ACTUATOR_CONTROL_TARGET", "TIMESYNC"]
    assert all(_same(a, b) for a, b in zip(got, expected, strict=True))


def _oversized_frame() -> bytes:
    """A TIMESYNC carrying two bytes more than this dialect knows (a newer extension): pymavlink ignores them."""
    payload = struct.pack("<qqBB", 5, 6, 7, 1) + b"\x09\x09"
    head = struct.pack("<BBBBBBHB", len(payload), 0, 0, 3, 1, 191, 111, 0)
    return b"\xfd" + head + payload + struct.pack("<H", codec_mod.crc16(head + payload + bytes([34])))


def test_payload_longer_than_the_dialects_decodes_like_pymavlink():
    data = _oversized_frame()
    (expected,) = _pymavlink(data)
    (got,) = fast_decode(data)
    assert _same(got, expected)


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
            c.set_position_target_local_ned_encode(1, 9, 1, 6, 2552, math.inf, 0, -2, 0, 0, 0, 0, 0, 0, 0, 0).pack(c)]


def test_fast_path_takes_only_whole_datagrams_of_intact_per_tick_frames():
    taken = [d for d in _zoo() if fast_decode(d) is not None]
    assert len(taken) == 7  # act+ts, act, ts, act+act+ts, the oversized TIMESYNC, the two NaN/inf setpoints


def test_parser_results_and_counters_are_the_general_paths(monkeypatch):
    fast = DatagramParser()
    fast_out = [fast.parse(d) for d in _zoo()]
    monkeypatch.setattr(codec_mod, "fast_decode", lambda data: None)
    general = DatagramParser()
    general_out = [general.parse(d) for d in _zoo()]
    assert fast.stats == general.stats
    assert fast.stats.bad_data > 0 and fast.stats.truncated > 0 and fast.stats.unknown_ids > 0
    for a, b in zip(fast_out, general_out, strict=True):
        assert len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    assert fast.mav.total_packets_received == general.mav.total_packets_received
    assert fast.mav.total_bytes_received == general.mav.total_bytes_received


def test_char_fields_are_not_supported():
    with pytest.raises(ValueError, match="char"):
        FastDecoder(mavlink.MAVLink_statustext_message)


PEER = ("127.0.0.1", 14541)


def _flight(fast: bool, monkeypatch: pytest.MonkeyPatch) -> tuple:
    """Lockstep ticks of the whole vehicle (sitl.core, in memory), each with the peer's datagram (setpoint +
    TIMESYNC reply, with bad setpoints, wrong targets and broken frames mixed in): everything the vehicle sent
    and logged, its states, counters and link statistics."""
    from sitl.airframe import load_airframe
    from sitl.core import VehicleCore
    from sitl.mav.lockstep import WaitKind
    from sitl.vehicle import Vehicle
    from sitl.vehicle_params import make_param_table

    decoded = [0]

    def counting(data: bytes) -> list | None:
        out = fast_decode(data) if fast else None
        decoded[0] += out is not None
        return out

    with monkeypatch.context() as m:
        m.setattr(codec_mod, "fast_decode", counting)
        af = load_airframe("paper")
        params = make_param_table(af, sysid=2, lockstep=True)
        params.set("SIM_POS_NOISE", 0.009)
        vehicle = Vehicle(af, params)
        core = VehicleCore(vehicle, 2, {"gcs": ("127.0.0.1", 14551), "offboard": PEER}, lockstep=True,
                           wall=lambda: 0.0)
        log: list[bytes] = []
        core.server.tap = log.append
        c = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)

        def deliver(data: bytes) -> None:
            core.receive("offboard", PEER, data)
            log.extend(b"sent" + d for _, _, d in core.datagrams())

        core.start()
        deliver(c.command_long_encode(2, 1, 511, 0, 111, 4000, 0, 0, 0, 0, 0).pack(c))
        deliver(c.set_actuator_control_target_encode(0, 0, 2, 1, [0, 0, 0, 0.5, 0, 0, 0, 0]).pack(c))
        deliver(c.command_long_encode(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(c))
        deliver(c.command_long_encode(2, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0).pack(c))
        zoo = _zoo()
        states = []
        for k in range(600):
            target = core.request_tick()
            log.extend(b"sent" + d for _, _, d in core.datagrams())
            t = vehicle.t_s
            awaited = core.lockstep.awaited_ns
            phase = k // 200
            if phase == 0:
                sp = c.set_actuator_control_target_encode(int(t * 1e6), k % 7 == 3, 2 if k % 11 else 9, 1,
                                                          [0.01 * math.sin(t), 0, math.nan if k % 13 == 5 else 0,
                                                           0.45, 0, 0, 0, 0])
            elif phase == 1:
                thrust = 1.2 if k % 17 == 1 else 0.45
                sp = c.set_attitude_target_encode(int(t * 1e3), 2, 1 if k % 9 else 3, 7,
                                                  [1.0, 0.02 * math.sin(t), 0.0, 0.0], 0, 0, 0, thrust)
            else:
                frame = 6 if k % 19 == 2 else (1, 7, 8, 9)[k % 4]
                sp = c.set_position_target_local_ned_encode(int(t * 1e3), 2, 1, frame, 3576, math.sin(t), 0, -2,
                                                            0, 0, 0, 0, 0, 0, 0.1, 0)
            data = sp.pack(c) + c.timesync_encode(max(1, awaited), awaited).pack(c)
            if k % 5 == 0:
                deliver(zoo[k // 5 % len(zoo)])
            deliver(data)
            assert core.lockstep.next_wait(target).kind is WaitKind.ADVANCE
            core.lockstep.advanced(target)
            core.advance_to(target)
            states.append((vehicle.t_s, tuple(vehicle.plant.x), vehicle.mode.name))
        stats = {n: (link.stats, [p.parser.stats for p in link.peers.values()])
                 for n, link in core.server.links.items()}
        assert decoded[0] >= (550 if fast else 0)
        return log, states, vehicle.counters, stats


def test_a_lockstep_flight_is_byte_for_byte_the_general_paths(monkeypatch):
    fast = _flight(True, monkeypatch)
    general = _flight(False, monkeypatch)
    assert fast[2].setpoints_rejected > 50 and fast[2].setpoints_accepted > 300
    assert fast[3]["offboard"][0].wrong_target > 10
    for a, b in zip(fast, general, strict=True):
        assert a == b
