"""Hostile MAVLink input for the fuzz tests: every kind a link may receive, from a seeded generator.

:class:`HostileInput` draws one datagram at a time from these kinds (each equally likely):

* ``bytes``: random bytes, 0..300 long;
* ``truncated``: a valid MAVLink 2 frame cut short at a random point;
* ``bad_crc``: a valid frame with one of its two CRC bytes changed;
* ``mavlink1``: a valid MAVLink 1 frame (magic 0xFE) of a message MAVLink 1 can carry;
* ``random_fields``: a valid MAVLink 2 frame of a random message id of the dialect, every field drawn from
  hostile values (NaN, +-inf, huge, negative, zero, one, the type's extremes, random; strings of random bytes),
  targets our system or another one at random, from a random system / component id;
* ``flood``: 5..40 valid random-field frames back to back in one datagram;
* ``bit_flip``: a valid frame with one random bit flipped.

Set ``QUAD_FUZZ_INPUTS`` for a deeper run than the default suite's (e.g. 100000 per link).
"""

from __future__ import annotations

import math
import os
import random
import struct

from pymavlink.dialects.v20 import common as mavlink

KINDS = ("bytes", "truncated", "bad_crc", "mavlink1", "random_fields", "flood", "bit_flip")
#: inputs per link in the default suite; QUAD_FUZZ_INPUTS overrides it
DEFAULT_INPUTS = 2000

_INT_RANGES = {
    "int8_t": (-(2**7), 2**7 - 1), "uint8_t": (0, 2**8 - 1), "int16_t": (-(2**15), 2**15 - 1),
    "uint16_t": (0, 2**16 - 1), "int32_t": (-(2**31), 2**31 - 1), "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1), "uint64_t": (0, 2**64 - 1),
}  # fmt: skip
_FLOATS = (math.nan, math.inf, -math.inf, 3.0e38, -3.0e38, 1e-40, 0.0, -0.0, 1.0, -1.0, 0.5, 1e6, -1e6)
#: messages the MAVLink 1 encoder can carry (id < 256)
_V1_IDS = tuple(i for i in mavlink.mavlink_map if i < 256)


def fuzz_inputs() -> int:
    """Inputs per link for this run."""
    return int(os.environ.get("QUAD_FUZZ_INPUTS", DEFAULT_INPUTS))


class HostileInput:
    """Seeded hostile datagrams (module docstring).

    Args:
        seed: the generator's seed.
        our_sysid: the system id of the process under test (half the targeted messages aim at it).
    """

    def __init__(self, seed: int, our_sysid: int = 1) -> None:
        self.rng = random.Random(seed)
        self.our_sysid = our_sysid
        self.ids = tuple(mavlink.mavlink_map)
        self.counts = dict.fromkeys(KINDS, 0)

    # ------------------------------------------------------------------ values
    def _value(self, ftype: str):
        r = self.rng
        if ftype in ("float", "double"):
            return r.choice(_FLOATS) if r.random() < 0.6 else r.gauss(0.0, 1000.0)
        if ftype == "char":
            return bytes(r.getrandbits(8) for _ in range(r.randint(0, 16)))
        lo, hi = _INT_RANGES[ftype]
        return r.choice((lo, hi, 0, 1)) if r.random() < 0.5 else r.randint(lo, hi)

    def message(self, msg_id: int | None = None) -> mavlink.MAVLink_message:
        """A message of ``msg_id`` (random if None) with hostile field values."""
        r = self.rng
        cls = mavlink.mavlink_map[msg_id if msg_id is not None else r.choice(self.ids)]
        values = []
        array_len = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))  # (wire order)
        for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
            alen = array_len[name]
            if name == "target_system":
                values.append(self.our_sysid if r.random() < 0.5 else r.choice((0, 2, 255)))
            elif ftype == "char":
                values.append(self._value("char")[: alen or 1])
            elif alen:
                values.append([self._value(ftype) for _ in range(alen)])
            else:
                values.append(self._value(ftype))
        return cls(*values)

    def frame(self, v1: bool = False, msg_id: int | None = None) -> bytes:
        """One packed frame of a random-field message, from a random system / component."""
        r = self.rng
        mav = mavlink.MAVLink(None, srcSystem=r.randint(1, 255), srcComponent=r.randint(0, 255))
        mav.seq = r.randint(0, 255)
        if v1:
            mav.WIRE_PROTOCOL_VERSION = "1.0"
        for _ in range(50):
            try:
                return self.message(msg_id).pack(mav, force_mavlink1=v1)
            except (struct.error, OverflowError, ValueError, TypeError):  # a value pymavlink cannot pack: draw again
                continue
        raise RuntimeError(f"no packable message of id {msg_id} in 50 draws")

    # ------------------------------------------------------------------ datagrams
    def datagram(self) -> tuple[str, bytes]:
        """(kind, datagram)."""
        r = self.rng
        kind = r.choice(KINDS)
        self.counts[kind] += 1
        if kind == "bytes":
            return kind, bytes(r.getrandbits(8) for _ in range(r.randint(0, 300)))
        if kind == "truncated":
            f = self.frame()
            return kind, f[: r.randint(0, len(f) - 1)]
        if kind == "bad_crc":
            f = bytearray(self.frame())
            i = len(f) - 1 - r.randint(0, 1)
            f[i] ^= r.randint(1, 255)
            return kind, bytes(f)
        if kind == "mavlink1":
            return kind, self.frame(v1=True, msg_id=r.choice(_V1_IDS))
        if kind == "flood":
            return kind, b"".join(self.frame() for _ in range(r.randint(5, 40)))
        if kind == "bit_flip":
            f = bytearray(self.frame())
            f[r.randrange(len(f))] ^= 1 << r.randrange(8)
            return kind, bytes(f)
        return kind, self.frame()
