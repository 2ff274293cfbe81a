"""``quad-sitl --gcs-streams when-heard``: a quiet GCS link sends HEARTBEAT alone until a ground station is heard,
then the default telemetry of docs/mavlink.md; the default (PX4's) streams from the start. In memory, no
sockets: the server's own transmit callback is the wire."""

from __future__ import annotations

from collections import Counter

from pymavlink.dialects.v20 import common as mavlink

from sitl.airframe import load_airframe
from sitl.mav.server import MavServer
from sitl.mav.streams import DEFAULT_RATES_HZ
from sitl.vehicle import Vehicle
from sitl.vehicle_params import make_param_table

GCS = ("127.0.0.1", 14550)
STATION = ("127.0.0.1", 50001)


def _fly(quiet: frozenset[str], seconds: float, hear_at_s: float | None = None) -> tuple[Counter, Counter]:
    """Message types sent on the GCS link before and after a ground station's HEARTBEAT at ``hear_at_s``."""
    af = load_airframe("paper")
    vehicle = Vehicle(af, make_param_table(af))
    sent: list[tuple[str, bytes]] = []
    server = MavServer(vehicle, 1, {"gcs": GCS, "offboard": ("127.0.0.1", 14540)},
                       lambda link, frames, addr: sent.extend((link, f) for f in frames), lambda: 0.0,
                       quiet_links=quiet)
    parser = mavlink.MAVLink(None)
    station = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    before, after = Counter(), Counter()
    for k in range(round(seconds / vehicle.plant.dt_s)):
        if hear_at_s is not None and k == round(hear_at_s / vehicle.plant.dt_s):
            server.receive("gcs", STATION, station.heartbeat_encode(6, 8, 0, 0, 4).pack(station))
        vehicle.step()
        server.tick()
        heard = hear_at_s is not None and k >= round(hear_at_s / vehicle.plant.dt_s)
        for link, frame in sent:
            if link == "gcs":
                for m in parser.parse_buffer(frame) or []:
                    (after if heard else before)[m.get_type()] += 1
        sent.clear()
    return before, after


def test_a_quiet_gcs_link_sends_only_heartbeats_until_a_ground_station_is_heard():
    before, after = _fly(frozenset({"gcs"}), 3.0, hear_at_s=2.0)
    assert set(before) == {"HEARTBEAT"} and 2 <= before["HEARTBEAT"] <= 3  # 1 Hz over 2 s
    # Once heard: every default stream of the GCS link, ATTITUDE at its 50 Hz.
    assert len(after) == len(DEFAULT_RATES_HZ["gcs"]) and 45 <= after["ATTITUDE"] <= 51


def test_by_default_the_gcs_link_streams_its_telemetry_from_the_start():
    before, _ = _fly(frozenset(), 2.0)
    assert len(before) == len(DEFAULT_RATES_HZ["gcs"]) and 95 <= before["ATTITUDE"] <= 101
