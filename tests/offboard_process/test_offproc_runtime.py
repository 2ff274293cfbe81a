"""The offboard's asyncio runtime (offboard.flight.OffboardRuntime) reads its socket however late its timers are.

A loop running behind (its ticks due back to back on a loaded machine) used to run them without ever yielding
to the event loop, so no datagram was read: the estimate's horizon grew with every queued input, each tick
cost more, and the clean real-time flight of tests/integration/test_lossy_link.py saw the link "down" for
seconds and exited 4 although the vehicle sent all along. Here the core is a stand-in whose timer is always
due and takes 5 ms (the runtime's scheduling is what is checked, not the flight); it sends a datagram to the
runtime's real UDP socket from each of its first timers.
"""

from __future__ import annotations

import asyncio
import math
import socket
import time
from types import SimpleNamespace

from offboard.config import load_config
from offboard.core import RunOptions
from offboard.flight import OffboardRuntime
from offboard.link import Endpoint
from offboard.session import SessionSettings
from offboard.trajectories import make_trajectory

TICK_COST_S = 0.005
RUN_S = 1.0
SENT = 100


class AlwaysLateCore:
    """The core's interface as the runtime uses it: a timer always due whose handling takes TICK_COST_S."""

    polling = lockstep = False
    session = None

    def __init__(self, port: int) -> None:
        self.port = port
        self.tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.received: list[float] = []
        self.timers = 0
        self.t_end: float | None = None
        self.finished = False

    def next_timer_s(self) -> float:
        return -math.inf  # due (late) at once, every time

    def handle_timer(self, now_s: float) -> None:
        self.t_end = now_s + RUN_S if self.t_end is None else self.t_end
        self.timers += 1
        if self.timers <= SENT:
            self.tx.sendto(b"\xfd" + bytes(40), ("127.0.0.1", self.port))
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < TICK_COST_S:
            pass
        self.finished = now_s >= self.t_end
        if self.finished:
            self.tx.close()

    def receive_datagram(self, data: bytes, addr: tuple, now_s: float) -> None:
        self.received.append(now_s)

    def datagrams_to_send(self) -> list:
        return []

    def outcome(self) -> SimpleNamespace:
        return SimpleNamespace(codec=SimpleNamespace(stats=SimpleNamespace(send_errors=0)))


def test_a_runtime_whose_ticks_are_always_late_still_reads_every_datagram():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    opts = RunOptions(Endpoint("udpin", "127.0.0.1", port), load_config(), make_trajectory("circle"),
                      SessionSettings())  # fmt: skip
    rt = OffboardRuntime(opts)
    core = rt.core = AlwaysLateCore(port)  # type: ignore[assignment]
    asyncio.run(rt.run())
    assert core.timers > SENT  # the timers ran, back to back, past the last send
    assert len(core.received) == SENT, f"{len(core.received)} of {SENT} datagrams read while the ticks ran late"
