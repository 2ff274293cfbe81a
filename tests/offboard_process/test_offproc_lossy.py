"""The whole offboard (offboard.core.OffboardCore, sans-IO) in real time against a paced scripted vehicle
through quad-netem's impairment core (tools.netem.Shaper) in memory: 20 % loss, 20 +- 10 ms delay, 1 %
duplicates and reordering each way. Deterministic (seeded, virtual wall clock), so the default run checks what
the real-process test (tests/integration/test_lossy_link.py) checks over UDP: S2 tracked within 3x the clean
flight, every late, reordered and repeated sample counted, no OFFBOARD exit."""

from __future__ import annotations

import heapq
import math
import random

from scripted_vehicle import ScriptedVehicle

from offboard.config import load_config
from offboard.core import OffboardCore, RunOptions
from offboard.link import Endpoint
from offboard.session import EXIT_OK, SessionSettings
from offboard.trajectories import make_trajectory
from tools.netem import Impairment, Shaper

CFG = load_config()
LOSSY = Impairment(loss_pct=20, delay_ms=20, jitter_ms=10, duplicate_pct=1, reorder_pct=1)
WALL_STEP_S = 0.0005
TICK_S = 0.004


class PacedVehicle(ScriptedVehicle):
    """The scripted vehicle in real time: one tick (physics, telemetry) every TICK_S of wall time."""

    def __init__(self) -> None:
        super().__init__(CFG.design_model, lockstep=False)
        self._next_tick = 0.0

    def poll(self, wall_s: float) -> list[bytes]:
        if wall_s + 1e-9 < self._next_tick:
            return []
        self._next_tick += TICK_S
        return super().poll(wall_s)


def fly_impaired(core: OffboardCore, vehicle: PacedVehicle, imp: Impairment, seed: int = 1,
                 wall_limit_s: float = 120.0) -> dict:  # fmt: skip
    """Run the core against the vehicle with ``imp`` each way; the shapers' counters."""
    rng = random.Random(seed)
    down, up = Shaper(imp, random.Random(rng.random())), Shaper(imp, random.Random(rng.random()))
    queue: list[tuple[float, int, str, bytes]] = []
    order = 0
    wall = 0.0

    def submit(shaper: Shaper, direction: str, data: bytes) -> None:
        nonlocal order
        for due in shaper.submit(wall, len(data)):
            heapq.heappush(queue, (due, order, direction, data))
            order += 1

    core.handle_timer(wall)
    while not core.finished and wall < wall_limit_s:
        for data in vehicle.poll(wall):
            submit(down, "down", data)
        while queue and queue[0][0] <= wall:
            _, _, direction, data = heapq.heappop(queue)
            if direction == "down":
                core.receive_datagram(data, vehicle.address, wall)
            else:
                vehicle.receive(data)
        core.handle_timer(wall)
        for data, _ in core.datagrams_to_send():
            submit(up, "up", data)
        wall = round(wall + WALL_STEP_S, 6)
    return {"down": down.stats, "up": up.stats}


def _flight(imp: Impairment, track_s: float = 6.0) -> tuple[OffboardCore, dict]:
    opts = RunOptions(Endpoint("udpin", "0.0.0.0", 14540), CFG, make_trajectory("S2"),
                      SessionSettings(track_duration_s=track_s))  # fmt: skip
    core = OffboardCore(opts, cpu_clock=lambda: 0.0)
    stats = fly_impaired(core, PacedVehicle(), imp)
    return core, stats


def _rmse_3d(core: OffboardCore) -> float:
    r = core.session.scores()["tracking_rmse"]
    return math.sqrt(r["x"] ** 2 + r["y"] ** 2 + r["z"] ** 2)


def test_s2_through_a_lossy_link_in_memory_tracks_within_3x_the_clean_flight():
    clean, _ = _flight(Impairment())
    lossy, stats = _flight(LOSSY)
    for core in (clean, lossy):
        out = core.outcome()
        assert out.exit_code == EXIT_OK, out.message
        assert [p for _, p in out.session.phase_log] == ["wait_data", "arm", "takeoff", "offboard", "fly", "land",
                                                        "done"]  # fmt: skip
    assert stats["down"].lost > 0 and stats["down"].duplicated > 0 and stats["down"].reordered > 0
    est = lossy.session.estimator.stats_dict()
    assert est["late"] > 0 and est["duplicate"] > 0, est
    assert est["horizon_moves"] == 0, est
    ce = clean.session.estimator.stats_dict()
    assert ce["late"] == 0 and ce["duplicate"] == 0, ce
    assert 0.005 < est["reorder_lag_s"] <= 0.03, est  # the front-end waits for the jitter it measured
    assert 0.01 < lossy.clock.uplink_s < 0.03  # half the median round trip of 20 +- 10 ms each way
    assert _rmse_3d(lossy) <= 3 * _rmse_3d(clean)
