"""The mission protocol's transfer state machine without sockets (sitl/mav/mission_protocol.py), over the real
navigator as its plan store: uploads, downloads, retries and time-outs on an injected clock, and every refusal
leaving the stored plan as it was."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl.geodesy import Home
from sitl.mav.mission_protocol import PROTOCOL_TIMEOUT_S, RETRY_TIMEOUT_S, MissionProtocol, Partner
from sitl.navigator.navigator import Navigator
from sitl.navigator.plan import FENCE, MISSION, RALLY

HOME = Home()
GCS = Partner("gcs", ("127.0.0.1", 14550), 255, 190)
OTHER = Partner("gcs", ("127.0.0.1", 14551), 254, 190)
R = mavlink  # MAV_MISSION_* constants


def wp(seq: int, north_m: float, east_m: float, alt_m: float = 10.0, command: int = 16, frame: int = 6,
       mission_type: int = MISSION, **kw) -> mavlink.MAVLink_mission_item_int_message:
    lat, lon, _ = HOME.to_geodetic((north_m, east_m, 0.0))
    p = dict(param1=0.0, param2=1.0, param3=0.0, param4=math.nan) | kw
    return mavlink.MAVLink_mission_item_int_message(1, 1, seq, frame, command, 0, 1, p["param1"], p["param2"],
                                                    p["param3"], p["param4"], round(lat * 1e7), round(lon * 1e7),
                                                    alt_m, mission_type)


class Bench:
    """A protocol, its navigator, the texts it said, and a clock."""

    def __init__(self) -> None:
        self.nav = Navigator(HOME)
        self.texts: list[str] = []
        self.proto = MissionProtocol(self.nav, lambda sev, text: self.texts.append(text))
        self.t = 0.0

    def upload(self, items, partner=GCS, mission_type=MISSION):
        """A complete, well-behaved upload; the final ACK result."""
        out = self.proto.on_count(partner, len(items), mission_type, self.t)
        for item in items:
            assert out[-1].msg.get_type() == "MISSION_REQUEST_INT" and out[-1].msg.seq == item.seq
            out = self.proto.on_item(partner, item, True, self.t)
        assert out[-1].msg.get_type() == "MISSION_ACK"
        return out[-1].msg.type

    def download(self, mission_type=MISSION, is_int=True):
        out = self.proto.on_request_list(GCS, mission_type, self.t)
        count = out[0].msg.count
        items = [self.proto.on_request(GCS, i, mission_type, is_int, self.t)[0].msg for i in range(count)]
        self.proto.on_ack(GCS, 0, mission_type)
        return items


FIELDS = ("seq", "frame", "command", "autocontinue", "param1", "param2", "param3", "x", "y", "z", "mission_type")


def same(a, b) -> bool:
    return all(getattr(a, f) == getattr(b, f) for f in FIELDS) and (
        a.param4 == b.param4 or (math.isnan(a.param4) and math.isnan(b.param4)))


def test_an_upload_downloads_identical_and_the_legacy_pair_is_answered_in_floats():
    b = Bench()
    items = [wp(0, 0, 0, command=22), wp(1, 10, 0), wp(2, 10, 10), wp(3, 0, 0, command=21)]
    assert b.upload(items) == R.MAV_MISSION_ACCEPTED
    got = b.download()
    assert all(g.get_type() == "MISSION_ITEM_INT" for g in got)
    assert all(same(g, w) for g, w in zip(got, items, strict=True))
    floats = b.download(is_int=False)
    assert all(f.get_type() == "MISSION_ITEM" for f in floats)
    assert floats[1].x == pytest.approx(items[1].x * 1e-7, abs=1e-6) and floats[1].z == 10.0
    # a legacy upload (MISSION_ITEM) switches the requests to MISSION_REQUEST
    b.proto.on_count(GCS, 2, MISSION, 0)
    f0 = mavlink.MAVLink_mission_item_message(1, 1, 0, 3, 16, 0, 1, 0, 1, 0, math.nan, 47.3978, 8.5456, 5.0, 0)
    out = b.proto.on_item(GCS, f0, False, 0)
    assert out[0].msg.get_type() == "MISSION_REQUEST" and out[0].msg.seq == 1


def test_bad_items_are_refused_with_the_right_result_naming_the_item_and_the_mission_stays():
    b = Bench()
    good = [wp(0, 0, 0), wp(1, 5, 0)]
    assert b.upload(good) == R.MAV_MISSION_ACCEPTED
    cases = [
        (wp(1, 5, 5, command=31), R.MAV_MISSION_UNSUPPORTED),  # NAV_LOITER_TO_ALT: not flown here
        (wp(1, 5, 5, frame=10), R.MAV_MISSION_UNSUPPORTED_FRAME),  # terrain frame
        (wp(1, 5, 5, alt_m=math.nan), R.MAV_MISSION_INVALID_PARAM7),
        (wp(1, 5, 5, command=5001, param1=3), R.MAV_MISSION_UNSUPPORTED),  # a fence vertex in a mission
        (wp(1, 5, 5, param1=-1), R.MAV_MISSION_INVALID_PARAM1),  # negative hold time
    ]
    for bad, result in cases:
        b.texts.clear()
        out = b.proto.on_count(GCS, 3, MISSION, 0)
        b.proto.on_item(GCS, wp(0, 1, 1), True, 0)
        out = b.proto.on_item(GCS, bad, True, 0)
        assert [o.msg.get_type() for o in out] == ["MISSION_ACK"] and out[0].msg.type == result, bad
        assert any("item 1" in t for t in b.texts), b.texts
        assert b.nav.mission == tuple(b.nav.mission) and len(b.nav.mission) == 2
        assert all(same(g, w) for g, w in zip(b.download(), good, strict=True))
    # a DO_JUMP to an item that does not exist is found at the end, the plan refused whole
    out = b.upload([wp(0, 1, 1), wp(1, 0, 0, command=177, frame=2, param1=7, param2=1)])
    assert out == R.MAV_MISSION_INVALID_PARAM1 and len(b.nav.mission) == 2


def test_sequence_errors_wrong_types_and_a_second_upload_leave_the_plan_intact():
    b = Bench()
    good = [wp(0, 0, 0), wp(1, 5, 0), wp(2, 5, 5)]
    assert b.upload(good) == R.MAV_MISSION_ACCEPTED
    # out of sequence: item 2 where 1 was expected
    b.proto.on_count(GCS, 3, MISSION, 0)
    assert b.proto.on_item(GCS, wp(0, 1, 1), True, 0)[0].msg.seq == 1
    assert b.proto.on_item(GCS, wp(0, 1, 1), True, 0) == []  # a duplicate is ignored
    out = b.proto.on_item(GCS, wp(2, 1, 1), True, 0)
    assert out[0].msg.type == R.MAV_MISSION_INVALID_SEQUENCE
    # an item beyond the announced count is out of sequence too
    b.proto.on_count(GCS, 1, MISSION, 0)
    b.proto.on_item(GCS, wp(0, 1, 1), True, 0)  # completes a 1-item upload ...
    assert len(b.nav.mission) == 1
    assert b.upload(good) == R.MAV_MISSION_ACCEPTED  # ... so upload the 3 again
    # an item of another mission type during a mission upload
    b.proto.on_count(GCS, 3, MISSION, 0)
    out = b.proto.on_item(GCS, wp(0, 1, 1, mission_type=RALLY, command=5100), True, 0)
    assert out[0].msg.type == R.MAV_MISSION_ERROR and out[0].msg.mission_type == MISSION
    # a second upload (another client) during an upload: ERROR to it, the first goes on and completes
    b.proto.on_count(GCS, 2, MISSION, 0)
    out = b.proto.on_count(OTHER, 1, MISSION, 0)
    assert out[0].to == OTHER and out[0].msg.type == R.MAV_MISSION_ERROR
    assert b.proto.on_item(OTHER, wp(0, 9, 9), True, 0)[0].msg.type == R.MAV_MISSION_ERROR
    b.proto.on_item(GCS, wp(0, 2, 2), True, 0)
    assert b.proto.on_item(GCS, wp(1, 3, 3), True, 0)[0].msg.type == R.MAV_MISSION_ACCEPTED
    assert len(b.nav.mission) == 2
    # the same client's MISSION_COUNT again before item 0: its request was lost, item 0 is asked again
    b.proto.on_count(GCS, 2, MISSION, 0)
    out = b.proto.on_count(GCS, 2, MISSION, 0)
    assert out[0].msg.get_type() == "MISSION_REQUEST_INT" and out[0].msg.seq == 0
    # too many items
    b.proto.on_ack(GCS, R.MAV_MISSION_OPERATION_CANCELLED, MISSION)
    assert b.proto.on_count(GCS, 100000, MISSION, 0)[0].msg.type == R.MAV_MISSION_NO_SPACE
    assert len(b.nav.mission) == 2


def test_a_silent_client_gets_requests_again_then_the_upload_is_cancelled():
    b = Bench()
    good = [wp(0, 0, 0)]
    assert b.upload(good) == R.MAV_MISSION_ACCEPTED
    b.proto.on_count(GCS, 3, MISSION, 0.0)
    b.proto.on_item(GCS, wp(0, 1, 1), True, 0.0)
    resent, t = [], 0.0
    while t < PROTOCOL_TIMEOUT_S + 0.5:
        t += 0.05
        for o in b.proto.poll(t):
            resent.append((t, o.msg))
    requests = [(t, m) for t, m in resent if m.get_type() == "MISSION_REQUEST_INT"]
    assert all(m.seq == 1 for _, m in requests)
    # one request per retry interval until the time-out, then one ACK OPERATION_CANCELLED
    assert len(requests) == pytest.approx(PROTOCOL_TIMEOUT_S / (RETRY_TIMEOUT_S + 0.05), abs=2)
    acks = [(t, m) for t, m in resent if m.get_type() == "MISSION_ACK"]
    assert len(acks) == 1 and acks[0][1].type == R.MAV_MISSION_OPERATION_CANCELLED
    assert PROTOCOL_TIMEOUT_S <= acks[0][0] <= PROTOCOL_TIMEOUT_S + 0.1
    assert any("timed out" in t for t in b.texts)
    assert len(b.nav.mission) == 1
    assert b.proto.poll(t + 10) == []


def test_count_zero_and_clear_all_clear_each_type_and_downloads_out_of_range_are_errors():
    b = Bench()
    assert b.upload([wp(0, 0, 0)]) == R.MAV_MISSION_ACCEPTED
    rally = [wp(0, 20, 0, command=5100, mission_type=RALLY)]
    assert b.upload(rally, mission_type=RALLY) == R.MAV_MISSION_ACCEPTED
    assert b.nav.rally_ned_m[0][0] == pytest.approx(20.0, abs=0.01)
    out = b.proto.on_request_list(GCS, RALLY, 0)
    assert out[0].msg.count == 1
    assert b.proto.on_request(GCS, 5, RALLY, True, 0)[0].msg.type == R.MAV_MISSION_ERROR
    assert b.proto.on_count(GCS, 0, MISSION, 0)[0].msg.type == R.MAV_MISSION_ACCEPTED
    assert b.nav.mission == () and len(b.nav.items(RALLY)) == 1
    assert b.proto.on_clear_all(GCS, 255)[0].msg.type == R.MAV_MISSION_ACCEPTED
    assert b.nav.items(RALLY) == () and b.nav.rally_ned_m == ()


def test_a_fence_is_built_checked_and_refuses_a_mission_outside_it():
    b = Bench()
    square = [wp(i, n, e, command=5001, mission_type=FENCE, param1=4)
              for i, (n, e) in enumerate([(-50, -50), (-50, 50), (50, 50), (50, -50)])]
    assert b.upload(square, mission_type=FENCE) == R.MAV_MISSION_ACCEPTED
    assert b.nav.fence.violation((0, 0, -5), (0, 0, 0), 0, 0) == ""
    assert "outside" in b.nav.fence.violation((60, 0, -5), (0, 0, 0), 0, 0)
    assert b.upload([wp(0, 10, 10), wp(1, 80, 0)]) == R.MAV_MISSION_DENIED
    assert any("mission item 1" in t and "geofence" in t for t in b.texts)
    # an incomplete polygon (4 announced, 3 sent) is refused whole; the square stays
    tri = [wp(i, n, e, command=5001, mission_type=FENCE, param1=4) for i, (n, e) in enumerate([(0, 0), (9, 0), (0, 9)])]
    assert b.upload(tri, mission_type=FENCE) == R.MAV_MISSION_INVALID
    assert len(b.nav.items(FENCE)) == 4


def test_the_capabilities_claimed_are_the_ones_implemented_and_the_new_parameters_are_read():
    from pathlib import Path

    from sitl.airframe import load_airframe
    from sitl.mav.identity import CAPABILITIES
    from sitl.vehicle_params import make_param_table

    for bit in ("MISSION_FLOAT", "MISSION_INT", "MISSION_FENCE", "MISSION_RALLY", "FLIGHT_TERMINATION"):
        assert CAPABILITIES & getattr(mavlink, f"MAV_PROTOCOL_CAPABILITY_{bit}"), bit
    for bit in ("FTP", "TERRAIN", "SET_POSITION_TARGET_GLOBAL_INT"):
        assert not CAPABILITIES & getattr(mavlink, f"MAV_PROTOCOL_CAPABILITY_{bit}"), bit
    # every geofence, mission, return and navigation parameter is read by the code (not only declared)
    root = Path(__file__).resolve().parents[2] / "sitl"
    code = "\n".join(p.read_text() for p in root.rglob("*.py") if p.name not in ("vehicle_params.py", "params.py"))
    names = [n for n in make_param_table(load_airframe("paper")).specs
             if n.split("_")[0] in ("GF", "MIS", "RTL", "NAV") and n not in ("NAV_RCL_ACT", "NAV_DLL_ACT")]
    assert len(names) >= 9
    for name in names:
        assert f'"{name}"' in code or f".{name.lower()}" in code, f"{name} is declared but never read"
