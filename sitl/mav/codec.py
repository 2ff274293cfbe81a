"""pymavlink's generated ``MAVLink`` object used as a sans-IO codec.

One :class:`Encoder` per link (its own sequence numbers) and one :class:`DatagramParser` per peer. A UDP
datagram carries whole frames, so the parser discards whatever a datagram leaves unfinished: a truncated
frame never swallows the next good one. Garbage, bad CRCs and unknown message ids are counted, never raised.
"""

from __future__ import annotations

import logging
import struct
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

log = logging.getLogger(__name__)

MAV = mavlink  # the dialect module: enums and message classes


try:  # pymavlink's own dependency; pure-Python fallback below
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover - fastcrc ships with pymavlink
    _mcrf4xx = None


def crc16(data: bytes) -> int:
    """MAVLink's CRC-16/MCRF4XX of ``data`` (initial value 0xFFFF)."""
    if _mcrf4xx is not None:
        return _mcrf4xx(data, 0xFFFF)
    from pymavlink.generator.mavcrc import x25crc

    return x25crc(data).crc


def new_codec(sysid: int = 0, compid: int = 0) -> mavlink.MAVLink:
    """A MAVLink 2 codec object with robust parsing (bad data becomes MAVLink_bad_data)."""
    codec = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    codec.robust_parsing = True
    return codec


@dataclass
class ParseStats:
    """Counters of one parser."""

    messages: int = 0
    bad_data: int = 0
    unknown_ids: int = 0
    datagrams: int = 0
    truncated: int = 0


@dataclass
class DatagramParser:
    """Turns datagrams into messages; never raises."""

    codec: mavlink.MAVLink = field(default_factory=new_codec)
    stats: ParseStats = field(default_factory=ParseStats)

    def parse(self, data: bytes) -> list[mavlink.MAVLink_message]:
        """Messages decoded from one datagram (bad frames counted and dropped)."""
        self.stats.datagrams += 1
        out: list[mavlink.MAVLink_message] = []
        try:
            msgs = self.codec.parse_buffer(data) or []
        except Exception as exc:  # pymavlink can raise on pathological input even when robust
            log.debug("parser error: %s", exc)
            msgs = []
            self.stats.bad_data += 1
        for msg in msgs:
            if isinstance(msg, mavlink.MAVLink_bad_data):
                if "unknown MAVLink message ID" in str(getattr(msg, "reason", "")):
                    self.stats.unknown_ids += 1
                else:
                    self.stats.bad_data += 1
                continue
            if msg.get_type() == "UNKNOWN" or msg.get_msgId() < 0:
                self.stats.unknown_ids += 1
                continue
            out.append(msg)
        if len(self.codec.buf) - self.codec.buf_index > 0:
            self.stats.truncated += 1
        # A datagram holds whole frames: drop any unfinished remainder.
        self.codec.buf = bytearray()
        self.codec.buf_index = 0
        self.codec.expected_length = mavlink.HEADER_LEN_V1 + 2
        self.codec.have_prefix_error = False
        self.stats.messages += len(out)
        return out


def pack_raw(codec: mavlink.MAVLink, msg_id: int, crc_extra: int, payload: bytes) -> bytes:
    """Pack a MAVLink 2 frame for a message the dialect lacks (e.g. PROTOCOL_VERSION 300).

    Uses and advances ``codec``'s sequence number and identity; trailing zero bytes are trimmed as
    MAVLink 2 requires.
    """
    body = payload.rstrip(b"\x00") or payload[:1]
    header = struct.pack("<BBBBBBBHB", 0xFD, len(body), 0, 0, codec.seq, codec.srcSystem, codec.srcComponent,
                         msg_id & 0xFFFF, msg_id >> 16)
    crc = crc16(header[1:] + body + bytes([crc_extra]))
    codec.seq = (codec.seq + 1) % 256
    return header + body + struct.pack("<H", crc)


def protocol_version_frame(codec: mavlink.MAVLink) -> bytes:
    """PROTOCOL_VERSION (300): MAVLink 2.0 supported (version 200, min 100, max 200), no hashes."""
    return pack_raw(codec, 300, 217, struct.pack("<HHH8s8s", 200, 100, 200, b"\x00" * 8, b"\x00" * 8))


class FastFrame:
    """Packs one scalar-field message type straight from values, byte-identical to pymavlink's ``pack``.

    pymavlink builds a message object, a header object and a bytearray per frame; the telemetry hot path
    (ATTITUDE and LOCAL_POSITION_NED at 250 Hz) packs with one precompiled struct instead.

    Args:
        msg_cls: the pymavlink message class (scalar fields only, no arrays).
    """

    _HEADER = struct.Struct("<BBBBBBBHB")

    def __init__(self, msg_cls: type) -> None:
        names = list(msg_cls.fieldnames)
        self.order = [names.index(n) for n in msg_cls.ordered_fieldnames]
        self.struct = msg_cls.unpacker
        if any(c.isdigit() for c in self.struct.format):
            raise ValueError(f"{msg_cls.__name__} has array fields: use pymavlink's encoder")
        self.crc_extra = bytes([msg_cls.crc_extra])
        self.msg_id = msg_cls.id

    def pack(self, codec: mavlink.MAVLink, *values: float) -> bytes:
        """A MAVLink 2 frame of ``values`` (definition order), using and advancing ``codec``'s sequence."""
        payload = self.struct.pack(*[values[i] for i in self.order])
        plen = len(payload)
        while plen > 1 and payload[plen - 1] == 0:
            plen -= 1
        msg_id = self.msg_id
        frame = self._HEADER.pack(0xFD, plen, 0, 0, codec.seq, codec.srcSystem, codec.srcComponent,
                                  msg_id & 0xFFFF, msg_id >> 16) + payload[:plen]
        crc = crc16(frame[1:] + self.crc_extra)
        codec.seq = (codec.seq + 1) % 256
        return frame + crc.to_bytes(2, "little")
