"""MAVLink 2 signing over real UDP: a signed lockstep offboard flight, pymavlink ground stations with the right
key, the wrong key and none, a replayed command, read-only telemetry, and the key in no file the run leaves.

The clients are pymavlink (mavutil with ``setup_signing``, as a ground-station user signs) and raw pymavlink
encoders on plain sockets for the attackers; the vehicle's state is read back through the signed client.
"""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mavutil_client import Gcs
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

pytestmark = pytest.mark.integration

KEY = bytes.fromhex("5b" * 16 + "a7" * 16)
WRONG_KEY = bytes(range(32))  # (an offboard with a wrong key: tests/offboard_process/test_offproc_signing.py)
MODE_HOLD = 0x03040000
MODE_POSCTL = 0x00030000


def _ts() -> int:
    return int((time.time() - 1420070400) * 100_000)


class Attacker:
    """A plain socket and a pymavlink encoder (unsigned, or signed with some key) aimed at a vehicle's link."""

    def __init__(self, dest: tuple[str, int], key: bytes | None = None, sysid: int = 255, compid: int = 190):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.dest = dest
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        if key is not None:
            self.mav.signing.secret_key, self.mav.signing.sign_outgoing, self.mav.signing.timestamp = key, True, _ts()

    def send(self, msg: mavlink.MAVLink_message) -> bytes:
        data = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sock.sendto(data, self.dest)
        return data

    def received(self, for_s: float) -> int:
        """Datagrams that reach this socket within ``for_s``."""
        n, end = 0, time.monotonic() + for_s
        while time.monotonic() < end:
            try:
                self.sock.recv(65536)
                n += 1
            except TimeoutError:
                pass
        return n

    def writes(self, target: int) -> None:
        """Arm, two mode changes, a parameter write, a mission upload, a setpoint."""
        nan = [math.nan] * 6
        self.send(self.mav.command_long_encode(target, 1, 400, 0, 1, *nan))
        self.send(self.mav.command_long_encode(target, 1, 176, 0, 1, 3, 0, *nan[:4]))
        self.send(self.mav.set_mode_encode(target, 1, MODE_POSCTL))
        self.send(self.mav.param_set_encode(target, 1, b"MPC_XY_VEL_MAX", 2.5, 9))
        self.send(self.mav.mission_count_encode(target, 1, 1, 0))
        self.send(self.mav.mission_item_int_encode(target, 1, 0, 6, 16, 0, 1, 0, 1, 0, math.nan,
                                                   473977420, 85455940, 5.0, 0))
        self.send(self.mav.set_position_target_local_ned_encode(0, target, 1, 1, 2552, 0, 0, -5, *[0.0] * 8))

    def close(self) -> None:
        self.sock.close()


def signed_gcs(port: int, key: bytes = KEY) -> Gcs:
    """mavutil signing with ``key`` (set after the first heartbeat: mavutil makes a new MAVLink 2 codec when it
    hears the first MAVLink 2 frame, as a user's script sets up signing once connected)."""
    g = Gcs(port)
    g.heartbeat()
    g.m.setup_signing(key, sign_outgoing=True)
    return g


def _state(g: Gcs) -> tuple:
    hb = g.recv("HEARTBEAT", 3.0, cond=lambda h: h.get_srcSystem() == g.target and h.get_srcComponent() == 1)
    assert hb is not None
    p = g.param_read("MPC_XY_VEL_MAX")
    g.m.mav.mission_request_list_send(g.target, 1, 0)
    count = g.recv("MISSION_COUNT", 3.0)
    assert p is not None and count is not None
    return bool(hb.base_mode & 128), hb.custom_mode, round(p.param_value, 4), count.count


def test_unsigned_and_wrong_key_writes_are_refused_and_replays_too_but_the_right_key_commands(vehicle_factory):
    vp = vehicle_factory("--signing-key", KEY.hex(), "--param", "COM_DISARM_PRFLT=-1")
    g = signed_gcs(vp.gcs_port)
    try:
        assert g.m.wait_heartbeat(timeout=3)._signed  # what the vehicle sends is signed with the key
        time.sleep(0.5)  # pre-arm: the estimator settles
        before = _state(g)
        assert before[0] is False
        for key in (None, WRONG_KEY):
            a = Attacker(vp.gcs_bind, key)
            a.writes(g.target)
            assert a.received(0.5) == 0  # not even telemetry: it is no peer of the vehicle
            a.close()
        assert _state(g) == before
        refused = [t for t in g.texts if t.startswith("Unsigned refused")]
        assert refused and len(refused) <= 2  # said at a limited rate (once per 5 s per link)

        # the right key: a raw signed sender arms, the signed ground station disarms; a replay of the arm is stale
        a = Attacker(vp.gcs_bind, KEY, sysid=250)
        arm = a.send(a.mav.command_long_encode(g.target, 1, 400, 0, 1, *[math.nan] * 6))
        assert g.recv("HEARTBEAT", 3.0, cond=lambda h: h.base_mode & 128) is not None
        ack = g.command(400, 0)
        assert ack is not None and ack.result == 0
        assert g.recv("HEARTBEAT", 3.0, cond=lambda h: not h.base_mode & 128) is not None
        other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        a.sock.sendto(arm, vp.gcs_bind)
        other.sendto(arm, vp.gcs_bind)
        other.close()
        time.sleep(0.5)
        assert _state(g)[0] is False
        ack = g.command(176, 1, 4, 3)  # and the right key changes mode, sets a parameter
        assert ack is not None and ack.result == 0
        assert g.param_set("MPC_XY_VEL_MAX", 7.5).param_value == pytest.approx(7.5)
        a.close()
    finally:
        g.close()


def test_read_only_serves_an_unsigned_ground_station_and_refuses_its_writes(vehicle_factory):
    vp = vehicle_factory("--signing-key", KEY.hex(), "--signing-allow-unsigned-readonly")
    gcs_bind = vp.gcs_bind
    ro = Gcs.__new__(Gcs)  # the test client, sending first (udpout) from a port of its own
    ro.m = mavutil.mavlink_connection(f"udpout:{gcs_bind[0]}:{gcs_bind[1]}", source_system=254, dialect="common")
    ro.texts = []
    ro.m.mav.heartbeat_send(6, 8, 0, 0, 4, 3)
    try:
        hb = ro.heartbeat()  # an unsigned receiver accepts signed frames
        assert hb._header.incompat_flags & mavlink.MAVLINK_IFLAG_SIGNED
        p = ro.param_read("MPC_XY_VEL_MAX")
        assert p is not None
        ro.m.mav.mission_request_list_send(ro.target, 1, 0)
        assert ro.recv("MISSION_COUNT", 3.0) is not None
        ack = ro.command(512, 148)
        assert ack is not None and ack.result == 0 and ro.recv("AUTOPILOT_VERSION", 3.0) is not None
        assert ro.command(400, 1, timeout=1.5) is None  # a write: no ACK, nothing done
        ro.m.mav.param_set_send(ro.target, 1, b"MPC_XY_VEL_MAX", p.param_value + 1, 9)
        time.sleep(0.5)
        assert ro.param_read("MPC_XY_VEL_MAX").param_value == p.param_value
        assert not ro.recv("HEARTBEAT", 2.0).base_mode & 128
    finally:
        ro.m.close()


def _grep_key(paths: list[Path], key: bytes) -> list[str]:
    hits = []
    for path in paths:
        data = path.read_bytes()
        for needle in (key.hex().encode(), key.hex().upper().encode(), key):
            if needle in data:
                hits.append(f"{path.name}: {needle[:8]!r}...")
    return hits


def test_signed_lockstep_flight_and_the_key_in_no_file_the_run_leaves(vehicle_factory, tmp_path: Path):
    key_file = tmp_path / "secret.key"
    key_file.write_text(KEY.hex())
    run = tmp_path / "run"
    vp = vehicle_factory("--lockstep", "--signing-key-file", str(key_file), "--log", str(run / "vehicle"))
    report = run / "report.json"
    fly = subprocess.run([sys.executable, "-m", "offboard.cli", "--connect", vp.offboard_connect,
                          "--signing-key-file", str(key_file), "--trajectory", "circle", "--duration", "1",
                          "--report", str(report), "--csv", str(run / "samples.csv"),
                          "--progress", str(run / "progress.jsonl")],
                         capture_output=True, text=True, timeout=240)  # fmt: skip
    assert fly.returncode == 0, fly.stderr[-3000:]
    link = json.loads(report.read_text())["link"]
    assert link["signing_refused"] == 0 and link["messages_in"]["ODOMETRY"] > 100
    assert json.loads(report.read_text())["settings"]["signing"] is True
    assert vp.stop() == 0
    (run / "offboard.log").write_text(fly.stdout + fly.stderr)
    files = [p for p in run.rglob("*") if p.is_file()] + [vp.log_path]
    assert any(p.suffix == ".tlog" for p in files) and any(p.suffix == ".csv" for p in files)
    assert _grep_key(files, KEY) == []


def test_a_vehicle_that_cannot_start_says_why_without_the_key():
    from sitl.testing import LaunchError, start

    bad = KEY.hex()[:-2]  # 62 digits: the CLI refuses it; neither its message nor the launcher's shows it
    with pytest.raises(LaunchError) as err:
        start(args=["--signing-key", bad, "--signing-allow-unsigned-readonly"])
    assert "64 hex digits" in str(err.value) and bad not in str(err.value)
