"""Failsafes and failure injection end to end: a quad-sitl process over real UDP, pymavlink clients.

Lockstep (the peer on the offboard link drives simulated time, so the simulated timings are exact): failure
injection refused while SYS_FAILURE_EN = 0, GPS off and back on (LOCAL_POSITION_NED stops and SYS_STATUS
clears the GPS bit), a motor off in flight ends disarmed by the crash/flip detection; a lost ground station
does nothing with NAV_DLL_ACT = 0 (but is reported) and lands the vehicle once NAV_DLL_ACT is 3; the battery
drains through critical (Return) and emergency (Land). Real time: the offboard link cut, restored from the GCS
link.
"""

from __future__ import annotations

import math
import struct
import time

import pytest
from lockstep_peer import LockstepPeer
from mavutil_client import Gcs
from pymavlink import mavutil

pytestmark = pytest.mark.integration

HOLD, RTL, LAND = 0x03040000, 0x05040000, 0x06040000
ARMED = 128
MAV_STATE_CRITICAL, MAV_STATE_EMERGENCY = 5, 6
GPS_BIT, MOTORS_BIT, BATTERY_BIT = 32, 1 << 15, 1 << 25
INJECT, DENIED, ACCEPTED = 420, 2, 0
UNIT_GPS, UNIT_MOTOR, UNIT_LINK, TYPE_OK, TYPE_OFF = 4, 101, 105, 0, 1
TICK_US = 10000  # 100 Hz lockstep ticks: fewer round trips, the vehicle's control still runs at 250 Hz
#: the offboard link's fast streams (ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED, GLOBAL_POSITION_INT,
#: HIGHRES_IMU, SIM_STATE, ODOMETRY): 20 Hz is plenty here, and the Python peer parses 10x less
FAST_STREAMS = (30, 31, 32, 33, 105, 108, 331)


def _connect(peer: LockstepPeer) -> None:
    peer.connect()
    for msg_id in FAST_STREAMS:
        peer.m.mav.command_long_send(peer.target, 1, 511, 0, msg_id, 50000, 0, 0, 0, 0, 0)
    t_end = peer.t_s + 0.2
    peer.run(lambda p: p.t_s >= t_end)


def _int32(value: int) -> float:
    """An INT32 parameter value as PARAM_SET carries it (bytewise, docs/mavlink.md)."""
    return struct.unpack("<f", struct.pack("<i", value))[0]


def _param(peer: LockstepPeer, name: str, value: int) -> None:
    peer.params.pop(name, None)
    peer.m.mav.param_set_send(peer.target, 1, name.encode(), _int32(value), 6)
    peer.run(lambda p: name in p.params, wall_timeout=10)


def _ack(peer: LockstepPeer, cmd: int, *params: float) -> int:
    """The command's result, one tick after its ACK (the tick's STATUSTEXT then has arrived too)."""
    peer.command(cmd, *params)
    peer.run(lambda p: cmd in p.acks, wall_timeout=10)
    ticks = peer.ticks
    peer.run(lambda p: p.ticks > ticks)
    return peer.acks[cmd]


def _take_off(peer: LockstepPeer, alt_m: float = 3.0, each=None) -> None:
    assert _ack(peer, 400, 1) == ACCEPTED
    assert _ack(peer, 22, 0, 0, 0, math.nan, math.nan, math.nan, alt_m) == ACCEPTED
    peer.run(lambda p: p.heartbeat_mode() == HOLD and -p.latest["LOCAL_POSITION_NED"].z > alt_m - 0.2,
             on_tick=each, wall_timeout=60)


def _said(peer: LockstepPeer, words: str) -> bool:
    return any(words in t for t in peer.texts)


def test_injection_denied_gps_off_and_on_then_a_motor_off_disarms(vehicle_factory):
    vp = vehicle_factory("--lockstep")
    peer = LockstepPeer(vp.api_port, tick_us=TICK_US)
    try:
        _connect(peer)
        assert _ack(peer, INJECT, UNIT_MOTOR, TYPE_OFF, 1) == DENIED  # SYS_FAILURE_EN = 0 (PX4's default)
        assert _said(peer, "SYS_FAILURE_EN is 0")
        _param(peer, "SYS_FAILURE_EN", 1)
        t_end = peer.t_s + 0.5
        peer.run(lambda p: p.t_s >= t_end)
        # GPS off: the position stops, SYS_STATUS says so; back on: it flows again
        assert _ack(peer, INJECT, UNIT_GPS, TYPE_OFF, 0) == ACCEPTED
        t_off = peer.t_s
        last_ms = peer.latest["LOCAL_POSITION_NED"].time_boot_ms
        peer.run(lambda p: p.t_s >= t_off + 1.0)
        assert peer.latest["LOCAL_POSITION_NED"].time_boot_ms <= t_off * 1000 + 5 and \
            peer.latest["LOCAL_POSITION_NED"].time_boot_ms >= last_ms
        assert not peer.latest["SYS_STATUS"].onboard_control_sensors_health & GPS_BIT
        assert peer.latest["SYS_STATUS"].onboard_control_sensors_present & GPS_BIT
        assert _ack(peer, INJECT, UNIT_GPS, TYPE_OK, 0) == ACCEPTED
        t_on = peer.t_s
        peer.run(lambda p: p.t_s >= t_on + 0.5)
        assert peer.latest["LOCAL_POSITION_NED"].time_boot_ms > (t_on + 0.4) * 1000
        assert peer.latest["SYS_STATUS"].onboard_control_sensors_health & GPS_BIT
        # a motor off in flight: the vehicle comes down and the failure detection disarms it
        _take_off(peer)
        assert _ack(peer, INJECT, UNIT_MOTOR, TYPE_OFF, 1) == ACCEPTED
        t_fail = peer.t_s
        motors_unhealthy = [False]

        def watch(p: LockstepPeer) -> None:
            ss = p.latest.get("SYS_STATUS")
            motors_unhealthy[0] |= ss is not None and not ss.onboard_control_sensors_health & MOTORS_BIT

        peer.run(lambda p: not p.latest["HEARTBEAT"].base_mode & ARMED, on_tick=watch, wall_timeout=30)
        assert peer.t_s - t_fail < 4.0 and motors_unhealthy[0]
        assert _said(peer, "Failure injected: motor 1 off")
        assert _said(peer, "crash detected") or _said(peer, "attitude failure"), peer.texts
        assert -peer.latest["LOCAL_POSITION_NED"].z < 0.3  # on the ground
    finally:
        peer.close()


def test_gcs_loss_nothing_with_nav_dll_act_0_land_with_3(vehicle_factory):
    vp = vehicle_factory("--lockstep", "--param", "COM_DL_LOSS_T=5")
    peer = LockstepPeer(vp.api_port, tick_us=TICK_US)
    gcs = mavutil.mavlink_connection(f"udpout:{vp.gcs_bind[0]}:{vp.gcs_bind[1]}", source_system=255,
                                     source_component=190, dialect="common")
    beating = [True]
    last_beat = [0.0]

    def beat(p: LockstepPeer) -> None:  # a ground station's 1 Hz heartbeat, in simulated time
        if beating[0] and p.t_s - last_beat[0] >= 1.0:
            gcs.mav.heartbeat_send(6, 8, 0, 0, 4)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID
            last_beat[0] = p.t_s

    try:
        _connect(peer)
        peer.run(lambda p: p.t_s > 1.2, on_tick=beat)
        _take_off(peer, 1.0, each=beat)
        # NAV_DLL_ACT = 0 (the default): the loss is reported, nothing else happens
        beating[0] = False
        t_quiet = last_beat[0]
        peer.run(lambda p: p.t_s >= t_quiet + 5.5)
        assert _said(peer, "Connection to ground station lost") and not _said(peer, "Failsafe")
        assert peer.heartbeat_mode() == HOLD and peer.latest["HEARTBEAT"].base_mode & ARMED
        # NAV_DLL_ACT = 3 while the link is still lost: Land at once (the timing after the last heartbeat is
        # tests/sitl/test_vehicle_failsafes.py's)
        _param(peer, "NAV_DLL_ACT", 3)
        t_set = peer.t_s
        peer.run(lambda p: _said(p, "Failsafe: connection to ground station lost, switching to Land"))
        assert peer.t_s - t_set < 0.1
        peer.run(lambda p: p.heartbeat_mode() == LAND, wall_timeout=30)  # the next 1 Hz HEARTBEAT
        t_end = peer.t_s + 1.1
        peer.run(lambda p: p.t_s >= t_end)
        assert peer.latest["HEARTBEAT"].system_status == MAV_STATE_CRITICAL
        assert peer.heartbeat_mode() == LAND and peer.latest["LOCAL_POSITION_NED"].vz > 0.2  # descending
    finally:
        gcs.close()
        peer.close()


@pytest.mark.slow  # ~9 s wall (a drained battery's flight); covered in the default run by
# tests/sitl/test_vehicle_failsafes.py::test_battery_low_critical_emergency_return_then_land (the same flight and
# texts, HEARTBEAT and SYS_STATUS built from the vehicle's status, without the sockets)
def test_battery_critical_returns_and_emergency_lands(vehicle_factory):
    params = {"SIM_BAT_MULT": 40, "BAT_LOW_THR": 0.5, "BAT_CRIT_THR": 0.45, "BAT_EMERGEN_THR": 0.4,
              "COM_LOW_BAT_ACT": 3, "RTL_RETURN_ALT": 2}
    args = [a for name, value in params.items() for a in ("--param", f"{name}={value}")]
    vp = vehicle_factory("--lockstep", *args)
    peer = LockstepPeer(vp.api_port, tick_us=TICK_US)
    try:
        _connect(peer)
        _take_off(peer, 2.0)
        modes: list[int] = []

        def watch(p: LockstepPeer) -> None:
            m = p.heartbeat_mode()
            if not modes or modes[-1] != m:
                modes.append(m)

        peer.run(lambda p: p.heartbeat_mode() == LAND, on_tick=watch, wall_timeout=60)
        watch(peer)
        assert modes == [HOLD, RTL, LAND]
        for words in ("Low battery level, return advised", "Critical battery level, land now: Return",
                      "Emergency battery level, land immediately: Land"):
            assert _said(peer, words), (words, peer.texts)
        t_end = peer.t_s + 1.5
        peer.run(lambda p: p.t_s >= t_end)
        assert peer.latest["HEARTBEAT"].system_status == MAV_STATE_EMERGENCY
        ss = peer.latest["SYS_STATUS"]
        assert ss.battery_remaining <= 40 and not ss.onboard_control_sensors_health & BATTERY_BIT
    finally:
        peer.close()


def test_the_offboard_link_cut_and_restored_from_the_gcs_link(vehicle_factory):
    vp = vehicle_factory("--speedup", "2", "--param", "SYS_FAILURE_EN=1")
    g = Gcs(vp.gcs_port)
    api = Gcs(vp.api_port, sysid=1, compid=191)
    try:
        g.heartbeat()
        api.heartbeat()
        assert api.recv("ATTITUDE", 2.0) is not None
        assert g.command(INJECT, UNIT_LINK, TYPE_OFF, 0).result == ACCEPTED
        time.sleep(0.3)
        while api.m.recv_match(blocking=False) is not None:  # what was in flight before the cut
            pass
        assert api.recv(["ATTITUDE", "HEARTBEAT", "STATUSTEXT"], 1.0) is None  # silent
        assert g.recv("ATTITUDE", 1.0) is not None  # the GCS link is not
        assert g.command(INJECT, UNIT_LINK, TYPE_OK, 0).result == ACCEPTED
        assert api.recv("ATTITUDE", 2.0) is not None
    finally:
        api.close()
        g.close()
