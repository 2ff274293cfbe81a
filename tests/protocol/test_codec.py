"""The codec: the fast packer is byte-identical to pymavlink's encoder for every message of the dialect; CRC extras
derived from the definitions are pymavlink's; a signing link takes pymavlink's own path."""

from __future__ import annotations

import math
import random

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl.mav.codec import (
    FAST_PACKERS,
    DatagramParser,
    Encoder,
    FastPacker,
    ProtocolVersionMessage,
    crc_extra,
    record,
    wire_fields,
)

SPECIAL = [0.0, -0.0, 1.0, -1.5, 1e-30, 3.4e38, math.nan, math.inf, -math.inf]
CLASSES = sorted(mavlink.mavlink_map.values(), key=lambda c: c.id)


def _value(ftype: str, rng: random.Random) -> float | int:
    if ftype in ("float", "double"):
        return rng.choice(SPECIAL + [rng.uniform(-10, 10)] * 4)
    bits = int("".join(c for c in ftype if c.isdigit()))
    if rng.random() < 0.4:
        return 0  # zeros, often trailing: MAVLink 2 trims them
    lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if ftype.startswith("int") else (0, (1 << bits) - 1)
    return rng.randint(lo, hi)


def _random_message(cls: type, rng: random.Random) -> mavlink.MAVLink_message:
    """An instance of ``cls`` built with keyword fields: every kind of number, char[] text, arrays of their length."""
    kwargs = {}
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        n = cls.array_lengths[cls.ordered_fieldnames.index(name)]
        if ftype == "char":
            kwargs[name] = bytes(rng.choice(b"ABCxyz09_") for _ in range(rng.randint(0, max(1, n))))
        elif n:
            kwargs[name] = [_value(ftype, rng) for _ in range(n)]
        else:
            kwargs[name] = _value(ftype, rng)
    return cls(**kwargs)


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.msgname)
def test_fast_packer_frames_are_pymavlinks_for_every_message(cls):
    rng = random.Random(cls.id)
    for _ in range(25):
        msg = _random_message(cls, rng)
        ref = mavlink.MAVLink(None, srcSystem=rng.randint(0, 255), srcComponent=rng.randint(0, 255))
        ref.seq = rng.randint(0, 255)
        assert FAST_PACKERS[cls].frame(msg, ref) == msg.pack(ref), cls.msgname


def test_all_zero_payload_keeps_one_byte_and_parses_back():
    msg = mavlink.MAVLink_actuator_output_status_message(time_usec=0, active=0, actuator=[0.0] * 32)
    ref = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = FastPacker(type(msg)).frame(msg, ref)
    assert frame == msg.pack(ref) and frame[1] == 1
    (back,) = DatagramParser().parse(frame)
    assert back.actuator == [0.0] * 32


def test_encoder_advances_its_sequence_and_a_signing_link_takes_pymavlinks_path():
    enc = Encoder(3, 1)
    enc.mav.seq = 254
    hb = mavlink.MAVLink_heartbeat_message(type=2, autopilot=12, base_mode=1, custom_mode=0, system_status=3,
                                           mavlink_version=3)
    frames = [enc.encode(hb) for _ in range(3)]
    assert [f[4] for f in frames] == [254, 255, 0] and enc.seq == 1
    signing = Encoder(3, 1)
    signing.mav.signing.secret_key = bytes(range(32))
    signing.mav.signing.sign_outgoing = True
    signed = signing.encode(hb)
    assert signed[2] & 1 and len(signed) == len(frames[0]) + 13  # incompat flag SIGNED and a 13-byte signature


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.msgname)
def test_crc_extra_from_the_definition_is_pymavlinks(cls):
    assert crc_extra(cls.msgname, wire_fields(cls)) == cls.crc_extra


def test_protocol_version_is_packed_by_pymavlink_with_its_published_crc_extra():
    assert ProtocolVersionMessage.crc_extra == 217  # mavlink.io's common.xml
    msg = ProtocolVersionMessage(version=200, min_version=100, max_version=200, spec_version_hash=[1] * 8,
                                 library_version_hash=[0] * 8)
    ref = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = msg.pack(ref)
    assert frame == FAST_PACKERS[ProtocolVersionMessage].frame(msg, ref)
    assert frame[7:10] == (300).to_bytes(3, "little") and frame[1] == 14  # 6 + 8 bytes, the zero hash trimmed


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.msgname)
def test_a_record_is_its_message_and_is_packed_as_pymavlink_packs_it(cls):
    """A record built with a message's keyword fields (extension fields left to their defaults half the time) is
    that message: its pymavlink object has the same attributes, and the encoder's frame is pymavlink's."""
    rng = random.Random(cls.id + 1000)
    rec_cls = record(cls)
    n_ext = len(cls.__init__.__defaults__ or ())
    for k in range(10):
        msg = _random_message(cls, rng)
        names = cls.fieldnames[:len(cls.fieldnames) - n_ext] if k % 2 and n_ext else cls.fieldnames
        kwargs = {n: getattr(msg, f"_{n}_raw", getattr(msg, n)) for n in names}
        rec = rec_cls(**kwargs)
        ref = cls(**kwargs)
        assert rec.get_type() == cls.msgname and rec.get_msgId() == cls.id
        got, want = dict(vars(rec.message())), dict(vars(ref))
        assert vars(got.pop("_header")) == vars(want.pop("_header")) and got == want
        enc = Encoder(rng.randint(0, 255), rng.randint(0, 255))
        enc.mav.seq = rng.randint(0, 255)
        mav = mavlink.MAVLink(None, srcSystem=enc.mav.srcSystem, srcComponent=enc.mav.srcComponent)
        mav.seq = enc.seq
        assert enc.encode(rec) == ref.pack(mav), cls.msgname
