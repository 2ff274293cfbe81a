"""A MAVLink link of the vehicle, the peers heard on it, and what a microservice's handler returns.

Every microservice of :mod:`sitl.mav` has the same face: a handler table from message type (or command id) to
a function ``handler(link, peer, msg) -> list[Send]``; the server routes each received message to its handler
and frames and sends what it returns. A handler never packs bytes and never sees a socket.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, NamedTuple

from sitl.mav.codec import DatagramParser, Encoder, Message

if TYPE_CHECKING:
    from sitl.mav.streams import StreamTable  # streams' commands use this module: no import at run time

Addr = tuple[str, int]

#: A peer heard within this many wall seconds is sent everything the link broadcasts (docs/mavlink.md).
PEER_TIMEOUT_S = 10.0


class Send(NamedTuple):
    """A message a handler wants sent on the link it was received on: to ``to``, or (None) to every peer of
    the link and its default destination."""

    msg: Message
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

    def __post_init__(self) -> None:
        self._peers_changed()

    def heard(self, addr: Addr, wall_s: float) -> tuple[Peer, bool]:
        """The peer at ``addr``, heard now (and whether it is new)."""
        peer = self.peers.get(addr)
        new = peer is None
        if peer is None:
            peer = self.peers[addr] = Peer(addr, wall_s)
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

    def _peers_changed(self) -> None:
        self.destinations = (self.default_dest, *(a for a in self.peers if a != self.default_dest))


#: ``handler(link, peer, msg) -> messages to send`` (see the module docstring).
Handler = Callable[[Link, Peer, Message], list[Send]]
