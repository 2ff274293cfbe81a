"""MAVLink 2 signing of the offboard's link (docs/mavlink.md "MAVLink 2 signing"), on pymavlink's own support.

With a key (``--signing-key HEX`` or ``--signing-key-file PATH``, the vehicle's), :class:`offboard.link.MavCodec`
signs every frame it sends (link id :data:`LINK_ID`, timestamps never behind the wall clock) and accepts only
frames signed with the key: unsigned, wrongly signed and replayed vehicle telemetry is ignored and counted
(``LinkStats.signing_refused``). pymavlink records a stream's timestamp before it checks the signature; the
decoder here (:class:`VerifyingMAVLink`) checks the signature first, so a forged frame with a far-future
timestamp cannot make the vehicle's own frames look stale. The key never reaches a log, a report or a repr.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

KEY_BYTES = 32
#: our MAVLink link id in the frames we sign (the vehicle tells its own streams apart by link id)
LINK_ID = 0
_EPOCH_2015_UNIX_S = 1420070400


class SigningKeyError(ValueError):
    """The key given cannot be used; the message never contains it."""


def read_key(hex_text: str | None, path: Path | None) -> bytes | None:
    """The key from ``--signing-key`` (64 hex digits) or ``--signing-key-file`` (64 hex digits or 32 raw bytes);
    None if neither is given.

    Raises:
        SigningKeyError: both given, the file unreadable, or not a 32-byte key.
    """
    if hex_text is not None and path is not None:
        raise SigningKeyError("give --signing-key or --signing-key-file, not both")
    if path is not None:
        try:
            raw = path.read_bytes()
        except OSError as exc:
            raise SigningKeyError(f"cannot read the signing key file {path}: {exc.strerror or exc}") from None
        if len(raw) == KEY_BYTES:
            return raw
        hex_text = raw.decode("ascii", "replace")
    if hex_text is None:
        return None
    digits = hex_text.strip()
    try:
        key = bytes.fromhex(digits)
    except ValueError:
        key = b""
    if len(key) != KEY_BYTES:
        where = f"{path}: " if path is not None else ""
        raise SigningKeyError(f"{where}a signing key is {2 * KEY_BYTES} hex digits ({KEY_BYTES} bytes; a file may "
                              f"also hold the raw bytes); got {len(digits)} characters")
    return key


def signing_timestamp(unix_s: float) -> int:
    """The MAVLink signing timestamp of unix time ``unix_s`` (10 us since 2015-01-01)."""
    return max(0, int((unix_s - _EPOCH_2015_UNIX_S) * 100_000))


class VerifyingMAVLink(mavlink.MAVLink):
    """pymavlink's decoder, checking a signature before pymavlink's timestamp rules record the stream; its own
    clock follows the wall clock (the one-minute rule for a new stream).

    Args:
        unix_clock: unix time (s).
    """

    def __init__(self, unix_clock: Callable[[], float] = time.time) -> None:
        super().__init__(None)
        self._unix_clock = unix_clock

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:  # noqa: N803
        s = self.signing
        if hashlib.sha256(s.secret_key + bytes(msgbuf[:-6])).digest()[:6] != msgbuf[-6:]:
            return False
        s.timestamp = max(s.timestamp, signing_timestamp(self._unix_clock()))
        return super().check_signature(msgbuf, srcSystem, srcComponent)


def enable(encoder: mavlink.MAVLink, decoder: mavlink.MAVLink, key: bytes,
           unix_clock: Callable[[], float] = time.time) -> None:
    """Sign what ``encoder`` packs and accept only what is signed in ``decoder`` (unsigned frames raise pymavlink's
    "Invalid signature", which the robust parser turns into bad data)."""
    now = signing_timestamp(unix_clock())
    for mav in (encoder, decoder):
        mav.signing.secret_key = key
        mav.signing.timestamp = now
    encoder.signing.sign_outgoing = True
    encoder.signing.link_id = LINK_ID
    decoder.signing.allow_unsigned_callback = None
