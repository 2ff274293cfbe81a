"""quad-offboard against real quad-sitl processes over UDP loopback (each vehicle on free ports of its own).

The vehicle runs as ``python -m sitl.cli`` (tests/conftest.py ``vehicle_factory``, one port allocator that holds
the ports until each process binds them); the offboard as the ``quad-offboard`` console script (``python -m
offboard.cli`` if the script is not on PATH), as a user starts them. Lockstep flights take a few wall seconds.
Accuracy bounds are the paper's Table 2 cells (docs/paper.md), not our own measured values.
"""

from __future__ import annotations

import json
import logging
import math
import random
import select
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

logger = logging.getLogger(__name__)
pytestmark = pytest.mark.integration

MODE_LOITER, MODE_OFFBOARD = 0x03040000, 0x00060000
#: the paper's Table 2 (docs/paper.md), RMS tracking error x, y, z (m): noise-free, and variance 0.009 with the EKF
PAPER_NOISE_FREE = (0.0055, 0.0053, 0.0091)
PAPER_VAR_0009 = (0.0062, 0.0062, 0.0123)
#: the vehicle's own PX4-style cascade on S2 (x, y), bounds with margin over what it measures: 25-28 mm on the
#: realistic airframe, 104-113 mm on the paper airframe (5 and 15 s; its gains are tuned for the realistic one)
PX4_BASELINE_REALISTIC_M = 0.04
PX4_BASELINE_PAPER_M = 0.15


def offboard_cmd(*args: str) -> list[str]:
    exe = shutil.which("quad-offboard")
    base = [exe] if exe else [sys.executable, "-m", "offboard.cli"]
    return [*base, *args]


class Offboard:
    """A running quad-offboard process with its stderr in a file and its JSON report."""

    def __init__(self, tmp_path: Path, name: str, *args: str) -> None:
        self.log_path = tmp_path / f"{name}.log"
        self.report_path = tmp_path / f"{name}.json"
        self._f = self.log_path.open("w")
        self.proc = subprocess.Popen(offboard_cmd("--report", str(self.report_path), *args),
                                     stdout=self._f, stderr=subprocess.STDOUT, cwd=tmp_path)  # fmt: skip

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def wait(self, timeout: float = 120.0) -> int:
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
            pytest.fail(f"quad-offboard did not finish in {timeout} s:\n{self.log()[-3000:]}")

    def wait_for(self, text: str, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if text in self.log():
                return
            if self.proc.poll() is not None:
                pytest.fail(f"quad-offboard exited ({self.proc.returncode}) before {text!r}:\n{self.log()[-3000:]}")
            time.sleep(0.05)
        pytest.fail(f"no {text!r} within {timeout} s:\n{self.log()[-3000:]}")

    def report(self) -> dict:
        return json.loads(self.report_path.read_text())

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)
        self._f.close()


@pytest.fixture
def offboard_factory(tmp_path: Path):
    started: list[Offboard] = []

    def make(name: str, *args: str) -> Offboard:
        ob = Offboard(tmp_path, name, *args)
        started.append(ob)
        return ob

    yield make
    for ob in started:
        ob.stop()


def _connect(vp) -> str:
    return f"udpin://127.0.0.1:{vp.api_port}"


def _xy(r: dict, key: str = "tracking_rmse") -> tuple[float, float]:
    return r[key]["x"], r[key]["y"]


# ------------------------------------------------------------------------------------ accuracy
def test_lockstep_s2_circle_paper_airframe_no_noise(vehicle_factory, offboard_factory):
    vp = vehicle_factory("--lockstep", "--airframe", "paper")
    ob = offboard_factory("s2", "--connect", _connect(vp), "--trajectory", "circle", "--quiet")
    assert ob.wait() == 0, ob.log()[-3000:]
    r = ob.report()
    logger.info("S2 no noise: tracking %s, estimate %s, timing %s", r["tracking_rmse"], r["estimate_rmse"],
                r["loop_timing"])  # fmt: skip
    t = r["tracking_rmse"]
    assert t["x"] < PAPER_NOISE_FREE[0] and t["y"] < PAPER_NOISE_FREE[1] and t["z"] < PAPER_NOISE_FREE[2], t
    assert r["loop_timing"]["lockstep"] is True
    assert r["scoring"]["truth_source"] == "ODOMETRY" and r["scoring"]["truth_samples"] >= 0.9 * 15 * 250
    assert r["result"]["ok"] and [p["phase"] for p in r["result"]["phases"]][-2:] == ["land", "done"]
    assert r["settings"]["vehicle"]["pos_noise_var_m2"] == 0.0
    assert r["link"]["parse_errors"] == 0 and r["link"]["messages_out"]["SET_ACTUATOR_CONTROL_TARGET"] > 3000


@pytest.mark.slow  # covered in the default run: EKF < raw under noise in every seed (tests/tools/test_sweep_dask.py),
# the 0.009 EKF cell (tests/tools/test_quad_fly.py's Table 2 run), the NIS and the fused blocks
# (tests/tools/test_memory_link.py); the in-memory flight is this one sample for sample (the same test)
def test_lockstep_noise_ekf_beats_raw_measurements(vehicle_factory, offboard_factory):
    """S2 (15 s), noise variance 0.009 on position and attitude telemetry at 250 Hz (velocities and rates clean,
    as the vehicle sends them). The EKF fuses position + velocity and angles + rates (R from the vehicle's
    SIM_* params): within the paper's Table 2 cell (6.2 mm x, y; 12.3 mm z), and better than raw telemetry
    (--estimator none), which must not climb away (saturation keeps the collective thrust)."""
    noise = ("--lockstep", "--noise-var", "0.009", "--seed", "1")
    v1, v2 = vehicle_factory(*noise), vehicle_factory(*noise)
    common = ("--trajectory", "circle", "--quiet")
    ekf = offboard_factory("ekf", "--connect", _connect(v1), "--estimator", "ekf", *common)
    raw = offboard_factory("raw", "--connect", _connect(v2), "--estimator", "none", *common)
    assert ekf.wait() == 0, ekf.log()[-3000:]
    raw.wait()
    re_, rr = ekf.report(), raw.report()
    logger.info("noise 0.009: EKF %s NIS %s; none %s", re_["tracking_rmse"], re_["estimator"]["nis_mean"],
                rr["tracking_rmse"])  # fmt: skip
    assert re_["settings"]["vehicle"]["pos_noise_var_m2"] == pytest.approx(0.009)
    assert re_["estimator"]["fused"] == {"position": True, "velocity": True, "attitude": True, "rate": True}
    assert re_["settings"]["ekf_meas_var"]["velocity_m2_s2"] == pytest.approx(1e-6)  # SIM_VEL_NOISE 0, floored
    ex, ey = _xy(re_)
    rx, ry = _xy(rr)
    assert ex < rx and ey < ry
    assert ex < PAPER_VAR_0009[0] and ey < PAPER_VAR_0009[1], re_["tracking_rmse"]
    assert re_["tracking_rmse"]["z"] < PAPER_VAR_0009[2]
    nis = re_["estimator"]["nis_mean"]
    assert 2.7 < nis["position"] < 3.3 and 2.7 < nis["attitude"] < 3.3, nis  # R = the true noise: consistent
    assert re_["estimator"]["covariance_repairs"] == 0
    assert rr["tracking_rmse"]["z"] < 0.5, rr["tracking_rmse"]  # no climb-away under torque saturation


def test_realistic_airframe_nlqt_at_most_half_the_px4_baseline_on_s2(vehicle_factory, offboard_factory):
    """Realistic airframe (25 ms motor lag, linear drag, rotor inertia 3e-5, idle speed): the NLQT with the
    packaged (paper) design model against the vehicle's own PX4-style cascade, same S2, no noise: at most half
    its error, and within the paper's noise-free cells although the design model is not the plant."""
    va = vehicle_factory("--lockstep", "--airframe", "realistic")
    vb = vehicle_factory("--lockstep", "--airframe", "realistic")
    common = ("--trajectory", "circle", "--end", "hover", "--quiet")  # (landing is checked elsewhere)
    nl = offboard_factory("real_nlqt", "--connect", _connect(va), *common)
    px = offboard_factory("real_px4", "--connect", _connect(vb), "--controller", "px4", *common)
    assert nl.wait() == 0, nl.log()[-3000:]
    assert px.wait() == 0, px.log()[-3000:]
    rn, rp = nl.report(), px.report()
    logger.info("realistic S2: nlqt %s; px4 %s", rn["tracking_rmse"], rp["tracking_rmse"])
    nx, ny = _xy(rn)
    px_, py_ = _xy(rp)
    assert nx <= 0.5 * px_ and ny <= 0.5 * py_, (rn["tracking_rmse"], rp["tracking_rmse"])
    assert nx < PAPER_NOISE_FREE[0] and ny < PAPER_NOISE_FREE[1], rn["tracking_rmse"]
    assert px_ < PX4_BASELINE_REALISTIC_M and py_ < PX4_BASELINE_REALISTIC_M, rp["tracking_rmse"]
    assert rn["estimator"]["covariance_repairs"] == 0


def test_px4_baseline_flies(vehicle_factory, offboard_factory):
    vp = vehicle_factory("--lockstep")
    ob = offboard_factory("px4", "--connect", _connect(vp), "--controller", "px4", "--duration", "5", "--quiet")
    assert ob.wait() == 0, ob.log()[-3000:]
    r = ob.report()
    logger.info("px4 baseline S2: %s", r["tracking_rmse"])
    x, y = _xy(r)
    assert x < PX4_BASELINE_PAPER_M and y < PX4_BASELINE_PAPER_M, r["tracking_rmse"]
    assert r["link"]["messages_out"]["SET_POSITION_TARGET_LOCAL_NED"] > 1000


# ------------------------------------------------------------------------------------ failure paths
@pytest.fixture
def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_no_vehicle_exit_code_and_message_within_timeout(offboard_factory, free_udp_port):
    t0 = time.monotonic()
    ob = offboard_factory("novehicle", "--connect", f"udpin://127.0.0.1:{free_udp_port}", "--timeout", "1.5",
                          "--quiet")  # fmt: skip
    assert ob.wait(30) == 3
    assert time.monotonic() - t0 < 15
    assert "no vehicle heartbeat" in ob.log()
    assert ob.report()["result"]["exit_code"] == 3


def _gcs(vp) -> mavutil.mavfile:
    m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{vp.gcs_port}", source_system=250, source_component=190)
    hb = m.wait_heartbeat(timeout=10)
    assert hb is not None, "no heartbeat on the GCS link"
    return m


def test_arming_refused_exits_nonzero_with_the_vehicles_reason(vehicle_factory, offboard_factory):
    """A GCS puts the (real-time) vehicle in OFFBOARD with one setpoint, then goes quiet: PX4-style pre-arm
    check 'no offboard signal' refuses our arm command."""
    vp = vehicle_factory()
    gcs = _gcs(vp)
    gcs.mav.set_position_target_local_ned_send(0, vp.sysid, 1, 1, 0b110111111000, 0, 0, -1, 0, 0, 0, 0, 0, 0, 0, 0)
    gcs.mav.command_long_send(vp.sysid, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)
    ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
    assert ack is not None and ack.result == 0, ack
    time.sleep(1.5)  # setpoints are now stale (COM_OF_LOSS_T = 1 s)
    ob = offboard_factory("armdenied", "--connect", _connect(vp), "--quiet", "--timeout", "5")
    rc = ob.wait(60)
    log = ob.log()
    assert rc == 1, log[-3000:]
    assert "Arming refused" in log and "no offboard signal" in log
    gcs.close()


def test_vehicle_killed_mid_flight_offboard_exits_4(vehicle_factory, offboard_factory):
    vp = vehicle_factory("--lockstep")
    ob = offboard_factory("vkill", "--connect", _connect(vp), "--duration", "30", "--link-timeout", "3", "--quiet")
    ob.wait_for("phase fly")
    vp.proc.kill()
    t0 = time.monotonic()
    rc = ob.wait(20)
    assert rc == 4, ob.log()[-3000:]
    assert 3 <= time.monotonic() - t0 < 8  # --link-timeout 3: rides the silence out that long, then gives up
    assert "link lost" in ob.log()


def test_offboard_killed_mid_flight_vehicle_fails_safe_to_hold(vehicle_factory, offboard_factory):
    vp = vehicle_factory("--lockstep")
    gcs = _gcs(vp)
    ob = offboard_factory("okill", "--connect", _connect(vp), "--duration", "30", "--quiet")
    ob.wait_for("vehicle mode OFFBOARD")
    ob.proc.kill()
    deadline = time.monotonic() + 15
    failsafe_text, hold_armed = None, False
    while time.monotonic() < deadline and not (failsafe_text and hold_armed):
        m = gcs.recv_match(type=["STATUSTEXT", "HEARTBEAT"], blocking=True, timeout=1)
        if m is None or m.get_srcSystem() != vp.sysid:
            continue
        if m.get_type() == "STATUSTEXT" and "ailsafe" in m.text:
            failsafe_text = m.text
        if m.get_type() == "HEARTBEAT" and failsafe_text and m.custom_mode == MODE_LOITER:
            hold_armed = bool(m.base_mode & 128)
    gcs.close()
    assert failsafe_text, "no failsafe STATUSTEXT on the GCS link"
    assert hold_armed, "vehicle not in Hold (armed, flying) after the offboard died"


def test_sigint_lands_first_then_exits_130(vehicle_factory, offboard_factory):
    vp = vehicle_factory("--lockstep")
    ob = offboard_factory("sigint", "--connect", _connect(vp), "--duration", "30", "--quiet")
    ob.wait_for("phase fly")
    ob.proc.send_signal(signal.SIGINT)
    assert ob.wait(60) == 130, ob.log()[-3000:]
    r = ob.report()
    assert "landed and disarmed" in r["result"]["message"]
    assert "land" in [p["phase"] for p in r["result"]["phases"]]


# ------------------------------------------------------------------------------------ truth isolation
class TruthProxy(threading.Thread):
    """UDP proxy between the vehicle's offboard link and the offboard: optionally shifts ODOMETRY x and
    SIM_STATE roll (re-packed with the sender's ids and sequence, valid CRC); records what the offboard sends."""

    def __init__(self, vp, corrupt: bool) -> None:
        super().__init__(daemon=True)
        self.vehicle_addr = vp.api_bind
        self.a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.a.bind(("127.0.0.1", vp.api_port))  # where the vehicle streams
        self.b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.b.bind(("127.0.0.1", 0))
        self.port = self.b.getsockname()[1]
        self.corrupt = corrupt
        self.offboard_addr: tuple | None = None
        self.sent_by_offboard: list[tuple[str, str]] = []  # (type, fields but the target sysid)
        self.corrupted = 0
        self._halt = threading.Event()
        self._parse_v = mavlink.MAVLink(None)
        self._parse_v.robust_parsing = True
        self._parse_o = mavlink.MAVLink(None)
        self._parse_o.robust_parsing = True

    def run(self) -> None:
        while not self._halt.is_set():
            ready, _, _ = select.select([self.a, self.b], [], [], 0.1)
            for s in ready:
                data, addr = s.recvfrom(65536)
                if s is self.b:
                    self.offboard_addr = addr
                    for m in self._parse_o.parse_buffer(data) or []:
                        if m.get_type() in ("SET_ACTUATOR_CONTROL_TARGET", "COMMAND_LONG", "COMMAND_INT"):
                            fields = {k: getattr(m, k) for k in m.get_fieldnames() if k != "target_system"}
                            self.sent_by_offboard.append((m.get_type(), repr(fields)))
                    self.a.sendto(data, self.vehicle_addr)
                elif self.offboard_addr is not None:
                    self.b.sendto(self._maybe_corrupt(data), self.offboard_addr)

    def _maybe_corrupt(self, data: bytes) -> bytes:
        if not self.corrupt:
            return data
        out = b""
        for m in self._parse_v.parse_buffer(data) or []:
            if m.get_type() == "ODOMETRY":
                m.x += 0.01
                self.corrupted += 1
            elif m.get_type() == "SIM_STATE":
                m.roll += 0.01
                self.corrupted += 1
            else:
                out += bytes(m.get_msgbuf())
                continue
            enc = mavlink.MAVLink(None, srcSystem=m.get_srcSystem(), srcComponent=m.get_srcComponent())
            enc.seq = m.get_seq()
            out += m.pack(enc)
        return out

    def close(self) -> None:
        self._halt.set()
        self.join(2)
        self.a.close()
        self.b.close()


def test_corrupting_truth_changes_scores_and_nothing_in_the_flight(vehicle_factory, offboard_factory):
    args = ("--lockstep", "--noise-var", "0.001", "--seed", "5")
    v1, v2 = vehicle_factory(*args), vehicle_factory(*args)
    p1, p2 = TruthProxy(v1, corrupt=False), TruthProxy(v2, corrupt=True)
    p1.start()
    p2.start()
    try:
        common = ("--duration", "3", "--end", "hover", "--quiet")  # (landing is checked elsewhere)
        o1 = offboard_factory("clean", "--connect", f"udpout:127.0.0.1:{p1.port}", *common)
        o2 = offboard_factory("corrupt", "--connect", f"udpout:127.0.0.1:{p2.port}", *common)
        assert o1.wait() == 0, o1.log()[-3000:]
        assert o2.wait() == 0, o2.log()[-3000:]
    finally:
        p1.close()
        p2.close()
    assert p2.corrupted > 1000 and p1.corrupted == 0
    assert len(p1.sent_by_offboard) > 1000
    assert p1.sent_by_offboard == p2.sent_by_offboard  # every setpoint and command, field by field
    r1, r2 = o1.report(), o2.report()
    assert r2["tracking_rmse"]["x"] > r1["tracking_rmse"]["x"] + 0.005  # ~10 mm shift shows in the score
    assert r2["tracking_rmse"]["roll"] == r1["tracking_rmse"]["roll"]  # ODOMETRY is the attitude source
    assert abs(r2["estimate_rmse"]["x"] - r1["estimate_rmse"]["x"]) > 0.005
    assert r1["tracking_rmse"]["y"] == r2["tracking_rmse"]["y"]
    for key in ("control", "estimator", "plan"):
        assert r1[key] == r2[key], key
    assert math.isfinite(r1["tracking_rmse"]["x"])


@pytest.mark.slow  # covered in the default run: the flood test compares two same-seed flights figure for figure,
# and tests/tools/test_memory_link.py two flights sample for sample
def test_lockstep_flights_with_one_seed_repeat_exactly(vehicle_factory, offboard_factory):
    """The vehicle's lockstep contract, end to end with our own offboard: same seed, same inputs -> the same
    tracking error to the last bit, and the same number of setpoints."""
    noise = ("--lockstep", "--noise-var", "0.005", "--seed", "11")
    reports = []
    for k in range(2):
        vp = vehicle_factory(*noise)
        ob = offboard_factory(f"rep{k}", "--connect", _connect(vp), "--trajectory", "circle", "--duration", "2",
                              "--quiet")
        assert ob.wait() == 0, ob.log()[-3000:]
        reports.append(ob.report())
    a, b = reports
    assert a["tracking_rmse"] == b["tracking_rmse"]
    assert a["estimate_rmse"] == b["estimate_rmse"]
    assert a["control"]["setpoints_sent"] == b["control"]["setpoints_sent"]


# ------------------------------------------------------------------------------------ strangers on the port
class Flood(threading.Thread):
    """~``rate`` datagrams/s to the offboard's port from two other processes' sockets: well-formed
    LOCAL_POSITION_NED, ATTITUDE, autopilot HEARTBEAT, COMMAND_ACK and PARAM_VALUE of system 77, and garbage."""

    def __init__(self, port: int, rate: float = 2000.0) -> None:
        super().__init__(daemon=True)
        self.dest = ("127.0.0.1", port)
        self.rate = rate
        self.sent = 0
        self._halt = threading.Event()
        self.well_formed = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.garbage = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        mav = mavlink.MAVLink(None, srcSystem=77, srcComponent=1)
        self.frames = []
        for k in range(50):
            msgs = [mav.heartbeat_encode(2, 12, 129, MODE_OFFBOARD, 4),
                    mav.local_position_ned_encode(4 * k, 5.0, -5.0, -3.0, 1.0, 0.0, 0.0),
                    mav.attitude_encode(4 * k, 0.3, -0.2, 1.0, 0.0, 0.0, 0.0),
                    mav.command_ack_encode([400, 22, 176, 21, 511][k % 5], 2, 0, 0, 0, 0),
                    mav.param_value_encode(b"SIM_THRUST_MAX", 1.0, 9, 10, 1)]  # fmt: skip
            self.frames.append(b"".join(m.pack(mav) for m in msgs))
        self.noise = [random.Random(k).randbytes(1 + k % 200) for k in range(50)]

    def run(self) -> None:
        t0 = time.monotonic()
        while not self._halt.is_set():
            due = int((time.monotonic() - t0) * self.rate)
            while self.sent < due:
                k = self.sent % 50
                if self.sent % 2:
                    self.well_formed.sendto(self.frames[k], self.dest)
                else:
                    self.garbage.sendto(self.noise[k], self.dest)
                self.sent += 1
            time.sleep(0.002)

    def close(self) -> None:
        self._halt.set()
        self.join(2)
        self.well_formed.close()
        self.garbage.close()


def test_a_flood_of_strangers_leaves_the_lockstep_flight_unchanged(vehicle_factory, offboard_factory):
    """Issue 19's test: 2000 datagrams/s from another system id (telemetry, autopilot heartbeats, acks,
    parameter values) and garbage on the offboard's port, from before it starts to the landing: the flight
    completes with the clean flight's figures (same seed), and each stranger is reported once."""
    noise = ("--lockstep", "--noise-var", "0.005", "--seed", "3")
    reports, floods = [], []
    for flooded in (False, True):
        vp = vehicle_factory(*noise)
        port = vp.api_port
        flood = Flood(port) if flooded else None
        if flood is not None:
            flood.start()
            floods.append(flood)
        try:
            ob = offboard_factory(f"flood{int(flooded)}", "--connect", f"udpin://127.0.0.1:{port}", "--sysid",
                                  str(vp.sysid), "--duration", "4", "--quiet")  # fmt: skip
            assert ob.wait() == 0, ob.log()[-3000:]
        finally:
            if flood is not None:
                flood.close()
        reports.append(ob.report())
    clean, flooded_report = reports
    assert floods[0].sent > 2000  # the flood ran for seconds, through the whole flight
    for key in ("tracking_rmse", "estimate_rmse"):
        assert flooded_report[key] == clean[key], key
    assert flooded_report["control"] == clean["control"]
    binding = flooded_report["link"]["binding"]
    assert binding["vehicle_sysid"] == clean["link"]["binding"]["vehicle_sysid"] and binding["restarts"] == 0
    strangers = {(s["sysid"], s["reason"].split(",")[0]): s for s in binding["strangers"]}
    assert (77, "system 77") in strangers and strangers[(77, "system 77")]["messages"] > 1000
    assert any(s["sysid"] is None and s["bad_datagrams"] > 500 for s in binding["strangers"])
    assert clean["link"]["binding"]["strangers"] == []
