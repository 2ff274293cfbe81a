"""quad-offboard against real quad-sitl processes over UDP loopback (each test on its own instance numbers).

The vehicle runs as ``python -m sitl.cli`` (tests/conftest.py ``vehicle_factory``); the offboard as the
``quad-offboard`` console script (``python -m offboard.cli`` if the script is not on PATH), as a user starts
them. Lockstep flights take a few wall seconds.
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


_rng = random.Random()
_mine: set[int] = set()


def _port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def instance() -> int:
    """A vehicle instance whose ports are free and that cannot collide with the other instances of this
    module: instance N streams to 14540+N, which is instance N-40's bind port 14580+(N-40) and the port
    instance N-10's GCS link streams to (14550+(N-10))."""
    for _ in range(500):
        n = _rng.randrange(20, 200)
        if any(abs(n - m) in (0, 10, 40) for m in _mine):  # N's offboard link streams to N-10's GCS port too
            continue
        if all(_port_free(p) for p in (18570 + n, 14550 + n, 14580 + n, 14540 + n)):
            _mine.add(n)
            return n
    raise RuntimeError("no free vehicle instance")


def _connect(vp) -> str:
    return f"udpin://127.0.0.1:{vp.offboard_port}"


def _xy(r: dict, key: str = "tracking_rmse") -> tuple[float, float]:
    return r[key]["x"], r[key]["y"]


# ------------------------------------------------------------------------------------ accuracy
def test_lockstep_s2_circle_paper_airframe_no_noise(vehicle_factory, offboard_factory):
    vp = vehicle_factory("--lockstep", "--airframe", "paper", instance=instance())
    ob = offboard_factory("s2", "--connect", _connect(vp), "--trajectory", "circle", "--quiet")
    assert ob.wait() == 0, ob.log()[-3000:]
    r = ob.report()
    logger.info("S2 no noise: tracking %s, estimate %s, timing %s", r["tracking_rmse"], r["estimate_rmse"],
                r["loop_timing"])  # fmt: skip
    x, y = _xy(r)
    assert x <= 1.5e-3 and y <= 1.5e-3, r["tracking_rmse"]
    assert r["loop_timing"]["lockstep"] is True
    assert r["scoring"]["truth_source"] == "ODOMETRY" and r["scoring"]["truth_samples"] >= 0.9 * 15 * 250
    assert r["result"]["ok"] and [p["phase"] for p in r["result"]["phases"]][-2:] == ["land", "done"]
    assert r["settings"]["vehicle"]["pos_noise_var_m2"] == 0.0
    assert r["link"]["parse_errors"] == 0 and r["link"]["messages_out"]["SET_ACTUATOR_CONTROL_TARGET"] > 3000


def test_lockstep_noise_ekf_beats_raw_measurements(vehicle_factory, offboard_factory):
    """S2 (15 s), noise variance 0.009 on position and attitude telemetry at 250 Hz (velocities and rates clean,
    as the vehicle sends them). The EKF fuses position + velocity and angles + rates (R from the vehicle's
    SIM_* params): measured 0.5 / 3.1 mm x / y with seed 1 (the paper's Table 2: 6.2 mm); raw telemetry
    (--estimator none) ~120-150 mm, without climbing away (saturation keeps the collective thrust)."""
    noise = ("--lockstep", "--noise-var", "0.009", "--seed", "1")
    v1, v2 = vehicle_factory(*noise, instance=instance()), vehicle_factory(*noise, instance=instance())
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
    assert ex < 4.5e-3 and ey < 4.5e-3, re_["tracking_rmse"]
    assert re_["tracking_rmse"]["z"] < 5e-3
    nis = re_["estimator"]["nis_mean"]
    assert 2.7 < nis["position"] < 3.3 and 2.7 < nis["attitude"] < 3.3, nis  # R = the true noise: consistent
    assert re_["estimator"]["covariance_repairs"] == 0
    assert rr["tracking_rmse"]["z"] < 0.5, rr["tracking_rmse"]  # no climb-away under torque saturation


def test_realistic_airframe_nlqt_at_most_half_the_px4_baseline_on_s2(vehicle_factory, offboard_factory):
    """Realistic airframe (25 ms motor lag, linear drag, rotor inertia 3e-5, idle speed): the NLQT with the
    packaged (paper) design model against the vehicle's own PX4-style cascade, same S2, no noise.
    Measured 3.9 / 3.9 mm against 27.8 / 25.6 mm."""
    va = vehicle_factory("--lockstep", "--airframe", "realistic", instance=instance())
    vb = vehicle_factory("--lockstep", "--airframe", "realistic", instance=instance())
    common = ("--trajectory", "circle", "--quiet")
    nl = offboard_factory("real_nlqt", "--connect", _connect(va), *common)
    px = offboard_factory("real_px4", "--connect", _connect(vb), "--controller", "px4", *common)
    assert nl.wait() == 0, nl.log()[-3000:]
    assert px.wait() == 0, px.log()[-3000:]
    rn, rp = nl.report(), px.report()
    logger.info("realistic S2: nlqt %s; px4 %s", rn["tracking_rmse"], rp["tracking_rmse"])
    nx, ny = _xy(rn)
    px_, py_ = _xy(rp)
    assert nx <= 0.5 * px_ and ny <= 0.5 * py_, (rn["tracking_rmse"], rp["tracking_rmse"])
    assert nx < 8e-3 and ny < 8e-3, rn["tracking_rmse"]
    assert rn["estimator"]["covariance_repairs"] == 0


def test_px4_baseline_flies(vehicle_factory, offboard_factory):
    vp = vehicle_factory("--lockstep", instance=instance())
    ob = offboard_factory("px4", "--connect", _connect(vp), "--controller", "px4", "--duration", "5", "--quiet")
    assert ob.wait() == 0, ob.log()[-3000:]
    r = ob.report()
    logger.info("px4 baseline S2: %s", r["tracking_rmse"])
    x, y = _xy(r)
    assert x < 0.3 and y < 0.3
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
    vp = vehicle_factory(instance=instance())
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
    vp = vehicle_factory("--lockstep", instance=instance())
    ob = offboard_factory("vkill", "--connect", _connect(vp), "--duration", "30", "--quiet")
    ob.wait_for("phase fly")
    vp.proc.kill()
    t0 = time.monotonic()
    rc = ob.wait(20)
    assert rc == 4, ob.log()[-3000:]
    assert time.monotonic() - t0 < 8
    assert "link lost" in ob.log()


def test_offboard_killed_mid_flight_vehicle_fails_safe_to_hold(vehicle_factory, offboard_factory):
    vp = vehicle_factory("--lockstep", instance=instance())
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
    vp = vehicle_factory("--lockstep", instance=instance())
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

    def __init__(self, vehicle_instance: int, corrupt: bool) -> None:
        super().__init__(daemon=True)
        self.vehicle_addr = ("127.0.0.1", 14580 + vehicle_instance)
        self.a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.a.bind(("127.0.0.1", 14540 + vehicle_instance))  # where the vehicle streams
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
    v1, v2 = vehicle_factory(*args, instance=instance()), vehicle_factory(*args, instance=instance())
    p1, p2 = TruthProxy(v1.instance, corrupt=False), TruthProxy(v2.instance, corrupt=True)
    p1.start()
    p2.start()
    try:
        common = ("--duration", "3", "--quiet")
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


def test_lockstep_flights_with_one_seed_repeat_exactly(vehicle_factory, offboard_factory):
    """The vehicle's lockstep contract, end to end with our own offboard: same seed, same inputs -> the same
    tracking error to the last bit, and the same number of setpoints."""
    noise = ("--lockstep", "--noise-var", "0.005", "--seed", "11")
    reports = []
    for k in range(2):
        vp = vehicle_factory(*noise, instance=instance())
        ob = offboard_factory(f"rep{k}", "--connect", _connect(vp), "--trajectory", "circle", "--duration", "2",
                              "--quiet")
        assert ob.wait() == 0, ob.log()[-3000:]
        reports.append(ob.report())
    a, b = reports
    assert a["tracking_rmse"] == b["tracking_rmse"]
    assert a["estimate_rmse"] == b["estimate_rmse"]
    assert a["control"]["setpoints_sent"] == b["control"]["setpoints_sent"]
