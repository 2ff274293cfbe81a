"""A MAVLink link of the vehicle (its peers, its streams' schedule) and the microservices' common face.

Every microservice of :mod:`sitl.mav` has a handler table from message type to a function
``handler(link, peer, msg) -> list[Send]``; the server routes each received message to its handler and frames
and sends what it returns. The command microservice has one from command id to ``handler(cmd: Command) ->
Outcome``. A handler never packs bytes and never sees a socket.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

from sitl.mav.codec import DatagramParser, Encoder, Message, Outgoing
from sitl.status import DENIED, SEV_ERROR, CommandResult

Addr = tuple[str, int]

#: A peer heard within this many wall seconds is sent everything the link broadcasts (docs/mavlink.md).
PEER_TIMEOUT_S = 10.0
#: at most this many peers per link; a new one beyond them replaces the longest silent (a flood from ever-new
#: addresses must neither grow the vehicle's memory nor multiply its telemetry)
MAX_PEERS = 16


class Send(NamedTuple):
    """A message a handler wants sent on the link it was received on: to ``to``, or (None) to every peer of
    the link and its default destination."""

    msg: Outgoing
    to: Addr | None


@dataclass
class Peer:
    """A client heard on a link: its address, identity (of its latest message) and own parser."""

    addr: Addr
    last_heard_wall_s: float
    parser: DatagramParser = field(default_factory=DatagramParser)
    sysid: int = 0
    compid: int = 0

    def reply(self, msg: Message) -> Send:
        """``msg`` to this peer alone."""
        return Send(msg, self.addr)


@dataclass
class LinkStats:
    """Traffic counters of one link."""

    datagrams_in: int = 0
    messages_in: int = 0
    messages_out: int = 0
    bytes_out: int = 0
    wrong_target: int = 0
    handler_errors: int = 0
    peers_replaced: int = 0  # peers forgotten to make room for a new one (:data:`MAX_PEERS`)
    signing_refused: int = 0  # frames refused for want of a good signature (sitl/mav/signing.py)


#: Highest rate a client may ask for (Hz); the physics runs at 1 kHz.
MAX_RATE_HZ = 1000.0


@dataclass
class _Stream:
    interval_s: float
    next_t_s: float = 0.0


class StreamTable:
    """The streams of one link.

    Args:
        defaults_hz: message id -> default rate (Hz).
        supported: every message id this vehicle can stream (a client may enable any of them).
    """

    def __init__(self, defaults_hz: dict[int, float], supported: set[int]) -> None:
        self.defaults_hz = dict(defaults_hz)
        self.supported = set(supported) | set(defaults_hz)
        self.streams: dict[int, _Stream] = {}
        for msg_id, hz in self.defaults_hz.items():
            self.streams[msg_id] = _Stream(1.0 / hz)
        #: Earliest time any stream is due (s): lets the caller skip :meth:`due` cheaply.
        self.next_due_s = 0.0

    def set_interval(self, msg_id: int, interval_us: float, now_s: float) -> bool:
        """SET_MESSAGE_INTERVAL semantics: >0 interval (us), 0 default rate, -1 stop. False if unsupported."""
        if msg_id not in self.supported or not math.isfinite(interval_us):
            return False
        if interval_us == -1:
            self.streams.pop(msg_id, None)
        elif interval_us == 0:
            if msg_id in self.defaults_hz:
                self.streams[msg_id] = _Stream(1.0 / self.defaults_hz[msg_id], now_s)
            else:
                self.streams.pop(msg_id, None)
        elif interval_us > 0:
            interval_s = max(interval_us * 1e-6, 1.0 / MAX_RATE_HZ)
            self.streams[msg_id] = _Stream(interval_s, now_s)
        else:
            return False
        self.next_due_s = min(self.next_due_s, now_s)
        return True

    def interval_us(self, msg_id: int) -> int:
        """GET_MESSAGE_INTERVAL: the interval (us), -1 if not streamed, 0 if unsupported."""
        if msg_id not in self.supported:
            return 0
        s = self.streams.get(msg_id)
        return -1 if s is None else round(s.interval_s * 1e6)

    def due(self, now_s: float) -> list[int]:
        """Message ids due at ``now_s`` (each stream keeps a fixed grid; missed slots are skipped)."""
        out = []
        limit = now_s + 1e-9
        if limit < self.next_due_s:
            return out
        nxt = math.inf
        for msg_id, s in self.streams.items():  # (every stream, every call: one read of its time, one write if due)
            t = s.next_t_s
            if limit >= t:
                out.append(msg_id)
                t += s.interval_s
                if t <= now_s:
                    t = now_s + s.interval_s
                s.next_t_s = t
            if t < nxt:
                nxt = t
        self.next_due_s = nxt
        return out


@dataclass
class Link:
    """One MAVLink link (GCS or offboard) of the vehicle.

    Attributes:
        name: ``gcs`` or ``offboard``.
        default_dest: where the link streams even before anyone is heard.
        streams: what it streams, at what rates.
        encoder: its identity and sequence numbers.
        peers: every client heard in the last :data:`PEER_TIMEOUT_S`, by address.
        destinations: where a broadcast goes: the default destination, then every peer.
    """

    name: str
    default_dest: Addr
    streams: StreamTable
    encoder: Encoder
    peers: dict[Addr, Peer] = field(default_factory=dict)
    stats: LinkStats = field(default_factory=LinkStats)
    destinations: tuple[Addr, ...] = ()
    #: a new peer's parser (signing gives one that checks signatures)
    parser_factory: Callable[[], DatagramParser] = DatagramParser

    def __post_init__(self) -> None:
        self._peers_changed()

    def heard(self, addr: Addr, wall_s: float) -> tuple[Peer, bool]:
        """The peer at ``addr``, heard now (and whether it is new)."""
        peer = self.peers.get(addr)
        new = peer is None
        if peer is None:
            if len(self.peers) >= MAX_PEERS:
                stalest = min(self.peers.values(), key=lambda p: p.last_heard_wall_s)
                del self.peers[stalest.addr]
                self.stats.peers_replaced += 1
            peer = self.peers[addr] = Peer(addr, wall_s, self.parser_factory())
            self._peers_changed()
        peer.last_heard_wall_s = wall_s
        return peer, new

    def expire_peers(self, wall_s: float) -> list[Addr]:
        """Forget the peers not heard for :data:`PEER_TIMEOUT_S`; their addresses."""
        gone = [a for a, p in self.peers.items() if wall_s - p.last_heard_wall_s > PEER_TIMEOUT_S]
        for addr in gone:
            del self.peers[addr]
        if gone:
            self._peers_changed()
        return gone

    def forget(self, addr: Addr) -> None:
        """Forget the peer at ``addr`` (one that sent nothing the link accepts)."""
        if self.peers.pop(addr, None) is not None:
            self._peers_changed()

    def _peers_changed(self) -> None:
        self.destinations = (self.default_dest, *(a for a in self.peers if a != self.default_dest))


#: ``handler(link, peer, msg) -> messages to send`` (see the module docstring).
Handler = Callable[[Link, Peer, Message], list[Send]]
#: The vehicle's STATUSTEXT: ``say(severity, text)``.
Say = Callable[[int, str], None]


@dataclass(frozen=True)
class Command:
    """A COMMAND_LONG or COMMAND_INT as its handler sees it.

    Attributes:
        id: the MAV_CMD.
        params: param1..param7 (COMMAND_INT: x and y as floats, still scaled by 1e7 where they are lat/lon).
        frame: COMMAND_INT's coordinate frame; None for COMMAND_LONG.
        link, peer: where it came from.
    """

    id: int
    params: tuple[float, float, float, float, float, float, float]
    frame: int | None
    link: Link
    peer: Peer


@dataclass(frozen=True)
class Outcome:
    """What a command handler returns: the ACK's MAV_RESULT, why (for a refusal), and messages for the sender,
    sent after the ACK (``replies_first``: before it)."""

    result: int
    reason: str = ""
    replies: tuple[Message, ...] = ()
    replies_first: bool = False

    @classmethod
    def of(cls, r: CommandResult) -> Outcome:
        """The outcome of a vehicle command's result."""
        return cls(r.result, r.reason)


CommandHandler = Callable[[Command], Outcome]


def refuse(say: Say, text: str, result: int = DENIED) -> Outcome:
    """A refusal the sender's user reads in STATUSTEXT."""
    say(SEV_ERROR, text)
    return Outcome(result, text)
