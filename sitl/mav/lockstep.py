"""TIMESYNC and the lockstep handshake built on it, as a sans-IO state machine.

TIMESYNC requests (tc1 = 0) are answered with the vehicle's simulated time (ns), to the sender.

Lockstep (``--lockstep``), from standard MAVLink only:

1. The vehicle holds simulated time at 0 (HEARTBEAT still goes out at 1 Hz wall time) until a lockstep peer
   registers, or for at most ``wait_s`` of wall time; then it runs in real time until one does.
2. A peer registers by sending, on the offboard link, SET_MESSAGE_INTERVAL (511) with param1 = 111 (TIMESYNC)
   and param2 = the tick in microseconds (1000..100000, e.g. 4000 for 250 Hz). Ordinary clients (MAVSDK,
   MAVProxy, QGC) never ask for a TIMESYNC stream, so they never drive the clock.
3. Every tick the vehicle advances the physics by one tick, sends the telemetry that is due, then a TIMESYNC
   request (tc1 = 0, ts1 = simulated time in ns) to the peer, and waits for the peer's TIMESYNC reply
   (tc1 != 0, ts1 echoed), which allows the next tick. Setpoints the peer sends before its reply act from the
   next tick on.
   A request unanswered for :data:`RESEND_S` of wall time is sent again (UDP: the request or its reply may be
   lost, e.g. behind a full socket buffer); the peer answers a repeated request with the reply it already sent.
4. If replies stop for ``timeout_s`` of wall time the vehicle falls back to real time (the offboard-loss
   failsafe then acts in simulated time as usual); the peer may register again, and a reply hands the clock
   back to it.

:class:`Lockstep` is that protocol without sockets or sleeps: fed messages, it says what to send
(:meth:`Lockstep.request`) and, given the wall time, how far simulated time may advance
(:meth:`Lockstep.next_wait`). The asyncio runner (:mod:`sitl.runner`) only drives it; an in-memory transport
can drive it the same way.
"""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Callable
from typing import NamedTuple

from sitl.mav.codec import MAV, Message, Outgoing, record
from sitl.mav.links import Addr, Command, Handler, Link, Outcome, Peer, Send, refuse
from sitl.status import ACCEPTED

# The records the builders build (sitl.mav.codec.record: light values the link's encoder packs).
Timesync = record(MAV.MAVLink_timesync_message)

log = logging.getLogger(__name__)

WAIT_S = 10.0  # wall seconds to hold at t = 0 for a first reply
#: wall seconds without a reply before the vehicle runs in real time. Long against a loaded machine's
#: scheduling stalls: at load 9-10 on 2 cores a process went up to 0.27 s unscheduled and a lockstep pair up to
#: 1.5 s between ticks (21:40 UTC, the one-hour soak over UDP), and with 1 s the vehicle fell back to real time
#: under a peer that was merely slow, failed safe and crashed. PX4's lockstep never falls back.
TIMEOUT_S = 5.0
TICK_RANGE_US = (1000.0, 100000.0)
#: wall seconds before an unanswered tick request goes out again (a reply takes well under a millisecond on
#: loopback; a lost one stalled the clock for TIMEOUT_S and then a tick in real time: a lockstep flight flooded
#: by 2000 datagrams/s of strangers at load 5, 2026-12-18)
RESEND_S = 0.2


class WaitKind(enum.Enum):
    """What the vehicle must do before it may advance to a tick's end."""

    ADVANCE = "advance"  # granted: step now
    GRANT = "grant"  # wait for the peer's reply, at most until ``until_wall_s`` (then ask again)
    REAL_TIME = "real time"  # no peer: pace this step in real time


class Wait(NamedTuple):
    """:meth:`Lockstep.next_wait`'s answer."""

    kind: WaitKind
    until_wall_s: float = math.inf
    #: REAL_TIME: the real-time pacing starts afresh at this simulated time (the fallback just began), else NaN
    reanchor_at_s: float = math.nan


class Lockstep:
    """The lockstep state of one vehicle (and its TIMESYNC answers).

    Args:
        enabled: whether a peer may register (``--lockstep``).
        now: the vehicle's simulated time (s).
        wall: wall time (s).
        say: the vehicle's STATUSTEXT (a refused registration says why).
        link: the link a peer registers and replies on.
        wait_s: wall seconds to hold at the start for a first reply.
        timeout_s: wall seconds without a reply after which the vehicle runs in real time.
    """

    def __init__(self, enabled: bool, now: Callable[[], float], wall: Callable[[], float],
                 say: Callable[[int, str], None], link: str = "offboard", wait_s: float = WAIT_S,
                 timeout_s: float = TIMEOUT_S) -> None:
        self.enabled = enabled
        self.now = now
        self.wall = wall
        self.say = say
        self.link = link
        self.wait_s = wait_s
        self.timeout_s = timeout_s
        self.peer: Addr | None = None
        self.tick_s = 0.004
        self.awaited_ns: int | None = None  # the stamp of the request whose reply allows the next tick
        self.resends = 0  # tick requests sent again (unanswered for RESEND_S)
        self._request_wall_s = -math.inf
        self.granted_until_s = 0.0
        self.grants = 0
        self.in_fallback = False
        self._hold_until_wall_s = wall() + wait_s
        self._last_grant_wall_s = -math.inf
        self._last_target_s = 0.0
        self.handlers: dict[str, Handler] = {"TIMESYNC": self.on_timesync}

    # ------------------------------------------------------------------ protocol
    def start(self) -> None:
        """The vehicle starts now: the hold for a first reply begins."""
        self._hold_until_wall_s = self.wall() + self.wait_s

    def set_interval(self, cmd: Command, interval_us: float) -> Outcome:
        """SET_MESSAGE_INTERVAL(TIMESYNC, tick us): the sender becomes the lockstep peer."""
        lo, hi = TICK_RANGE_US
        if not (self.enabled and cmd.link.name == self.link and lo <= interval_us <= hi):
            return refuse(self.say, "TIMESYNC stream: lockstep not enabled (start the vehicle with --lockstep)")
        self.peer = cmd.peer.addr
        self.tick_s = round(interval_us) * 1e-6
        log.info("lockstep peer %s:%d registered, tick %.1f ms", self.peer[0], self.peer[1], self.tick_s * 1e3)
        return Outcome(ACCEPTED)

    def on_timesync(self, link: Link, peer: Peer, msg: Message) -> list[Send]:
        """A request is answered with simulated time; the peer's reply to the awaited request grants a tick."""
        if msg.tc1 == 0:
            return [peer.reply(Timesync(tc1=int(round(self.now() * 1e9)), ts1=msg.ts1))]
        if (link.name == self.link and peer.addr == self.peer and self.awaited_ns is not None
                and msg.ts1 == self.awaited_ns):
            self.awaited_ns = None
            self.grant(msg.ts1 * 1e-9 + self.tick_s)
        return []

    def request(self, t_s: float) -> tuple[Outgoing, float]:
        """This tick's TIMESYNC request to the peer (tc1 = 0, ts1 = ``t_s`` in ns), and the simulated time the
        tick advances to once the peer replies."""
        self.awaited_ns = int(round(t_s * 1e9))
        self._request_wall_s = self.wall()
        return Timesync(tc1=0, ts1=self.awaited_ns), t_s + self.tick_s

    def resend(self) -> Timesync | None:
        """The awaited tick request again, once it has gone :data:`RESEND_S` of wall time unanswered (then every
        RESEND_S); None otherwise."""
        if self.awaited_ns is None or self.peer is None or self.wall() - self._request_wall_s < RESEND_S:
            return None
        self._request_wall_s = self.wall()
        self.resends += 1
        return Timesync(tc1=0, ts1=self.awaited_ns)

    def grant(self, t_s: float) -> None:
        """Simulated time may run up to ``t_s`` (monotonic; older grants change nothing but the peer's liveness)."""
        self.grants += 1
        self._last_grant_wall_s = self.wall()
        if t_s > self.granted_until_s:
            self.granted_until_s = t_s

    # ------------------------------------------------------------------ time
    def holding(self) -> bool:
        """Still waiting, at the start, for a first reply."""
        return self.grants == 0 and self.wall() < self._hold_until_wall_s

    def peer_active(self) -> bool:
        """A peer has replied within the time-out."""
        return self.wall() - self._last_grant_wall_s < self.timeout_s

    def next_wait(self, target_s: float) -> Wait:
        """What to do before advancing to ``target_s``: step (granted), wait for a reply, or pace in real time.
        Ask again after every wait; call :meth:`advanced` once the step to ``target_s`` may go."""
        if target_s <= self.granted_until_s + 1e-9:
            return Wait(WaitKind.ADVANCE)
        now = self.wall()
        resend_at = self._request_wall_s + RESEND_S if self.awaited_ns is not None else math.inf
        if self.grants == 0 and now < self._hold_until_wall_s:
            return Wait(WaitKind.GRANT, min(self._hold_until_wall_s, resend_at))
        if now - self._last_grant_wall_s < self.timeout_s:
            self.in_fallback = False
            return Wait(WaitKind.GRANT, min(self._last_grant_wall_s + self.timeout_s, resend_at))
        if not self.in_fallback:
            self.in_fallback = True
            return Wait(WaitKind.REAL_TIME, reanchor_at_s=self._last_target_s)
        return Wait(WaitKind.REAL_TIME)

    def advanced(self, target_s: float) -> None:
        """The vehicle goes on to ``target_s`` (granted, or paced in real time)."""
        self._last_target_s = target_s
