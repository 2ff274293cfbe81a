"""Bad mission transfers over UDP loopback (pymavlink's mavutil as two ground stations): out-of-sequence items,
wrong counts, items of another mission type, a second upload during an upload, a client that goes silent, items
the vehicle cannot fly; each answered with the right MISSION_ACK and a STATUSTEXT, the stored mission intact."""

from __future__ import annotations

import math
import time

import pytest
from mavutil_client import Gcs
from pymavlink.dialects.v20 import common as mavlink

from sitl.geodesy import Home

pytestmark = pytest.mark.integration

HOME = Home()


def item(seq: int, north_m: float, command: int = 16, mission_type: int = 0, alt: float = 5.0, frame: int = 6):
    lat, lon, _ = HOME.to_geodetic((north_m, 0.0, 0.0))
    return dict(seq=seq, frame=frame, command=command, current=0, autocontinue=1, param1=0.0, param2=1.0, param3=0.0,
                param4=math.nan, x=round(lat * 1e7), y=round(lon * 1e7), z=alt, mission_type=mission_type)


class Client(Gcs):
    def send_item(self, it: dict) -> None:
        self.m.mav.mission_item_int_send(self.target, 1, **it)

    def count(self, n: int, mission_type: int = 0) -> None:
        self.m.mav.mission_count_send(self.target, 1, n, mission_type)

    def request(self, seq: int | None = None, timeout: float = 2.0):
        return self.recv("MISSION_REQUEST_INT", timeout, cond=lambda r: seq is None or r.seq == seq)

    def ack(self, timeout: float = 2.0):
        return self.recv("MISSION_ACK", timeout)

    def upload(self, items: list[dict]) -> int:
        self.count(len(items))
        for it in items:
            assert self.request(it["seq"]) is not None
            self.send_item(it)
        return self.ack().type

    def download(self) -> list:
        self.m.mav.mission_request_list_send(self.target, 1, 0)
        n = self.recv("MISSION_COUNT", 2.0).count
        got = []
        for seq in range(n):
            self.m.mav.mission_request_int_send(self.target, 1, seq, 0)
            got.append(self.recv("MISSION_ITEM_INT", 2.0, cond=lambda m, s=seq: m.seq == s))
        self.m.mav.mission_ack_send(self.target, 1, 0, 0)
        return [(g.command, g.x, g.y, g.z) for g in got]


def test_bad_transfers_get_the_right_ack_and_the_stored_mission_stays(vehicle_factory):
    vp = vehicle_factory()
    a, b = Client(vp.gcs_port), Client(vp.api_port, sysid=254)
    try:
        a.heartbeat()
        b.heartbeat()
        good = [item(0, 0, command=22), item(1, 10), item(2, 20)]
        stored = [(it["command"], it["x"], it["y"], it["z"]) for it in good]
        assert a.upload(good) == mavlink.MAV_MISSION_ACCEPTED
        assert a.download() == stored

        def refused(expected: int, words: str) -> None:
            a.texts.clear()
            ack = a.ack()
            assert ack is not None and ack.type == expected, ack
            deadline = time.monotonic() + 2  # the STATUSTEXT follows in 50-byte chunks
            while words not in "".join(a.texts) and time.monotonic() < deadline:
                a.recv("STATUSTEXT", 0.2)
            assert words in "".join(a.texts), a.texts
            assert a.download() == stored

        # out of sequence: item 2 where item 1 is expected
        a.count(3)
        a.request(0)
        a.send_item(item(0, 1))
        a.request(1)
        a.send_item(item(2, 2))
        refused(mavlink.MAV_MISSION_INVALID_SEQUENCE, "item 2 arrived")
        # wrong counts: more than the vehicle holds; an item beyond the count announced
        a.count(60000)
        refused(mavlink.MAV_MISSION_NO_SPACE, "at most")
        a.count(1)
        a.request(0)
        a.send_item(item(1, 1))
        refused(mavlink.MAV_MISSION_INVALID_SEQUENCE, "item 1 arrived")
        # an item of another mission type (rally) during a mission upload
        a.count(2)
        a.request(0)
        a.send_item(item(0, 5, command=5100, mission_type=2))
        refused(mavlink.MAV_MISSION_ERROR, "mission type 2")
        # items the vehicle cannot fly, named in the STATUSTEXT
        a.count(2)
        a.request(0)
        a.send_item(item(0, 5, command=31))
        refused(mavlink.MAV_MISSION_UNSUPPORTED, "mission item 0")
        a.count(2)
        a.request(0)
        a.send_item(item(0, 5, alt=math.nan))
        refused(mavlink.MAV_MISSION_INVALID_PARAM7, "mission item 0: altitude")
        # a second upload (another client, another link) during an upload: ERROR to it, the first completes
        a.count(2)
        a.request(0)
        b.count(1)
        ack = b.ack()
        assert ack is not None and ack.type == mavlink.MAV_MISSION_ERROR
        a.send_item(item(0, 3))
        a.request(1)
        a.send_item(item(1, 4))
        assert a.ack().type == mavlink.MAV_MISSION_ACCEPTED
        stored = [(16, item(0, 3)["x"], item(0, 3)["y"], 5.0), (16, item(1, 4)["x"], item(1, 4)["y"], 5.0)]
        assert a.download() == stored
        # a client that goes silent after item 0: the request is repeated, then the upload is cancelled
        a.count(3)
        a.request(0)
        a.send_item(item(0, 7))
        t0 = time.monotonic()
        repeats = 0
        ack = None
        while ack is None and time.monotonic() - t0 < 8:
            m = a.recv(["MISSION_REQUEST_INT", "MISSION_ACK"], 1.0)
            if m is not None and m.get_type() == "MISSION_REQUEST_INT":
                assert m.seq == 1
                repeats += 1
            elif m is not None:
                ack = m
        waited = time.monotonic() - t0
        assert ack is not None and ack.type == mavlink.MAV_MISSION_OPERATION_CANCELLED
        assert 4.5 < waited < 6.5 and repeats >= 10, (waited, repeats)
        assert a.download() == stored
    finally:
        a.close()
        b.close()
