"""A geofence breach leads to each GF_ACTION (pymavlink's mavutil on the GCS link): none, warning, Hold, Land,
Return, terminate; and arming is refused outside an inclusion fence. GF_MAX_HOR_DIST = 15 m around home; the
vehicle is sent 40 m north (DO_REPOSITION) for each action in turn."""

from __future__ import annotations

import struct
import time

import pytest
from mavutil_client import Gcs
from pymavlink.dialects.v20 import common as mavlink

from sitl.geodesy import Home
from sitl.status import Mode

pytestmark = pytest.mark.integration

HOME = Home()
FENCE_M = 15.0
ALT_M = 4.0


class Pilot(Gcs):
    def go_north(self, north_m: float) -> int:
        lat, lon, _ = HOME.to_geodetic((north_m, 0.0, 0.0))
        self.m.mav.command_int_send(self.target, 1, 6, 192, 0, 0, -1, 0, 0, float("nan"), round(lat * 1e7),
                                    round(lon * 1e7), ALT_M)
        return self.recv("COMMAND_ACK", 3, cond=lambda a: a.command == 192).result

    def take_off(self) -> None:
        assert self.command(400, 1).result == 0
        assert self.command(22, *[float("nan")] * 6, ALT_M).result == 0
        assert self.recv("LOCAL_POSITION_NED", 20, cond=lambda p: -p.z > ALT_M - 0.2) is not None

    def said(self, words: str, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while words not in "".join(self.texts) and time.monotonic() < deadline:
            self.recv("STATUSTEXT", 0.2)
        return words in "".join(self.texts)

    def max_north(self, seconds: float) -> float:
        """The farthest north the vehicle gets within ``seconds`` (m)."""
        deadline, best = time.monotonic() + seconds, -1e9
        while time.monotonic() < deadline:
            p = self.recv("LOCAL_POSITION_NED", 0.5)
            if p is not None:
                best = max(best, p.x)
        return best


def test_each_gf_action_and_arming_outside_the_fence(vehicle_factory):
    vp = vehicle_factory("--speedup", "6")
    g = Pilot(vp.gcs_port)
    try:
        g.heartbeat()
        for name, value in (("RTL_RETURN_ALT", ALT_M), ("GF_MAX_HOR_DIST", FENCE_M)):
            assert g.param_set(name, value).param_value == pytest.approx(value)
        g.take_off()

        def breach(action: int) -> float:
            g.texts.clear()
            as_float = struct.unpack("<f", struct.pack("<i", action))[0]  # INT32 bytewise (docs/mavlink.md)
            assert g.param_set("GF_ACTION", as_float, ptype=6) is not None
            assert g.go_north(40.0) == 0
            return g.max_north(2.5)

        def back_home() -> None:
            assert g.go_north(0.0) == 0
            assert g.recv("LOCAL_POSITION_NED", 15, cond=lambda p: abs(p.x) < 1.0) is not None

        # none: nothing happens, the vehicle flies out; warning: said, nothing else
        assert breach(0) > 35.0 and "Geofence" not in "".join(g.texts)
        back_home()
        assert breach(1) > 35.0
        assert g.said("Geofence breached (more than 15 m from home): warning", 2), g.texts
        back_home()
        # Hold: predicted, so the vehicle stops inside the fence
        north = breach(2)
        assert g.said("Hold", 2) and 8.0 < north < FENCE_M, north
        assert g.wait_mode(Mode.LOITER.custom_mode, 2)
        back_home()
        # Land: lands inside, disarms
        north = breach(5)
        assert g.said("Land", 2) and north < FENCE_M
        assert g.recv("HEARTBEAT", 30, cond=lambda h: not h.base_mode & 128) is not None
        g.take_off()
        # Return: flies home and lands there
        north = breach(3)
        assert g.said("Return", 2) and north < FENCE_M
        assert g.recv("HEARTBEAT", 30, cond=lambda h: not h.base_mode & 128) is not None
        p = g.local_position()
        assert abs(p.x) < 0.5 and abs(p.y) < 0.5
        # outside an inclusion fence arming is refused: a 10 m circle 30 m north of us
        lat, lon, _ = HOME.to_geodetic((30.0, 0.0, 0.0))
        g.m.mav.mission_count_send(g.target, 1, 1, 1)
        assert g.recv("MISSION_REQUEST_INT", 2) is not None
        g.m.mav.mission_item_int_send(g.target, 1, 0, 5, 5003, 0, 0, 10.0, 0, 0, 0, round(lat * 1e7),
                                      round(lon * 1e7), 0, 1)
        assert g.recv("MISSION_ACK", 2).type == mavlink.MAV_MISSION_ACCEPTED
        g.texts.clear()
        assert g.command(400, 1).result == mavlink.MAV_RESULT_DENIED
        assert g.said("geofence: outside the inclusion area", 2)
        g.m.mav.mission_clear_all_send(g.target, 1, 1)
        assert g.recv("MISSION_ACK", 2).type == mavlink.MAV_MISSION_ACCEPTED
        # terminate: the motors stop in the air, the vehicle disarms and falls
        g.take_off()
        breach(4)
        assert g.said("Flight termination", 2)
        hb = g.recv("HEARTBEAT", 3, cond=lambda h: not h.base_mode & 128)
        assert hb is not None
        assert g.recv("LOCAL_POSITION_NED", 5, cond=lambda p: -p.z < 0.3) is not None  # on the ground
    finally:
        g.close()
