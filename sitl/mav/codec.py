"""pymavlink's generated ``MAVLink`` object used as a sans-IO codec.

One :class:`Encoder` per link (its own sequence numbers) and one :class:`DatagramParser` per peer. A UDP
datagram carries whole frames, so the parser discards whatever a datagram leaves unfinished: a truncated
frame never swallows the next good one. Garbage, bad CRCs and unknown message ids are counted, never raised.
A datagram made only of intact unsigned MAVLink 2 frames of the few types an offboard peer sends every tick
(:data:`FAST_DECODED`) is decoded by :class:`FastDecoder` (the same message objects, without pymavlink's
byte-wise state machine); any other datagram takes pymavlink's parser whole.
"""

from __future__ import annotations

import logging
import operator
import re
import struct
from collections.abc import Callable, Iterable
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


def _crc16_from_ffff(data: bytes, _initial: int) -> int:  # pragma: no cover - fastcrc ships with pymavlink
    return crc16(data)


#: ``_crc16(data, 0xFFFF)``: the C CRC called directly on hot paths (one Python call fewer than :func:`crc16`).
_crc16: Callable[[bytes, int], int] = _mcrf4xx if _mcrf4xx is not None else _crc16_from_ffff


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


class FastDecoder:
    """Decodes one message type from an intact, unsigned MAVLink 2 frame into the object pymavlink's
    ``MAVLink.decode`` builds (same class and field values, arrays as lists; same ``_header``, ``_msgbuf``,
    ``_payload``, ``_crc``), with one precompiled struct and the C CRC.

    Args:
        msg_cls: the pymavlink message class (numeric fields only: ``char[]`` fields are not supported).
    """

    def __init__(self, msg_cls: type) -> None:
        unpacker: struct.Struct = msg_cls.unpacker
        if "s" in unpacker.format:
            raise ValueError(f"{msg_cls.msgname}: char[] fields are not supported")
        self.cls = msg_cls
        self.msg_id: int = msg_cls.id
        self.crc_extra = bytes([msg_cls.crc_extra])
        self.size = unpacker.size
        self._unpack = unpacker.unpack
        lengths = msg_cls.lengths  # wire order
        # Per field in definition order: where its value(s) start in the unpacked tuple, and how many.
        fields = [(sum(lengths[:order]), lengths[order]) for order in msg_cls.orders]
        self._args: Callable[[tuple], tuple] | None = None
        if all(n == 1 for _, n in fields):
            get = operator.itemgetter(*(tip for tip, _ in fields))
            self._args = get if len(fields) > 1 else (lambda t: (get(t),))
        self._fields = fields

    def __call__(self, data: bytes, start: int, end: int) -> mavlink.MAVLink_message | None:
        """The message of the frame ``data[start:end]`` (its header checked by the caller: magic 0xFD,
        incompat_flags 0, this message id, ``end - start`` = 12 + payload length), or None if its CRC is bad."""
        crc = data[end - 2] | data[end - 1] << 8
        if _crc16(data[start + 1:end - 2] + self.crc_extra, 0xFFFF) != crc:
            return None
        payload = data[start + 10:end - 2]
        size = self.size
        if len(payload) != size:  # MAVLink 2 trims trailing zeros; pymavlink ignores bytes beyond the struct
            payload = payload[:size] if len(payload) > size else payload + bytes(size - len(payload))
        t = self._unpack(payload)
        if self._args is not None:
            args = self._args(t)
        else:
            args = tuple(t[tip] if n == 1 else list(t[tip:tip + n]) for tip, n in self._fields)
        msg = self.cls(*args)
        msgbuf = bytearray(data[start:end])
        msg._signed = False
        msg._msgbuf = msgbuf
        msg._payload = msgbuf[6:-2]  # what pymavlink stores (from the sequence byte on)
        msg._crc = crc
        msg._header = mavlink.MAVLink_header(self.msg_id, 0, msgbuf[3], msgbuf[1], msgbuf[4], msgbuf[5], msgbuf[6])
        return msg


#: Message types an offboard peer sends every lockstep tick: its setpoint, then its TIMESYNC reply.
FAST_DECODED: dict[int, FastDecoder] = {
    cls.id: FastDecoder(cls) for cls in (
        mavlink.MAVLink_set_actuator_control_target_message,
        mavlink.MAVLink_set_attitude_target_message,
        mavlink.MAVLink_set_position_target_local_ned_message,
        mavlink.MAVLink_timesync_message,
    )
}


def fast_decode(data: bytes, decoders: dict[int, FastDecoder] = FAST_DECODED) -> list[mavlink.MAVLink_message] | None:
    """The messages of ``data`` if it is nothing but intact unsigned MAVLink 2 frames of types in ``decoders``
    (then pymavlink's parser would return exactly these), else None: the datagram needs the general parser."""
    n = len(data)
    if n == 0:
        return None
    out: list[mavlink.MAVLink_message] = []
    i = 0
    while i < n:
        end = i + 12 + data[i + 1] if i + 1 < n else n + 1
        if end > n or data[i] != 0xFD or data[i + 2]:
            return None
        decode = decoders.get(data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16)
        msg = None if decode is None else decode(data, i, end)
        if msg is None:
            return None
        out.append(msg)
        i = end
    return out


@dataclass
class DatagramParser:
    """Turns datagrams into messages; never raises."""

    codec: mavlink.MAVLink = field(default_factory=new_codec)
    stats: ParseStats = field(default_factory=ParseStats)

    def parse(self, data: bytes) -> list[mavlink.MAVLink_message]:
        """Messages decoded from one datagram (bad frames counted and dropped)."""
        self.stats.datagrams += 1
        fast = fast_decode(data)
        if fast is not None:  # what the general path below returns for this datagram, decoded directly
            codec = self.codec
            codec.total_bytes_received += len(data)
            codec.total_packets_received += len(fast)
            self.stats.messages += len(fast)
            return fast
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


class _Layout:
    """How the values of one message (definition order) become its struct's arguments (wire order)."""

    def __init__(self, packer: struct.Struct, wire: list[tuple[int, int]]) -> None:
        self.struct = packer
        # Runs of scalar fields are fetched by one itemgetter each; array fields are spliced in.
        self.segments: list[tuple[Callable[[tuple], tuple] | int, bool]] = []
        run: list[int] = []
        for i, length in [*wire, (-1, -1)]:  # (-1, -1) ends the last run
            if length == 0:
                run.append(i)
                continue
            if run:
                self.segments.append((operator.itemgetter(*run) if len(run) > 1
                                      else (lambda v, _i=run[0]: (v[_i],)), False))
                run = []
            if length > 0:
                self.segments.append((i, True))
        self.scalars = self.segments[0][0] if len(self.segments) == 1 and not self.segments[0][1] else None
        self.in_order = self.scalars is not None and [i for i, _ in wire] == list(range(len(wire)))

    def pack(self, values: tuple) -> bytes:
        if self.in_order:  # scalar fields whose wire order is their definition order
            return self.struct.pack(*values)
        if self.scalars is not None:
            return self.struct.pack(*self.scalars(values))  # type: ignore[operator]
        args: list = []
        for get, is_array in self.segments:
            args += values[get] if is_array else get(values)  # type: ignore[index, operator]
        return self.struct.pack(*args)


class FastFrame:
    """Packs one message type straight from values, byte-identical to pymavlink's ``*_encode(...).pack()``.

    pymavlink builds a message object, a header object and a bytearray per frame; the telemetry hot path packs
    with one precompiled struct instead. Values come in the order of the dialect's ``*_encode`` arguments (the
    message definition order): an array field takes a sequence of exactly its length, a ``char[]`` field bytes.
    Trailing extension fields may be left out; they take the encoder's defaults (zeros). MAVLink 2 trims the
    payload's trailing zero bytes, as pymavlink does.

    Args:
        msg_cls: the pymavlink message class.
    """

    def __init__(self, msg_cls: type) -> None:
        names = list(msg_cls.fieldnames)
        types = dict(zip(names, msg_cls.fieldtypes, strict=True))
        wire = [(names.index(n), 0 if types[n].startswith("char") else length)
                for n, length in zip(msg_cls.ordered_fieldnames, msg_cls.array_lengths, strict=True)]
        self.n_fields = len(names)
        self.defaults: tuple = tuple(msg_cls.__init__.__defaults__ or ())  # the trailing (extension) fields
        self._layouts = {self.n_fields: _Layout(msg_cls.unpacker, wire)}
        # Extension fields follow every base field on the wire, so zero ones left out are exactly what MAVLink 2
        # trims: without them a shorter struct packs the same frame.
        n_base = self.n_fields - len(self.defaults)
        tokens = re.findall(r"\d*[a-zA-Z?]", msg_cls.unpacker.format[1:])
        if self.defaults and len(tokens) == len(wire) and not any(_flat(self.defaults)):
            self._layouts[n_base] = _Layout(struct.Struct("<" + "".join(tokens[:n_base])), wire[:n_base])
        self.crc_extra = bytes([msg_cls.crc_extra])
        self.msg_id = msg_cls.id
        self._id = struct.pack("<HB", msg_cls.id & 0xFFFF, msg_cls.id >> 16)

    def payload(self, *values: object) -> bytes:
        """The payload of ``values`` (definition order) before MAVLink 2's trimming (extension fields left out
        may be missing from it: they would be trimmed)."""
        layout = self._layouts.get(len(values))
        if layout is None:
            missing = self.n_fields - len(values)
            if not 0 < missing <= len(self.defaults):
                raise TypeError(f"{self.n_fields} values expected (extensions optional), got {len(values)}")
            values = values + self.defaults[len(self.defaults) - missing:]
            layout = self._layouts[self.n_fields]
        return layout.pack(values)

    def pack(self, codec: mavlink.MAVLink, *values: object) -> bytes:
        """A MAVLink 2 frame of ``values`` (definition order), using and advancing ``codec``'s sequence."""
        layout = self._layouts.get(len(values))
        return self.frame(codec, layout.pack(values) if layout is not None else self.payload(*values))

    def frame(self, codec: mavlink.MAVLink, payload: bytes) -> bytes:
        """A MAVLink 2 frame around an untrimmed ``payload`` of this message, using and advancing ``codec``'s
        sequence."""
        body = payload.rstrip(b"\x00") or payload[:1]
        seq = codec.seq
        head = _HEAD.pack(len(body), 0, 0, seq, codec.srcSystem, codec.srcComponent) + self._id + body
        codec.seq = (seq + 1) % 256
        return b"\xfd" + head + _CRC.pack(_crc16(head + self.crc_extra, 0xFFFF))


_HEAD = struct.Struct("<BBBBBB")  # a MAVLink 2 header after the 0xFD magic: len, incompat, compat, seq, sysid, compid
_CRC = struct.Struct("<H")
_CRC_EXTRA = {msg_id: bytes([cls.crc_extra]) for msg_id, cls in mavlink.mavlink_map.items()}


def _flat(values: Iterable) -> list:
    """``values`` with every array value spliced in."""
    return [x for v in values for x in (v if isinstance(v, list | tuple) else (v,))]


def resequence(frame: bytes, codec: mavlink.MAVLink) -> bytes:
    """An unsigned MAVLink 2 ``frame`` of the dialect re-stamped with ``codec``'s sequence number and identity
    (CRC recomputed), using and advancing its sequence: the same message, as sent on another link."""
    if frame[0] != 0xFD or frame[2] & 1:
        raise ValueError("not an unsigned MAVLink 2 frame")
    seq = codec.seq
    head = frame[1:4] + bytes((seq, codec.srcSystem, codec.srcComponent)) + frame[7:-2]
    codec.seq = (seq + 1) % 256
    return b"\xfd" + head + _CRC.pack(_crc16(head + _CRC_EXTRA[frame[7] | frame[8] << 8 | frame[9] << 16], 0xFFFF))
