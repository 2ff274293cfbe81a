"""A real-time flight through an impaired link, in memory: the real vehicle core (:class:`sitl.core.VehicleCore`
in real-time mode) and the offboard core (:class:`offboard.core.OffboardCore`) on one virtual wall clock, each
direction through quad-netem's impairment core (:class:`tools.netem.Shaper`).

What ``quad-sitl``, ``quad-netem`` and ``quad-offboard`` do as three processes in real time
(tests/integration/test_lossy_link.py), without sockets or a clock: the vehicle steps every
:data:`BATCH_S` of wall time as ``sitl.runner`` does, the offboard's timers fire when they ask, and each
datagram arrives when its shaper says. Seeded and deterministic, so a flight that fails once fails every time,
and a sweep over seeds measures a failure rate in minutes::

    python -m tools.netem_memory --seeds 0-39            # S2 through 20 % loss, 20 +- 10 ms, 1 % dup/reorder
"""

from __future__ import annotations

import argparse
import heapq
import json
import math
import random
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from offboard import cli as offboard_cli
from offboard.core import OffboardCore
from sitl import cli as sitl_cli
from sitl.core import VehicleCore
from sitl.vehicle import Vehicle
from tools.netem import Impairment, Shaper

VEHICLE_ADDR, OFFBOARD_ADDR = ("memory", 14580), ("memory", 14540)
BATCH_S = 0.004  # the vehicle's real-time wake-up (sitl.runner.BATCH_S)
#: issue 17's lossy link, each way
LOSSY = Impairment(loss_pct=20, delay_ms=20, jitter_ms=10, duplicate_pct=1, reorder_pct=1)
#: the vehicle of tests/integration/test_lossy_link.py
VEHICLE_ARGV = ("--seed", "2", "--noise-var", "0.0001")


@dataclass
class ImpairedFlight:
    """One flight: the offboard's report (as ``quad-offboard --report`` writes it) and both cores."""

    report: dict[str, Any]
    vehicle: Vehicle
    offboard: OffboardCore


def fly(imp: Impairment, offboard_argv: list[str], seed: int = 5, vehicle_argv: tuple[str, ...] = VEHICLE_ARGV,
        up: Impairment | None = None, on_step: Callable[[Vehicle], None] | None = None,
        wall_limit_s: float = 300.0,
        offboard_wakes: Callable[[float], float] | None = None) -> ImpairedFlight:  # fmt: skip
    """Fly ``quad-offboard offboard_argv`` against ``quad-sitl vehicle_argv`` in real time through ``imp``
    down (and ``up``, default the same), the shapers seeded from ``seed``; ``on_step(vehicle)`` after every
    physics step. ``offboard_wakes(t)``: when the offboard's timer asked for wall time ``t`` actually fires
    (>= t; a control loop starved of CPU), default on time.

    Raises:
        RuntimeError: the flight had not ended after ``wall_limit_s`` of virtual wall time.
    """
    wall = 0.0
    vehicle, sysid = sitl_cli.build_vehicle(sitl_cli.build_parser().parse_args(list(vehicle_argv)))
    args = offboard_cli.build_parser().parse_args([*offboard_argv, "--connect", "udpin://0.0.0.0:14540"])
    options, settings = offboard_cli.build_options(args)
    vcore = VehicleCore(vehicle, sysid, {"gcs": ("memory", 14550), "offboard": OFFBOARD_ADDR}, lockstep=False,
                        wall=lambda: wall)  # fmt: skip
    ocore = OffboardCore(options, cpu_clock=lambda: 0.0)
    rng = random.Random(seed)
    shapers = {"down": Shaper(imp, random.Random(rng.random())), "up": Shaper(up or imp, random.Random(rng.random()))}
    queue: list[tuple[float, int, str, bytes]] = []
    order = 0

    def submit(direction: str, data: bytes) -> None:
        nonlocal order
        for due in shapers[direction].submit(wall, len(data)):
            heapq.heappush(queue, (due, order, direction, data))
            order += 1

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
        if wall > wall_limit_s:
            raise RuntimeError(f"the flight had not ended after {wall_limit_s:g} s of virtual wall time")
        timer_s = ocore.next_timer_s() if offboard_wakes is None else max(wall, offboard_wakes(ocore.next_timer_s()))
        wall = max(wall, min(next_vehicle_s, timer_s, queue[0][0] if queue else math.inf))
        while queue and queue[0][0] <= wall:
            _, _, direction, data = heapq.heappop(queue)
            if direction == "down":
                ocore.receive_datagram(data, VEHICLE_ADDR, wall)
            else:
                vcore.receive("offboard", OFFBOARD_ADDR, data)
            outputs()
        if wall >= next_vehicle_s:
            vcore.advance_to(next_vehicle_s, on_step)
            vcore.heartbeat_floor()
            next_vehicle_s += BATCH_S
        if wall >= timer_s:
            ocore.handle_timer(wall)
        outputs()
    report = offboard_cli.write_outputs(args, ocore.outcome(), settings, None)
    return ImpairedFlight(report, vehicle, ocore)


def rmse_3d(report: dict) -> float:
    """The tracking RMSE's 3-D norm (m; NaN when the flight was not scored)."""
    r = report.get("tracking_rmse") or {}
    return math.sqrt(sum(r[k] ** 2 for k in "xyz")) if r else math.nan


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out.extend(range(int(lo), int(hi or lo) + 1))
    return out


def main(argv: list[str] | None = None) -> int:
    """``python -m tools.netem_memory``: one JSON line per seed (RMSE, exit code), then the failure count."""
    p = argparse.ArgumentParser(prog="python -m tools.netem_memory", description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=_seeds, default=_seeds("0-39"), help="shaper seeds, e.g. 0-39 or 3,11")
    p.add_argument("--clean", action="store_true", help="fly without impairment (the reference figure)")
    p.add_argument("--max-ratio", type=float, default=3.0, help="a flight fails above this x the clean RMSE")
    p.add_argument("offboard_args", nargs="*", help="extra quad-offboard arguments (after --)")
    args = p.parse_args(argv)
    base = ["--trajectory", "S2", "--quiet", *args.offboard_args]
    clean = rmse_3d(fly(Impairment(), base).report)
    print(json.dumps({"clean_rmse_mm": round(clean * 1e3, 3)}), flush=True)
    failed = 0
    for seed in args.seeds:
        rep = fly(Impairment() if args.clean else LOSSY, base, seed=seed).report
        e = rmse_3d(rep)
        bad = not (e <= args.max_ratio * clean) or rep["result"]["exit_code"] != 0
        failed += bad
        print(json.dumps({"seed": seed, "rmse_mm": round(e * 1e3, 3), "exit_code": rep["result"]["exit_code"],
                          "failed": bad}), flush=True)  # fmt: skip
    print(json.dumps({"failed": failed, "flights": len(args.seeds)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
