"""The whole offboard (offboard.core.OffboardCore, sans-IO) in real time against a paced scripted vehicle
through quad-netem's impairment core (tools.netem.Shaper) in memory: 20 % loss, 20 +- 10 ms delay, 1 %
duplicates and reordering each way. Deterministic (seeded, virtual wall clock), so the default run checks what
the real-process test (tests/integration/test_lossy_link.py) checks over UDP: S2 tracked within 3x the clean
flight, every late, reordered and repeated sample counted, no OFFBOARD exit."""

from __future__ import annotations

import heapq
import math
import random

from scripted_vehicle import MODE_LOITER, MODE_OFFBOARD, ScriptedVehicle

from offboard.config import load_config
from offboard.core import OffboardCore, RunOptions
from offboard.link import Endpoint
from offboard.session import EXIT_LINK_LOST, EXIT_OK, SessionSettings
from offboard.trajectories import make_trajectory
from tools.netem import Impairment, Shaper

CFG = load_config()
LOSSY = Impairment(loss_pct=20, delay_ms=20, jitter_ms=10, duplicate_pct=1, reorder_pct=1)
WALL_STEP_S = 0.0005
TICK_S = 0.004


class PacedVehicle(ScriptedVehicle):
    """The scripted vehicle in real time: one tick (physics, telemetry) every TICK_S of wall time, and the
    offboard-loss failsafe (no setpoint for COM_OF_LOSS_T in OFFBOARD: Hold), as the SITL vehicle has."""

    def __init__(self) -> None:
        super().__init__(CFG.design_model, lockstep=False)
        self._next_tick = 0.0

    def poll(self, wall_s: float) -> list[bytes]:
        if wall_s + 1e-9 < self._next_tick:
            return []
        self._next_tick += TICK_S
        if self.mode == MODE_OFFBOARD and self.t_s - self.last_setpoint_t_s > self.params["COM_OF_LOSS_T"]:
            self.mode = MODE_LOITER
        return super().poll(wall_s)


def fly_impaired(core: OffboardCore, vehicle: PacedVehicle, imp: Impairment, seed: int = 1,
                 wall_limit_s: float = 120.0, up: Impairment | None = None) -> dict:  # fmt: skip
    """Run the core against the vehicle with ``imp`` down (and up, unless ``up`` is given); the counters."""
    rng = random.Random(seed)
    down, up = Shaper(imp, random.Random(rng.random())), Shaper(up or imp, random.Random(rng.random()))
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


def _flight(imp: Impairment, track_s: float = 6.0, up: Impairment | None = None) -> tuple[OffboardCore, dict]:
    opts = RunOptions(Endpoint("udpin", "0.0.0.0", 14540), CFG, make_trajectory("S2"),
                      SessionSettings(track_duration_s=track_s))  # fmt: skip
    core = OffboardCore(opts, cpu_clock=lambda: 0.0)
    stats = fly_impaired(core, PacedVehicle(), imp, up=up)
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
    # The front-end waits half the delay spread it measured: the link's ±10 ms spreads the delays over at most
    # 20 ms (the 1 % reordered datagrams, held 10 ms more, are overtaken further but are few).
    spread_s = 2 * LOSSY.jitter_ms * 1e-3
    assert 0.25 * spread_s < est["reorder_lag_s"] <= 0.5 * spread_s + 0.002, est
    assert 0.01 < lossy.clock.uplink_s < 0.03  # half the median round trip of 20 +- 10 ms each way
    assert _rmse_3d(lossy) <= 3 * _rmse_3d(clean)


def _outage(start_s: float, duration_s: float) -> Impairment:
    return Impairment(outages_s=((start_s, duration_s),))


def test_a_short_link_drop_mid_flight_is_detected_and_the_flight_resumes():
    """Both directions cut for 0.7 s mid-track (< COM_OF_LOSS_T = 1 s): logged within 1 s, the vehicle stays in
    OFFBOARD, the offboard predicts through the gap and tracks on to the end."""
    core, _ = _flight(_outage(12.0, 0.7), track_s=8.0)
    out = core.outcome()
    assert out.exit_code == EXIT_OK, out.message
    ev = {e["event"]: e for e in out.events}
    assert ev["link down"]["phase"] == "fly" and ev["link down"]["wall_s"] - 12.0 <= 1.0
    assert 0.6 < ev["link back"]["duration_s"] < 0.9 and out.restarts == 0
    assert [p for _, p in out.session.phase_log][-3:] == ["fly", "land", "done"]
    r = out.session.scores()["tracking_rmse"]
    assert math.hypot(r["x"], r["y"], r["z"]) < 0.05  # it came back onto the circle


def test_a_long_link_drop_lets_the_vehicle_fail_safe_and_the_offboard_lands_it():
    """Both directions cut for 2.5 s mid-track (> COM_OF_LOSS_T): the vehicle holds on its own; when the link
    is back the offboard does not fight it: it lands the vehicle and exits with EXIT_LINK_LOST."""
    core, _ = _flight(_outage(12.0, 2.5), track_s=8.0)
    out = core.outcome()
    assert out.exit_code == EXIT_LINK_LOST and "failed safe" in out.message, out.message
    assert [p for _, p in out.session.phase_log][-2:] == ["land", "failed"]
    assert not any(e["event"] == "vehicle restart" for e in out.events)
