"""MAVLink 2 signing of the vehicle's protocol core (in memory, no sockets): what passes, what is refused.

The clients are pymavlink's own codec with pymavlink's own signing (``MAVLink.signing``), the reference a
ground station uses; the replies are checked with a pymavlink parser holding the key.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink
from test_server import CLIENT, Harness, of

from sitl.mav.server import MavServer
from sitl.mav.signing import (
    REFUSAL_TEXT_EVERY_S,
    SigningConfig,
    SigningKeyError,
    load_key,
    may_hold_setup_signing,
    timestamp_now,
)
from sitl.status import Mode

KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(100, 132))
ARM = 400


def _sign(mav: mavlink.MAVLink, key: bytes | None, link_id: int = 0, timestamp: int | None = None) -> None:
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = key is not None
    mav.signing.link_id = link_id
    mav.signing.timestamp = timestamp_now(time.time()) if timestamp is None else timestamp


class SignedHarness(Harness):
    """The test_server harness with a signing vehicle; its client signs with ``client_key`` (None: unsigned)."""

    def __init__(self, key: bytes | None = KEY, client_key: bytes | None = KEY, readonly: bool = False,
                 accept_setup: bool = False) -> None:
        super().__init__()
        self.server = MavServer(self.vehicle, 1, {"gcs": ("127.0.0.1", 14550), "offboard": ("127.0.0.1", 14540)},
                                lambda link, frames, addr: self.sent.extend((link, f, addr) for f in frames),
                                lambda: self.wall, signing=SigningConfig(key, readonly, accept_setup))
        _sign(self.client, client_key)
        self.parser.signing.secret_key = key  # replies must verify with the vehicle's key
        self.tapped: list[bytes] = []
        self.server.tap = self.tapped.append

    def raw(self, data: bytes, addr=CLIENT, link: str = "gcs") -> list:
        self.sent.clear()
        self.server.receive(link, addr, data)
        return self.replies()

    def texts(self) -> list[str]:
        self.server.tick()
        return [m.text for m in of(self.replies("gcs"), "STATUSTEXT")]


def test_key_parsing_errors_are_clear_and_never_show_the_key(tmp_path: Path) -> None:
    assert load_key(KEY.hex(), None) == KEY
    assert load_key(f"  {KEY.hex().upper()}\n", None) == KEY
    (tmp_path / "hex").write_text(KEY.hex() + "\n")
    (tmp_path / "raw").write_bytes(KEY)
    assert load_key(None, tmp_path / "hex") == KEY == load_key(None, tmp_path / "raw")
    assert load_key(None, None) is None
    bad = KEY.hex()[:-2] + "zz"
    for args, match in (((KEY.hex()[:-2], None), "64 hex digits"), ((bad, None), "not all hex"),
                        ((KEY.hex(), tmp_path / "hex"), "not both"), ((None, tmp_path / "nope"), "cannot read")):
        with pytest.raises(SigningKeyError, match=match) as err:
            load_key(*args)
        assert KEY.hex()[:10] not in str(err.value) and bad[:10] not in str(err.value)
    assert KEY.hex() not in repr(SigningConfig(KEY)) and str(KEY) not in repr(SigningConfig(KEY))


def test_unsigned_and_wrongly_signed_writes_are_refused_counted_and_said_at_a_limited_rate() -> None:
    for client_key in (None, OTHER_KEY):
        h = SignedHarness(client_key=client_key)
        before = h.vehicle.params["MPC_XY_VEL_MAX"]
        assert h.command(ARM, 1) == []
        assert h.command(176, 1, 4, 3) == []  # DO_SET_MODE Hold
        assert h.send(h.client.set_mode_encode(1, 1, Mode.POSCTL.custom_mode)) == []
        assert h.send(h.client.param_set_encode(1, 1, b"MPC_XY_VEL_MAX", 3.0, 9)) == []
        assert h.send(h.client.mission_count_encode(1, 1, 1, 0)) == []
        assert h.send(h.client.set_attitude_target_encode(0, 1, 1, 0x07, [1, 0, 0, 0], 0, 0, 0, 0.9)) == []
        assert not h.vehicle.armed and h.vehicle.mode is not Mode.POSCTL
        assert h.vehicle.params["MPC_XY_VEL_MAX"] == before
        assert h.server.links["gcs"].stats.signing_refused == 6
        texts = h.texts()
        assert len(texts) == 1 and "Unsigned refused" in texts[0]  # one, not six
        h.command(ARM, 1)
        assert h.texts() == []  # within the 5 s
        h.wall += REFUSAL_TEXT_EVERY_S
        h.command(ARM, 1)
        assert h.texts() == ["Unsigned refused: 7 COMMAND_LONG (gcs)"]  # 5 + 1 unsaid since the first, and this one
        assert not h.vehicle.armed


def test_the_right_key_commands_and_every_reply_is_signed() -> None:
    h = SignedHarness()
    h.step(0.5)
    acks = of(h.command(ARM, 1), "COMMAND_ACK")
    assert acks and acks[0].result == 0 and h.vehicle.armed
    assert acks[0]._signed  # verified with the key by pymavlink's parser
    h.step(0.05)
    assert all(m._signed for m in h.replies())


def test_a_replayed_command_is_refused_from_any_address() -> None:
    h = SignedHarness()
    h.step(0.5)
    arm = h.client.command_long_encode(1, 1, ARM, 0, 1, *[math.nan] * 6).pack(h.client)
    assert of(h.raw(arm), "COMMAND_ACK")[0].result == 0
    disarm = h.client.command_long_encode(1, 1, ARM, 0, 0, *[math.nan] * 6).pack(h.client)
    assert of(h.raw(disarm), "COMMAND_ACK")[0].result == 0 and not h.vehicle.armed
    for addr in (CLIENT, ("127.0.0.1", 50001)):
        assert h.raw(arm, addr) == []
        assert not h.vehicle.armed
    assert h.server.links["gcs"].stats.signing_refused == 2


def test_a_forged_future_timestamp_does_not_lock_the_real_sender_out() -> None:
    """pymavlink alone records a stream's timestamp before checking the signature; the vehicle checks first."""
    h = SignedHarness()
    h.step(0.5)
    forger = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)  # the client's identity and link id
    _sign(forger, OTHER_KEY, timestamp=timestamp_now(time.time()) + 10**12)
    assert h.raw(forger.command_long_encode(1, 1, ARM, 0, 1, *[math.nan] * 6).pack(forger)) == []
    assert of(h.command(ARM, 1), "COMMAND_ACK")[0].result == 0  # the real sender, with a present-day timestamp


def test_a_new_stream_more_than_a_minute_old_is_refused() -> None:
    h = SignedHarness()
    h.step(0.5)
    now = timestamp_now(time.time())
    _sign(h.client, KEY, link_id=7, timestamp=now - 61 * 100_000)
    assert h.command(ARM, 1) == [] and not h.vehicle.armed
    _sign(h.client, KEY, link_id=8, timestamp=now - 30 * 100_000)
    assert of(h.command(ARM, 1), "COMMAND_ACK")[0].result == 0


def test_read_only_lets_an_unsigned_station_read_but_not_write() -> None:
    h = SignedHarness(client_key=None, readonly=True)
    h.step(0.1)
    assert h.send(h.client.heartbeat_encode(6, 8, 0, 0, 4, 3)) == []
    values = of(h.send(h.client.param_request_read_encode(1, 1, b"MPC_XY_VEL_MAX", -1)), "PARAM_VALUE")
    assert values and values[0].param_id == "MPC_XY_VEL_MAX"
    assert of(h.send(h.client.mission_request_list_encode(1, 1, 0)), "MISSION_COUNT")
    got = h.command(512, 148)  # REQUEST_MESSAGE AUTOPILOT_VERSION
    assert of(got, "COMMAND_ACK")[0].result == 0 and of(got, "AUTOPILOT_VERSION")
    h.send(h.client.param_request_list_encode(1, 1))
    h.step(0.05)
    assert len(of(h.replies(), "PARAM_VALUE")) > 10
    assert h.command(ARM, 1) == [] and h.command(511, 30, 1e5) == []  # a write, and a stream rate
    assert h.send(h.client.param_set_encode(1, 1, b"MPC_XY_VEL_MAX", 3.0, 9)) == []
    assert h.send(h.client.mission_clear_all_encode(1, 1, 0)) == []
    assert not h.vehicle.armed and h.server.links["gcs"].stats.signing_refused == 4


def test_an_unsigned_newcomer_is_not_made_a_peer() -> None:
    h = SignedHarness(client_key=None)
    h.send(h.client.heartbeat_encode(6, 8, 0, 0, 4, 3))
    assert h.server.links["gcs"].peers == {}
    r = SignedHarness(client_key=None, readonly=True)
    r.send(r.client.heartbeat_encode(6, 8, 0, 0, 4, 3))
    assert CLIENT in r.server.links["gcs"].peers


def test_without_a_key_setup_signing_is_refused_by_default() -> None:
    h = SignedHarness(key=None, client_key=None)
    h.raw(h.client.setup_signing_encode(1, 1, list(KEY), timestamp_now(time.time())).pack(h.client))
    assert not h.server.signing.active and h.server.links["gcs"].stats.signing_refused == 1


def test_setup_signing_as_px4_first_from_anyone_then_only_signed_and_never_in_the_tlog() -> None:
    h = SignedHarness(key=None, client_key=None, accept_setup=True)
    h.step(0.5)
    setup = h.client.setup_signing_encode(1, 1, list(KEY), timestamp_now(time.time()))
    data = setup.pack(h.client)
    assert may_hold_setup_signing(data)
    h.raw(data)
    assert h.server.signing.active and not any(KEY in t for t in h.tapped)
    assert h.command(ARM, 1) == []  # unsigned, now refused
    h.raw(h.client.setup_signing_encode(1, 1, list(OTHER_KEY), 0).pack(h.client))  # an unsigned re-key: refused
    _sign(h.client, KEY)
    h.parser.signing.secret_key = KEY
    assert of(h.command(ARM, 1), "COMMAND_ACK")[0].result == 0  # still KEY
    h.raw(h.client.setup_signing_encode(1, 1, [0] * 32, 0).pack(h.client))  # signed all-zero: signing off
    assert not h.server.signing.active
    _sign(h.client, None)
    h.parser.signing.secret_key = None
    assert of(h.command(ARM, 0), "COMMAND_ACK")[0].result == 0
    assert not any(KEY in t or OTHER_KEY in t for t in h.tapped)


def test_the_setup_signing_detector_is_not_fooled_by_ordinary_frames() -> None:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    frames = [mav.set_attitude_target_encode(i, 1, 1, 0, [1, 0, 0, 0], 0, 0, 0, 0.5).pack(mav) for i in range(50)]
    frames += [mav.heartbeat_encode(2, 12, 1, 0, 3, 3).pack(mav), mav.param_request_list_encode(1, 1).pack(mav)]
    assert not any(may_hold_setup_signing(f) for f in frames)
    _sign(mav, KEY)
    assert may_hold_setup_signing(frames[0] + mav.setup_signing_encode(1, 1, list(KEY), 5).pack(mav))


def test_setup_signing_with_a_timestamp_beyond_48_bits_is_refused_and_the_vehicle_goes_on() -> None:
    """(The fuzzer found it: such a timestamp made every later frame unpackable.)"""
    h = SignedHarness(key=None, client_key=None, accept_setup=True)
    h.raw(h.client.setup_signing_encode(1, 1, list(KEY), 2**64 - 1).pack(h.client))
    assert not h.server.signing.active
    assert any("SETUP_SIGNING refused" in t for t in h.texts())
    h.step(1.0)
    assert of(h.replies(), "HEARTBEAT")


def test_a_known_peers_unsigned_timesync_is_refused_and_a_signed_one_answered() -> None:
    """(A known peer's datagram of one TIMESYNC skips the parser while signing is off, never while it is on.)"""
    h = SignedHarness()
    h.command(520)  # signed: the client is now a known peer
    unsigned = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    assert h.raw(unsigned.timesync_encode(0, 77).pack(unsigned)) == []
    assert h.server.links["gcs"].stats.signing_refused == 1
    (reply,) = of(h.send(h.client.timesync_encode(0, 78)), "TIMESYNC")
    assert reply.ts1 == 78 and reply._signed
