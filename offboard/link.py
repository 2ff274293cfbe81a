"""The offboard's MAVLink link: connection strings, a sans-IO codec with statistics, a thin asyncio adapter.

* :func:`parse_connect` turns ``udpin://HOST:PORT`` (listen; MAVSDK's convention, default
  ``udpin://0.0.0.0:14540``) or ``udpout:HOST:PORT`` (send to the vehicle first) into an :class:`Endpoint`.
* :class:`MavCodec` is pymavlink's generated ``MAVLink`` object used as a sans-IO codec: ``decode(datagram)``
  feeds one datagram to ``parse_buffer`` (robust parsing; an unfinished frame is dropped with its datagram,
  never carried into the next one) and returns the messages; ``encode(messages)`` packs a datagram. It counts
  messages in/out per type, parse errors and sequence gaps per source (``LinkStats``). It never touches a
  socket.
* :class:`UdpLink` is the ``asyncio.DatagramProtocol`` that moves datagrams: it hands each one, with its source
  address, to the sans-IO core (:mod:`offboard.core`), and sends what the core says to the address the core
  names (its vehicle's, :mod:`offboard.binding`).

Our identity (documented choice): the vehicle's system id with component id 191
(MAV_COMP_ID_ONBOARD_COMPUTER), as a companion computer on the vehicle does; it never clashes with the
autopilot (component 1). Until the vehicle's heartbeat is heard the system id is ``DEFAULT_SYSID``.
"""

from __future__ import annotations

import asyncio
import logging
import re
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

from pymavlink.dialects.v20 import common as mavlink

from offboard import signing

logger = logging.getLogger(__name__)

DEFAULT_CONNECT = "udpin://0.0.0.0:14540"
DEFAULT_SYSID = 1
COMPANION_COMPID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
AUTOPILOT_COMPID = 1
#: sources (system, component) whose sequence gaps are counted; more are not tracked (a flood of made-up ids)
MAX_SEQ_SOURCES = 64

Addr = tuple[str, int]


class LinkError(ValueError):
    """A connection string is malformed or the socket cannot be opened."""


@dataclass(frozen=True)
class Endpoint:
    """Where to talk to the vehicle.

    ``mode`` 'udpin': bind ``host:port`` and wait for the vehicle (it streams to us first); 'udpout': bind an
    ephemeral port and send to ``host:port`` first. Either way the offboard then talks to its bound vehicle
    only (:mod:`offboard.binding`).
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
    ``parse_errors``: bad CRCs, garbage, truncated frames; ``unknown_ids``: frames of ids the dialect lacks;
    ``signing_refused``: with a signing key, frames ignored as unsigned, wrongly signed or replayed.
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
    signing_refused: int = 0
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
            "signing_refused": self.signing_refused,
            "messages_in": dict(sorted(self.in_by_type.items())),
            "messages_out": dict(sorted(self.out_by_type.items())),
        }


class Decoded(NamedTuple):
    """One datagram decoded: its messages, and how many frames in it were bad (CRC, truncated, garbage)."""

    messages: list[mavlink.MAVLink_message]
    bad_frames: int


class MavCodec:
    """Sans-IO MAVLink 2 codec of the companion computer: pymavlink's generated ``MAVLink`` object, robust
    parsing, with statistics.

    Args:
        sysid: our system id (see the module docstring); ``set_identity`` changes it later.
        compid: our component id (191, onboard computer).
        signing_key: MAVLink 2 signing key (32 bytes; :mod:`offboard.signing`), or None: unsigned.
        unix_clock: unix time (s), for signing timestamps.
    """

    def __init__(self, sysid: int = DEFAULT_SYSID, compid: int = COMPANION_COMPID, signing_key: bytes | None = None,
                 unix_clock: Callable[[], float] = time.time) -> None:
        self._enc = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._dec = mavlink.MAVLink(None) if signing_key is None else signing.VerifyingMAVLink(unix_clock)
        self._dec.robust_parsing = True
        self._unix_clock = unix_clock
        self.signed = signing_key is not None
        if signing_key is not None:
            signing.enable(self._enc, self._dec, signing_key, unix_clock)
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

    def encode(self, messages: list[mavlink.MAVLink_message]) -> bytes:
        """Pack messages (our sequence numbers, one per message) into one datagram, in order, and count them."""
        enc, by_type = self._enc, self.stats.out_by_type
        if self.signed:  # a signed frame's timestamp never falls behind the wall clock
            enc.signing.timestamp = max(enc.signing.timestamp, signing.signing_timestamp(self._unix_clock()))
        frames = []
        for m in messages:
            frames.append(m.pack(enc))
            enc.seq = (enc.seq + 1) % 256
            by_type[m.get_type()] += 1
        out = b"".join(frames)
        self.stats.datagrams_out += 1
        self.stats.bytes_out += len(out)
        return out

    def decode(self, data: bytes) -> Decoded:
        """The messages of one datagram (pymavlink's robust parser); bad frames are counted and dropped, an
        unfinished frame is dropped with its datagram (never carried into the next one); never raises."""
        st = self.stats
        st.datagrams_in += 1
        st.bytes_in += len(data)
        dec = self._dec
        bad = 0
        try:
            parsed = dec.parse_buffer(data) or []
        except Exception as exc:  # pymavlink may raise on pathological input even when robust
            logger.debug("parse error: %s", exc)
            parsed = []
            bad += 1
        out: list[mavlink.MAVLink_message] = []
        for msg in parsed:
            if isinstance(msg, mavlink.MAVLink_bad_data):
                reason = str(getattr(msg, "reason", ""))
                if "unknown MAVLink message ID" in reason:
                    st.unknown_ids += 1
                elif reason == "Invalid signature":
                    if not st.signing_refused:
                        logger.warning("ignoring unsigned or wrongly signed frames (does the vehicle run with the "
                                       "same signing key?); the report counts them (link.signing_refused)")
                    st.signing_refused += 1
                else:
                    bad += 1
                continue
            if msg.get_type() == "UNKNOWN" or msg.get_msgId() < 0:
                st.unknown_ids += 1
                continue
            self._count_gap(msg)
            st.in_by_type[msg.get_type()] += 1
            out.append(msg)
        if len(dec.buf) - dec.buf_index > 0:
            st.truncated += 1
            bad += 1
        dec.buf = bytearray()
        dec.buf_index = 0
        dec.expected_length = mavlink.HEADER_LEN_V1 + 2
        dec.have_prefix_error = False
        st.parse_errors += bad
        return Decoded(out, bad)

    def _count_gap(self, msg: mavlink.MAVLink_message) -> None:
        """Messages missing by the sender's sequence numbers (per source; larger jumps: reordering)."""
        key = (msg.get_srcSystem(), msg.get_srcComponent())
        seq = msg.get_seq()
        last = self._last_seq.get(key)
        if last is None and len(self._last_seq) >= MAX_SEQ_SOURCES:
            return  # a flood from ever-new source ids must not grow the table (only our vehicle's gaps matter)
        if last is not None:
            missing = (seq - last - 1) % 256
            if missing < 128:
                self.stats.gaps += missing
        self._last_seq[key] = seq


Receiver = Callable[[bytes, Addr, float], None]


class UdpLink(asyncio.DatagramProtocol):
    """asyncio adapter: moves datagrams, nothing else. ``receiver(data, addr, t_wall)`` gets every datagram with
    its source address and arrival time (``loop.time()``, s); :meth:`send` sends one to an address.

    Args:
        endpoint: where to listen (udpin: HOST:PORT; udpout: an ephemeral port).
        receiver: called for every datagram. Exceptions from it are logged and swallowed (bad input never
            kills the loop).
    """

    def __init__(self, endpoint: Endpoint, receiver: Receiver) -> None:
        self.endpoint = endpoint
        self.receiver = receiver
        self.transport: asyncio.DatagramTransport | None = None
        self.send_errors = 0
        self._loop: asyncio.AbstractEventLoop | None = None

    async def open(self) -> None:
        """Bind the socket (udpin: HOST:PORT; udpout: ephemeral)."""
        loop = asyncio.get_running_loop()
        self._loop = loop
        local = (self.endpoint.host, self.endpoint.port) if self.endpoint.mode == "udpin" else ("0.0.0.0", 0)
        try:
            await loop.create_datagram_endpoint(lambda: self, local_addr=local)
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
            self.receiver(data, (addr[0], addr[1]), now)
        except Exception:  # never let a datagram kill the loop
            logger.exception("handling a datagram from %s failed", addr)

    def error_received(self, exc: Exception) -> None:
        logger.debug("link error: %s", exc)

    def send(self, data: bytes, addr: Addr) -> bool:
        """Send one datagram; False if the socket is closed or sending failed."""
        if self.transport is None:
            return False
        try:
            self.transport.sendto(data, addr)
        except OSError as exc:
            self.send_errors += 1
            logger.debug("send failed: %s", exc)
            return False
        return True
