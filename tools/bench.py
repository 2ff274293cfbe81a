"""``quad-bench``: performance of the plant, the vehicle, the offboard controller and the link, in one run.

Every figure is measured on this machine in this run; ratios against RotorPy are taken in the same run.
Targets (the issues that own them say more) are printed beside the numbers; a missed target is shown, not
hidden. ``--json FILE`` writes exactly the metric keys (numbers), plus machine info and the date.

One module on purpose: one function per group of figures (plant, vehicle, offboard, processes, fleet, RotorPy,
sweeps), each short and independent, and one table of targets, so that a reader sees every figure the project
promises and how it is measured in one place.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import json
import logging
import math
import os
import platform
import socket
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

from sitl.testing import LaunchedVehicle, start

log = logging.getLogger("quad-bench")

#: metric -> (target, "<=" or ">=", unit, description)
TARGETS: dict[str, tuple[float, str, str, str]] = {
    "plant_step_us": (15.0, "<=", "us", "one 1 ms RK4 step, paper airframe (median)"),
    "plant_step_realistic_us": (15.0, "<=", "us", "same, realistic airframe (motor lag, drag)"),
    "physics_rtf": (60.0, ">=", "x", "physics-only real-time factor at 1 kHz"),
    "vehicle_rtf": (20.0, ">=", "x", "vehicle in-process: physics + control + sensors + both links' telemetry"),
    "telemetry_encode_us": (math.nan, "", "us", "build + pack one 4 ms tick of default streams, both links"),
    "offboard_cycle_us": (150.0, "<=", "us", "EKF predict + updates + NLQT + LQT + encode (median; bench_cycle)"),
    "offboard_cycle_p99_us": (math.nan, "", "us", "  same, p99"),
    "offboard_ekf_us": (math.nan, "", "us", "  of which EKF predict + position/velocity + attitude/rate updates"),
    "offboard_control_us": (math.nan, "", "us", "  of which NLQT + LQT (and the EKF's input)"),
    "offboard_encode_us": (math.nan, "", "us", "  of which normalisation + SET_ACTUATOR_CONTROL_TARGET pack"),
    "lockstep_peer_rtf": (30.0, ">=", "x", "quad-sitl --lockstep, minimal pymavlink peer polling its socket"),
    "lockstep_peer_blocking_rtf": (math.nan, "", "x", "same, the peer sleeping in recv() between ticks"),
    "lockstep_rtf": (10.0, ">=", "x", "quad-sitl --lockstep + quad-offboard closed loop over UDP, first to last tick"),
    "lockstep_process_rtf": (math.nan, "", "x", "same, over the offboard process's whole life (start-up included)"),
    "rt_cycle_p50_ms": (math.nan, "", "ms", "real-time offboard loop at 250 Hz, cycle time p50"),
    "rt_cycle_p99_ms": (1.0, "<=", "ms", "real-time offboard loop at 250 Hz, cycle time p99"),
    "missed_deadline_pct": (0.1, "<=", "%", "real-time offboard loop: missed 4 ms deadlines"),
    "rtt_p50_ms": (math.nan, "", "ms", "TIMESYNC round trip to the vehicle over loopback, p50"),
    "rtt_p99_ms": (1.0, "<=", "ms", "TIMESYNC round trip, p99"),
    "parse_msgs_per_s": (20000.0, ">=", "msg/s", "setpoints/s the real-time vehicle takes in and keeps up"),
    "vehicle_cpu_pct": (25.0, "<=", "%", "vehicle CPU (one core) in real time, default streams"),
    "fleet_vehicles_rt": (10.0, ">=", "pairs", "quad-fleet: most vehicle + offboard pairs (up to 10) in real time, "
                                               "each < 1 % missed deadlines, cycle p99 within its period"),
    "fleet_worst_missed_pct": (1.0, "<", "%", "  that fleet's worst vehicle: missed deadlines"),
    "fleet_offboard_rate_hz": (math.nan, "", "Hz", "  the fleet's offboard control rate (quad-fleet's, stated)"),
    "rotorpy_step_us": (math.nan, "", "us", "RotorPy Multirotor.step, 1 ms step (median)"),
    "rotorpy_step_ratio": (50.0, ">=", "x", "RotorPy step time / ours, same simulated second, same step"),
    "rotorpy_env_rtf": (math.nan, "", "x", "RotorPy simulate() with its SE3 controller, 1 ms step"),
    "memory_link_speedup": (2.0, ">=", "x", "a sweep flight's wall time, UDP lockstep pair / in-memory link"),
    "sweep_flights_per_min_1": (math.nan, "", "/min", "quad-sweep flights per minute, LocalCluster, 1 worker"),
    "sweep_flights_per_min_2": (math.nan, "", "/min", "  same, 2 workers"),
    "sweep_scaling": (1.8, ">=", "x", "sweep throughput, 2 workers / 1 worker"),
}


#: The keys ``--json`` writes at the top level (quad-bench's contract).
JSON_KEYS = ("plant_step_us", "physics_rtf", "telemetry_encode_us", "offboard_cycle_us", "lockstep_rtf",
             "rt_cycle_p50_ms", "rt_cycle_p99_ms", "missed_deadline_pct", "rtt_p50_ms", "rtt_p99_ms",
             "parse_msgs_per_s", "vehicle_cpu_pct", "fleet_vehicles_rt", "rotorpy_step_ratio", "rotorpy_env_rtf",
             "memory_link_speedup", "sweep_flights_per_min_1", "sweep_flights_per_min_2", "sweep_scaling")


def _median_us(fn: Callable[[], object], n: int) -> tuple[float, float]:
    ts = []
    pc = time.perf_counter
    for _ in range(n):
        t0 = pc()
        fn()
        ts.append(pc() - t0)
    ts.sort()
    return statistics.median(ts) * 1e6, ts[int(0.99 * (len(ts) - 1))] * 1e6


# ---------------------------------------------------------------------------------------------- plant
def bench_plant(quick: bool) -> dict[str, float]:
    from sitl.airframe import load_airframe
    from sitl.dynamics import Quadrotor

    out: dict[str, float] = {}
    for name, key in (("paper", "plant_step_us"), ("realistic", "plant_step_realistic_us")):
        af = load_airframe(name)
        wh = af.hover_speed_rad_s
        quad = Quadrotor(af, pos_ned_m=(0, 0, -10), rotor_speed_rad_s=(wh,) * 4, ground=False,
                         rate_frd_rad_s=(0.1, -0.1, 0.05))
        quad.command_speeds((wh * 1.01, wh * 0.99, wh * 1.0, wh * 1.0))
        med, _ = _median_us(quad.step, 5000 if quick else 20000)
        out[key] = med
    af = load_airframe("paper")
    quad = Quadrotor(af, pos_ned_m=(0, 0, -10), rotor_speed_rad_s=(af.hover_speed_rad_s,) * 4, ground=False)
    quad.command_speeds((af.hover_speed_rad_s,) * 4)
    sim_s = 2.0 if quick else 10.0
    t0 = time.perf_counter()
    quad.run(sim_s)
    out["physics_rtf"] = sim_s / (time.perf_counter() - t0)
    return out


def bench_vehicle(quick: bool) -> dict[str, float]:
    """The vehicle in-process with both links' default streams (transmit discarded)."""
    from sitl.airframe import load_airframe
    from sitl.mav.server import MavServer
    from sitl.vehicle import Vehicle
    from sitl.vehicle_params import make_param_table

    af = load_airframe("paper")
    v = Vehicle(af, make_param_table(af))
    enc_time = [0.0]
    srv = MavServer(v, 1, {"gcs": ("127.0.0.1", 9), "offboard": ("127.0.0.1", 9)}, lambda *a: None, time.monotonic)
    v.arm()
    v.takeoff(None)
    for _ in range(3000):  # airborne first
        v.step()
        srv.tick()
    sim_s = 2.0 if quick else 5.0
    n = int(sim_s / v.plant.dt_s)
    pc = time.perf_counter
    t0 = pc()
    for _ in range(n):
        v.step()
        a = pc()
        srv.tick()
        enc_time[0] += pc() - a
    wall = pc() - t0
    return {"vehicle_rtf": sim_s / wall, "telemetry_encode_us": enc_time[0] / (sim_s / 0.004) * 1e6}


# ---------------------------------------------------------------------------------------------- offboard
def bench_offboard_cycle(quick: bool) -> dict[str, float]:
    """One control cycle as the flight runs it (:mod:`offboard.bench_cycle`, the one definition): EKF predict +
    position/velocity + attitude/rate updates, NLQT + attitude LQT on the flight plan, actuator normalisation +
    SET_ACTUATOR_CONTROL_TARGET pack; closed loop on the design model with noisy S2 measurements."""
    from offboard import bench_cycle

    r = bench_cycle.run(2000 if quick else 10000)
    return {"offboard_cycle_us": r["median_us"], "offboard_cycle_p99_us": r["p99_us"],
            "offboard_ekf_us": r["ekf_median_us"], "offboard_control_us": r["control_median_us"],
            "offboard_encode_us": r["encode_median_us"]}


# ---------------------------------------------------------------------------------------------- processes
@contextlib.contextmanager
def _vehicle(*args: str) -> Iterator[LaunchedVehicle]:
    """A vehicle on free ports of its own (:mod:`sitl.testing`): the port its API link streams to stays held
    until the caller binds it (``v.api_port`` hands it over); its address to speak to is ``v.api_bind``."""
    with tempfile.TemporaryDirectory() as tmp:
        v = start(args=args, log_path=Path(tmp) / "vehicle.log")
        try:
            yield v
        finally:
            v.stop()


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def bench_vehicle_cpu(quick: bool) -> dict[str, float]:
    with _vehicle() as v:
        proc = v.proc
        time.sleep(1.0)
        c0, w0 = _cpu_s(proc.pid), time.monotonic()
        time.sleep(3.0 if quick else 10.0)
        c1, w1 = _cpu_s(proc.pid), time.monotonic()
    return {"vehicle_cpu_pct": 100.0 * (c1 - c0) / (w1 - w0)}


def bench_rtt(quick: bool) -> dict[str, float]:
    from pymavlink.dialects.v20 import common as mavlink

    with _vehicle() as v:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", v.api_port))
        sock.settimeout(1.0)
        codec = mavlink.MAVLink(None, srcSystem=254, srcComponent=190)
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        dest = v.api_bind
        rtts = []
        for k in range(200 if quick else 1000):
            stamp = 1_000_000 + k
            t0 = time.perf_counter()
            sock.sendto(codec.timesync_encode(0, stamp).pack(codec), dest)
            deadline = t0 + 0.5
            while time.perf_counter() < deadline:
                try:
                    data, addr = sock.recvfrom(65536)
                except TimeoutError:
                    break
                if addr != dest:
                    continue  # only our vehicle's answers
                msgs = parser.parse_buffer(data) or []
                if any(m.get_type() == "TIMESYNC" and m.get_srcSystem() == v.sysid and m.ts1 == stamp and m.tc1 != 0
                       for m in msgs):  # fmt: skip
                    rtts.append(time.perf_counter() - t0)
                    break
            time.sleep(0.002)
        sock.close()
    rtts.sort()
    return {"rtt_p50_ms": statistics.median(rtts) * 1e3, "rtt_p99_ms": rtts[int(0.99 * (len(rtts) - 1))] * 1e3}


def bench_parse(quick: bool) -> dict[str, float]:
    """Flood the real-time vehicle with setpoints at rising rates; the highest rate it keeps up with."""
    from pymavlink.dialects.v20 import common as mavlink

    best = 0.0
    for rate in (5000, 10000, 20000, 40000, 80000):
        with _vehicle() as v:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind(("127.0.0.1", v.api_port))
            sock.setblocking(False)
            codec = mavlink.MAVLink(None, srcSystem=254, srcComponent=190)
            parser = mavlink.MAVLink(None)
            parser.robust_parsing = True
            frames = b"".join(codec.set_position_target_local_ned_encode(0, v.sysid, 1, 1, 2552, 0, 0, -1, 0, 0, 0,
                                                                         0, 0, 0, 0, 0).pack(codec)
                              for _ in range(10))
            dest = v.api_bind
            period = 10.0 / rate
            dur = 2.0 if quick else 4.0
            t_start = time.perf_counter()
            next_t = t_start
            first_sim = last_sim = None
            first_wall = last_wall = 0.0
            while time.perf_counter() - t_start < dur:
                now = time.perf_counter()
                while next_t <= now:
                    sock.sendto(frames, dest)
                    next_t += period
                with contextlib.suppress(BlockingIOError):
                    while True:
                        data, addr = sock.recvfrom(65536)
                        if addr != dest:
                            continue  # only our vehicle's telemetry
                        for m in parser.parse_buffer(data) or []:
                            if m.get_type() == "HEARTBEAT" or not hasattr(m, "time_boot_ms") or \
                                    m.get_srcSystem() != v.sysid:  # fmt: skip
                                continue
                            if first_sim is None:
                                first_sim, first_wall = m.time_boot_ms / 1e3, time.perf_counter()
                            last_sim, last_wall = m.time_boot_ms / 1e3, time.perf_counter()
            sock.close()
            if first_sim is None or last_sim is None:
                break
            lag = (last_wall - first_wall) - (last_sim - first_sim)
            if lag > 0.05:
                break
            best = float(rate)
    return {"parse_msgs_per_s": best}


_TS = struct.Struct("<qq")


class _MinimalPeer:
    """Registers as lockstep peer and answers every tick, nothing else."""

    def __init__(self, v: LaunchedVehicle, tick_us: int = 4000) -> None:
        from pymavlink.dialects.v20 import common as mavlink

        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", v.api_port))
        self.sock.settimeout(2.0)
        self.sysid = v.sysid
        self.codec = mavlink.MAVLink(None, srcSystem=v.sysid, srcComponent=191)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.dest = v.api_bind
        self.sock.sendto(self.codec.command_long_encode(v.sysid, 1, 511, 0, 111, tick_us, 0, 0, 0, 0, 0)
                         .pack(self.codec), self.dest)

    def _timesync_requests(self, data: bytes) -> list[int]:
        """ts1 of every TIMESYNC request (tc1 = 0) of our vehicle's system id in a datagram (the caller takes
        datagrams from the vehicle's address only); other frames are skipped unparsed.

        A minimal peer needs nothing else: the two int64 fields are read in place (the CRC is not checked: the
        datagram came from the vehicle over loopback).
        """
        out = []
        i, n = 0, len(data)
        while i + 12 <= n:
            if data[i] != 0xFD:
                i += 1
                continue
            length = data[i + 1]
            size = 12 + length + (13 if data[i + 2] & 1 else 0)
            if data[i + 7] == 111 and data[i + 8] == 0 and data[i + 9] == 0 and data[i + 5] == self.sysid:
                payload = data[i + 10:i + 10 + length] + bytes(16 - min(16, length))
                tc1, ts1 = _TS.unpack_from(payload)
                if tc1 == 0:
                    out.append(ts1)
            i += size
        return out

    def run(self, sim_s: float, poll: bool = True) -> float:
        """Answer ticks until ``sim_s`` simulated seconds passed; returns simulated s per wall s.

        ``poll``: spin on a non-blocking socket (the fastest way to answer each tick: a process woken from
        recv() costs ~100 us on a VM); otherwise sleep in recv() between ticks.
        """
        t0_sim = None
        t0_wall = 0.0
        self.sock.setblocking(not poll)
        if not poll:
            self.sock.settimeout(2.0)
        deadline = time.monotonic() + 10 + 2 * sim_s
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except BlockingIOError:
                if time.monotonic() > deadline:
                    raise TimeoutError("the lockstep vehicle stopped ticking") from None
                continue
            if addr != self.dest:
                continue  # only our vehicle drives us
            for ts1 in self._timesync_requests(data):
                t = ts1 * 1e-9
                if t0_sim is None:
                    t0_sim, t0_wall = t, time.perf_counter()
                self.sock.sendto(self.codec.timesync_encode(ts1 + 1, ts1).pack(self.codec), self.dest)
                if t - t0_sim >= sim_s:
                    return (t - t0_sim) / (time.perf_counter() - t0_wall)


def bench_lockstep_peer(quick: bool) -> dict[str, float]:
    out = {}
    for key, poll in (("lockstep_peer_rtf", True), ("lockstep_peer_blocking_rtf", False)):
        with _vehicle("--lockstep") as v:
            peer = _MinimalPeer(v)
            out[key] = peer.run(5.0 if quick else 20.0, poll=poll)
            peer.sock.close()
    return out


def bench_closed_loop(quick: bool) -> dict[str, float]:
    """quad-offboard against the vehicle: lockstep real-time factor, and the real-time loop's timing."""
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "lockstep.json"
        with _vehicle("--lockstep") as v:
            t0 = time.perf_counter()
            r = subprocess.run([sys.executable, "-m", "offboard.cli", "--connect", v.offboard_connect, "--sysid",
                                str(v.sysid),
                                "--trajectory", "circle", "--duration", "5" if quick else "15", "--report",
                                str(report)], capture_output=True, text=True, timeout=300)  # fmt: skip
            wall = time.perf_counter() - t0
        if r.returncode == 0 and report.exists():
            timing = json.loads(report.read_text()).get("loop_timing", {})
            if timing.get("realtime_factor"):
                # From the first tick to the last: takeoff, tracking, landing (process start-up excluded).
                out["lockstep_rtf"] = float(timing["realtime_factor"])
                out["lockstep_process_rtf"] = float(timing["sim_s"]) / wall
        else:
            log.warning("lockstep closed loop failed (%d): %s", r.returncode, r.stderr[-500:])
        report = Path(tmp) / "rt.json"
        with _vehicle() as v:
            r = subprocess.run([sys.executable, "-m", "offboard.cli", "--connect", v.offboard_connect, "--sysid",
                                str(v.sysid),
                                "--trajectory", "circle", "--duration", "5" if quick else "15", "--report",
                                str(report)], capture_output=True, text=True, timeout=300)  # fmt: skip
        if r.returncode == 0 and report.exists():
            timing = json.loads(report.read_text()).get("loop_timing", {})
            if timing.get("cycles"):
                out["rt_cycle_p50_ms"] = float(timing["cycle_p50_us"]) / 1000.0
                out["rt_cycle_p99_ms"] = float(timing["cycle_p99_us"]) / 1000.0
                out["missed_deadline_pct"] = 100.0 * float(timing["missed_deadlines"]) / float(timing["cycles"])
        else:
            log.warning("real-time closed loop failed (%d): %s", r.returncode, r.stderr[-500:])
    return out


def fleet_holds_real_time(n: int, duration_s: float, rate_hz: float | None = None) -> tuple[bool, dict]:
    """Fly ``quad-fleet --vehicles n`` in real time (the fleet's own offboard rate and loop mode unless
    ``rate_hz``); whether every pair kept real time (flight ok, < 1 % missed deadlines, cycle p99 within the
    period), and the fleet summary."""
    from tools.fleet import FLEET_RATE_HZ, MISSED_LIMIT

    rate = rate_hz or FLEET_RATE_HZ
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "fleet"
        cmd = [sys.executable, "-m", "tools.fleet", "--vehicles", str(n), "--duration", str(duration_s), "--rate",
               str(rate), "--no-plots", "--dashboard", "plain", "--out", str(out), "--gcs-remote", "127.0.0.1:9"]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        path = out / "fleet.json"
        if not path.exists():
            log.warning("fleet of %d wrote no summary (exit %d): %s", n, r.returncode, r.stderr[-500:])
            return False, {}
        doc = json.loads(path.read_text())
    rows = doc["vehicles"]
    ok = r.returncode == 0 and all(v["ok"] and v["missed_pct"] is not None and v["missed_pct"] < 100 * MISSED_LIMIT
                                   and (v["cycle_p99_us"] or math.inf) < 1e6 / rate for v in rows)
    worst = max((v["missed_pct"] or 0.0) for v in rows) if rows else math.nan
    log.info("fleet of %d: %s (worst missed deadlines %.2f %%)", n, "real time" if ok else "NOT real time", worst)
    return ok, doc


def bench_fleet(quick: bool) -> dict[str, float]:
    """``fleet_vehicles_rt``: the largest fleet (of 10, 8, 6, 4, 3, 2, 1; quick: 10, 5, 2, 1) that holds real time,
    the offboards at quad-fleet's own rate and output (:data:`tools.fleet.FLEET_RATE_HZ`, reported beside it;
    :data:`tools.fleet.FLEET_OUTPUT`)."""
    from tools.fleet import FLEET_RATE_HZ

    stated = {"fleet_offboard_rate_hz": FLEET_RATE_HZ}
    for n in (10, 5, 2, 1) if quick else (10, 8, 6, 4, 3, 2, 1):
        ok, doc = fleet_holds_real_time(n, 3.0 if quick else 8.0)
        if ok:
            worst = max(v["missed_pct"] for v in doc["vehicles"])
            return {"fleet_vehicles_rt": float(n), "fleet_worst_missed_pct": worst, **stated}
    return {"fleet_vehicles_rt": 0.0, **stated}


# ---------------------------------------------------------------------------------------------- RotorPy
# ---------------------------------------------------------------------------------------------- sweeps
def _sweep_tasks(n: int, link: str, duration_s: float) -> list:
    from tools.sweep.spec import build_sweep

    return build_sweep({"noise_var": [0.001]}, {"duration_s": duration_s}, n, name="bench", link=link).tasks()


def bench_memory_link(quick: bool) -> dict[str, float]:
    """The same sweep flight (S2, 1 s tracking, noise 0.001) on the UDP lockstep pair and on the in-memory link,
    interleaved (udp, memory, udp, memory, ...): the ratio of the medians of the task's wall time (what a sweep
    pays per flight, process start-up included)."""
    from tools.sweep.flights import fly

    rounds = 1 if quick else 3
    walls: dict[str, list[float]] = {"udp": [], "memory": []}
    with tempfile.TemporaryDirectory(prefix="quad-bench-sweep-") as tmp:
        for _ in range(rounds):
            for link in ("udp", "memory"):
                task = _sweep_tasks(1, link, 1.0)[0]
                t0 = time.perf_counter()
                fly(task, Path(tmp))
                walls[link].append(time.perf_counter() - t0)
    return {"memory_link_speedup": statistics.median(walls["udp"]) / statistics.median(walls["memory"])}


def bench_sweep(quick: bool) -> dict[str, float]:
    """quad-sweep's throughput on a LocalCluster of 1 and of 2 single-threaded worker processes: flights per
    minute of wall time from submitting the tasks to the last row (workers started and warmed up first), the
    memory link, S2 with 1 s tracking and noise 0.001, a different seed per flight."""
    from dask.distributed import Client, LocalCluster

    from tools.sweep.flights import run_task

    n = 2 if quick else 6
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="quad-bench-sweep-") as tmp:
        for workers in (1, 2):
            with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                              silence_logs=logging.WARNING) as cluster, Client(cluster) as client:
                client.wait_for_workers(workers)
                client.run(lambda: __import__("tools.sweep.memory_link"))  # imports done before the clock starts
                tasks = _sweep_tasks(n * workers, "memory", 1.0)
                t0 = time.perf_counter()
                rows = client.gather(client.map(run_task, tasks, workdir=tmp, retries=0, pure=False))
                wall = time.perf_counter() - t0
            bad = [r["error"] for r in rows if r["status"] != "ok"]
            if bad:
                raise RuntimeError(f"sweep flights failed: {bad[:2]}")
            out[f"sweep_flights_per_min_{workers}"] = len(rows) / wall * 60.0
    out["sweep_scaling"] = out["sweep_flights_per_min_2"] / out["sweep_flights_per_min_1"]
    return out


def bench_rotorpy(quick: bool, ours_step_us: float | None) -> dict[str, float]:
    try:
        import numpy as np
        from rotorpy.vehicles.crazyflie_params import quad_params
        from rotorpy.vehicles.multirotor import Multirotor
    except ImportError:
        log.info("RotorPy not installed (pip install -e '.[bench]'): skipping the comparison")
        return {}
    quad = Multirotor(quad_params)
    w = 1788.53
    state = {"x": np.zeros(3), "v": np.zeros(3), "q": np.array([0, 0, 0, 1.0]), "w": np.zeros(3),
             "wind": np.zeros(3), "rotor_speeds": np.ones(4) * w}
    ctrl = {"cmd_motor_speeds": np.ones(4) * w}
    n = 200 if quick else 1000  # one simulated second at 1 ms is 1000 steps
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        state = quad.step(state, ctrl, 0.001)
        ts.append(time.perf_counter() - t0)
    step_us = statistics.median(ts) * 1e6
    out = {"rotorpy_step_us": step_us}
    if ours_step_us:
        out["rotorpy_step_ratio"] = step_us / ours_step_us
    try:
        from rotorpy.controllers.quadrotor_control import SE3Control
        from rotorpy.estimators.nullestimator import NullEstimator
        from rotorpy.sensors.external_mocap import MotionCapture
        from rotorpy.sensors.imu import Imu
        from rotorpy.simulate import simulate
        from rotorpy.trajectories.hover_traj import HoverTraj
        from rotorpy.wind.default_winds import NoWind
        from rotorpy.world import World

        sim_s = 0.5 if quick else 2.0
        x0 = {"x": np.zeros(3), "v": np.zeros(3), "q": np.array([0, 0, 0, 1.0]), "w": np.zeros(3),
              "wind": np.zeros(3), "rotor_speeds": np.ones(4) * w}
        t0 = time.perf_counter()
        simulate(World({"bounds": {"extents": [-10, 10, -10, 10, -10, 10]}, "blocks": []}), x0,
                 Multirotor(quad_params), SE3Control(quad_params), HoverTraj(), NoWind(), Imu(),
                 MotionCapture(sampling_rate=1000), NullEstimator(), sim_s, 0.001, 0.25, use_mocap=False,
                 terminate=False)
        out["rotorpy_env_rtf"] = sim_s / (time.perf_counter() - t0)
    except Exception as exc:  # RotorPy's API differs between versions: say so, keep the rest
        log.warning("RotorPy simulate() benchmark skipped: %s", exc)
    return out


# ---------------------------------------------------------------------------------------------- report
def _ok(key: str, value: float) -> str:
    target, op, _, _ = TARGETS[key]
    if not op or math.isnan(target):
        return ""
    good = {"<=": value <= target, "<": value < target, ">=": value >= target, ">": value > target}[op]
    return "yes" if good else "NO"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="quad-bench", description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, default=None, help="write the metrics to this JSON file")
    ap.add_argument("--quick", action="store_true", help="shorter runs (noisier numbers)")
    ap.add_argument("--only", default=None,
                    help="comma-separated groups: plant,vehicle,offboard,procs,fleet,rotorpy,sweep")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    groups = set((args.only or "plant,vehicle,offboard,procs,fleet,rotorpy,sweep").split(","))
    metrics: dict[str, float] = {}
    steps: list[tuple[str, Callable[[], dict[str, float]]]] = []
    q = args.quick
    if "plant" in groups:
        steps.append(("plant", lambda: bench_plant(q)))
    if "vehicle" in groups:
        steps.append(("vehicle", lambda: bench_vehicle(q)))
    if "offboard" in groups:
        steps.append(("offboard cycle", lambda: bench_offboard_cycle(q)))
    if "procs" in groups:
        steps += [("vehicle CPU", lambda: bench_vehicle_cpu(q)), ("TIMESYNC RTT", lambda: bench_rtt(q)),
                  ("parse rate", lambda: bench_parse(q)), ("lockstep minimal peer", lambda: bench_lockstep_peer(q)),
                  ("closed loop", lambda: bench_closed_loop(q))]
    if "fleet" in groups:
        steps.append(("fleet in real time", lambda: bench_fleet(q)))
    if "rotorpy" in groups:
        steps.append(("RotorPy", lambda: bench_rotorpy(q, metrics.get("plant_step_us"))))
    if "sweep" in groups:
        steps += [("memory link", lambda: bench_memory_link(q)), ("sweep throughput", lambda: bench_sweep(q))]
    for name, fn in steps:
        log.info("measuring: %s", name)
        try:
            metrics.update(fn())
        except Exception as exc:
            log.error("%s failed: %s", name, exc)
    _print(metrics)
    if args.json:
        # The keys at the top level; everything else measured (breakdowns, extra figures) in "details".
        doc: dict = {k: metrics[k] for k in JSON_KEYS if k in metrics}
        doc["details"] = {k: metrics[k] for k in TARGETS if k in metrics and k not in JSON_KEYS}
        doc["machine"] = {"python": platform.python_version(), "implementation": platform.python_implementation(),
                          "system": platform.platform(), "processor": platform.processor() or platform.machine(),
                          "cpus": os.cpu_count()}
        doc["date"] = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
        args.json.write_text(json.dumps(doc, indent=2) + "\n")
    return 0


def _print(metrics: dict[str, float]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"quad-bench ({platform.python_implementation()} {platform.python_version()}, "
                        f"{os.cpu_count()} cores, {dt.date.today()})")
    for col in ("metric", "value", "target", "met", "what"):
        table.add_column(col)
    for key, (target, op, unit, what) in TARGETS.items():
        if key not in metrics:
            continue
        v = metrics[key]
        tgt = "" if not op else f"{op} {target:g} {unit}"
        table.add_row(key, f"{v:.3g} {unit}", tgt, _ok(key, v), what)
    Console(width=None if sys.stdout.isatty() else 140).print(table)


if __name__ == "__main__":
    sys.exit(main())
