"""A minimal lockstep peer for tests: registers, answers every tick, runs a user callback per tick.

It is the handshake of sitl/runner.py written with plain pymavlink, as any client could.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from pymavlink import mavutil


class LockstepPeer:
    """Drives a ``--lockstep`` vehicle from its offboard link port.

    :meth:`run` answers ticks until a condition holds, and returns *holding* that tick: commands sent before
    the next :meth:`run` reach the vehicle before the tick's reply, at a repeatable simulated time.
    """

    def __init__(self, port: int, tick_us: int = 4000) -> None:
        self.m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1, source_component=191,
                                            dialect="common")
        self.tick_us = tick_us
        self.latest: dict[str, object] = {}
        self.texts: list[str] = []
        #: (the latest tick's simulated time s, SIM_STATE payload) of every SIM_STATE after the first tick: the
        #: telemetry a vehicle sends at start-up may or may not reach a client still binding its port
        self.sim_state: list[tuple[float, bytes]] = []
        self.ticks = 0
        self.t_s = 0.0
        self.acks: dict[int, int] = {}
        self.target = 0
        self.params: dict[str, float] = {}
        self._pending: int | None = None

    def close(self) -> None:
        self.m.close()

    def connect(self, timeout: float = 10.0) -> None:
        hb = self.m.wait_heartbeat(timeout=timeout)
        assert hb is not None, "no heartbeat"
        self.target = self.m.target_system
        self.m.mav.command_long_send(self.target, 1, 511, 0, 111, self.tick_us, 0, 0, 0, 0, 0)

    def command(self, cmd: int, *params: float) -> None:
        p = list(params) + [math.nan] * (7 - len(params))
        self.acks.pop(cmd, None)
        self.m.mav.command_long_send(self.target, 1, cmd, 0, *p)

    def run(self, until: Callable[[LockstepPeer], bool], on_tick: Callable[[LockstepPeer], None] | None = None,
            wall_timeout: float = 60.0) -> None:
        """Answer ticks until ``until(self)`` is true (checked every tick)."""
        if self._pending is not None:  # the tick we stopped on: release it now (after the caller's sends)
            self.m.mav.timesync_send(self._pending + 1, self._pending)
            self._pending = None
        deadline = time.monotonic() + wall_timeout
        while time.monotonic() < deadline:
            msg = self.m.recv_match(blocking=True, timeout=0.5)
            if msg is None:
                continue
            mtype = msg.get_type()
            if mtype == "TIMESYNC":
                if msg.tc1 == 0:
                    self.ticks += 1
                    self.t_s = msg.ts1 * 1e-9
                    if on_tick is not None:
                        on_tick(self)
                    if until(self):
                        # Hold this tick: whatever the caller sends next arrives before the reply, so it acts
                        # at a deterministic simulated time.
                        self._pending = msg.ts1
                        return
                    self.m.mav.timesync_send(msg.ts1 + 1, msg.ts1)
                continue
            if mtype == "STATUSTEXT":
                if msg.id and msg.chunk_seq > 0 and self.texts:  # a continuation chunk
                    self.texts[-1] += msg.text
                else:
                    self.texts.append(msg.text)
            elif mtype == "COMMAND_ACK":
                self.acks[msg.command] = msg.result
            elif mtype == "PARAM_VALUE":
                self.params[msg.param_id] = msg.param_value
            elif mtype == "SIM_STATE" and self.ticks:
                self.sim_state.append((self.t_s, bytes(msg.get_msgbuf()[10:-2])))  # payload only (no sequence number)
            self.latest[mtype] = msg
        raise TimeoutError(f"lockstep run timed out at t = {self.t_s:.3f} s after {self.ticks} ticks")

    def heartbeat_mode(self) -> int | None:
        hb = self.latest.get("HEARTBEAT")
        return None if hb is None else hb.custom_mode  # type: ignore[attr-defined]
