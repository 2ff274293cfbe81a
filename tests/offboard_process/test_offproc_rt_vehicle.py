"""The offboard in real time against the REAL vehicle core (sitl.core.VehicleCore, real-time mode), both in
memory on a virtual wall clock, through quad-netem's impairment core (tools.netem.Shaper) each way.

tests/offboard_process/test_offproc_lossy.py flies the scripted vehicle; this one flies the SITL vehicle, which
is what tests/integration/test_lossy_link.py flies over UDP. Behind a steady 20 ms each way the real-time tick
used to run at ``now + half the round trip``, 20 ms before its setpoint took effect (the vehicle clock's
``now`` is the vehicle's time less the downlink's smallest delay, which one-way stamps cannot see), and S2
diverged (3-D RMSE 632 mm against 0.37 mm clean; through 20 % loss and 20 +- 10 ms, 30.9 mm). Deterministic
(seeded shaper, virtual wall), so the default run checks it; the full lossy flight is slow.
"""

from __future__ import annotations

import heapq
import math
import random

import pytest

from offboard import cli as offboard_cli
from offboard.core import OffboardCore
from sitl import cli as sitl_cli
from sitl.core import VehicleCore
from tools.netem import Impairment, Shaper

VEHICLE_ADDR, OFFBOARD_ADDR = ("memory", 14580), ("memory", 14540)
BATCH_S = 0.004  # the vehicle's real-time wake-up (sitl.runner.BATCH_S)
LOSSY = Impairment(loss_pct=20, delay_ms=20, jitter_ms=10, duplicate_pct=1, reorder_pct=1)


def fly(imp: Impairment, duration_s: float, seed: int = 5, wall_limit_s: float = 120.0) -> dict:
    """One real-time S2 flight (vehicle seed 2, noise 1e-4) through ``imp`` both ways; the offboard's report."""
    wall = 0.0
    vehicle, sysid = sitl_cli.build_vehicle(sitl_cli.build_parser().parse_args(["--seed", "2", "--noise-var",
                                                                               "0.0001"]))  # fmt: skip
    args = offboard_cli.build_parser().parse_args(["--connect", "udpin://0.0.0.0:14540", "--trajectory", "S2",
                                                   "--duration", str(duration_s), "--quiet"])  # fmt: skip
    options, settings = offboard_cli.build_options(args)
    vcore = VehicleCore(vehicle, sysid, {"gcs": ("memory", 14550), "offboard": OFFBOARD_ADDR}, lockstep=False,
                        wall=lambda: wall)  # fmt: skip
    ocore = OffboardCore(options, cpu_clock=lambda: 0.0)
    rng = random.Random(seed)
    shapers = {"down": Shaper(imp, random.Random(rng.random())), "up": Shaper(imp, random.Random(rng.random()))}
    queue: list[tuple[float, int, str, bytes]] = []

    def submit(direction: str, data: bytes) -> None:
        for due in shapers[direction].submit(wall, len(data)):
            heapq.heappush(queue, (due, len(queue) + rng.random(), direction, data))

    def outputs() -> None:
        for data, _ in ocore.datagrams_to_send():
            submit("up", data)
        for link, _, data in vcore.datagrams():
            if link == "offboard":
                submit("down", data)

    ocore.handle_timer(wall)
    vcore.start()
    outputs()
    next_vehicle_s = BATCH_S
    while not ocore.finished:
        assert wall < wall_limit_s, "the flight did not end"
        wall = max(wall, min(next_vehicle_s, ocore.next_timer_s(), queue[0][0] if queue else math.inf))
        while queue and queue[0][0] <= wall:
            _, _, direction, data = heapq.heappop(queue)
            if direction == "down":
                ocore.receive_datagram(data, VEHICLE_ADDR, wall)
            else:
                vcore.receive("offboard", OFFBOARD_ADDR, data)
            outputs()
        if wall >= next_vehicle_s:
            vcore.advance_to(next_vehicle_s)
            vcore.heartbeat_floor()
            next_vehicle_s += BATCH_S
        if wall >= ocore.next_timer_s():
            ocore.handle_timer(wall)
        outputs()
    return offboard_cli.write_outputs(args, ocore.outcome(), settings, None)


def rmse_3d(report: dict) -> float:
    r = report["tracking_rmse"]
    return math.sqrt(r["x"] ** 2 + r["y"] ** 2 + r["z"] ** 2)


def check(clean: dict, impaired: dict) -> None:
    assert clean["result"]["exit_code"] == 0 and impaired["result"]["exit_code"] == 0, impaired["result"]
    phases = [p["phase"] for p in impaired["result"]["phases"]]
    assert phases == ["wait_data", "arm", "takeoff", "offboard", "fly", "land", "done"], phases
    assert not any("offboard lost" in t.lower() for t in impaired["result"]["statustext"])
    assert rmse_3d(impaired) <= 3 * rmse_3d(clean), (clean["tracking_rmse"], impaired["tracking_rmse"])


def test_the_real_vehicle_behind_a_steady_20_ms_each_way_tracks_within_3x_the_clean_flight():
    check(fly(Impairment(), 3.0), fly(Impairment(delay_ms=20), 3.0))


@pytest.mark.slow  # the steady-delay flight above covers the tick's lead in the default run
def test_the_real_vehicle_through_a_lossy_link_tracks_within_3x_the_clean_flight():
    clean, lossy = fly(Impairment(), 6.0), fly(LOSSY, 6.0)
    check(clean, lossy)
    assert lossy["estimator"]["late"] > 0 and lossy["estimator"]["duplicate"] > 0, lossy["estimator"]
