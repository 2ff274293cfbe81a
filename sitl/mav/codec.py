"""pymavlink's generated ``MAVLink`` object used as a sans-IO codec.

One :class:`Encoder` per link (its own sequence numbers) and one :class:`DatagramParser` per peer. A UDP
datagram carries whole frames, so the parser discards whatever a datagram leaves unfinished: a truncated
frame never swallows the next good one. Garbage, bad CRCs and unknown message ids are counted, never raised.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

log = logging.getLogger(__name__)

MAV = mavlink  # the dialect module: enums and message classes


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
    import struct

    from pymavlink.generator.mavcrc import x25crc

    body = payload.rstrip(b"\x00") or payload[:1]
    header = struct.pack("<BBBBBBBHB", 0xFD, len(body), 0, 0, codec.seq, codec.srcSystem, codec.srcComponent,
                         msg_id & 0xFFFF, msg_id >> 16)
    crc = x25crc(header[1:] + body)
    crc.accumulate(bytes([crc_extra]))
    codec.seq = (codec.seq + 1) % 256
    return header + body + struct.pack("<H", crc.crc)


def protocol_version_frame(codec: mavlink.MAVLink) -> bytes:
    """PROTOCOL_VERSION (300): MAVLink 2.0 supported (version 200, min 100, max 200), no hashes."""
    import struct

    return pack_raw(codec, 300, 217, struct.pack("<HHH8s8s", 200, 100, 200, b"\x00" * 8, b"\x00" * 8))
