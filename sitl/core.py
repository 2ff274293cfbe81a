"""The whole vehicle, sans-IO: simulation, MAVLink server and lockstep; datagrams in, datagrams out.

:class:`VehicleCore` is what the UDP runner (:mod:`sitl.runner`) drives, and what an in-memory transport can
drive the same way (no asyncio, no sockets; wall time is an injected callable)::

    core = VehicleCore(vehicle, sysid, {"gcs": gcs_addr, "offboard": offboard_addr}, lockstep=True, wall=clock)
    core.start()                                  # t = 0 telemetry
    core.receive("offboard", peer_addr, data)     # each datagram a client sends
    target = core.request_tick()                  # lockstep: this tick's TIMESYNC request (None: no peer)
    ... deliver core.datagrams(), feed the peer's reply to core.receive ...
    if core.lockstep.next_wait(target).kind is WaitKind.ADVANCE:
        core.lockstep.advanced(target)
        core.advance_to(target)                   # physics, control, sensors, telemetry of the tick

Frames queued for one destination leave together, packed into datagrams of at most :data:`MAX_DATAGRAM`
bytes (as PX4 does): the telemetry of a lockstep tick and its TIMESYNC request share a datagram.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

from sitl.mav.identity import heartbeat
from sitl.mav.links import Addr
from sitl.mav.lockstep import Lockstep
from sitl.mav.server import MavServer
from sitl.mav.signing import SigningConfig
from sitl.vehicle import Vehicle

MAX_DATAGRAM = 1400  # bytes of MAVLink frames per UDP datagram (below a 1500-byte MTU)
HEARTBEAT_FLOOR_S = 1.0  # wall seconds: at least one HEARTBEAT this often (MAVSDK drops a link after 3 s)


class VehicleCore:
    """One vehicle, steppable without I/O.

    Args:
        vehicle: the vehicle.
        sysid: its MAVLink system id.
        dests: link name -> default destination.
        lockstep: whether a lockstep peer may drive its clock.
        wall: wall clock (s).
        quiet_links: links that stream only HEARTBEAT until a peer is heard (:class:`MavServer`).
        signing: MAVLink 2 signing (default: none until a SETUP_SIGNING; :mod:`sitl.mav.signing`).
    """

    def __init__(self, vehicle: Vehicle, sysid: int, dests: Mapping[str, Addr], lockstep: bool,
                 wall: Callable[[], float], quiet_links: frozenset[str] = frozenset(),
                 signing: SigningConfig | None = None) -> None:
        self.vehicle = vehicle
        self.wall = wall
        self.lockstep = Lockstep(lockstep, lambda: vehicle.t_s, wall, vehicle.say)
        self.server = MavServer(vehicle, sysid, dests, self._queue, wall, self.lockstep, quiet_links, signing)
        self._outbox: dict[tuple[str, Addr], list[bytes]] = {}

    def start(self) -> None:
        """The vehicle comes up: its t = 0 telemetry, and the lockstep's wait for a peer begins."""
        self.lockstep.start()
        self.server.tick()

    def receive(self, link: str, addr: Addr, data: bytes) -> None:
        """A datagram from ``addr`` on ``link``."""
        self.server.receive(link, addr, data)

    def request_tick(self) -> float | None:
        """Lockstep: queue this tick's TIMESYNC request to the peer; the simulated time the tick advances to once
        the peer replies. None while no peer has registered."""
        peer = self.lockstep.peer
        if peer is None:
            return None
        msg, target = self.lockstep.request(self.vehicle.t_s)
        self.server.send(self.server.links[self.lockstep.link], msg, peer)
        return target

    def resend_tick_request(self) -> None:
        """Lockstep: queue the awaited tick request again if it has gone unanswered too long
        (:meth:`sitl.mav.lockstep.Lockstep.resend`)."""
        msg = self.lockstep.resend()
        if msg is not None:
            self.server.send(self.server.links[self.lockstep.link], msg, self.lockstep.peer)

    def advance_to(self, t_s: float, on_step: Callable[[Vehicle], None] | None = None) -> None:
        """Step the vehicle (and stream) until simulated time ``t_s``; ``on_step(vehicle)`` after each step."""
        v = self.vehicle
        plant = v.plant
        server = self.server
        while plant.t_s < t_s - 1e-9:
            v.step()
            server.tick()
            if on_step is not None:
                on_step(v)

    def heartbeat_floor(self) -> None:
        """A HEARTBEAT on every link if none went out for :data:`HEARTBEAT_FLOOR_S` of wall time, whatever
        simulated time does (e.g. while a lockstep vehicle holds for its peer). Not while a lockstep peer
        drives time: its ticks carry the heartbeats, and a run stays repeatable."""
        if self.lockstep.peer_active():
            return
        if self.wall() - self.server.last_heartbeat_wall >= HEARTBEAT_FLOOR_S:
            self.server.send_all_links(heartbeat(self.vehicle.status()))

    def _queue(self, link: str, frames: list[bytes], addr: Addr | None) -> None:
        outbox = self._outbox
        for dest in (addr,) if addr is not None else self.server.links[link].destinations:
            queued = outbox.get((link, dest))
            if queued is None:
                outbox[(link, dest)] = list(frames)
            else:
                queued.extend(frames)

    def datagrams(self) -> list[tuple[str, Addr, bytes]]:
        """Everything queued since the last call, as (link, destination, datagram), at most :data:`MAX_DATAGRAM`
        bytes of whole frames per datagram (a single larger frame goes alone)."""
        out: list[tuple[str, Addr, bytes]] = []
        if not self._outbox:
            return out
        outbox, self._outbox = self._outbox, {}
        for (link, addr), frames in outbox.items():
            batch: list[bytes] = []
            size = 0
            for frame in frames:
                if batch and size + len(frame) > MAX_DATAGRAM:
                    out.append((link, addr, b"".join(batch)))
                    batch, size = [], 0
                batch.append(frame)
                size += len(frame)
            out.append((link, addr, b"".join(batch)))
        return out
