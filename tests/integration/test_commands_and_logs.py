"""More of the vehicle's face over real UDP: RTL, DO_REPOSITION, SET_MODE, forced disarm, param files, logs."""

from __future__ import annotations

import math
import signal

import pytest
from mavutil_client import Gcs
from pymavlink import mavutil

pytestmark = pytest.mark.integration

HOLD, RTL, LAND = 0x03040000, 0x05040000, 0x06040000


def _airborne(gcs: Gcs, alt: float = 3.0) -> None:
    gcs.heartbeat()
    assert gcs.param_set("MIS_TAKEOFF_ALT", alt).param_value == alt
    assert gcs.command(400, 1).result == 0
    assert gcs.command(22).result == 0
    assert gcs.wait_mode(HOLD, timeout=20)


def test_reposition_set_mode_rtl_and_forced_disarm(vehicle_factory):
    vp = vehicle_factory("--speedup", "5")
    gcs = Gcs(vp.gcs_port)
    try:
        _airborne(gcs)
        # DO_REPOSITION (COMMAND_INT, global frame, relative altitude): 3 m north, 2 m east, 4 m up.
        lat0, lon0 = 47.397742, 8.545594
        lat = lat0 + math.degrees(3.0 / 6378137.0)
        lon = lon0 + math.degrees(2.0 / (6378137.0 * math.cos(math.radians(lat0))))
        gcs.m.mav.command_int_send(gcs.target, 1, 6, 192, 0, 0, -1, 0, 0, math.nan,
                                   int(lat * 1e7), int(lon * 1e7), 4.0)
        ack = gcs.recv("COMMAND_ACK", 3, cond=lambda a: a.command == 192)
        assert ack is not None and ack.result == 0
        lp = gcs.recv("LOCAL_POSITION_NED", 30, cond=lambda m: math.dist((m.x, m.y, m.z), (3, 2, -4)) < 0.1)
        assert lp is not None, "did not reach the reposition target"
        # SET_MODE message (as QGC does): AUTO.LOITER -> AUTO.LAND, seen in the heartbeat.
        gcs.m.mav.set_mode_send(gcs.target, 1, LAND)
        assert gcs.wait_mode(LAND, timeout=5)
        gcs.m.mav.set_mode_send(gcs.target, 1, HOLD)
        assert gcs.wait_mode(HOLD, timeout=5)
        # RTL: returns home and lands (RTL_RETURN_ALT is 60 m by default: lower it for a short test).
        assert gcs.param_set("RTL_RETURN_ALT", 5.0).param_value == 5.0
        assert gcs.command(20).result == 0
        assert gcs.wait_mode(RTL, timeout=5)
        home = gcs.recv("LOCAL_POSITION_NED", 60, cond=lambda m: math.hypot(m.x, m.y) < 0.2 and m.z > -0.05)
        assert home is not None, "RTL did not land at home"
        # Disarm in the air is refused unless forced: take off again and try.
        gcs.recv("HEARTBEAT", 15, cond=lambda h: not h.base_mode & 128)
        _airborne(gcs, 2.0)
        assert gcs.command(400, 0).result == 2  # DENIED: not landed
        assert gcs.command(400, 0, 21196).result == 0
        assert gcs.recv("HEARTBEAT", 5, cond=lambda h: not h.base_mode & 128) is not None
    finally:
        gcs.close()


def test_param_file_round_trip_and_logs_flushed_on_sigterm(vehicle_factory, tmp_path):
    pfile = tmp_path / "vehicle.params"
    logs = tmp_path / "logs"
    vp = vehicle_factory("--param-file", str(pfile), "--log", str(logs), "--speedup", "5")
    gcs = Gcs(vp.gcs_port)
    try:
        gcs.heartbeat()
        assert gcs.param_set("MPC_XY_VEL_MAX", 7.5).param_value == 7.5
        # Simulated time must pass before the signal: the truth CSV has a row per 10 ms of it, and a vehicle
        # signalled a few ms after its first heartbeat has written none (this test's old flake: a header only).
        seen = gcs.recv("ATTITUDE", 10.0, cond=lambda m: m.time_boot_ms >= 500)
        assert seen is not None
    finally:
        gcs.close()
    vp.proc.send_signal(signal.SIGTERM)
    assert vp.proc.wait(15) == 0
    assert "MPC_XY_VEL_MAX\t7.5" in pfile.read_text()
    (tlog,) = logs.glob("vehicle-*.tlog")
    (truth,) = logs.glob("truth-*.csv")
    reader = mavutil.mavlink_connection(str(tlog))
    types = set()
    while (m := reader.recv_match()) is not None:
        types.add(m.get_type())
    assert {"HEARTBEAT", "ATTITUDE", "PARAM_SET", "PARAM_VALUE", "SIM_STATE"} <= types
    rows = truth.read_text().splitlines()
    assert rows[0].startswith("t_s,n_m,e_m,d_m") and len(rows) > 10
    assert float(rows[-1].split(",")[0]) >= seen.time_boot_ms * 1e-3 - 0.01  # flushed up to the signal
    # A second start loads the saved value.
    vp2 = vehicle_factory("--param-file", str(pfile))
    gcs = Gcs(vp2.gcs_port)
    try:
        gcs.heartbeat()
        assert gcs.param_read("MPC_XY_VEL_MAX").param_value == 7.5
    finally:
        gcs.close()


def test_bad_param_file_is_refused_with_file_and_line(tmp_path):
    import subprocess
    import sys

    bad = tmp_path / "bad.params"
    bad.write_text("1\t1\tMPC_XY_VEL_MAX\t7.5\t9\n1\t1\tNO_SUCH\t1\t9\n")
    r = subprocess.run([sys.executable, "-m", "sitl.cli", "--gcs-bind", ":0", "--api-bind", ":0", "--param-file",
                        str(bad)], capture_output=True, text=True, timeout=30)
    assert r.returncode == 2
    assert "bad.params:2" in r.stderr and "NO_SUCH" in r.stderr
