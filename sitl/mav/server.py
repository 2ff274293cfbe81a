"""The vehicle's MAVLink protocol core, sans-IO.

:class:`MavServer` takes datagrams (``receive(link, addr, data)``) and produces datagrams through the
``transmit(link, data, addr)`` callback (``addr`` None: every peer of the link plus its default
destination). It never touches a socket or a clock: the runner calls :meth:`MavServer.tick` after each
batch of physics steps, in simulated time. Every handler is guarded: no exception escapes into the event
loop; a failure is logged, counted and, where a client waits for an answer, refused with a reason.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from sitl.mav import streams as ids
from sitl.mav.codec import DatagramParser, new_codec, protocol_version_frame, resequence
from sitl.mav.setpoints import MAX_POSITION_M, SETPOINT_PARSERS
from sitl.mav.streams import DEFAULT_RATES_HZ, StreamTable
from sitl.mav.telemetry import BUILDERS
from sitl.params import MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32, ParamError, decode_bytewise
from sitl.vehicle import (
    ACCEPTED,
    DENIED,
    FAILED,
    SEV_ERROR,
    SEV_WARNING,
    UNSUPPORTED,
    CommandResult,
    Vehicle,
)

log = logging.getLogger(__name__)

Addr = tuple[str, int]
Transmit = Callable[[str, bytes, Addr | None], None]
TransmitMany = Callable[[str, list[bytes], Addr | None], None]

PEER_TIMEOUT_S = 10.0
PARAMS_PER_TICK = 25
AUTOPILOT_VERSION = 148
PROTOCOL_VERSION = 300
FORCE_MAGIC = 21196

# MAV_PROTOCOL_CAPABILITY bits we really implement.
CAPABILITIES = (
    4  # MISSION_INT (the mission protocol is answered with MISSION_ITEM_INT semantics)
    | 8  # COMMAND_INT
    | 16  # PARAM_ENCODE_BYTEWISE
    | 64  # SET_ATTITUDE_TARGET
    | 128  # SET_POSITION_TARGET_LOCAL_NED
    | 8192  # MAVLINK2
)

FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT = 0, 3, 5, 6


@dataclass
class Peer:
    """A client heard on a link."""

    addr: Addr
    last_heard_wall_s: float
    parser: DatagramParser = field(default_factory=DatagramParser)
    sysid: int | None = None
    compid: int | None = None


@dataclass
class LinkStats:
    """Traffic counters of one link."""

    datagrams_in: int = 0
    messages_in: int = 0
    messages_out: int = 0
    bytes_out: int = 0
    wrong_target: int = 0
    handler_errors: int = 0


@dataclass
class Link:
    """One MAVLink link (GCS or offboard) of the vehicle."""

    name: str
    default_dest: Addr
    streams: StreamTable
    codec: mavlink.MAVLink
    peers: dict[Addr, Peer] = field(default_factory=dict)
    stats: LinkStats = field(default_factory=LinkStats)
    param_queue: deque[tuple[int, Addr]] = field(default_factory=deque)
    #: Where a broadcast goes: the default destination, then every peer (kept up to date with ``peers``).
    destinations: tuple[Addr, ...] = ()

    def __post_init__(self) -> None:
        self.peers_changed()

    def peers_changed(self) -> None:
        """Recompute :attr:`destinations` after ``peers`` changed."""
        self.destinations = (self.default_dest, *(a for a in self.peers if a != self.default_dest))


@dataclass
class _CachedAck:
    params: tuple[float, ...]
    result: int
    t_s: float


class MavServer:
    """MAVLink protocol logic of one vehicle.

    Args:
        vehicle: the vehicle it fronts.
        sysid: MAVLink system id (instance + 1); component id is 1 (autopilot).
        dests: link name -> default destination (the address the link streams to first).
        transmit: ``transmit(link, datagram, addr)``.
        wall: wall clock (s), used only for peer time-outs.
    """

    def __init__(self, vehicle: Vehicle, sysid: int, dests: dict[str, Addr], transmit: Transmit,
                 wall: Callable[[], float]) -> None:
        self.vehicle = vehicle
        self.sysid = sysid
        self.compid = 1
        self.transmit = transmit
        self.wall = wall
        self.links: dict[str, Link] = {}
        supported = set(BUILDERS)
        for name, dest in dests.items():
            self.links[name] = Link(name, dest, StreamTable(DEFAULT_RATES_HZ[name], supported),
                                    new_codec(sysid, self.compid))
        self._acks: dict[tuple[int, int, int], _CachedAck] = {}
        self.tap: Callable[[bytes], None] | None = None  # sees every datagram in and out (tlog)
        #: Optional ``transmit_many(link, frames, addr)``: several frames at once, as ``transmit`` would queue them
        #: one by one (the runner's outbox); the streams of one tick go out through it.
        self.transmit_many: TransmitMany | None = None
        self.on_lockstep: Callable[[str, Addr, mavlink.MAVLink_message], None] | None = None
        #: ``register(link, addr, interval_us) -> bool``: a SET_MESSAGE_INTERVAL for TIMESYNC (lockstep).
        self.on_timesync_interval: Callable[[str, Addr, float], bool] | None = None
        self._handlers: dict[str, Callable[[Link, Peer, mavlink.MAVLink_message], None]] = {
            "HEARTBEAT": self._on_heartbeat,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "COMMAND_LONG": self._on_command,
            "COMMAND_INT": self._on_command,
            "SET_MODE": self._on_set_mode,
            "PING": self._on_ping,
            "TIMESYNC": self._on_timesync,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "MISSION_COUNT": self._on_mission_count,
            "MISSION_CLEAR_ALL": self._on_mission_clear_all,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_setpoint,
            "SET_ATTITUDE_TARGET": self._on_setpoint,
            "SET_ACTUATOR_CONTROL_TARGET": self._on_setpoint,
            "FILE_TRANSFER_PROTOCOL": self._on_ftp,
        }
        self.last_heartbeat_wall = -1e9
        self._ticks = 0
        self._next_due_s = 0.0  # earliest stream due on any link (s)

    # ------------------------------------------------------------------ I/O boundary
    def receive(self, link_name: str, addr: Addr, data: bytes) -> None:
        """One datagram from ``addr`` on ``link_name``. Never raises."""
        link = self.links[link_name]
        link.stats.datagrams_in += 1
        if self.tap is not None:
            self.tap(data)
        peer = link.peers.get(addr)
        now = self.wall()
        if peer is None:
            peer = Peer(addr, now)
            link.peers[addr] = peer
            link.peers_changed()
            log.info("%s link: new peer %s:%d", link_name, *addr)
        peer.last_heard_wall_s = now
        for msg in peer.parser.parse(data):
            link.stats.messages_in += 1
            peer.sysid, peer.compid = msg.get_srcSystem(), msg.get_srcComponent()
            try:
                self._dispatch(link, peer, msg)
            except Exception:  # a handler bug must not take the vehicle down
                link.stats.handler_errors += 1
                log.exception("error handling %s from %s", msg.get_type(), addr)

    def note_datagram(self, link_name: str, addr: Addr, data: bytes) -> None:
        """Book-keeping for a datagram an I/O fast path handled itself (peer seen, counters, log tap)."""
        link = self.links[link_name]
        link.stats.datagrams_in += 1
        link.stats.messages_in += 1
        peer = link.peers.get(addr)
        if peer is not None:
            peer.last_heard_wall_s = self.wall()
        if self.tap is not None:
            self.tap(data)

    def _dispatch(self, link: Link, peer: Peer, msg: mavlink.MAVLink_message) -> None:
        mtype = msg.get_type()
        if not self._for_us(msg, mtype):
            link.stats.wrong_target += 1
            return
        if self.on_lockstep is not None and (mtype == "TIMESYNC" or mtype == "SYSTEM_TIME"):
            self.on_lockstep(link.name, peer.addr, msg)
        handler = self._handlers.get(mtype)
        if handler is not None:
            handler(link, peer, msg)

    def _for_us(self, msg: mavlink.MAVLink_message, mtype: str) -> bool:
        """``msg`` (of type ``mtype``) targets this vehicle, or everyone."""
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        if mtype == "SET_ACTUATOR_CONTROL_TARGET" or mtype == "SET_MODE":
            tc = 0  # these carry no (or a meaningless) target component
        return ts in (0, self.sysid) and tc in (0, self.compid)

    def send(self, link: Link, msg: mavlink.MAVLink_message | bytes, addr: Addr | None = None) -> None:
        """Pack ``msg`` (or send a packed MAVLink 2 frame) on ``link`` to ``addr`` (None: all peers + default
        dest)."""
        if isinstance(msg, bytes):
            data = msg
        else:
            codec = link.codec
            data = msg.pack(codec)
            codec.seq = (codec.seq + 1) % 256  # pymavlink advances the sequence in send(), not in pack()
        if data[7] == 0 and data[8] == 0 and data[9] == 0:  # message id 0: HEARTBEAT
            self.last_heartbeat_wall = self.wall()
        self._send_raw(link, data, addr)

    def _send_raw(self, link: Link, data: bytes, addr: Addr | None) -> None:
        stats = link.stats
        stats.messages_out += 1
        stats.bytes_out += len(data)
        if self.tap is not None:
            self.tap(data)
        self.transmit(link.name, data, addr)

    def _send_raw_many(self, link: Link, frames: list[bytes]) -> None:
        """:meth:`_send_raw` of each of ``frames`` (broadcast), in order, with one transmit call if the I/O edge
        offers ``transmit_many``."""
        many = self.transmit_many
        if many is None:
            for frame in frames:
                self._send_raw(link, frame, None)
            return
        stats = link.stats
        stats.messages_out += len(frames)
        stats.bytes_out += sum(map(len, frames))
        tap = self.tap
        if tap is not None:
            for frame in frames:
                tap(frame)
        many(link.name, frames, None)

    def send_all_links(self, build: Callable[[mavlink.MAVLink], mavlink.MAVLink_message | bytes]) -> None:
        """Build and send one message on every link."""
        for link in self.links.values():
            self.send(link, build(link.codec))

    # ------------------------------------------------------------------ periodic work
    def tick(self) -> None:
        """Stream what is due, flush STATUSTEXT, pace parameter lists, expire peers. Never raises.

        Called after every physics step, so the common case (nothing due) returns after a few comparisons.
        """
        v = self.vehicle
        try:
            self._ticks += 1
            if self._ticks % 100 == 0:
                self._housekeeping()
            while v.statustext:
                severity, text = v.statustext.popleft()
                self._statustext_all(severity, text)
            t = v.plant.t_s  # v.t_s without the property call: this runs after every physics step
            if t + 1e-9 < self._next_due_s:  # -inf while a parameter list is being paced out
                return
            nxt = math.inf
            built: dict[int, bytes] = {}  # this tick's frames: a message due on two links is built once
            for link in self.links.values():
                streams = link.streams
                if t + 1e-9 >= streams.next_due_s:
                    codec = link.codec
                    frames = []
                    for msg_id in streams.due(t):
                        frame = built.get(msg_id)
                        if frame is None:
                            frame = built[msg_id] = BUILDERS[msg_id](v, codec)
                        else:  # same vehicle state, same identity: only this link's sequence number differs
                            frame = resequence(frame, codec)
                        if msg_id == ids.HEARTBEAT:
                            self.last_heartbeat_wall = self.wall()
                        frames.append(frame)
                    if frames:
                        self._send_raw_many(link, frames)
                if link.param_queue:
                    self._pace_params(link)
                    if link.param_queue:
                        nxt = -math.inf  # more to pace at the next tick
                if streams.next_due_s < nxt:
                    nxt = streams.next_due_s
            self._next_due_s = nxt
        except Exception:
            log.exception("telemetry tick failed")

    def _housekeeping(self) -> None:
        now_wall = self.wall()
        for link in self.links.values():
            for addr in [a for a, p in link.peers.items() if now_wall - p.last_heard_wall_s > PEER_TIMEOUT_S]:
                log.info("%s link: peer %s:%d timed out", link.name, *addr)
                del link.peers[addr]
                link.peers_changed()

    def destinations(self, link_name: str) -> tuple[Addr, ...]:
        """Where a broadcast on ``link_name`` goes: its default destination and every recent peer."""
        return self.links[link_name].destinations

    def _statustext_all(self, severity: int, text: str) -> None:
        raw = text.encode("utf-8", "replace")
        chunks = [raw[i:i + 50] for i in range(0, len(raw), 50)] or [b""]
        msg_id = 0
        if len(chunks) > 1:
            self._text_id = getattr(self, "_text_id", 0) % 65535 + 1
            msg_id = self._text_id
        for k, chunk in enumerate(chunks):
            for link in self.links.values():
                self.send(link, link.codec.statustext_encode(severity, chunk, msg_id, k))

    # ------------------------------------------------------------------ parameters
    def _param_value(self, link: Link, name: str, addr: Addr | None) -> None:
        value, ptype, count, index = self.vehicle.params.encoded(name)
        self.send(link, link.codec.param_value_encode(name.encode(), value, ptype, count, index), addr)

    def _pace_params(self, link: Link) -> None:
        names = self.vehicle.params.names
        for _ in range(min(PARAMS_PER_TICK, len(link.param_queue))):
            index, addr = link.param_queue.popleft()
            self._param_value(link, names[index], addr)

    def _on_param_request_list(self, link: Link, peer: Peer, msg: mavlink.MAVLink_message) -> None:
        queued = {i for i, a in link.param_queue if a == peer.addr}
        link.param_queue.extend((i, peer.addr) for i in range(len(self.vehicle.params)) if i not in queued)
        self._next_due_s = -math.inf  # tick paces the list out

    def _param_name(self, msg: mavlink.MAVLink_message) -> str:
        pid = msg.param_id
        if isinstance(pid, bytes):
            pid = pid.decode("utf-8", "replace")
        return pid.rstrip("\x00")

    def _on_param_request_read(self, link: Link, peer: Peer, msg: mavlink.MAVLink_message) -> None:
        params = self.vehicle.params
        if msg.param_index >= 0:
            if msg.param_index >= len(params):
                self.vehicle.say(SEV_WARNING, f"Param index {msg.param_index} out of range")
                return
            name = params.names[msg.param_index]
        else:
            name = self._param_name(msg)
            if name not in params.specs:
                self.vehicle.say(SEV_WARNING, f"Unknown param {name!r}")
                return
        self._param_value(link, name, peer.addr)

    def _on_param_set(self, link: Link, peer: Peer, msg: mavlink.MAVLink_message) -> None:
        params = self.vehicle.params
        name = self._param_name(msg)
        if name not in params.specs:
            self.vehicle.say(SEV_ERROR, f"Param set refused: unknown param {name!r}")
            return
        try:
            if msg.param_type not in (MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32):
                raise ParamError(f"{name}: param type {msg.param_type} not supported (INT32 or REAL32)")
            value = decode_bytewise(msg.param_value, msg.param_type)
            params.set(name, value, msg.param_type)
        except ParamError as exc:
            self.vehicle.say(SEV_ERROR, f"Param set refused: {exc}")
        # Always answer with the (new or unchanged) value, to every client of the link.
        self._param_value(link, name, None)

    # ------------------------------------------------------------------ commands
    def _ack(self, link: Link, peer: Peer, command: int, result: int, progress: int = 0) -> None:
        msg = link.codec.command_ack_encode(command, result, progress, 0, peer.sysid or 0, peer.compid or 0)
        self.send(link, msg, peer.addr)

    def _on_command(self, link: Link, peer: Peer, msg: mavlink.MAVLink_message) -> None:
        is_int = msg.get_type() == "COMMAND_INT"
        if is_int:
            p = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        else:
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        key = (peer.sysid or 0, peer.compid or 0, msg.command)
        confirmation = 0 if is_int else msg.confirmation
        cached = self._acks.get(key)
        v = self.vehicle
        if (confirmation > 0 and cached is not None and _same(cached.params, p)
                and v.t_s - cached.t_s < 3.0):
            self._ack(link, peer, msg.command, cached.result)  # a resend: same ACK, no second action
            return
        v.counters.commands += 1
        try:
            res = self._execute(link, peer, msg, p, is_int)
        except Exception:
            log.exception("command %d failed", msg.command)
            res = CommandResult(FAILED, "internal error")
        if res.result != ACCEPTED and res.reason and res.result != UNSUPPORTED:
            log.info("command %d refused: %s", msg.command, res.reason)
        self._acks[key] = _CachedAck(p, res.result, v.t_s)
        if not isinstance(res, _AlreadyAcked):
            self._ack(link, peer, msg.command, res.result)

    def _execute(self, link: Link, peer: Peer, msg: mavlink.MAVLink_message, p: tuple[float, ...],
                 is_int: bool) -> CommandResult:
        v = self.vehicle
        cmd = msg.command
        if cmd == 400:  # COMPONENT_ARM_DISARM
            if not math.isfinite(p[0]):
                return self._refuse("Arm/disarm refused: param1 must be 0 or 1")
            force = math.isfinite(p[1]) and int(p[1]) == FORCE_MAGIC
            if p[0] == 1.0:
                return v.arm(force)
            if p[0] == 0.0:
                return v.disarm(force)
            return self._refuse("Arm/disarm refused: param1 must be 0 or 1")
        if cmd == 22:  # NAV_TAKEOFF
            return v.takeoff(self._takeoff_alt(p[6], msg.frame if is_int else None))
        if cmd == 21:  # NAV_LAND
            return v.land()
        if cmd == 20:  # NAV_RETURN_TO_LAUNCH
            return v.return_to_launch()
        if cmd == 176:  # DO_SET_MODE
            if not all(math.isfinite(x) for x in p[:3]):
                return self._refuse("Mode change refused: base, main and sub mode must be numbers")
            if not int(p[0]) & 1:
                return self._refuse("Mode change refused: only PX4 custom modes (base_mode bit 0) are supported")
            return v.set_mode(int(p[1]), int(p[2]))
        if cmd == 192:  # DO_REPOSITION
            return self._reposition(p, msg.frame if is_int else FRAME_GLOBAL, is_int)
        if cmd == 511:  # SET_MESSAGE_INTERVAL
            if not (math.isfinite(p[0]) and math.isfinite(p[1])):
                return self._refuse("Set message interval refused: NaN id or interval")
            if int(p[0]) == ids.TIMESYNC:
                hook = self.on_timesync_interval
                if hook is not None and hook(link.name, peer.addr, p[1]):
                    return CommandResult(ACCEPTED)
                return self._refuse("TIMESYNC stream: lockstep not enabled (start the vehicle with --lockstep)")
            ok = link.streams.set_interval(int(p[0]), p[1], v.t_s)
            self._next_due_s = min(self._next_due_s, link.streams.next_due_s)
            return CommandResult(ACCEPTED) if ok else CommandResult(UNSUPPORTED, f"message {int(p[0])}")
        if cmd == 510:  # GET_MESSAGE_INTERVAL
            if not math.isfinite(p[0]):
                return CommandResult(DENIED, "NaN id")
            mid = int(p[0])
            self.send(link, link.codec.message_interval_encode(mid, link.streams.interval_us(mid)), peer.addr)
            return CommandResult(ACCEPTED)
        if cmd == 512:  # REQUEST_MESSAGE
            if not math.isfinite(p[0]):
                return CommandResult(DENIED, "NaN id")
            return self._request_message(link, peer, cmd, int(p[0]))
        if cmd == 520:  # REQUEST_AUTOPILOT_CAPABILITIES
            return self._request_message(link, peer, cmd, AUTOPILOT_VERSION)
        if cmd == 519:  # REQUEST_PROTOCOL_VERSION
            return self._request_message(link, peer, cmd, PROTOCOL_VERSION)
        if cmd == 410:  # GET_HOME_POSITION
            return self._request_message(link, peer, cmd, ids.HOME_POSITION)
        return CommandResult(UNSUPPORTED)

    def _refuse(self, text: str, result: int = DENIED) -> CommandResult:
        self.vehicle.say(SEV_ERROR, text)
        return CommandResult(result, text)

    def _takeoff_alt(self, p7: float, frame: int | None) -> float | None:
        """Takeoff altitude above home (m), or None for MIS_TAKEOFF_ALT.

        Rule: NaN -> MIS_TAKEOFF_ALT. COMMAND_INT: its frame decides (GLOBAL* AMSL, *_RELATIVE_ALT
        relative). COMMAND_LONG: values at or above home's AMSL altitude are AMSL (QGC, MAVSDK send AMSL),
        smaller values are relative to home (MAVProxy's ``takeoff 3``).
        """
        if not math.isfinite(p7):
            return None
        home = self.vehicle.home.alt_amsl_m
        if frame in (FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT):
            return p7
        if frame in (FRAME_GLOBAL, FRAME_GLOBAL_INT):
            return p7 - home
        return p7 - home if p7 >= home and home > 0 else p7

    def _reposition(self, p: tuple[float, ...], frame: int, is_int: bool) -> CommandResult:
        v = self.vehicle
        lat = p[4] * 1e-7 if is_int else p[4]
        lon = p[5] * 1e-7 if is_int else p[5]
        _, x = v.meas["pos_ned_m"]
        here = v.home.to_geodetic((x[0], x[1], x[2]))
        lat = lat if math.isfinite(lat) and (lat != 0 or lon != 0) else here[0]
        lon = lon if math.isfinite(lon) and (lat != 0 or lon != 0) else here[1]
        alt = p[6]
        if not math.isfinite(alt):
            alt = here[2]
        elif frame in (FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT):
            alt = v.home.alt_amsl_m + alt
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            return self._refuse("Reposition refused: latitude/longitude out of range")
        n, e, d = v.home.to_local(lat, lon, alt)
        if max(abs(n), abs(e)) > MAX_POSITION_M:
            return self._refuse("Reposition refused: target too far")
        yaw = math.radians(p[3]) if math.isfinite(p[3]) else math.nan
        return v.reposition((n, e, d), yaw)

    def _request_message(self, link: Link, peer: Peer, command: int, msg_id: int) -> CommandResult:
        v = self.vehicle
        if msg_id == PROTOCOL_VERSION:
            self._ack(link, peer, command, ACCEPTED)
            self._send_raw(link, protocol_version_frame(link.codec), peer.addr)
            return _AlreadyAcked()
        if msg_id == AUTOPILOT_VERSION:
            build = self._autopilot_version
        elif msg_id in BUILDERS:
            def build(codec: mavlink.MAVLink, _b=BUILDERS[msg_id]) -> mavlink.MAVLink_message:
                return _b(v, codec)
        else:
            return CommandResult(UNSUPPORTED, f"message {msg_id} not available")
        # ACK first, then the message (MAVLINK.md).
        self._ack(link, peer, command, ACCEPTED)
        self.send(link, build(link.codec), peer.addr)
        return _AlreadyAcked()

    def _autopilot_version(self, codec: mavlink.MAVLink) -> mavlink.MAVLink_message:
        version = (1 << 24) | (15 << 16) | (0 << 8) | 255  # report as PX4 v1.15.0 (release)
        uid = 0x5155_4144_0000_0000 + self.sysid
        return codec.autopilot_version_encode(CAPABILITIES, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                              0, 0, uid)

    def _on_set_mode(self, link: Link, peer: Peer, msg: mavlink.MAVLink_message) -> None:
        if not msg.base_mode & 1:
            self.vehicle.say(SEV_ERROR, "SET_MODE refused: only PX4 custom modes are supported")
            return
        main = (msg.custom_mode >> 16) & 0xFF
        sub = (msg.custom_mode >> 24) & 0xFF
        self.vehicle.set_mode(main, sub)

    # ------------------------------------------------------------------ misc services
    def _on_heartbeat(self, link: Link, peer: Peer, msg: mavlink.MAVLink_message) -> None:
        return

    def _on_ftp(self, link: Link, peer: Peer, msg: mavlink.MAVLink_message) -> None:
        """MAVLink FTP is not implemented: NAK every request so clients fall back at once (MAVProxy fetches
        parameters over FTP first, and waits ~6 s for an answer otherwise)."""
        req = bytes(msg.payload)
        if len(req) < 12:
            return
        seq = int.from_bytes(req[0:2], "little")
        session, opcode = req[2], req[3]
        reply = bytearray(251)
        reply[0:2] = ((seq + 1) % 65536).to_bytes(2, "little")
        reply[2] = session
        reply[5] = opcode
        if opcode in (1, 2):  # TerminateSession, ResetSessions: nothing to do, ACK
            reply[3], reply[4] = 128, 0
        else:
            reply[3], reply[4], reply[12] = 129, 1, 10  # NAK, size 1, FileNotFound
        self.send(link, link.codec.file_transfer_protocol_encode(0, peer.sysid or 0, peer.compid or 0,
                                                                 list(reply)), peer.addr)

    def _on_ping(self, link: Link, peer: Peer, msg: mavlink.MAVLink_message) -> None:
        if msg.target_system == 0:  # a ping request (a reply would carry our id as target)
            self.send(link, link.codec.ping_encode(msg.time_usec, msg.seq, peer.sysid or 0, peer.compid or 0),
                      peer.addr)

    def _on_timesync(self, link: Link, peer: Peer, msg: mavlink.MAVLink_message) -> None:
        if msg.tc1 == 0:
            now_ns = int(round(self.vehicle.t_s * 1e9))
            self.send(link, link.codec.timesync_encode(now_ns, msg.ts1), peer.addr)

    def _on_mission_request_list(self, link: Link, peer: Peer, msg: mavlink.MAVLink_message) -> None:
        mtype = getattr(msg, "mission_type", 0)
        self.send(link, link.codec.mission_count_encode(peer.sysid or 0, peer.compid or 0, 0, mtype), peer.addr)

    def _on_mission_count(self, link: Link, peer: Peer, msg: mavlink.MAVLink_message) -> None:
        mtype = getattr(msg, "mission_type", 0)
        if msg.count == 0:
            result = 0  # MAV_MISSION_ACCEPTED: an empty upload is a clear
        else:
            result = 3  # MAV_MISSION_UNSUPPORTED
            self.vehicle.say(SEV_ERROR, "Mission upload not supported by this vehicle yet")
        self.send(link, link.codec.mission_ack_encode(peer.sysid or 0, peer.compid or 0, result, mtype),
                  peer.addr)

    def _on_mission_clear_all(self, link: Link, peer: Peer, msg: mavlink.MAVLink_message) -> None:
        mtype = getattr(msg, "mission_type", 0)
        self.send(link, link.codec.mission_ack_encode(peer.sysid or 0, peer.compid or 0, 0, mtype), peer.addr)

    # ------------------------------------------------------------------ offboard setpoints
    def _on_setpoint(self, link: Link, peer: Peer, msg: mavlink.MAVLink_message) -> None:
        target = SETPOINT_PARSERS[msg.get_type()](msg)
        if isinstance(target, str):
            self.vehicle.reject_setpoint(target)
        else:
            self.vehicle.offboard_setpoint(target)


class _AlreadyAcked(CommandResult):
    """A result whose ACK was sent already (REQUEST_MESSAGE sends ACK before the message)."""

    def __init__(self) -> None:
        super().__init__(ACCEPTED)


def _same(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    return all((x == y) or (math.isnan(x) and math.isnan(y)) for x, y in zip(a, b, strict=True))

