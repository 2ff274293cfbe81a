"""MAVProxy's wp / fence / rally against the vehicle (mavproxy.py driven on stdin, as test_mavproxy.py does): a
QGC WPL 110 mission loaded, listed back identical and flown in AUTO.MISSION with every MISSION_ITEM_REACHED; a
fence and rally points loaded and listed back."""

from __future__ import annotations

import contextlib
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from mavutil_client import Gcs

from sitl.geodesy import Home

pytestmark = pytest.mark.integration

MAVPROXY = shutil.which("mavproxy.py")
HOME = Home()


class MavProxy:
    """mavproxy.py on the vehicle's GCS link; its output collected."""

    def __init__(self, port: int, cwd: Path) -> None:
        assert MAVPROXY is not None, "MAVProxy is missing: install the test extra, pip install -e '.[test]'"
        self.proc = subprocess.Popen([sys.executable, MAVPROXY, f"--master=udpin:127.0.0.1:{port}", "--no-state"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, cwd=cwd)
        self.out: list[str] = []
        threading.Thread(target=lambda: self.out.extend(self.proc.stdout), daemon=True).start()

    def text(self) -> str:
        return "".join(self.out)

    def send(self, line: str) -> None:
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def wait_for(self, pattern: str, timeout: float, after: int = 0) -> re.Match:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = re.search(pattern, self.text()[after:])
            if m:
                return m
            time.sleep(0.1)
        raise AssertionError(f"MAVProxy never printed {pattern!r}:\n{self.text()[-3000:]}")

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.proc.stdin.close()
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def wpl(rows: list[tuple]) -> str:
    """A QGC WPL 110 file: rows of (current, frame, command, p1..p4, lat, lon, alt, autocontinue)."""
    lines = ["QGC WPL 110"]
    for i, r in enumerate(rows):
        lines.append("\t".join(str(v) for v in (i, *r)))
    return "\n".join(lines) + "\n"


def at(north_m: float, east_m: float) -> tuple[float, float]:
    lat, lon, _ = HOME.to_geodetic((north_m, east_m, 0.0))
    return round(lat, 7), round(lon, 7)


def listed(text: str) -> list[tuple[float, ...]]:
    """The items ``wp list`` (or fence/rally list) printed: (cmd, frame, x, y, z, p1..p4, autocontinue)."""
    pat = (r"^(\d+) (\d+) (-?[\d.]+) (-?[\d.]+) (-?[\d.]+) p1=(-?[\d.]+) p2=(-?[\d.]+) p3=(-?[\d.]+) "
           r"p4=(-?[\d.]+|nan) cur=\d+ auto=(\d+)")
    return [tuple(float(g) for g in m.groups()) for m in re.finditer(pat, text, re.M)]


def same_items(got: list[tuple[float, ...]], rows: list[tuple]) -> None:
    assert len(got) == len(rows), got
    for g, r in zip(got, rows, strict=True):
        cur, frame, cmd, p1, p2, p3, p4, lat, lon, alt, auto = r
        assert (g[0], g[1], g[9]) == (cmd, frame, auto)
        assert g[2] == pytest.approx(lat, abs=1.5e-7) and g[3] == pytest.approx(lon, abs=1.5e-7)
        assert g[4] == pytest.approx(alt, abs=1e-4)
        assert g[5:8] == pytest.approx((p1, p2, p3), abs=0.05)


def test_mavproxy_loads_lists_and_flies_a_mission_and_loads_and_lists_fence_and_rally(vehicle_factory, tmp_path):
    vp = vehicle_factory("--speedup", "4")
    rows = [(1, 3, 22, 0, 0, 0, 0, *at(0, 0), 4.0, 1),   # takeoff to 4 m
            (0, 3, 16, 0, 1, 0, 0, *at(12, 0), 4.0, 1),  # waypoints with a 1 m acceptance radius
            (0, 3, 16, 1, 1, 0, 0, *at(12, 10), 5.0, 1),  # held 1 s
            (0, 3, 16, 0, 1, 0, 0, *at(0, 10), 4.0, 1),
            (0, 3, 21, 0, 0, 0, 0, *at(0, 0), 0.0, 1)]   # land at home
    (tmp_path / "mission.txt").write_text(wpl(rows))
    fence_rows = [(0, 0, 5001, 4, 0, 0, 0, *at(n, e), 0.0, 0) for n, e in [(-60, -60), (-60, 60), (60, 60), (60, -60)]]
    (tmp_path / "fence.txt").write_text(wpl(fence_rows))
    rally_rows = [(0, 3, 5100, 0, 0, 0, 0, *at(30, 30), 10.0, 0)]
    (tmp_path / "rally.txt").write_text(wpl(rally_rows))
    mp = MavProxy(vp.gcs_port, tmp_path)
    watcher = Gcs(vp.api_port)
    try:
        mp.wait_for(r"Received \d+ parameters", 30)
        for kind, n, what in (("fence", 4, "fence"), ("rally", 1, "rally"), ("wp", 5, "waypoints")):
            mark = len(mp.text())
            mp.send(f"{kind} load {kind if kind != 'wp' else 'mission'}.txt")
            mp.wait_for(rf"Sent all {n} {what}", 20, mark)
        for kind, file_rows in (("fence", fence_rows), ("rally", rally_rows), ("wp", rows)):
            mark = len(mp.text())
            mp.send(f"{kind} list")
            deadline = time.monotonic() + 20
            while len(listed(mp.text()[mark:])) < len(file_rows) and time.monotonic() < deadline:
                time.sleep(0.1)
            same_items(listed(mp.text()[mark:]), file_rows)
        watcher.heartbeat()
        mp.send("arm throttle")
        mp.wait_for(r"COMPONENT_ARM_DISARM: ACCEPTED", 10)
        mp.send("long MISSION_START 0 0")
        mp.wait_for(r"MISSION_START: ACCEPTED", 10)
        reached: list[int] = []
        modes: set[int] = set()
        disarmed = False
        deadline = time.monotonic() + 40
        while not disarmed and time.monotonic() < deadline:
            m = watcher.recv(["MISSION_ITEM_REACHED", "HEARTBEAT"], 1.0)
            if m is not None and m.get_type() == "HEARTBEAT":
                modes.add(m.custom_mode)
                disarmed = bool(reached) and not m.base_mode & 128
            elif m is not None and (not reached or reached[-1] != m.seq):
                reached.append(m.seq)
        assert 0x04040000 in modes, "never in AUTO.MISSION"
        assert reached == list(range(len(rows))), reached
        assert disarmed, "not disarmed after the land item"
        lp = watcher.local_position()
        assert abs(lp.x) < 0.5 and abs(lp.y) < 0.5 and abs(lp.z) < 0.2  # landed at home
    finally:
        watcher.close()
        mp.close()
