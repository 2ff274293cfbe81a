"""The in-memory link: the vehicle's and the offboard's sans-IO cores in one process, exchanging the same MAVLink
datagrams through memory instead of UDP.

A lockstep flight is a conversation the two cores hold one datagram at a time: the vehicle sends a tick's
telemetry and its TIMESYNC request, the offboard answers with the tick's setpoint and the TIMESYNC reply, the
vehicle steps. Over UDP that costs two process hand-overs per 4 ms tick; here :class:`MemoryLink` hands each
datagram straight to the other core (:class:`sitl.core.VehicleCore`, :class:`offboard.core.OffboardCore`),
built from the same command-line arguments as ``quad-sitl --lockstep`` and ``quad-offboard``
(:func:`sitl.cli.build_vehicle`, :func:`offboard.cli.build_options`). Wall time is virtual: it advances by
:data:`WALL_PER_TICK_S` per lockstep tick and jumps to the offboard's next timer while the vehicle holds for
its peer, so neither core ever waits for a clock, and every decision in a lockstep flight follows simulated
time: the flight is the UDP lockstep flight with the same arguments, sample for sample
(tests/tools/test_memory_link.py compares them).

The GCS link has no listener here: its datagrams are counted and dropped.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from offboard import cli as offboard_cli
from offboard.core import OffboardCore, RunOutcome
from offboard.flight import control_loop_gc
from sitl import cli as sitl_cli
from sitl.core import VehicleCore
from sitl.mav.lockstep import WaitKind
from tools.sweep.spec import Task

log = logging.getLogger(__name__)

#: where each side "is" (the addresses the datagrams carry; PX4's instance-0 offboard-link ports)
VEHICLE_ADDR = ("memory", 14580)
OFFBOARD_ADDR = ("memory", 14540)
#: virtual wall seconds one lockstep tick takes (any value well inside the lockstep and link-loss time-outs)
WALL_PER_TICK_S = 1e-4
#: virtual wall seconds after which a flight that is not over is abandoned (the offboard's own time-outs end
#: any honest flight long before)
WALL_LIMIT_S = 3600.0


class MemoryLinkError(RuntimeError):
    """The flight could not be run in memory (bad arguments, or it never ended)."""


class VirtualWall:
    """A wall clock that moves only when told (s)."""

    def __init__(self) -> None:
        self.now_s = 0.0

    def __call__(self) -> float:
        return self.now_s


@dataclass
class MemoryFlight:
    """What one in-memory flight leaves: the offboard's outcome and report, and the link's counts."""

    outcome: RunOutcome
    report: dict[str, Any]
    ticks: int
    datagrams_to_offboard: int
    datagrams_to_vehicle: int
    gcs_datagrams_dropped: int


class MemoryLink:
    """Both cores, wired back to back (module docstring).

    Args:
        vehicle_argv: ``quad-sitl`` arguments (``--lockstep`` is added if missing).
        offboard_argv: ``quad-offboard`` arguments (``--connect`` is set to the in-memory peer).
        progress: called every control tick with (vehicle time s, the offboard core), as ``--progress`` is.

    Raises:
        MemoryLinkError: an argument is bad (the message is the CLI's).
    """

    def __init__(self, vehicle_argv: list[str], offboard_argv: list[str],
                 progress: Callable[[float, OffboardCore], object] | None = None) -> None:
        if "--lockstep" not in vehicle_argv:
            vehicle_argv = [*vehicle_argv, "--lockstep"]
        self.wall = VirtualWall()
        self.vehicle_args = sitl_cli.build_parser().parse_args(vehicle_argv)
        self.offboard_args = offboard_cli.build_parser().parse_args(
            [*offboard_argv, "--connect", f"udpin://0.0.0.0:{OFFBOARD_ADDR[1]}"])
        try:
            vehicle, sysid = sitl_cli.build_vehicle(self.vehicle_args)
            signing = sitl_cli.build_signing(self.vehicle_args)
            options, self.run_settings = offboard_cli.build_options(self.offboard_args)
            options, self.csv_out = offboard_cli.attach_csv(self.offboard_args, options)
            if progress is not None:
                options = dataclasses.replace(options, progress=progress)
        except (sitl_cli.UsageError, offboard_cli.UsageError) as exc:
            raise MemoryLinkError(str(exc)) from exc
        self.run_settings["connect"] = "memory"
        self.vehicle = vehicle
        self.vcore = VehicleCore(vehicle, sysid, {"gcs": ("memory", 14550), "offboard": OFFBOARD_ADDR},
                                 lockstep=True, wall=self.wall, signing=signing)
        self.ocore = OffboardCore(options)
        self.ticks = 0
        self.to_offboard = 0
        self.to_vehicle = 0
        self.gcs_dropped = 0

    # ------------------------------------------------------------------ moving datagrams
    def _vehicle_out(self) -> None:
        """Everything the vehicle queued, to the offboard (and what the offboard answers, back)."""
        for link, _addr, data in self.vcore.datagrams():
            if link != "offboard":
                self.gcs_dropped += 1
                continue
            self.to_offboard += 1
            self.ocore.receive_datagram(data, VEHICLE_ADDR, self.wall.now_s)
        self._offboard_out()

    def _offboard_out(self) -> None:
        """Everything the offboard queued, to the vehicle (whose answers are queued for :meth:`_vehicle_out`)."""
        for data, _addr in self.ocore.datagrams_to_send():
            self.to_vehicle += 1
            self.vcore.receive("offboard", OFFBOARD_ADDR, data)

    def _offboard_timer(self) -> None:
        self.ocore.handle_timer(self.wall.now_s)
        self._offboard_out()
        self._vehicle_out()

    # ------------------------------------------------------------------ the flight
    def fly(self) -> MemoryFlight:
        """Fly until the offboard's run ends; returns its outcome and report (as ``quad-offboard`` writes it).

        Raises:
            MemoryLinkError: the flight had not ended after :data:`WALL_LIMIT_S` virtual wall seconds.
        """
        with control_loop_gc():  # as quad-offboard sets the collector for a flight
            self._run()
        outcome = self.ocore.outcome()
        report = offboard_cli.write_outputs(self.offboard_args, outcome, self.run_settings, self.csv_out)
        return MemoryFlight(outcome, report, self.ticks, self.to_offboard, self.to_vehicle, self.gcs_dropped)

    def _run(self) -> None:
        vcore, ocore, wall = self.vcore, self.ocore, self.wall
        ls = vcore.lockstep
        ocore.handle_timer(wall.now_s)  # the offboard is listening before the vehicle comes up
        self._offboard_out()
        vcore.start()
        self._vehicle_out()
        while not ocore.finished:
            if wall.now_s > WALL_LIMIT_S:
                raise MemoryLinkError(f"the flight had not ended after {WALL_LIMIT_S:g} s of virtual wall time "
                                      f"(vehicle at t = {self.vehicle.t_s:.3f} s)")
            if ls.peer is None:  # holding at t = 0 (or, past the hold, real time) until the peer registers
                wall.now_s = max(wall.now_s, ocore.next_timer_s())
                vcore.heartbeat_floor()
                self._offboard_timer()
                if ls.peer is None and not ls.holding():
                    raise MemoryLinkError("the offboard did not register as the lockstep peer within the "
                                          f"vehicle's hold ({ls.wait_s:g} s)")
                continue
            target = vcore.request_tick()
            assert target is not None
            self._vehicle_out()  # the tick's telemetry and request; the offboard's setpoint and reply come back
            if ocore.finished:
                break
            if ls.next_wait(target).kind is not WaitKind.ADVANCE:  # no reply (yet): let the offboard's timers run
                wall.now_s = max(wall.now_s + WALL_PER_TICK_S, min(ocore.next_timer_s(), wall.now_s + 0.01))
                self._offboard_timer()
                if ls.next_wait(target).kind is not WaitKind.ADVANCE:
                    continue  # (the request is repeated; a real peer's reply to it grants the tick)
            ls.advanced(target)
            vcore.advance_to(target)
            self.ticks += 1
            wall.now_s += WALL_PER_TICK_S
            if wall.now_s >= ocore.next_timer_s():
                self._offboard_timer()


def fly_memory(task: Task, workdir: Path) -> dict[str, Any]:
    """A sweep task's flight on the in-memory link; returns the offboard's report (as :func:`fly_udp` does; also
    when the vehicle crashed: the report says so).

    Raises:
        tools.sweep.flights.FlightError: the flight failed (its message).
    """
    from tools.sweep.flights import FlightError, offboard_args, vehicle_args, vehicle_crashed

    report_path = workdir / f"{task.key}.json"
    try:
        flight = MemoryLink(vehicle_args(task), [*offboard_args(task), "--report", str(report_path)]).fly()
    except MemoryLinkError as exc:
        raise FlightError(str(exc)) from exc
    if flight.outcome.exit_code != 0 and not vehicle_crashed(flight.report):
        raise FlightError(f"the flight ended with exit code {flight.outcome.exit_code}: {flight.outcome.message}")
    return flight.report
