"""MAVLink 2 signing of the vehicle (docs/mavlink.md "MAVLink 2 signing"), on pymavlink's own signing support.

With a key (``--signing-key`` / ``--signing-key-file``, or a SETUP_SIGNING), the vehicle:

* signs every frame it sends (each link its own MAVLink ``link_id``: GCS 0, offboard 1) with a timestamp that
  never falls behind the wall clock (10 us units since 2015-01-01, the spec's);
* accepts a frame only if it is signed with the key: pymavlink checks the signature and the timestamp (newer
  than the last one accepted for its (link id, system, component) stream, and, for a stream not seen before,
  at most one minute behind our own clock). The streams' timestamps are shared by every peer of both links, so a
  captured frame replayed from another address is as stale as from the first. Unlike pymavlink's own check,
  :class:`VerifyingMAVLink` verifies the signature *before* it records the stream's timestamp: a forged frame
  with a far-future timestamp can neither lock the real sender out nor grow the table;
* refuses everything else: counted in :attr:`sitl.mav.links.LinkStats.signing_refused`, reported in STATUSTEXT
  at most once per :data:`REFUSAL_TEXT_EVERY_S` per link. With ``allow_unsigned_readonly`` an unsigned ground
  station may still read: :data:`READ_ONLY_MSG_IDS` and the :data:`READ_ONLY_COMMANDS` of COMMAND_LONG/INT;
  every write (commands, setpoints, modes, missions, parameters, TIMESYNC of the lockstep, FTP) stays refused.

SETUP_SIGNING (256) sets or replaces the key. Once a key is set only a frame signed with it passes the parser, so
only a holder of the key changes it. A vehicle without a key refuses it unless started with
``accept_first_setup`` (``--signing-accept-setup``): then, as PX4 does (its ``mavlink_sign_control.cpp``), it
accepts the first from anyone (trust on first use). Not by default: a single forged SETUP_SIGNING from anyone
on the network would lock every ground station out (tests/sitl/test_fuzz_vehicle.py sends such frames). An
all-zero key with timestamp 0 turns signing off. The key is the vehicle's (both links), for the life of the
process; it is never logged, and the server keeps datagrams holding a SETUP_SIGNING out of the tlog
(:func:`may_hold_setup_signing`).
"""

from __future__ import annotations

import hashlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from sitl.mav.codec import MAV, DatagramParser, Message, _robust
from sitl.mav.links import Handler, Link, Peer, Say, Send
from sitl.status import SEV_NOTICE, SEV_WARNING

log = logging.getLogger(__name__)

KEY_BYTES = 32
#: signing timestamps are 48-bit (the frame carries 6 bytes of them)
TIMESTAMP_LIMIT = 1 << 48
#: 2015-01-01T00:00:00Z, the origin of signing timestamps (unix s)
SIGNING_EPOCH_UNIX_S = 1420070400
#: at most one STATUSTEXT about refused frames per link this often (wall s)
REFUSAL_TEXT_EVERY_S = 5.0
#: MAVLink ``link_id`` of each of the vehicle's links in the frames it signs
LINK_IDS = {"gcs": 0, "offboard": 1}
#: messages an unsigned ground station may send with ``allow_unsigned_readonly``: HEARTBEAT, PING,
#: PARAM_REQUEST_READ, PARAM_REQUEST_LIST, MISSION_REQUEST, MISSION_REQUEST_LIST, MISSION_REQUEST_INT, and the
#: two command messages (whose command must then be one of :data:`READ_ONLY_COMMANDS`)
READ_ONLY_MSG_IDS = frozenset({0, 4, 20, 21, 40, 43, 51, 75, 76})
#: GET_MESSAGE_INTERVAL, REQUEST_MESSAGE, REQUEST_PROTOCOL_VERSION, REQUEST_AUTOPILOT_CAPABILITIES
READ_ONLY_COMMANDS = frozenset({510, 512, 519, 520})
_COMMANDS = ("COMMAND_LONG", "COMMAND_INT")


class SigningKeyError(ValueError):
    """A signing key that cannot be used; the message says why and never contains the key."""


def parse_key(text: str) -> bytes:
    """A 32-byte key from 64 hex digits (surrounding white space ignored).

    Raises:
        SigningKeyError: not 64 hex digits (the message gives the length found, never the text).
    """
    text = text.strip()
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise SigningKeyError(f"a signing key is {2 * KEY_BYTES} hex digits (0-9, a-f); got {len(text)} characters "
                              f"that are not all hex digits") from None
    if len(key) != KEY_BYTES:
        raise SigningKeyError(f"a signing key is {KEY_BYTES} bytes = {2 * KEY_BYTES} hex digits; got {len(text)}")
    return key


def load_key(hex_text: str | None, path: Path | None) -> bytes | None:
    """The key given as hex (``--signing-key``) or in a file (``--signing-key-file``: 64 hex digits, or the 32 raw
    bytes), or None if neither.

    Raises:
        SigningKeyError: both given, the file is unreadable, or the key is malformed.
    """
    if hex_text is not None and path is not None:
        raise SigningKeyError("give --signing-key or --signing-key-file, not both")
    if hex_text is not None:
        return parse_key(hex_text)
    if path is None:
        return None
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise SigningKeyError(f"cannot read the signing key file {path}: {exc.strerror or exc}") from None
    if len(raw) == KEY_BYTES:
        return raw
    try:
        return parse_key(raw.decode("ascii"))
    except (UnicodeDecodeError, SigningKeyError):
        raise SigningKeyError(f"{path}: a signing key file holds {2 * KEY_BYTES} hex digits or {KEY_BYTES} raw "
                              f"bytes ({len(raw)} bytes found)") from None


def timestamp_now(unix_s: float) -> int:
    """The signing timestamp of unix time ``unix_s``: 10 us units since 2015-01-01 (0 before it)."""
    return max(0, int((unix_s - SIGNING_EPOCH_UNIX_S) * 100_000))


def may_hold_setup_signing(data: bytes) -> bool:
    """Whether ``data`` may hold a SETUP_SIGNING frame (a MAVLink 2 header with message id 256): such a datagram
    carries a key in clear and stays out of the tlog. A false positive only leaves one datagram out."""
    i = data.find(b"\x00\x01\x00", 7)
    while i >= 7:
        if data[i - 7] == 0xFD:
            return True
        i = data.find(b"\x00\x01\x00", i + 1)
    return False


class VerifyingMAVLink(MAV.MAVLink):
    """pymavlink's parser, with its signature check in the safe order: the signature first, then pymavlink's own
    timestamp rules (which record the stream's timestamp). Its receiving clock is kept at the wall clock, so the
    one-minute rule for a new stream holds however long the vehicle has run.

    Args:
        unix_clock: the wall clock (unix s).
    """

    def __init__(self, unix_clock: Callable[[], float]) -> None:
        super().__init__(None)
        self._unix_clock = unix_clock

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:  # noqa: N803
        s = self.signing
        if hashlib.sha256(s.secret_key + bytes(msgbuf[:-6])).digest()[:6] != msgbuf[-6:]:
            return False
        s.timestamp = max(s.timestamp, timestamp_now(self._unix_clock()))
        return super().check_signature(msgbuf, srcSystem, srcComponent)


@dataclass(frozen=True)
class SigningConfig:
    """How the vehicle signs (the command line's choice).

    Attributes:
        key: the 32-byte secret key, or None (signing off until a SETUP_SIGNING sets one). Never in a repr.
        allow_unsigned_readonly: let unsigned ground stations read (module docstring).
        accept_first_setup: without a key, accept an unsigned SETUP_SIGNING (trust on first use, as PX4).
    """

    key: bytes | None = field(default=None, repr=False)
    allow_unsigned_readonly: bool = False
    accept_first_setup: bool = False

    def __post_init__(self) -> None:
        if self.key is not None and len(self.key) != KEY_BYTES:
            raise SigningKeyError(f"a signing key is {KEY_BYTES} bytes, got {len(self.key)}")


class VehicleSigning:
    """The vehicle's signing: the key, each link's sending and receiving state, the refusals.

    Args:
        config: the key and the read-only choice.
        links: the server's links (their encoders are set to sign; their new peers get verifying parsers).
        say: the vehicle's STATUSTEXT.
        wall: the server's wall clock (s), for the rate of the refusal STATUSTEXT.
        unix_clock: unix time (s), for signing timestamps.
    """

    def __init__(self, config: SigningConfig, links: dict[str, Link], say: Say, wall: Callable[[], float],
                 unix_clock: Callable[[], float] = time.time) -> None:
        self.allow_unsigned_readonly = config.allow_unsigned_readonly
        self.accept_first_setup = config.accept_first_setup
        self.links = links
        self.say = say
        self.wall = wall
        self.unix_clock = unix_clock
        #: (link id, system, component) -> newest timestamp accepted: one table for every peer of every link
        self.stream_timestamps: dict[tuple[int, int, int], int] = {}
        self._rx = {name: MAV.MAVLinkSigning() for name in links}
        self._last_text_wall: dict[str, float] = {}
        self._unsaid: dict[str, int] = {}
        self.handlers: dict[str, Handler] = {"SETUP_SIGNING": self.on_setup_signing}
        for name, link in links.items():
            rx = self._rx[name]
            rx.stream_timestamps = self.stream_timestamps
            rx.allow_unsigned_callback = self._unsigned_callback(link)
            link.parser_factory = self._parser_factory(rx)
            enc = link.encoder
            enc.mav.signing.link_id = LINK_IDS.get(name, len(LINK_IDS))
            enc.timestamp_now = self._timestamp_now
        self._key: bytes | None = None
        self.set_key(config.key)

    @property
    def active(self) -> bool:
        """True while a key is set (everything unsigned is refused, but for the read-only set if allowed)."""
        return self._key is not None

    def _timestamp_now(self) -> int:
        return timestamp_now(self.unix_clock())

    def _parser_factory(self, rx: MAV.MAVLinkSigning) -> Callable[[], DatagramParser]:
        def new_parser() -> DatagramParser:
            mav = _robust(VerifyingMAVLink(self.unix_clock))
            mav.signing = rx
            return DatagramParser(mav)
        return new_parser

    def set_key(self, key: bytes | None, initial_timestamp: int = 0) -> None:
        """Sign with ``key`` from now on on every link (None: signing off), timestamps from at least
        ``initial_timestamp`` and the wall clock."""
        self._key = key
        ts = max(initial_timestamp, self._timestamp_now())
        for name, link in self.links.items():
            tx = link.encoder.mav.signing
            tx.secret_key, tx.sign_outgoing = key, key is not None
            tx.timestamp = max(tx.timestamp, ts)
            rx = self._rx[name]
            rx.secret_key = key
            rx.timestamp = max(rx.timestamp, ts)

    # ------------------------------------------------------------------ refusing
    def _unsigned_callback(self, link: Link) -> Callable[[MAV.MAVLink, int], bool]:
        """pymavlink's ``allow_unsigned_callback`` of ``link``: called for an unsigned or badly signed frame."""
        def allow(mav: MAV.MAVLink, msg_id: int) -> bool:
            if self.allow_unsigned_readonly and msg_id in READ_ONLY_MSG_IDS:
                return True
            self.refused(link, _msg_name(msg_id))
            return False
        return allow

    def admit(self, link: Link, peer: Peer, msg: Message) -> bool:
        """Whether an unsigned ``msg`` that passed the parser (the read-only set) may be handled: a command only
        if it is read-only. A refusal is counted and reported."""
        mtype = msg.get_type()
        if mtype not in _COMMANDS or msg.command in READ_ONLY_COMMANDS:
            return True
        self.refused(link, f"{mtype} {msg.command}")
        return False

    def refused(self, link: Link, what: str) -> None:
        """Count a refused frame on ``link`` and say so, at most once per :data:`REFUSAL_TEXT_EVERY_S`."""
        link.stats.signing_refused += 1
        name = link.name
        self._unsaid[name] = self._unsaid.get(name, 0) + 1
        now = self.wall()
        if now - self._last_text_wall.get(name, -1e18) >= REFUSAL_TEXT_EVERY_S:
            self._last_text_wall[name] = now
            n, self._unsaid[name] = self._unsaid[name], 0
            self.say(SEV_WARNING, f"Unsigned refused: {n} {what} ({name})")  # or badly signed, or replayed

    def counts(self) -> dict[str, dict[str, int]]:
        """pymavlink's signing counters and our refusals, per link (no key material)."""
        return {name: {"signed_in": rx.sig_count, "good_signatures": rx.goodsig_count,
                       "bad_signatures": rx.badsig_count, "unsigned_accepted": rx.unsigned_count,
                       "refused": self.links[name].stats.signing_refused}
                for name, rx in self._rx.items()}

    # ------------------------------------------------------------------ SETUP_SIGNING
    def on_setup_signing(self, link: Link, peer: Peer, msg: Message) -> list[Send]:
        """SETUP_SIGNING (module docstring); no reply (the message has none)."""
        if self.active and not msg._signed:  # the parser passes none such; a second lock
            self.refused(link, "SETUP_SIGNING")
            return []
        if not self.active and not self.accept_first_setup:
            self.refused(link, "SETUP_SIGNING")  # no key set, and trust on first use not chosen
            return []
        key = bytes(msg.secret_key)
        if not any(key) and msg.initial_timestamp == 0:
            if self.active:
                self.set_key(None)
                self.say(SEV_NOTICE, f"MAVLink signing turned off by system {peer.sysid}")
            return []
        ts = int(msg.initial_timestamp)
        if len(key) != KEY_BYTES or not 0 <= ts < TIMESTAMP_LIMIT - 2**32:  # room for 4e9 frames after it
            self.say(SEV_WARNING, "SETUP_SIGNING refused: initial timestamp beyond 48 bits")
            return []
        self.set_key(key, ts)
        self.say(SEV_NOTICE, f"MAVLink signing key set by system {peer.sysid} on the {link.name} link")
        log.info("signing key set by SETUP_SIGNING from system %d on the %s link", peer.sysid, link.name)
        return []


def _msg_name(msg_id: int) -> str:
    cls = MAV.mavlink_map.get(msg_id)
    return cls.msgname if cls is not None else f"id {msg_id}"
