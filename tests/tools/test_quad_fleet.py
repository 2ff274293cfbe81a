"""quad-fleet (quad-fly --vehicles N) as a user runs it: three vehicles with their offboards in real time, one
ground station on the shared GCS port seeing all three, one run folder with every vehicle's files."""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl.ports import HeldPort
from tools.fleet import formation

pytestmark = pytest.mark.integration

R_EARTH = 6378137.0


def test_formation_is_a_grid_row_by_row():
    assert formation(1, 2.0) == [(0.0, 0.0)]
    assert formation(3, 2.0) == [(0.0, 0.0), (0.0, 2.0), (2.0, 0.0)]
    assert formation(10, 1.5)[9] == (3.0, 1.5) and len(set(formation(10, 1.5))) == 10  # 4 columns: row 2, col 1


def test_three_vehicles_fly_in_formation_seen_by_one_ground_station(tmp_path):
    out = tmp_path / "run"
    with HeldPort() as gcs_port:
        port = gcs_port.port
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", port))  # the ground station every vehicle's GCS link streams to
    gcs.settimeout(0.2)
    proc = subprocess.Popen([sys.executable, "-m", "tools.fly", "--vehicles", "3", "--spacing", "3", "--duration",
                             "3", "--no-plots", "--dashboard", "plain", "--out", str(out), "--gcs-remote",
                             f"127.0.0.1:{port}"], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    homes: dict[int, tuple[float, float]] = {}
    armed: set[int] = set()
    deadline = time.monotonic() + 120
    gcs_mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)  # a ground station announces itself, as QGC
    heard: set = set()  # does: a fleet's vehicles stream telemetry to a GCS link only once one is heard there
    while proc.poll() is None and time.monotonic() < deadline:
        try:
            data, addr = gcs.recvfrom(65536)
        except TimeoutError:
            continue
        if addr not in heard:
            heard.add(addr)
            gcs.sendto(gcs_mav.heartbeat_encode(6, 8, 0, 0, 4).pack(gcs_mav), addr)
        for m in parser.parse_buffer(data) or []:
            if m.get_type() == "HOME_POSITION":
                homes[m.get_srcSystem()] = (m.latitude * 1e-7, m.longitude * 1e-7)
            elif m.get_type() == "HEARTBEAT" and m.base_mode & 128:
                armed.add(m.get_srcSystem())
    gcs.close()
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stdout[-2000:] + stderr[-3000:]
    assert sorted(homes) == [1, 2, 3] and armed == {1, 2, 3}  # one ground station saw all three fly
    lat0, lon0 = homes[1]
    for sysid, (north, east) in zip((1, 2, 3), ((0, 0), (0, 3), (3, 0)), strict=True):
        lat, lon = homes[sysid]
        assert math.radians(lat - lat0) * R_EARTH == pytest.approx(north, abs=0.02)
        assert math.radians(lon - lon0) * R_EARTH * math.cos(math.radians(lat0)) == pytest.approx(east, abs=0.02)
    doc = json.loads((out / "fleet.json").read_text())
    assert [v["sysid"] for v in doc["vehicles"]] == [1, 2, 3] and doc["all_ok"]
    settings = doc["settings"]
    assert settings["output"] == "attitude" and settings["rate_hz"] == 25.0  # the fleet's own loop (README)
    for v in doc["vehicles"]:
        # Each flew its own copy of the 1 m circle in its own frame: a vehicle that hovered or flew another copy
        # would be ~1 m off; the vehicle's attitude loop tracks it within ~40 mm (docs/results.md, "Ten pairs").
        assert 0 < v["rmse_xyz_m"] < 0.1
        assert v["cycles"] >= settings["rate_hz"] * settings["duration_s"]  # a control cycle every period
        folder = out / f"vehicle-{v['sysid']}"
        rep = json.loads((folder / "report.json").read_text())
        assert rep["link"]["binding"]["vehicle_sysid"] == v["sysid"]
        assert list(folder.glob("vehicle-*.tlog")) and list(folder.glob("truth-*.csv"))
        assert (folder / "samples.csv").stat().st_size > 1000 and (folder / "vehicle.log").exists()
    worst = max(doc["vehicles"], key=lambda v: v["rmse_xyz_m"])
    assert doc["worst_rmse"]["sysid"] == worst["sysid"]
    assert "worst tracking: vehicle" in (out / "fleet.md").read_text()
