"""The vehicle's one MAVLink codec: everything that turns bytes into messages and back.

pymavlink's generated dialect is the codec: its message classes (built with keyword fields) are the messages,
its ``MAVLink`` object carries a link's identity and sequence numbers, its parser decodes. This module adds
only what a UDP vehicle needs around it, all derived from pymavlink's own message metadata (field order and
types, array lengths, CRC extra, message ids):

* :class:`Encoder` (one per link): ``encode(msg)`` -> one MAVLink 2 frame, advancing the link's sequence.
* :class:`DatagramParser` (one per peer): ``parse(datagram)`` -> messages. A UDP datagram carries whole frames,
  so whatever a datagram leaves unfinished is discarded: a truncated frame never swallows the next good one.
  Garbage, bad CRCs and unknown message ids are counted (:class:`ParseStats`), never raised.
* :class:`ProtocolVersionMessage`: PROTOCOL_VERSION (300), which pymavlink's ``common`` dialect lacks, in the
  shape pymavlink generates, its CRC extra computed from its definition (:func:`crc_extra`).
* :func:`record`: a light value of a message (a named tuple of its fields in wire order), what the telemetry
  builders build every tick; the encoder packs it, ``rec.message()`` is the pymavlink object.

Two fast paths sit behind those interfaces, each a reading of pymavlink's metadata (no message is packed or
unpacked by hand), kept for the figure its docstring names: :class:`FastPacker` (every frame the vehicle sends)
and :func:`read_timesync` (a datagram of one TIMESYNC: the lockstep peer's reply, every tick). Every other
datagram takes pymavlink's parser. Tried and removed under the 10 % rule:
- a metadata-driven decoder of every frame: 9 % of ``lockstep_peer_rtf`` (20.1x against 18.4x, medians of 6
  interleaved 20 s runs, 2026-12-17 20:52 UTC); once more on 2026-12-18 03:53 UTC: 8.2 % of an idle lockstep
  tick's instructions (508.1k -> 466.2k) and 8.0 % of a flying one (987.5k -> 908.8k), callgrind, 300 ticks;
- cutting each frame at its length byte for pymavlink's own ``decode``: 4.3 % of an idle tick's instructions
  (508.3k -> 486.3k) and 3.5 % of a flying one (1012.8k -> 977.8k), callgrind, 300 ticks, 2026-12-18 01:22 UTC.
Those decoders still routed every message; the TIMESYNC reader pays because the server also skips the routing
for it (one handler, no target, no stream change).
"""

from __future__ import annotations

import collections
import functools
import logging
import operator
import struct
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import NamedTuple

from pymavlink.dialects.v20 import common as mavlink
from pymavlink.generator.mavcrc import x25crc

log = logging.getLogger(__name__)

MAV = mavlink  # the dialect module: enums and message classes
Message = mavlink.MAVLink_message

try:  # pymavlink's own dependency (its x25crc uses it too)
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover - fastcrc ships with pymavlink
    _mcrf4xx = None


def _crc16_x25(data: bytes, initial: int) -> int:  # pragma: no cover - fastcrc ships with pymavlink
    crc = x25crc()
    crc.crc = initial
    crc.accumulate(data)
    return crc.crc


#: ``_crc16(data, 0xFFFF)``: the C CRC itself where there is one (the packer calls it for every frame).
_crc16: Callable[[bytes, int], int] = _mcrf4xx if _mcrf4xx is not None else _crc16_x25


def crc16(data: bytes, initial: int = 0xFFFF) -> int:
    """MAVLink's CRC-16/MCRF4XX of ``data``."""
    return _crc16(data, initial)


def crc_extra(msgname: str, wire_fields: Iterable[tuple[str, str, int]]) -> int:
    """A message's CRC extra, as mavgen computes it from the definition: ``wire_fields`` = (base type, name, array
    length or 0) of each non-extension field, in wire order."""
    crc = x25crc(msgname + " ")
    for ftype, name, length in wire_fields:
        crc.accumulate(ftype + " ")
        crc.accumulate(name + " ")
        if length:
            crc.accumulate(bytes([length]))
    return (crc.crc & 0xFF) ^ (crc.crc >> 8)


def wire_fields(msg_cls: type) -> list[tuple[str, str, int]]:
    """(base type, name, array length or 0) of ``msg_cls``'s non-extension fields, in wire order (pymavlink's
    metadata: its constructor's defaulted arguments are the extension fields, which follow every base field)."""
    types = dict(zip(msg_cls.fieldnames, msg_cls.fieldtypes, strict=True))
    n_ext = len(msg_cls.__init__.__defaults__ or ())
    ordered = list(zip(msg_cls.ordered_fieldnames, msg_cls.array_lengths, strict=True))
    return [(types[name], name, length) for name, length in ordered[:len(ordered) - n_ext]]


class ProtocolVersionMessage(Message):
    """PROTOCOL_VERSION (300): the MAVLink versions a component speaks. The ``common`` dialect of pymavlink 2.4.50
    lacks it (docs/mavlink.md); this class has the shape pymavlink generates, so its encoder packs it."""

    id = 300
    msgname = "PROTOCOL_VERSION"
    fieldnames = ["version", "min_version", "max_version", "spec_version_hash", "library_version_hash"]
    ordered_fieldnames = fieldnames
    fieldtypes = ["uint16_t", "uint16_t", "uint16_t", "uint8_t", "uint8_t"]
    orders = [0, 1, 2, 3, 4]
    lengths = [1, 1, 1, 8, 8]
    array_lengths = [0, 0, 0, 8, 8]
    unpacker = struct.Struct("<HHH8B8B")
    crc_extra = crc_extra(msgname, zip(fieldtypes, fieldnames, array_lengths, strict=True))
    instance_field = None
    instance_offset = -1

    def __init__(self, version: int, min_version: int, max_version: int, spec_version_hash: list[int],
                 library_version_hash: list[int]) -> None:
        Message.__init__(self, self.id, self.msgname)
        self._fieldnames = self.fieldnames
        self.version, self.min_version, self.max_version = version, min_version, max_version
        self.spec_version_hash = spec_version_hash
        self.library_version_hash = library_version_hash

    def pack(self, mav: mavlink.MAVLink, force_mavlink1: bool = False) -> bytes:
        payload = self.unpacker.pack(self.version, self.min_version, self.max_version, *self.spec_version_hash[:8],
                                     *self.library_version_hash[:8])
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)


# ---------------------------------------------------------------------------------------------- encoding
class FastPacker:
    """Packs one message class into a MAVLink 2 frame byte-identical to pymavlink's ``msg.pack(mav)``: the field
    values fetched in wire order by one ``attrgetter`` (a ``char[]`` field from its raw bytes, as pymavlink keeps
    them), array fields spliced, the class's own struct, the payload's trailing zeros trimmed, the C CRC.

    pymavlink builds a header object and two bytearrays per frame; this packer does not. It buys quad-bench's
    ``lockstep_peer_rtf`` (the vehicle packs ~4 telemetry frames and a TIMESYNC request every tick): with it
    12.7x, with pymavlink's ``pack`` 9.95x, median of 5 back-to-back pairs (ratio 1.28; 2026-12-17, 2-core VM;
    ``vehicle_cpu_pct`` 15.5 vs 16.5 %, ``lockstep_rtf`` 3.85 vs 3.92x: no difference there).

    Args:
        msg_cls: a pymavlink message class (or one of its shape, such as :class:`ProtocolVersionMessage`).
    """

    _HEAD = struct.Struct("<BBBBBB")  # after the 0xFD magic: length, incompat, compat, seq, sysid, compid
    _CRC = struct.Struct("<H")

    def __init__(self, msg_cls: type, records: bool = False) -> None:
        types = dict(zip(msg_cls.fieldnames, msg_cls.fieldtypes, strict=True))
        names = [f"_{n}_raw" if types[n] == "char" else n for n in msg_cls.ordered_fieldnames]
        #: the field values in wire order: a record is that tuple itself (``records``), a message is read
        self._get: Callable[[Message], tuple] | None = None if records else operator.attrgetter(*names)
        self._single = len(names) == 1 and not records
        #: wire positions of the (non-char) array fields, with their lengths
        self._arrays = [(i, n) for i, (name, n) in enumerate(zip(msg_cls.ordered_fieldnames, msg_cls.array_lengths,
                                                                  strict=True)) if n and types[name] != "char"]
        self._pack = msg_cls.unpacker.pack
        #: a record without array fields is its struct's argument tuple as it stands
        self._flat = records and not self._arrays
        self._id = struct.pack("<HB", msg_cls.id & 0xFFFF, msg_cls.id >> 16)
        self._crc_extra = bytes([msg_cls.crc_extra])

    def payload(self, msg: Message) -> bytes:
        """The untrimmed payload of ``msg``: its field values in wire order, arrays spliced, packed."""
        values = msg if self._get is None else self._get(msg)
        if self._single:
            values = (values,)
        if self._arrays:
            flat: list = []
            start = 0
            for i, n in self._arrays:
                flat += values[start:i]
                flat += values[i][:n]
                start = i + 1
            flat += values[start:]
            values = flat
        return self._pack(*values)

    def frame(self, msg: Message, mav: mavlink.MAVLink) -> bytes:
        """The unsigned MAVLink 2 frame of ``msg`` with ``mav``'s identity and sequence (which it leaves alone)."""
        payload = self._pack(*msg) if self._flat else self.payload(msg)
        body = payload.rstrip(b"\x00") or payload[:1]  # MAVLink 2 trims trailing zeros, keeping one byte
        head = self._HEAD.pack(len(body), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent) + self._id + body
        return b"\xfd" + head + self._CRC.pack(_crc16(head + self._crc_extra, 0xFFFF))


_PACKERS: dict[type, FastPacker] = {cls: FastPacker(cls) for cls in (*mavlink.mavlink_map.values(),
                                                                     ProtocolVersionMessage)}
#: message class (and :func:`record` class) -> its packer, for every message of the dialect and PROTOCOL_VERSION.
FAST_PACKERS: Mapping[type, FastPacker] = MappingProxyType(_PACKERS)


class _RecordBase:
    """What every :func:`record` class adds to its named tuple: the message it stands for."""

    __slots__ = ()
    #: the pymavlink message class this record is a value of (set on each record class)
    message_class: type = Message

    def get_type(self) -> str:
        """The message's name, as pymavlink's ``get_type()``."""
        return self.message_class.msgname

    def get_msgId(self) -> int:  # noqa: N802 - pymavlink's name
        """The message id, as pymavlink's ``get_msgId()``."""
        return self.message_class.id

    def message(self) -> Message:
        """The same message as a pymavlink object (its encoder and signing take it)."""
        return self.message_class(**self._asdict())  # type: ignore[attr-defined]

    def pack(self, mav: mavlink.MAVLink) -> bytes:
        """pymavlink's frame of this message with ``mav``'s identity and sequence (pymavlink's own encoder)."""
        return self.message().pack(mav)


@functools.cache
def record(msg_cls: type) -> type:
    """A light value of ``msg_cls`` messages: a named tuple of its fields in wire order (pymavlink's
    ``ordered_fieldnames``; its extension fields default as pymavlink's constructor defaults them), built with
    keyword fields like the class itself; ``char[]`` fields as bytes. :class:`Encoder` packs it straight from
    the tuple; ``rec.message()`` is the pymavlink object.

    The telemetry builders and the lockstep's TIMESYNC build records: every lockstep tick builds ~5 messages,
    and a pymavlink object costs several times a tuple to build. Measured (callgrind, the vehicle's lockstep tick
    in one process, 300 ticks, 2026-12-17 19:12 UTC): an idle tick 574k -> 523k instructions, a flying tick
    983k -> 922k (ATTITUDE's builder 16k -> 11k); the wall-clock ``lockstep_peer_rtf`` with and without could
    not be taken that day (load 12 on 2 cores): it stays only if that A/B shows >= 10 %.
    """
    defaults = msg_cls.__init__.__defaults__ or ()
    wire = list(msg_cls.ordered_fieldnames)
    base = collections.namedtuple(f"{msg_cls.msgname.title().replace('_', '')}Record", wire,
                                  defaults=defaults or None)
    cls = type(base.__name__, (_RecordBase, base), {"__slots__": (), "message_class": msg_cls})
    _PACKERS[cls] = FastPacker(msg_cls, records=True)
    return cls


#: What an encoder packs: a pymavlink message or a :func:`record`.
Outgoing = Message | _RecordBase


class Encoder:
    """One link's sending side: its identity and sequence numbers.

    Args:
        sysid, compid: the identity its frames carry.
    """

    def __init__(self, sysid: int, compid: int) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        #: signing: the timestamp of now (:mod:`sitl.mav.signing` sets it); a signed frame's is never older
        self.timestamp_now: Callable[[], int] | None = None

    @property
    def seq(self) -> int:
        """The sequence number of the next frame."""
        return self.mav.seq

    def encode(self, msg: Outgoing) -> bytes:
        """``msg`` (a message or a :func:`record`) as one MAVLink 2 frame (signed if the link signs), advancing
        the sequence number."""
        mav = self.mav
        if mav.signing.sign_outgoing:  # pymavlink packs and signs (sitl/mav/signing.py)
            if self.timestamp_now is not None:
                mav.signing.timestamp = max(mav.signing.timestamp, self.timestamp_now())
            frame = msg.pack(mav)
        else:
            packer = _PACKERS.get(type(msg))
            frame = packer.frame(msg, mav) if packer is not None else msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256  # pymavlink advances it in send(), not in pack()
        return frame


# ---------------------------------------------------------------------------------------------- decoding
@dataclass
class ParseStats:
    """Counters of one parser."""

    messages: int = 0
    bad_data: int = 0
    unknown_ids: int = 0
    datagrams: int = 0
    truncated: int = 0
    signing_refused: int = 0  # frames the signing check refused (unsigned, wrong key, replayed)


@dataclass
class DatagramParser:
    """Turns datagrams into messages; never raises."""

    mav: mavlink.MAVLink = field(default_factory=lambda: _robust(mavlink.MAVLink(None)))
    stats: ParseStats = field(default_factory=ParseStats)

    def parse(self, data: bytes) -> list[Message]:
        """Messages decoded from one datagram (bad frames counted and dropped)."""
        self.stats.datagrams += 1
        mav = self.mav
        out: list[Message] = []
        try:
            msgs = mav.parse_buffer(data) or []
        except Exception as exc:  # pymavlink can raise on pathological input even when robust
            log.debug("parser error: %s", exc)
            msgs = []
            self.stats.bad_data += 1
        for msg in msgs:
            if isinstance(msg, mavlink.MAVLink_bad_data):
                reason = str(msg.reason)
                if "unknown MAVLink message ID" in reason:
                    self.stats.unknown_ids += 1
                elif reason == "Invalid signature":
                    self.stats.signing_refused += 1
                else:
                    self.stats.bad_data += 1
                continue
            if msg.get_type() == "UNKNOWN" or msg.get_msgId() < 0:
                self.stats.unknown_ids += 1
                continue
            out.append(msg)
        if len(mav.buf) - mav.buf_index > 0:
            self.stats.truncated += 1
        # A datagram holds whole frames: drop any unfinished remainder.
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        mav.have_prefix_error = False
        self.stats.messages += len(out)
        return out


# ---------------------------------------------------------------------------------------------- the lockstep tick
class TimesyncFrame(NamedTuple):
    """A TIMESYNC frame read by :func:`read_timesync`: its sender and the message (a :func:`record`)."""

    src_system: int
    src_component: int
    msg: _RecordBase


_TIMESYNC = mavlink.MAVLink_timesync_message
_TIMESYNC_RECORD = record(_TIMESYNC)
_TIMESYNC_ID = struct.pack("<HB", _TIMESYNC.id & 0xFFFF, _TIMESYNC.id >> 16)  # the frame's three id bytes
_TIMESYNC_CRC_EXTRA = bytes([_TIMESYNC.crc_extra])
_TIMESYNC_SIZE = _TIMESYNC.unpacker.size  # the untrimmed payload (bytes)


def read_timesync(data: bytes) -> TimesyncFrame | None:
    """The TIMESYNC of a datagram that is exactly one unsigned MAVLink 2 TIMESYNC frame with a good CRC; None for
    any other datagram (which takes :class:`DatagramParser`).

    The one fast path of decoding, for the frame that drives a lockstep vehicle's clock: the peer's reply, one per
    tick, alone in its datagram. The frame is read from pymavlink's metadata (TIMESYNC's id, CRC extra and
    struct, the payload's trailing zeros restored) without pymavlink's byte-wise parser, and the server hands it
    to the lockstep without routing it (:meth:`sitl.mav.server.MavServer.receive`). It buys quad-bench's
    ``lockstep_peer_rtf``: 25.6x with it, 22.3x without (+15 %; medians of 6 interleaved runs of quad-bench's
    minimal peer for 60 simulated s, this commit and the one before, 2026-12-18 09:07 UTC, load 0.7-1.2). A signed
    frame, MAVLink 1, several frames, a truncated or corrupt frame all return None.
    """
    n = len(data)
    if n < 13 or data[0] != 0xFD or data[2] != 0 or n != 12 + data[1] or data[7:10] != _TIMESYNC_ID:
        return None  # (incompat flags 0: unsigned; the whole datagram one frame; TIMESYNC)
    payload = data[10:-2]
    if len(payload) > _TIMESYNC_SIZE or _crc16(data[1:-2] + _TIMESYNC_CRC_EXTRA, 0xFFFF) != int.from_bytes(
            data[-2:], "little"):
        return None
    fields = _TIMESYNC.unpacker.unpack(payload + bytes(_TIMESYNC_SIZE - len(payload)))
    return TimesyncFrame(data[5], data[6], _TIMESYNC_RECORD._make(fields))


def _robust(mav: mavlink.MAVLink) -> mavlink.MAVLink:
    mav.robust_parsing = True  # bad data becomes MAVLink_bad_data instead of an exception
    return mav
