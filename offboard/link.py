"""The offboard's MAVLink link: connection strings, a sans-IO codec with statistics, a thin asyncio adapter.

* :func:`parse_connect` turns ``udpin://HOST:PORT`` (listen; MAVSDK's convention, default
  ``udpin://0.0.0.0:14540``) or ``udpout:HOST:PORT`` (send to the vehicle first) into an :class:`Endpoint`.
* :class:`MavCodec` is pymavlink's generated ``MAVLink`` object used as a sans-IO codec: ``decode(datagram)``
  feeds one datagram to ``parse_buffer`` (robust parsing; an unfinished frame is dropped with its datagram,
  never carried into the next one) and returns the messages; ``encode(msg)`` packs one. It counts messages
  in/out per type, parse errors and sequence gaps per source (``LinkStats``). It never touches a socket.
* :class:`UdpLink` is the ``asyncio.DatagramProtocol`` around it. In ``udpin`` mode it replies to the address
  the vehicle's datagrams come from; in ``udpout`` mode to the fixed address.

Our identity (documented choice): the vehicle's system id with component id 191
(MAV_COMP_ID_ONBOARD_COMPUTER), as a companion computer on the vehicle does; it never clashes with the
autopilot (component 1). Until the vehicle's heartbeat is heard the system id is ``DEFAULT_SYSID``.
"""

from __future__ import annotations

import asyncio
import logging
import re
import struct
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

logger = logging.getLogger(__name__)

DEFAULT_CONNECT = "udpin://0.0.0.0:14540"
DEFAULT_SYSID = 1
COMPANION_COMPID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
AUTOPILOT_COMPID = 1

Addr = tuple[str, int]


class LinkError(ValueError):
    """A connection string is malformed or the socket cannot be opened."""


@dataclass(frozen=True)
class Endpoint:
    """Where to talk to the vehicle.

    ``mode`` 'udpin': bind ``host:port`` and answer whoever sends (the vehicle streams to us first);
    'udpout': bind an ephemeral port and send to ``host:port``.
    """

    mode: str
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.mode}://{self.host}:{self.port}"


_CONNECT_RE = re.compile(r"^(?P<scheme>udpin|udpout|udp)(?::/{0,2}|://)(?P<host>[^:/]*):(?P<port>\d+)$")


def parse_connect(text: str) -> Endpoint:
    """Parse ``udpin://HOST:PORT``, ``udpin:HOST:PORT``, ``udpout:HOST:PORT`` or ``udp://:PORT`` (= udpin).

    An empty host means 0.0.0.0 for udpin and 127.0.0.1 for udpout.

    Raises:
        LinkError: naming the accepted forms.
    """
    m = _CONNECT_RE.match(text.strip())
    if m is None:
        raise LinkError(
            f"--connect {text!r}: expected udpin://HOST:PORT (listen) or udpout:HOST:PORT (send first)"
        )
    scheme = m["scheme"]
    mode = "udpout" if scheme == "udpout" else "udpin"
    port = int(m["port"])
    if not 0 < port < 65536:
        raise LinkError(f"--connect {text!r}: port {port} out of range 1..65535")
    host = m["host"] or ("0.0.0.0" if mode == "udpin" else "127.0.0.1")
    return Endpoint(mode, host, port)


@dataclass
class LinkStats:
    """Traffic counters of the link (what the report shows).

    ``gaps``: messages missing according to the sender's sequence numbers (per source, summed);
    ``parse_errors``: bad CRCs, garbage, truncated frames; ``unknown_ids``: frames of ids the dialect lacks.
    """

    datagrams_in: int = 0
    bytes_in: int = 0
    datagrams_out: int = 0
    bytes_out: int = 0
    send_errors: int = 0
    parse_errors: int = 0
    unknown_ids: int = 0
    truncated: int = 0
    gaps: int = 0
    in_by_type: Counter = field(default_factory=Counter)
    out_by_type: Counter = field(default_factory=Counter)

    def as_dict(self) -> dict:
        """JSON-friendly copy."""
        return {
            "datagrams_in": self.datagrams_in,
            "bytes_in": self.bytes_in,
            "datagrams_out": self.datagrams_out,
            "bytes_out": self.bytes_out,
            "send_errors": self.send_errors,
            "parse_errors": self.parse_errors,
            "unknown_ids": self.unknown_ids,
            "truncated": self.truncated,
            "gaps": self.gaps,
            "messages_in": dict(sorted(self.in_by_type.items())),
            "messages_out": dict(sorted(self.out_by_type.items())),
        }


try:  # optional C CRC (the vehicle's fast packer uses it too); without it every message takes pymavlink's pack
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover
    _mcrf4xx = None

#: messages sent every control tick (packed by FastPacker): the setpoints and the lockstep TIMESYNC reply
FAST_PACKED = (
    mavlink.MAVLink_set_actuator_control_target_message,
    mavlink.MAVLink_set_attitude_target_message,
    mavlink.MAVLink_set_position_target_local_ned_message,
    mavlink.MAVLink_timesync_message,
)


class FastPacker:
    """MAVLink 2 frame of one numeric message type (arrays allowed, no strings) with one precompiled struct
    and a C CRC; unsigned, byte-identical to ``msg.pack(mav)`` (tested). Does not advance the sequence."""

    _HEADER = struct.Struct("<BBBBBBBHB")

    def __init__(self, msg_cls: type) -> None:
        self.struct = msg_cls.unpacker
        self.fields = list(zip(msg_cls.ordered_fieldnames, msg_cls.array_lengths, strict=True))
        self.crc_extra = bytes([msg_cls.crc_extra])
        self.msg_id = msg_cls.id

    def pack(self, msg: mavlink.MAVLink_message, mav: mavlink.MAVLink) -> bytes:
        vals: list = []
        for name, n in self.fields:
            v = getattr(msg, name)
            if n:
                vals.extend(v[:n])
            else:
                vals.append(v)
        payload = self.struct.pack(*vals)
        plen = len(payload)
        while plen > 1 and payload[plen - 1] == 0:  # MAVLink 2 trailing-zero truncation
            plen -= 1
        mid = self.msg_id
        frame = self._HEADER.pack(0xFD, plen, 0, 0, mav.seq, mav.srcSystem, mav.srcComponent, mid & 0xFFFF,
                                  mid >> 16) + payload[:plen]  # fmt: skip
        return frame + _mcrf4xx(frame[1:] + self.crc_extra, 0xFFFF).to_bytes(2, "little")


#: message ids the offboard reads (flight.py / session.py); every other type is counted, not unpacked
DECODED_IDS = (
    mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mavlink.MAVLINK_MSG_ID_ODOMETRY, mavlink.MAVLINK_MSG_ID_SIM_STATE, mavlink.MAVLINK_MSG_ID_TIMESYNC,
    mavlink.MAVLINK_MSG_ID_COMMAND_ACK, mavlink.MAVLINK_MSG_ID_STATUSTEXT, mavlink.MAVLINK_MSG_ID_PARAM_VALUE,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
)  # fmt: skip
_TYPE_NAMES = {mid: cls.msgname for mid, cls in mavlink.mavlink_map.items()}


class FastDecoder:
    """Decoder of one MAVLink 2 message type from an unsigned frame: the same message object as pymavlink's
    ``MAVLink.decode`` (fields, header, ``_msgbuf``, ``_payload``, ``_crc``; tested), with a C CRC and a
    precompiled field order. ``__call__`` returns None for a bad CRC or invalid frame."""

    def __init__(self, msg_cls: type) -> None:
        self.cls = msg_cls
        self.unpacker = msg_cls.unpacker
        self.size = msg_cls.unpacker.size
        self.crc_extra = bytes([msg_cls.crc_extra])
        lens = msg_cls.lengths
        self.plain = sum(lens) == len(lens)
        self.order = list(msg_cls.orders)
        self.slices = [(sum(lens[:o]), lens[o]) for o in msg_cls.orders]
        self.strings = "s" in msg_cls.unpacker.format

    def __call__(self, data: bytes, i: int, end: int) -> mavlink.MAVLink_message | None:
        frame = bytearray(data[i:end])
        crc = frame[-2] | (frame[-1] << 8)
        if _mcrf4xx(bytes(frame[1:-2]) + self.crc_extra, 0xFFFF) != crc:
            return None
        payload = bytes(frame[10:-2])
        if len(payload) < self.size:
            payload += bytes(self.size - len(payload))
        t = self.unpacker.unpack(payload[: self.size])
        if self.plain:
            tlist = [t[o] for o in self.order]
        else:
            tlist = []
            for tip, n in self.slices:
                field = t[tip]
                tlist.append(field if n == 1 or isinstance(field, bytes) else list(t[tip:tip + n]))
        if self.strings:
            tlist = [e.rstrip(b"\x00") if isinstance(e, bytes) else e for e in tlist]
        m = self.cls(*tlist)
        m._msgbuf = frame
        m._payload = frame[6:-2]  # (pymavlink's own offset, kept identical)
        m._crc = crc
        m._header = mavlink.MAVLink_header(
            frame[7] | (frame[8] << 8) | (frame[9] << 16), 0, frame[3], frame[1], frame[4], frame[5], frame[6]
        )
        return m


class MavCodec:
    """Sans-IO MAVLink 2 codec of the companion computer (pymavlink ``MAVLink`` object, robust parsing).

    Args:
        sysid: our system id (see the module docstring); ``set_identity`` changes it later.
        compid: our component id (191, onboard computer).
        decode_ids: the message ids to decode (the runtime passes :data:`DECODED_IDS`); frames of other known
            types are only counted. None: decode every type of the dialect.
    """

    def __init__(
        self, sysid: int = DEFAULT_SYSID, compid: int = COMPANION_COMPID, decode_ids: tuple[int, ...] | None = None
    ) -> None:
        self._enc = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._fast = {cls.id: FastPacker(cls) for cls in FAST_PACKED}
        self._dec = mavlink.MAVLink(None)
        self._dec.robust_parsing = True
        self._decode_ids = None if decode_ids is None else frozenset(decode_ids)
        self._fast_dec: dict[int, FastDecoder] = {}
        self._skip: set[int] = set()
        self._last_seq: dict[tuple[int, int], int] = {}
        self.stats = LinkStats()

    @property
    def mav(self) -> mavlink.MAVLink:
        """The encoder object (its ``*_encode`` methods build messages)."""
        return self._enc

    @property
    def sysid(self) -> int:
        """Our system id."""
        return self._enc.srcSystem

    def set_identity(self, sysid: int, compid: int = COMPANION_COMPID) -> None:
        """Adopt a system id (the vehicle's) and component id for everything sent from now on."""
        self._enc.srcSystem = sysid
        self._enc.srcComponent = compid

    def encode(self, msg: mavlink.MAVLink_message) -> bytes:
        """Pack one message (our sequence numbers) and count it. The per-tick setpoints take
        :class:`FastPacker` (byte-identical to pymavlink's ``pack``, a third of its time)."""
        fast = self._fast.get(msg.id) if _mcrf4xx is not None else None
        data = fast.pack(msg, self._enc) if fast is not None else msg.pack(self._enc)
        self._enc.seq = (self._enc.seq + 1) % 256
        self.stats.out_by_type[msg.get_type()] += 1
        return data

    def decode(self, data: bytes) -> list[mavlink.MAVLink_message]:
        """Messages of one datagram; bad frames are counted and dropped; never raises.

        MAVLink 2 frames are walked by their headers: the types asked for (``decode_ids``; the runtime's
        are :data:`DECODED_IDS`) are decoded (:class:`FastDecoder`, the same objects as pymavlink's parser
        gives), every other known type is only counted (type, sequence gaps), neither unpacked nor
        CRC-checked. Anything else (MAVLink 1, garbage, signed frames) takes pymavlink's robust parser."""
        st = self.stats
        st.datagrams_in += 1
        st.bytes_in += len(data)
        out: list[mavlink.MAVLink_message] = []
        i, n = 0, len(data)
        fast = self._fast_dec
        by_type = st.in_by_type
        while i < n:
            if data[i] != 0xFD or n - i < 12 or data[i + 2] != 0:  # not a plain unsigned v2 frame start
                out.extend(self._decode_robust(data[i:]))
                return out
            end = i + 12 + data[i + 1]
            if end > n:
                st.truncated += 1
                st.parse_errors += 1
                return out
            mid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
            dec = fast.get(mid)
            if dec is None and mid not in self._skip:
                dec = self._decoder(mid)
            if dec is not None:
                msg = dec(data, i, end)
                if msg is None:
                    st.parse_errors += 1
                else:
                    self._gap(data[i + 5], data[i + 6], data[i + 4])
                    by_type[msg._type] += 1
                    out.append(msg)
            else:
                name = _TYPE_NAMES.get(mid)
                if name is None:
                    st.unknown_ids += 1
                else:
                    self._gap(data[i + 5], data[i + 6], data[i + 4])
                    by_type[name] += 1
            i = end
        return out

    def _decoder(self, mid: int) -> FastDecoder | None:
        """Build (and keep) the decoder of message id ``mid``; None (and remembered) for a type we skip."""
        cls = mavlink.mavlink_map.get(mid)
        if cls is None or _mcrf4xx is None or (self._decode_ids is not None and mid not in self._decode_ids):
            self._skip.add(mid)
            return None
        dec = self._fast_dec[mid] = FastDecoder(cls)
        return dec

    def _gap(self, sysid: int, compid: int, seq: int) -> None:
        key = (sysid, compid)
        last = self._last_seq.get(key)
        if last is not None:
            missing = (seq - last - 1) % 256
            if missing < 128:  # larger jumps are duplicates / reordering, not loss
                self.stats.gaps += missing
        self._last_seq[key] = seq

    def _decode_robust(self, data: bytes) -> list[mavlink.MAVLink_message]:
        """pymavlink's robust parser over (the rest of) a datagram; bad frames counted and dropped."""
        st = self.stats
        dec = self._dec
        try:
            msgs = dec.parse_buffer(data) or []
        except Exception as exc:  # pymavlink may raise on pathological input even when robust
            logger.debug("parse error: %s", exc)
            msgs = []
            st.parse_errors += 1
        out: list[mavlink.MAVLink_message] = []
        for msg in msgs:
            if isinstance(msg, mavlink.MAVLink_bad_data):
                if "unknown MAVLink message ID" in str(getattr(msg, "reason", "")):
                    st.unknown_ids += 1
                else:
                    st.parse_errors += 1
                continue
            if msg.get_type() == "UNKNOWN" or msg.get_msgId() < 0:
                st.unknown_ids += 1
                continue
            self._count_gap(msg)
            st.in_by_type[msg.get_type()] += 1
            out.append(msg)
        if len(dec.buf) - dec.buf_index > 0:
            st.truncated += 1
            st.parse_errors += 1
        # One datagram holds whole frames: drop an unfinished remainder so it cannot eat the next datagram.
        dec.buf = bytearray()
        dec.buf_index = 0
        dec.expected_length = mavlink.HEADER_LEN_V1 + 2
        dec.have_prefix_error = False
        return out

    def _count_gap(self, msg: mavlink.MAVLink_message) -> None:
        self._gap(msg.get_srcSystem(), msg.get_srcComponent(), msg.get_seq())


Receiver = Callable[[list[mavlink.MAVLink_message], Addr, float], None]


class UdpLink(asyncio.DatagramProtocol):
    """asyncio adapter: datagrams -> :meth:`MavCodec.decode` -> ``receiver(messages, addr, t_wall)``.

    Args:
        endpoint: where to talk.
        codec: the codec (owned by the caller, so its stats outlive the socket).
        receiver: called for every datagram with its messages, the source address and the arrival time
            (``loop.time()``, s). Exceptions from it are logged and swallowed (bad input never kills the loop).
        inbound_filter: optional bytes -> bytes applied before decoding (test hook; None in the CLI).
    """

    def __init__(
        self,
        endpoint: Endpoint,
        codec: MavCodec,
        receiver: Receiver,
        inbound_filter: Callable[[bytes], bytes] | None = None,
    ) -> None:
        self.endpoint = endpoint
        self.codec = codec
        self.receiver = receiver
        self.inbound_filter = inbound_filter
        self.transport: asyncio.DatagramTransport | None = None
        self.remote: Addr | None = (endpoint.host, endpoint.port) if endpoint.mode == "udpout" else None
        self.last_rx_wall_s: float | None = None
        self._loop: asyncio.AbstractEventLoop | None = None

    async def open(self) -> None:
        """Bind the socket (udpin: HOST:PORT; udpout: ephemeral)."""
        loop = asyncio.get_running_loop()
        self._loop = loop
        kw: dict = {}
        if self.endpoint.mode == "udpin":
            kw["local_addr"] = (self.endpoint.host, self.endpoint.port)
        else:
            kw["local_addr"] = ("0.0.0.0", 0)
        try:
            await loop.create_datagram_endpoint(lambda: self, **kw)
        except OSError as exc:
            raise LinkError(
                f"cannot open {self.endpoint}: {exc.strerror or exc} (another offboard on this port? "
                "use the vehicle's instance port 14540+N)"
            ) from exc
        logger.info("link %s open", self.endpoint)

    def close(self) -> None:
        """Close the socket."""
        if self.transport is not None:
            self.transport.close()
            self.transport = None

    # asyncio.DatagramProtocol
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple) -> None:
        now = self._loop.time() if self._loop is not None else 0.0
        try:
            if self.inbound_filter is not None:
                data = self.inbound_filter(data)
            msgs = self.codec.decode(data)
        except Exception:  # never let a datagram kill the loop
            logger.exception("decoding a datagram from %s failed", addr)
            return
        if not msgs:
            return
        self.last_rx_wall_s = now
        if self.endpoint.mode == "udpin" and any(
            m.get_srcComponent() == AUTOPILOT_COMPID for m in msgs
        ):  # reply to where the vehicle's datagrams come from
            self.remote = (addr[0], addr[1])
        try:
            self.receiver(msgs, (addr[0], addr[1]), now)
        except Exception:
            logger.exception("handling messages from %s failed", addr)

    def error_received(self, exc: Exception) -> None:
        logger.debug("link error: %s", exc)

    def send(self, msg: mavlink.MAVLink_message) -> bool:
        """Encode and send one message to the vehicle; False if there is no remote yet or sending failed."""
        return self.send_many([msg])

    def send_many(self, msgs: list[mavlink.MAVLink_message]) -> bool:
        """Encode several messages and send them in ONE datagram, in order (one syscall and one wake-up of
        the vehicle instead of one per message); False if there is no remote yet or sending failed."""
        if self.transport is None or self.remote is None:
            return False
        data = b"".join([self.codec.encode(m) for m in msgs])
        try:
            self.transport.sendto(data, self.remote)
        except OSError as exc:
            self.codec.stats.send_errors += 1
            logger.debug("send failed: %s", exc)
            return False
        self.codec.stats.datagrams_out += 1
        self.codec.stats.bytes_out += len(data)
        return True
