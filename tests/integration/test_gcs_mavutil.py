"""Acceptance 1 of the vehicle issue: mavutil as a GCS on the GCS link, over real UDP on loopback."""

from __future__ import annotations

import time

import pytest
from mavutil_client import Gcs

pytestmark = pytest.mark.integration

HOLD = 0x03040000


@pytest.fixture
def gcs_and_vehicle(vehicle_factory):
    vp = vehicle_factory("--speedup", "4")
    gcs = Gcs(vp.gcs_port)
    yield gcs, vp
    gcs.close()


def test_heartbeat_identity(gcs_and_vehicle):
    gcs, vp = gcs_and_vehicle
    hb = gcs.heartbeat()
    assert (hb.type, hb.autopilot) == (2, 12)
    assert hb.base_mode & 1 and not hb.base_mode & 128
    assert hb.custom_mode == HOLD and hb.system_status == 3
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (vp.sysid, 1)


def test_full_param_list_every_index_consistent_count(gcs_and_vehicle):
    gcs, _ = gcs_and_vehicle
    gcs.heartbeat()
    gcs.m.mav.param_request_list_send(gcs.target, 1)
    seen: dict[int, str] = {}
    counts = set()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        pv = gcs.recv("PARAM_VALUE", 1.0)
        if pv is None:
            break
        seen[pv.param_index] = pv.param_id
        counts.add(pv.param_count)
        if len(seen) == pv.param_count:
            break
    assert len(counts) == 1
    (count,) = counts
    assert sorted(seen) == list(range(count)) and count >= 50
    assert {"MIS_TAKEOFF_ALT", "MPC_XY_VEL_MAX", "COM_OF_LOSS_T", "SYS_AUTOSTART", "MAV_SYS_ID"} <= set(seen.values())


def test_set_param_read_back_autopilot_version_and_empty_missions(gcs_and_vehicle):
    gcs, _ = gcs_and_vehicle
    gcs.heartbeat()
    assert gcs.param_set("MIS_TAKEOFF_ALT", 3.0).param_value == 3.0
    assert gcs.param_read("MIS_TAKEOFF_ALT").param_value == 3.0
    ack = gcs.command(512, 148)
    assert ack is not None and ack.result == 0
    ver = gcs.recv("AUTOPILOT_VERSION", 2.0)
    assert ver is not None and ver.capabilities & 8192
    for mtype in (0, 1, 2):
        gcs.m.mav.mission_request_list_send(gcs.target, 1, mtype)
        mc = gcs.recv("MISSION_COUNT", 2.0, cond=lambda m, t=mtype: m.mission_type == t)
        assert mc is not None and mc.count == 0


def test_arm_takeoff_hold_land_auto_disarm(gcs_and_vehicle):
    gcs, _ = gcs_and_vehicle
    gcs.heartbeat()
    assert gcs.param_set("MIS_TAKEOFF_ALT", 3.0).param_value == 3.0
    assert gcs.command(400, 1).result == 0
    assert gcs.command(22).result == 0  # all NaN: MIS_TAKEOFF_ALT
    assert gcs.wait_mode(HOLD, timeout=15), "takeoff did not finish in Hold"
    # Hold 5 s (simulated; the vehicle runs at 4x): altitude within 0.2 m of 3 m, drift within 0.1 m.
    first = gcs.local_position()
    assert abs(-first.z - 3.0) < 0.2
    t_end = first.time_boot_ms + 5000
    worst = 0.0
    while True:
        lp = gcs.local_position()
        worst = max(worst, abs(lp.x - first.x), abs(lp.y - first.y), abs(lp.z - first.z))
        if lp.time_boot_ms >= t_end:
            break
    assert worst < 0.1
    assert gcs.command(21).result == 0
    landed = gcs.recv("EXTENDED_SYS_STATE", 20, cond=lambda m: m.landed_state == 1)
    assert landed is not None
    disarmed = gcs.recv("HEARTBEAT", 15, cond=lambda h: not h.base_mode & 128)
    assert disarmed is not None, "no auto-disarm after landing"
    assert any("Landing detected" in t for t in gcs.texts)
