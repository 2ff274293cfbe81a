"""The vehicle's MAVLink protocol core, sans-IO: routes datagrams to the microservices, frames what they return.

:class:`MavServer` takes datagrams (``receive(link, addr, data)``) and produces frames through the
``transmit(link, frames, addr)`` callback (``addr`` None: every peer of the link plus its default destination).
It never touches a socket or a clock of its own: wall time comes from the ``wall`` callable, simulated time
from the vehicle, and the caller runs :meth:`MavServer.tick` after each physics step.

Each microservice (``sitl/mav/*.py``) has a handler table from message type to ``handler(link, peer, msg) ->
list[Send]``; the command microservice has one from command id to handler. The server only checks the target
(this system or broadcast), dispatches, and encodes and sends the replies; in its tick it streams what is due
(built once from one :class:`sitl.status.VehicleStatus`, encoded per link), flushes STATUSTEXT to every link,
paces parameter lists and forgets peers silent for 10 s. Every handler is guarded: no exception escapes into
the event loop; a failure is logged and counted.

A datagram of one unsigned TIMESYNC frame from a known peer (the lockstep peer's reply every tick, or anyone's
request) skips the parser and the routing: the codec's :func:`sitl.mav.codec.read_timesync` reads it and the
TIMESYNC handler takes it (its docstring has the figure that fast path buys). While signing is on, every
datagram takes the parser.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping

from sitl.mav import streams as ids
from sitl.mav.codec import Encoder, Message, Outgoing, TimesyncFrame, read_timesync
from sitl.mav.commands import CommandService, VehicleCommands
from sitl.mav.failure_injection import FailureCommands
from sitl.mav.flyview import FlyViewCommands
from sitl.mav.ftp import FtpService
from sitl.mav.identity import Heartbeat, Identity, autopilot_version_builder, protocol_version
from sitl.mav.links import Addr, Handler, Link, Peer, Send, StreamTable
from sitl.mav.lockstep import Lockstep
from sitl.mav.missions import MissionService
from sitl.mav.parameters import ParameterService
from sitl.mav.setpoints import SetpointService
from sitl.mav.signing import SigningConfig, VehicleSigning, may_hold_setup_signing
from sitl.mav.streams import DEFAULT_RATES_HZ, StreamService
from sitl.mav.telemetry import BUILDERS
from sitl.vehicle import Vehicle

log = logging.getLogger(__name__)

Transmit = Callable[[str, list[bytes], Addr | None], None]
COMPID = 1  # MAV_COMP_ID_AUTOPILOT1
HOUSEKEEPING_EVERY = 100  # ticks between peer time-out checks


class MavServer:
    """MAVLink protocol logic of one vehicle.

    Args:
        vehicle: the vehicle it fronts.
        sysid: MAVLink system id (instance + 1); component id is 1 (autopilot).
        dests: link name -> default destination (the address the link streams to first).
        transmit: ``transmit(link, frames, addr)``: frames (in order) for ``addr`` on ``link``.
        wall: wall clock (s), for peer time-outs and the heartbeat floor.
        lockstep: the lockstep state (default: lockstep disabled; TIMESYNC requests are still answered).
        quiet_links: links that stream only HEARTBEAT until a first peer is heard on them, then their defaults
            (a ground station announces itself with its own HEARTBEAT; telemetry nobody reads costs a fleet's
            vehicles CPU). PX4 streams from the start: the default is no quiet link.
        signing: the signing key and read-only choice (default: no key; a SETUP_SIGNING may set one).
    """

    def __init__(self, vehicle: Vehicle, sysid: int, dests: Mapping[str, Addr], transmit: Transmit,
                 wall: Callable[[], float], lockstep: Lockstep | None = None,
                 quiet_links: frozenset[str] = frozenset(), signing: SigningConfig | None = None) -> None:
        self.vehicle = vehicle
        self.sysid = sysid
        self.compid = COMPID
        self.transmit = transmit
        self.wall = wall
        self.tap: Callable[[bytes], None] | None = None  # sees every datagram in and every frame out (tlog)
        self._quiet = set(quiet_links)  # quiet links no peer has been heard on yet
        self.links: dict[str, Link] = {
            name: Link(name, dest, self._default_streams(name), Encoder(sysid, COMPID))
            for name, dest in dests.items()}
        self._links = tuple(self.links.values())
        self.signing = VehicleSigning(signing or SigningConfig(), self.links, vehicle.say, wall)
        self.lockstep = lockstep or Lockstep(False, lambda: vehicle.t_s, wall, vehicle.say)
        self.identity = Identity(on_gcs_heartbeat=vehicle.heard_gcs)
        self.parameters = ParameterService(vehicle.params, vehicle.say)
        self.streams = StreamService(
            {**BUILDERS, ids.AUTOPILOT_VERSION: autopilot_version_builder(sysid),
             ids.PROTOCOL_VERSION: protocol_version},
            vehicle.status, lambda: vehicle.t_s, vehicle.say, {ids.TIMESYNC: self.lockstep.set_interval})
        vehicle_commands = VehicleCommands(vehicle)
        self.missions = MissionService(vehicle, wall)
        flyview = FlyViewCommands(vehicle, on_reboot=self._rebooted)
        self.commands = CommandService(
            _merged(vehicle_commands.table, self.streams.commands, self.missions.commands, flyview.table,
                    FailureCommands(vehicle).table), vehicle)
        self.handlers: dict[str, Handler] = _merged(
            self.identity.handlers, self.parameters.handlers, self.commands.handlers, vehicle_commands.handlers,
            SetpointService(vehicle).handlers, self.missions.handlers, FtpService().handlers,
            self.lockstep.handlers, flyview.handlers, self.signing.handlers)
        self.last_heartbeat_wall = -1e9
        self._ticks = 0
        self._next_due_s = 0.0  # the earliest simulated time tick() has something to send (s)

    # ------------------------------------------------------------------ in
    def receive(self, link_name: str, addr: Addr, data: bytes) -> None:
        """One datagram from ``addr`` on ``link_name``. Never raises."""
        link = self.links[link_name]
        if link_name in self.vehicle.cut_links:  # an injected link failure: nothing gets through
            return
        link.stats.datagrams_in += 1
        if self.tap is not None:
            if may_hold_setup_signing(data):  # a key in clear: never in the tlog (sitl/mav/signing.py)
                log.info("%s link: a datagram that may hold SETUP_SIGNING left out of the tlog", link_name)
            else:
                self.tap(data)
        peer, new = link.heard(addr, self.wall())
        signing = self.signing
        if not new and not signing.active:
            frame = read_timesync(data)  # one TIMESYNC (a lockstep tick's reply), read without the parser
            if frame is not None:
                self._timesync(link, peer, frame)
                return
        msgs = peer.parser.parse(data)
        if new:
            if not msgs and signing.active:  # nothing signed from a newcomer: not a peer (gets no telemetry)
                link.forget(addr)
                return
            log.info("%s link: new peer %s:%d", link_name, *addr)
            if link_name in self._quiet:
                self._quiet.discard(link_name)
                link.streams = self._default_streams(link_name)
                log.info("%s link: a peer is heard, streaming the default telemetry", link_name)
        for msg in msgs:
            link.stats.messages_in += 1
            peer.sysid, peer.compid = msg.get_srcSystem(), msg.get_srcComponent()
            try:
                mtype = msg.get_type()
                if not self._for_us(msg, mtype):
                    link.stats.wrong_target += 1
                    continue
                if not msg._signed and signing.active and not signing.admit(link, peer, msg):
                    continue
            except Exception:  # a bug in a check must not take the vehicle down
                link.stats.handler_errors += 1
                log.exception("error checking %s from %s", msg.get_type(), addr)
                continue
            self._deliver(link, peer, mtype, msg)
        self._next_due_s = self._earliest_due()  # a handler may have set a stream rate or queued parameters

    def _timesync(self, link: Link, peer: Peer, frame: TimesyncFrame) -> None:
        """A datagram of one TIMESYNC frame (:func:`sitl.mav.codec.read_timesync`, the lockstep's fast path):
        counted as the parser and the routing above count it, then delivered as they deliver it."""
        peer.parser.stats.datagrams += 1
        peer.parser.stats.messages += 1
        link.stats.messages_in += 1
        peer.sysid, peer.compid = frame.src_system, frame.src_component
        self._deliver(link, peer, "TIMESYNC", frame.msg)

    def _deliver(self, link: Link, peer: Peer, mtype: str, msg: Message) -> None:
        """``msg`` (of type ``mtype``) to its handler, and the handler's replies out. Never raises: a handler's bug
        is logged and counted (``handler_errors``), and the vehicle goes on."""
        handler = self.handlers.get(mtype)
        if handler is None:
            return
        try:
            replies = handler(link, peer, msg)
            if replies:
                self._send_replies(link, replies)
        except Exception:  # a handler bug must not take the vehicle down
            link.stats.handler_errors += 1
            log.exception("error handling %s from %s", mtype, peer.addr)

    def _for_us(self, msg: Message, mtype: str) -> bool:
        """``msg`` (of type ``mtype``) targets this vehicle, or everyone."""
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        if mtype == "SET_ACTUATOR_CONTROL_TARGET" or mtype == "SET_MODE":
            tc = 0  # these carry no (or a meaningless) target component
        return ts in (0, self.sysid) and tc in (0, self.compid)

    # ------------------------------------------------------------------ out
    def send(self, link: Link, msg: Outgoing, addr: Addr | None = None) -> None:
        """Encode ``msg`` on ``link`` and send it to ``addr`` (None: every peer and the default destination)."""
        self._send(link, [msg], addr)

    def _send(self, link: Link, msgs: list[Outgoing], addr: Addr | None) -> None:
        """Encode ``msgs`` on ``link`` and hand them to ``transmit`` at once, in order."""
        if link.name in self.vehicle.cut_links:  # an injected link failure: nothing gets out
            return
        encode = link.encoder.encode
        frames = []
        size = 0
        for m in msgs:
            frame = encode(m)
            frames.append(frame)
            size += len(frame)
            if type(m) is Heartbeat:
                self.last_heartbeat_wall = self.wall()
        stats = link.stats
        stats.messages_out += len(frames)
        stats.bytes_out += size
        tap = self.tap
        if tap is not None:
            for frame in frames:
                tap(frame)
        self.transmit(link.name, frames, addr)

    def _send_replies(self, link: Link, replies: list[Send]) -> None:
        """A handler's replies, each run of them for one destination at once (their order kept)."""
        i, n = 0, len(replies)
        while i < n:
            to = replies[i].to
            j = i + 1
            while j < n and replies[j].to == to:
                j += 1
            self._send(link, [r.msg for r in replies[i:j]], to)
            i = j

    def send_all_links(self, msg: Outgoing) -> None:
        """Send ``msg`` on every link (to every destination)."""
        for link in self._links:
            self.send(link, msg)

    def destinations(self, link_name: str) -> tuple[Addr, ...]:
        """Where a broadcast on ``link_name`` goes: its default destination and every recent peer."""
        return self.links[link_name].destinations

    # ------------------------------------------------------------------ periodic work
    def tick(self) -> None:
        """Flush STATUSTEXT, stream what is due, pace parameter lists, expire peers. Never raises.

        Called after every physics step, so the common case (nothing due) returns after a few comparisons.
        """
        v = self.vehicle
        try:
            self._ticks += 1
            if self._ticks % HOUSEKEEPING_EVERY == 0:
                self._expire_peers()
                for link_name, send in self.missions.poll():
                    self.send(self.links[link_name], send.msg, send.to)
            while v.statustext:
                severity, text = v.statustext.popleft()
                for msg in self.identity.statustext(severity, text):
                    self.send_all_links(msg)
            if v.navigator.reports:
                for msg in self.missions.reports():
                    self.send_all_links(msg)
            now = v.plant.t_s
            t = now + 1e-9
            if t < self._next_due_s:  # the common case: nothing due on any link, no parameter list to pace
                return
            pacing = self.parameters.pacing
            status = None
            built: dict[int, Outgoing | None] = {}  # this tick's messages: one due on two links is built once
            for link in self._links:
                if t >= link.streams.next_due_s:
                    msgs = []
                    for msg_id in link.streams.due(now):
                        msg = built.get(msg_id)
                        if msg is None:
                            if status is None:
                                status = v.status()
                            msg = built[msg_id] = BUILDERS[msg_id](status)
                        if msg is not None:  # None: its sensor is off (an injected failure)
                            msgs.append(msg)
                    if msgs:
                        self._send(link, msgs, None)
                if pacing:
                    self._send_replies(link, self.parameters.pace(link))
            self._next_due_s = self._earliest_due()
        except Exception:
            log.exception("telemetry tick failed")

    def _earliest_due(self) -> float:
        """When :meth:`tick` next has something to do: the earliest stream due, or at once while a parameter list
        is being paced out."""
        if self.parameters.pacing:
            return -math.inf
        due = math.inf
        for link in self._links:  # (a plain loop: this runs after every datagram)
            if link.streams.next_due_s < due:
                due = link.streams.next_due_s
        return due

    def _rebooted(self) -> None:
        """After the vehicle's reboot: every link streams its defaults again, transfers are forgotten (the links,
        their sockets and peers stay: the vehicle comes back on the same ports)."""
        for link in self._links:
            link.streams = self._default_streams(link.name)
        self.missions.protocol.upload = None
        self.missions.protocol.downloads.clear()

    def _default_streams(self, link_name: str) -> StreamTable:
        """A link's default schedule: docs/mavlink.md's rates, or HEARTBEAT alone on a quiet link not yet heard."""
        rates = DEFAULT_RATES_HZ[link_name]
        if link_name in self._quiet:
            rates = {ids.HEARTBEAT: rates[ids.HEARTBEAT]}
        return StreamTable(rates, set(BUILDERS) | set(DEFAULT_RATES_HZ[link_name]))

    def _expire_peers(self) -> None:
        now = self.wall()
        for link in self._links:
            for addr in link.expire_peers(now):
                log.info("%s link: peer %s:%d timed out", link.name, *addr)


def _merged(*tables: Mapping) -> dict:
    """One table from several; a key in two is a wiring error."""
    out: dict = {}
    for table in tables:
        twice = out.keys() & table.keys()
        if twice:
            raise ValueError(f"handled twice: {sorted(twice)}")
        out.update(table)
    return out

