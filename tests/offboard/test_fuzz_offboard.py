"""Fuzzing the offboard's link (the sans-IO core, as its asyncio runtime drives it): the hostile datagrams of
tests/fuzz_inputs.py from strangers and from the address of a vehicle it is connecting to.

Whatever arrives: nothing raises or is logged as an error, the bad frames are counted, the core keeps its
heartbeat and its timers going, and memory stays flat. A deep run:
``QUAD_FUZZ_INPUTS=100000 python -m pytest tests/offboard/test_fuzz_offboard.py``.
"""

from __future__ import annotations

import logging
import tracemalloc

import pytest
from fuzz_inputs import HostileInput, fuzz_inputs
from pymavlink.dialects.v20 import common as mavlink
from scripted_vehicle import ScriptedVehicle

from offboard.cli import build_options, build_parser
from offboard.config import load_config
from offboard.core import OffboardCore

STRANGERS = tuple((f"10.0.0.{i + 1}", 41000 + i) for i in range(16))


def _fly(n: int, hostile: bool) -> tuple[OffboardCore, int, int, float]:
    """The offboard connecting to and flying a scripted vehicle for ``n`` ticks of 4 ms, with a hostile datagram
    (from a stranger, or from the vehicle's own address) after every tick if ``hostile``. Returns the core, the
    HEARTBEATs it sent, the memory it grew by over the last four fifths (bytes) and the wall time (s)."""
    options, _ = build_options(build_parser().parse_args(["--quiet", "--timeout", "3600", "--sysid", "1"]))
    core = OffboardCore(options)
    gen = HostileInput(seed=99, our_sysid=1)
    own = mavlink.MAVLink(None)
    vehicle = ScriptedVehicle(load_config().design_model, lockstep=False)  # the real vehicle, among the noise
    now = 0.0
    heartbeats = 0
    for i in range(n):
        if i == n // 5:
            tracemalloc.start()
            mem0 = tracemalloc.get_traced_memory()[0]
        for d in vehicle.poll(now):
            core.receive_datagram(d, vehicle.address, now)
        if hostile:
            _, data = gen.datagram()
            core.receive_datagram(data, vehicle.address if i % 2 else STRANGERS[i % len(STRANGERS)], now)
        now += 0.004
        if now >= core.next_timer_s():
            core.handle_timer(now)
        for out, _addr in core.datagrams_to_send():
            vehicle.receive(out)
            heartbeats += sum(1 for m in own.parse_buffer(out) or [] if m.get_type() == "HEARTBEAT")
    grown = tracemalloc.get_traced_memory()[0] - mem0
    tracemalloc.stop()
    return core, heartbeats, grown, now


def test_hostile_input_never_raises_and_is_counted(caplog: pytest.LogCaptureFixture) -> None:
    n = fuzz_inputs()
    caplog.set_level(logging.ERROR)
    core, heartbeats, grown, now = _fly(n, hostile=True)
    assert [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR] == []
    assert core.codec.stats.parse_errors > 0  # the garbage was seen and counted, not silently dropped
    assert not core.finished or core.exit_code in (0, 1, 3, 4), core.message  # flying on, or a defined end
    assert core.binding.sysid == 1 and core.binding.address == ScriptedVehicle.__init__.__defaults__[1]
    assert heartbeats >= int(now) - 1 or core.finished  # its own 1 Hz heartbeat went on
    _, _, grown_clean, _ = _fly(n, hostile=False)  # the same flight without the noise: what the flight keeps
    assert grown - grown_clean < 1_000_000, f"hostile input cost {grown - grown_clean} bytes over {n} inputs"
