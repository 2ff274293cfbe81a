"""The MAVLink protocol core over an in-memory transport (no sockets): params, commands, streams."""

from __future__ import annotations

import math
import struct

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl.airframe import load_airframe
from sitl.mav.server import MavServer
from sitl.vehicle import Mode, Vehicle
from sitl.vehicle_params import make_param_table

CLIENT = ("127.0.0.1", 50000)


class Harness:
    """A vehicle + server, a client codec, and the datagrams the server sent."""

    def __init__(self, sysid: int = 1) -> None:
        af = load_airframe("paper")
        params = make_param_table(af, sysid=sysid)
        self.vehicle = Vehicle(af, params)
        params.on_change = self.vehicle.on_param_change
        self.wall = 0.0
        self.sent: list[tuple[str, bytes, object]] = []
        self.server = MavServer(self.vehicle, sysid, {"gcs": ("127.0.0.1", 14550), "offboard": ("127.0.0.1", 14540)},
                                lambda link, frames, addr: self.sent.extend((link, f, addr) for f in frames),
                                lambda: self.wall)
        self.client = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True

    def send(self, msg: mavlink.MAVLink_message, link: str = "gcs") -> list[mavlink.MAVLink_message]:
        """Deliver ``msg`` and return what the server answered (decoded)."""
        self.sent.clear()
        self.server.receive(link, CLIENT, msg.pack(self.client))
        return self.replies()

    def replies(self, link: str | None = None) -> list[mavlink.MAVLink_message]:
        out = []
        for name, data, _ in self.sent:
            if link is not None and name != link:
                continue
            out.extend(m for m in self.parser.parse_buffer(data) or [] if not isinstance(m, mavlink.MAVLink_bad_data))
        self.sent.clear()
        return out

    def command(self, cmd: int, *params: float, confirmation: int = 0, target: int = 1) -> list:
        p = list(params) + [math.nan] * (7 - len(params))
        return self.send(self.client.command_long_encode(target, 1, cmd, confirmation, *p))

    def step(self, seconds: float) -> None:
        for _ in range(round(seconds / self.vehicle.plant.dt_s)):
            self.vehicle.step()
            self.server.tick()


def of(msgs, mtype):
    return [m for m in msgs if m.get_type() == mtype]


@pytest.fixture
def h() -> Harness:
    return Harness()


def test_param_list_is_paced_consistent_and_complete(h):
    assert h.send(h.client.param_request_list_encode(1, 1)) == []  # nothing in the same tick: paced
    seen = {}
    for _ in range(50):
        h.server.tick()
        for m in of(h.replies(), "PARAM_VALUE"):
            seen[m.param_index] = m
    count = len(h.vehicle.params)
    assert sorted(seen) == list(range(count))
    assert {m.param_count for m in seen.values()} == {count}


def test_int32_params_travel_bytewise(h):
    (pv,) = of(h.send(h.client.param_request_read_encode(1, 1, b"SYS_AUTOSTART", -1)), "PARAM_VALUE")
    assert pv.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 10015


def test_param_set_echoes_and_refuses_wrong_type_or_unknown_name(h):
    (pv,) = of(h.send(h.client.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 3.5, mavlink.MAV_PARAM_TYPE_REAL32)),
               "PARAM_VALUE")
    assert pv.param_value == 3.5 and h.vehicle.params["MIS_TAKEOFF_ALT"] == 3.5
    bits = struct.unpack("<f", struct.pack("<i", 7))[0]
    replies = h.send(h.client.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", bits, mavlink.MAV_PARAM_TYPE_INT32))
    assert h.vehicle.params["MIS_TAKEOFF_ALT"] == 3.5  # unchanged
    h.server.tick()
    replies += h.replies()
    assert of(replies, "PARAM_VALUE")[0].param_value == 3.5
    assert any("refused" in m.text for m in of(replies, "STATUSTEXT"))
    before = dict(h.vehicle.params.values)
    replies = h.send(h.client.param_set_encode(1, 1, b"NO_SUCH_PARAM", 1.0, mavlink.MAV_PARAM_TYPE_REAL32))
    h.server.tick()
    replies += h.replies()
    assert h.vehicle.params.values == before
    assert of(replies, "PARAM_VALUE") == []
    assert any("unknown param" in m.text for m in of(replies, "STATUSTEXT"))


def test_out_of_range_param_is_refused_unchanged(h):
    (pv,) = of(h.send(h.client.param_set_encode(1, 1, b"COM_OF_LOSS_T", -5.0, mavlink.MAV_PARAM_TYPE_REAL32)),
               "PARAM_VALUE")
    assert pv.param_value == 1.0


def test_request_message_acks_first_then_sends(h):
    replies = h.command(512, 148)
    assert [m.get_type() for m in replies] == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
    ack, ver = replies
    assert ack.command == 512 and ack.result == 0 and (ack.target_system, ack.target_component) == (255, 190)
    assert ver.capabilities & 8192 and ver.capabilities & 16  # MAVLINK2, PARAM_ENCODE_BYTEWISE
    assert not ver.capabilities & 32  # no FTP claimed
    assert [m.get_type() for m in h.command(520, 1)] == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
    assert [m.get_type() for m in h.command(512, 242)] == ["COMMAND_ACK", "HOME_POSITION"]
    (ack,) = h.command(512, 435)  # AVAILABLE_MODES: not implemented -> UNSUPPORTED, nothing else
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED


def test_unknown_command_is_unsupported_and_nan_params_refused(h):
    (ack,) = h.command(31000)
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
    replies = h.command(400, math.nan)
    h.server.tick()
    replies += h.replies()
    assert of(replies, "COMMAND_ACK")[0].result == mavlink.MAV_RESULT_DENIED
    assert of(replies, "STATUSTEXT")
    assert not h.vehicle.armed


def test_resent_command_gets_the_same_ack_without_a_second_action(h):
    (a1,) = of(h.command(400, 1, confirmation=0), "COMMAND_ACK")
    assert a1.result == 0 and h.vehicle.armed
    h.vehicle.disarm()
    (a2,) = of(h.command(400, 1, confirmation=1), "COMMAND_ACK")  # a resend (confirmation > 0)
    assert a2.result == a1.result
    assert not h.vehicle.armed  # not executed again


def test_wrong_target_is_ignored(h):
    assert h.command(400, 1, target=42) == []
    assert not h.vehicle.armed
    assert h.server.links["gcs"].stats.wrong_target == 1


def test_offboard_mode_refused_without_setpoints_then_accepted(h):
    replies = h.command(176, 1, 6, 0)
    assert of(replies, "COMMAND_ACK")[0].result == mavlink.MAV_RESULT_DENIED
    sp = h.client.set_position_target_local_ned_encode(0, 1, 1, 1, 2552, 0, 0, -2, 0, 0, 0, 0, 0, 0, 0, 0)
    h.send(sp, "offboard")
    (ack,) = of(h.command(176, 1, 6, 0), "COMMAND_ACK")
    assert ack.result == 0 and h.vehicle.mode == Mode.OFFBOARD


@pytest.mark.parametrize("bad", [math.nan, math.inf, 1e9])
def test_bad_setpoints_are_rejected_and_counted(h, bad):
    sp = h.client.set_position_target_local_ned_encode(0, 1, 1, 1, 2552, bad, 0, -2, 0, 0, 0, 0, 0, 0, 0, 0)
    h.send(sp, "offboard")
    assert h.vehicle.counters.setpoints_rejected == 1 and h.vehicle.counters.setpoints_accepted == 0
    wrong_frame = h.client.set_position_target_local_ned_encode(0, 1, 1, 6, 2552, 0, 0, -2, 0, 0, 0, 0, 0, 0, 0, 0)
    h.send(wrong_frame, "offboard")
    assert h.vehicle.counters.setpoints_rejected == 2


def test_set_and_get_message_interval_and_stream_rate_in_sim_time(h):
    (ack,) = h.command(511, 30, 100_000)  # ATTITUDE at 10 Hz on the GCS link
    assert ack.result == 0
    replies = h.command(510, 30)
    assert of(replies, "MESSAGE_INTERVAL")[0].interval_us == 100_000
    h.step(1.0)
    assert 9 <= len(of(h.replies("gcs"), "ATTITUDE")) <= 11
    h.command(511, 30, -1)
    h.step(0.5)
    assert of(h.replies("gcs"), "ATTITUDE") == []
    h.step(1.0)
    assert 249 <= len(of(h.replies("offboard"), "ATTITUDE")) <= 251  # the other link keeps its 250 Hz
    (ack,) = h.command(511, 9999, 1000)
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED


def test_ping_and_timesync_answer_the_sender(h):
    (ping,) = h.send(h.client.ping_encode(123, 7, 0, 0))
    assert (ping.target_system, ping.target_component, ping.seq, ping.time_usec) == (255, 190, 7, 123)
    (ts,) = h.send(h.client.timesync_encode(0, 555))
    assert (ts.tc1, ts.ts1) == (0, 555)  # at boot the vehicle's clock reads 0 ns
    h.step(0.25)
    h.sent.clear()
    h.server.receive("gcs", CLIENT, h.client.timesync_encode(0, 556).pack(h.client))
    assert [(link, addr) for link, _, addr in h.sent] == [("gcs", CLIENT)]  # to the sender alone
    (ts,) = of(h.replies(), "TIMESYNC")
    assert (ts.tc1, ts.ts1) == (250_000_000, 556)  # simulated time in ns, the request's stamp echoed
    h.server.receive("gcs", CLIENT, h.client.timesync_encode(7, 556).pack(h.client))
    assert of(h.replies(), "TIMESYNC") == []  # a reply (tc1 != 0) is not answered


def test_missions_count_zero_for_every_type(h):
    for mtype in (0, 1, 2):
        (mc,) = h.send(h.client.mission_request_list_encode(1, 1, mtype))
        assert (mc.count, mc.mission_type) == (0, mtype)


def test_ftp_is_nakked_so_clients_fall_back(h):
    req = bytearray(251)
    req[0:2] = (5).to_bytes(2, "little")
    req[3] = 4  # OpenFileRO
    (r,) = h.send(h.client.file_transfer_protocol_encode(0, 1, 1, list(req)))
    payload = bytes(r.payload)
    assert int.from_bytes(payload[0:2], "little") == 6 and payload[3] == 129 and payload[12] == 10


def test_garbage_truncated_and_unknown_ids_are_counted_not_raised(h):
    hb = h.client.heartbeat_encode(6, 8, 0, 0, 0, 3).pack(h.client)
    h.server.receive("gcs", CLIENT, hb)
    stats = h.server.links["gcs"].peers[CLIENT].parser.stats
    assert (stats.bad_data, stats.unknown_ids, stats.truncated, stats.messages) == (0, 0, 0, 1)
    h.server.receive("gcs", CLIENT, b"\x00\xff garbage")
    assert stats.bad_data >= 1 and stats.unknown_ids == 0 and stats.truncated == 0
    bad = stats.bad_data
    h.server.receive("gcs", CLIENT, hb[:7])
    assert stats.truncated == 1 and stats.bad_data == bad and stats.unknown_ids == 0
    unknown = bytearray(hb)
    unknown[7:10] = (0x3039).to_bytes(3, "little")  # message id 12345: not in the dialect (CRC cannot be checked)
    h.server.receive("gcs", CLIENT, bytes(unknown))
    assert stats.unknown_ids == 1 and stats.bad_data == bad and stats.messages == 1
    (ack,) = h.command(400, 1)  # still answering
    assert ack.result == 0


def test_qgc_connect_sequence_is_answered_without_hanging(h):
    """QGroundControl's initial connect: version, protocol version, modes/metadata (refused), params, missions."""
    import struct as _struct

    from pymavlink.generator.mavcrc import x25crc

    assert [m.get_type() for m in h.command(512, 148)] == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
    h.sent.clear()
    h.server.receive("gcs", CLIENT, h.client.command_long_encode(1, 1, 519, 0, 1, 0, 0, 0, 0, 0, 0).pack(h.client))
    frames = [data for _, data, _ in h.sent]
    acks = [m for m in h.parser.parse_buffer(frames[0]) or [] if m.get_type() == "COMMAND_ACK"]
    assert acks and acks[0].command == 519 and acks[0].result == 0
    pv = frames[1]
    msg_id = pv[7] | pv[8] << 8 | pv[9] << 16
    assert msg_id == 300
    crc = x25crc(pv[1:-2])
    crc.accumulate(bytes([217]))
    assert _struct.unpack("<H", pv[-2:])[0] == crc.crc
    assert _struct.unpack("<HHH", (pv[10:-2] + bytes(6))[:6]) == (200, 100, 200)
    for mid in (435, 397, 395):
        (ack,) = h.command(512, mid)
        assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
    (mc,) = h.send(h.client.mission_request_list_encode(1, 1, 0))
    assert mc.count == 0


def test_a_timesync_alone_in_its_datagram_is_answered_and_counted_as_any_message():
    """(A known peer's datagram of one TIMESYNC skips the parser: sitl.mav.codec.read_timesync.)"""
    h = Harness()
    h.step(0.1)
    h.send(h.client.heartbeat_encode(6, 8, 0, 0, 0))  # the client is now a known peer
    link = h.server.links["gcs"]
    peer = link.peers[CLIENT]
    before = (link.stats.datagrams_in, link.stats.messages_in, peer.parser.stats.datagrams, peer.parser.stats.messages)
    (reply,) = of(h.send(h.client.timesync_encode(0, 1234)), "TIMESYNC")
    assert (reply.tc1, reply.ts1) == (round(h.vehicle.t_s * 1e9), 1234)
    after = (link.stats.datagrams_in, link.stats.messages_in, peer.parser.stats.datagrams, peer.parser.stats.messages)
    assert after == tuple(n + 1 for n in before)
    assert (peer.sysid, peer.compid) == (255, 190)


def test_a_handler_bug_is_counted_and_the_vehicle_goes_on_on_either_path():
    """The parser's path and the lone-TIMESYNC path deliver alike: a raising handler is logged and counted."""
    h = Harness()
    h.send(h.client.heartbeat_encode(6, 8, 0, 0, 0))  # a known peer: its lone TIMESYNC takes the fast path

    def broken(link, peer, msg):
        raise RuntimeError("a handler bug")

    h.server.handlers["TIMESYNC"] = broken
    stats = h.server.links["gcs"].stats
    ts = h.client.timesync_encode(0, 5)
    assert h.send(ts) == [] and stats.handler_errors == 1  # alone in its datagram
    h.sent.clear()
    h.server.receive("gcs", CLIENT, h.client.heartbeat_encode(6, 8, 0, 0, 0).pack(h.client) + ts.pack(h.client))
    assert stats.handler_errors == 2  # beside another frame: the parser's path
    assert of(h.command(512, 148), "COMMAND_ACK")[0].result == 0  # and the vehicle still answers
