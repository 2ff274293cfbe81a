"""The vehicle process: UDP links, the simulation loop, real time / speedup / lockstep, logs.

This is the I/O edge around :class:`sitl.vehicle.Vehicle` and :class:`sitl.mav.server.MavServer`.

Lockstep handshake (``--lockstep``), built from standard MAVLink only:

1. The vehicle holds simulated time at 0 (HEARTBEAT still goes out at 1 Hz wall time) until a lockstep
   peer registers, or for at most ``LOCKSTEP_WAIT_S`` of wall time; then it runs in real time until one does.
2. A peer registers by sending, on the offboard link, COMMAND_LONG SET_MESSAGE_INTERVAL (511) with
   param1 = 111 (TIMESYNC) and param2 = the tick in microseconds (e.g. 4000 for 250 Hz). Ordinary clients
   (MAVSDK, MAVProxy, QGC) never ask for a TIMESYNC stream, so they never drive the clock.
3. Every tick the vehicle advances the physics by one tick, sends the telemetry that is due, then a TIMESYNC
   request (tc1 = 0, ts1 = simulated time in ns) to the peer, and waits for the peer's TIMESYNC reply
   (tc1 != 0, ts1 echoed). Setpoints the peer sends before its reply act from the next tick on.
4. If replies stop for ``LOCKSTEP_TIMEOUT_S`` of wall time the vehicle falls back to real time (the
   offboard-loss failsafe then acts in simulated time as usual); the peer may register again.
"""

from __future__ import annotations

import asyncio
import contextlib
import csv
import logging
import struct
import time
from dataclasses import dataclass
from pathlib import Path

from sitl.clock import LockstepClock, RealTimeClock
from sitl.mav.codec import MAV, FastFrame, crc16
from sitl.mav.server import Addr, MavServer
from sitl.vehicle import Vehicle

log = logging.getLogger(__name__)

LOCKSTEP_WAIT_S = 10.0
LOCKSTEP_TIMEOUT_S = 1.0
LOCKSTEP_SPIN_S = 0.002  # poll this long for the peer's reply before sleeping (a lockstep run trades CPU for speed)
TIMESYNC_ID = 111
_TIMESYNC = struct.Struct("<qq")  # tc1, ts1 (pymavlink's MAVLink_timesync_message layout)
_TIMESYNC_CRC_EXTRA = bytes([34])
_TIMESYNC_FRAME = FastFrame(MAV.MAVLink_timesync_message)
BATCH_S = 0.004  # real-time mode: physics steps per wake-up (sim seconds)
MAX_DATAGRAM = 1400  # bytes of MAVLink frames per UDP datagram (below a 1500-byte MTU)


@dataclass(frozen=True)
class LinkPorts:
    """Ports of one vehicle instance (PX4 SITL convention: instance N adds N)."""

    gcs_bind: int
    gcs_dest: int
    offboard_bind: int
    offboard_dest: int

    @classmethod
    def for_instance(cls, instance: int) -> LinkPorts:
        """PX4's ports: GCS link binds 18570 and streams to 14550; offboard binds 14580 -> 14540."""
        return cls(18570 + instance, 14550 + instance, 14580 + instance, 14540 + instance)


class _LinkProtocol(asyncio.DatagramProtocol):
    def __init__(self, runner: VehicleRunner, name: str) -> None:
        self.runner = runner
        self.name = name
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple) -> None:
        try:
            a = (addr[0], addr[1])
            if self.runner.fast_lockstep_reply(self.name, a, data):
                return
            self.runner.server.receive(self.name, a, data)
            self.runner.flush()
        except Exception:  # never let a datagram kill the loop
            log.exception("receive on %s failed", self.name)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable on loopback when nobody listens yet: normal for a vehicle that streams first.
        log.debug("%s link: %s", self.name, exc)


class TlogWriter:
    """MAVLink telemetry log: each packet preceded by its 64-bit big-endian timestamp (us since epoch)."""

    def __init__(self, path: Path, t0_unix_s: float, sim_time: callable) -> None:  # type: ignore[valid-type]
        self.path = path
        self._f = path.open("wb")
        self.t0_us = int(t0_unix_s * 1e6)
        self.sim_time = sim_time

    def write(self, packet: bytes) -> None:
        self._f.write(struct.pack(">Q", self.t0_us + int(self.sim_time() * 1e6)) + packet)

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._f.flush()
            self._f.close()


class TruthWriter:
    """Ground truth CSV at a fixed rate (simulated time)."""

    FIELDS = ("t_s", "n_m", "e_m", "d_m", "vn_m_s", "ve_m_s", "vd_m_s", "qw", "qx", "qy", "qz",
              "p_rad_s", "q_rad_s", "r_rad_s", "w1_rad_s", "w2_rad_s", "w3_rad_s", "w4_rad_s",
              "armed", "mode", "landed_state")

    def __init__(self, path: Path, every_steps: int = 10) -> None:
        self._f = path.open("w", newline="")
        self._w = csv.writer(self._f)
        self._w.writerow(self.FIELDS)
        self.every = every_steps
        self._n = 0

    def maybe_write(self, v: Vehicle) -> None:
        self._n += 1
        if self._n % self.every:
            return
        x = v.plant.x
        self._w.writerow([f"{v.t_s:.6f}", *(f"{a:.9g}" for a in x), *(f"{w:.6g}" for w in v.plant.rotor_speed_rad_s),
                          int(v.armed), v.mode.label, v.landed_state])

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._f.flush()
            self._f.close()


class VehicleRunner:
    """Runs one vehicle: binds its links, steps the simulation, streams, logs.

    Args:
        vehicle: the vehicle.
        sysid: MAVLink system id.
        ports: the instance's ports.
        host: the address to bind and to stream to (loopback by default).
        speedup: simulated seconds per wall second (real time: 1).
        lockstep: run the lockstep handshake (module docstring).
        log_dir: where to write the .tlog and truth CSV (None: no logs).
    """

    def __init__(self, vehicle: Vehicle, sysid: int, ports: LinkPorts, host: str = "127.0.0.1",
                 speedup: float = 1.0, lockstep: bool = False, log_dir: Path | None = None) -> None:
        self.vehicle = vehicle
        self.ports = ports
        self.host = host
        self.speedup = speedup
        self.lockstep = lockstep
        self.log_dir = log_dir
        self._transports: dict[str, asyncio.DatagramTransport] = {}
        self._outbox: dict[tuple[str, Addr], list[bytes]] = {}
        self.server = MavServer(vehicle, sysid,
                                {"gcs": (host, ports.gcs_dest), "offboard": (host, ports.offboard_dest)},
                                self._transmit, time.monotonic)
        self.server.transmit_many = self._transmit_many
        self.server.on_lockstep = self._on_lockstep_msg
        self.server.on_timesync_interval = lambda link, addr, us: link == "offboard" and self.register_peer(addr, us)
        self._stop = asyncio.Event()
        self._tlog: TlogWriter | None = None
        self._truth: TruthWriter | None = None
        # Lockstep peer state.
        self.peer_addr: Addr | None = None
        self.tick_s = 0.004
        self._awaited_ns: int | None = None
        self.clock: RealTimeClock | LockstepClock | None = None
        self.lockstep_ticks = 0
        self.fast_replies = 0
        self.lockstep_busy_s = 0.0  # wall time spent simulating lockstep ticks (physics + control + telemetry)
        self.wall_start = time.monotonic()

    # ------------------------------------------------------------------ I/O
    def _transmit(self, link: str, data: bytes, addr: Addr | None) -> None:
        """Queue a frame; :meth:`flush` packs the queued frames of each destination into few datagrams
        (as PX4 does), which saves a system call per message."""
        outbox = self._outbox
        for dest in (addr,) if addr is not None else self.server.links[link].destinations:
            frames = outbox.get((link, dest))
            if frames is None:
                outbox[(link, dest)] = [data]
            else:
                frames.append(data)

    def _transmit_many(self, link: str, frames: list[bytes], addr: Addr | None) -> None:
        """:meth:`_transmit` of each of ``frames``, in order."""
        outbox = self._outbox
        for dest in (addr,) if addr is not None else self.server.links[link].destinations:
            queued = outbox.get((link, dest))
            if queued is None:
                outbox[(link, dest)] = list(frames)
            else:
                queued.extend(frames)

    def flush(self) -> None:
        """Send everything queued, at most ``MAX_DATAGRAM`` bytes per datagram."""
        if not self._outbox:
            return
        outbox, self._outbox = self._outbox, {}
        for (link, addr), frames in outbox.items():
            tr = self._transports.get(link)
            if tr is None:
                continue
            try:
                if len(frames) == 1 or sum(map(len, frames)) <= MAX_DATAGRAM:
                    tr.sendto(b"".join(frames), addr)
                    continue
                buf = bytearray()
                for f in frames:
                    if buf and len(buf) + len(f) > MAX_DATAGRAM:
                        tr.sendto(bytes(buf), addr)
                        buf.clear()
                    buf += f
                if buf:
                    tr.sendto(bytes(buf), addr)
            except OSError as exc:
                log.debug("send on %s failed: %s", link, exc)

    async def _open(self) -> None:
        loop = asyncio.get_running_loop()
        for name, port in (("gcs", self.ports.gcs_bind), ("offboard", self.ports.offboard_bind)):
            try:
                tr, _ = await loop.create_datagram_endpoint(lambda n=name: _LinkProtocol(self, n),
                                                            local_addr=(self.host, port))
            except OSError as exc:
                raise OSError(f"cannot bind the {name} link to {self.host}:{port}: {exc.strerror or exc} "
                              f"(is another vehicle running? use --instance N)") from exc
            self._transports[name] = tr  # type: ignore[assignment]
        log.info("GCS link: bound %s:%d, streaming to %s:%d", self.host, self.ports.gcs_bind, self.host,
                 self.ports.gcs_dest)
        log.info("offboard link: bound %s:%d, streaming to %s:%d", self.host, self.ports.offboard_bind,
                 self.host, self.ports.offboard_dest)
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            stamp = time.strftime("%Y%m%d-%H%M%S")
            self._tlog = TlogWriter(self.log_dir / f"vehicle-{stamp}.tlog", time.time(), lambda: self.vehicle.t_s)
            self._truth = TruthWriter(self.log_dir / f"truth-{stamp}.csv")
            self.server.tap = self._tlog.write
            log.info("logging to %s", self.log_dir)

    def stop(self) -> None:
        """Ask the loop to finish (signal handlers call this)."""
        self._stop.set()

    def close(self) -> None:
        """Close sockets and flush logs."""
        for tr in self._transports.values():
            tr.close()
        self._transports.clear()
        if self._tlog:
            self._tlog.close()
        if self._truth:
            self._truth.close()

    # ------------------------------------------------------------------ lockstep
    def _on_lockstep_msg(self, link: str, addr: Addr, msg: object) -> None:
        if not self.lockstep or link != "offboard":
            return
        is_reply = (msg.get_type() == "TIMESYNC" and addr == self.peer_addr  # type: ignore[attr-defined]
                    and msg.tc1 != 0 and self._awaited_ns is not None  # type: ignore[attr-defined]
                    and msg.ts1 == self._awaited_ns)  # type: ignore[attr-defined]
        if is_reply and isinstance(self.clock, LockstepClock):
            self._awaited_ns = None
            self.clock.grant(msg.ts1 * 1e-9 + self.tick_s)  # type: ignore[attr-defined]

    def fast_lockstep_reply(self, link: str, addr: Addr, data: bytes) -> bool:
        """The peer's TIMESYNC reply alone in a datagram: checked (CRC, stamp) and granted without the general
        parser, once per tick on the lockstep hot path. Anything else returns False for the general path."""
        if (self._awaited_ns is None or link != "offboard" or addr != self.peer_addr or len(data) < 13
                or data[0] != 0xFD or data[7] != TIMESYNC_ID or data[8] or data[9] or data[2] & 1
                or len(data) != 12 + data[1] or data[1] > 16):
            return False
        if crc16(data[1:-2] + _TIMESYNC_CRC_EXTRA) != int.from_bytes(data[-2:], "little"):
            return False
        tc1, ts1 = _TIMESYNC.unpack(data[10:-2] + bytes(16 - data[1]))  # MAVLink 2 trims trailing zeros
        if tc1 == 0 or ts1 != self._awaited_ns or not isinstance(self.clock, LockstepClock):
            return False
        self.server.note_datagram(link, addr, data)
        self.fast_replies += 1
        self._awaited_ns = None
        self.clock.grant(ts1 * 1e-9 + self.tick_s)
        return True

    def _request_tick(self) -> float:
        """Queue one tick's TIMESYNC request to the peer (tc1 = 0, ts1 = now in ns); the simulated time the tick
        advances to once the peer replies."""
        v = self.vehicle
        target = v.t_s + self.tick_s
        self._awaited_ns = int(round(v.t_s * 1e9))
        link = self.server.links["offboard"]
        self.server.send(link, _TIMESYNC_FRAME.pack(link.codec, 0, self._awaited_ns), self.peer_addr)
        return target

    def register_peer(self, addr: Addr, interval_us: float) -> bool:
        """A SET_MESSAGE_INTERVAL(TIMESYNC) arrived: make ``addr`` the lockstep peer."""
        if not self.lockstep or not (1000 <= interval_us <= 100000):
            return False
        self.peer_addr = addr
        self.tick_s = round(interval_us) * 1e-6
        log.info("lockstep peer %s:%d registered, tick %.1f ms", addr[0], addr[1], self.tick_s * 1e3)
        return True

    # ------------------------------------------------------------------ simulation loop
    def _advance_to(self, t_target_s: float, flush: bool = True) -> None:
        v = self.vehicle
        plant = v.plant  # plant.t_s is v.t_s without the property call
        server = self.server
        truth = self._truth
        while plant.t_s < t_target_s - 1e-9:
            v.step()
            server.tick()
            if truth is not None:
                truth.maybe_write(v)
        if flush:
            self.flush()

    async def run(self, duration_s: float | None = None) -> None:
        """Run until :meth:`stop` (or ``duration_s`` of simulated time)."""
        await self._open()
        self.wall_start = time.monotonic()
        hb = asyncio.create_task(self._wall_heartbeat())
        try:
            await self._loop(duration_s)
        finally:
            self._stop.set()
            hb.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await hb
            self.close()

    async def _loop(self, duration_s: float | None) -> None:
        v = self.vehicle
        self.clock = clock = (LockstepClock(LOCKSTEP_TIMEOUT_S, LOCKSTEP_WAIT_S, spin_s=LOCKSTEP_SPIN_S)
                              if self.lockstep else RealTimeClock(self.speedup))
        self.server.tick()  # t = 0 telemetry
        self.flush()
        was_fallback = False
        while not self._stop.is_set():
            if duration_s is not None and v.t_s >= duration_s - 1e-9:
                break
            if self.lockstep and self.peer_addr is None and clock.holding:  # type: ignore[union-attr]
                await self._sleep_or_stop(0.005)  # wait at t = 0 for a peer to register
                continue
            if self.lockstep and self.peer_addr is not None:
                target = self._request_tick()
                self.flush()
            else:
                target = v.t_s + BATCH_S
            await clock.wait_until(target)
            if self.lockstep and clock.in_fallback != was_fallback:  # type: ignore[union-attr]
                was_fallback = clock.in_fallback  # type: ignore[union-attr]
                if was_fallback:
                    log.warning("no lockstep peer for %.1f s: running in real time", LOCKSTEP_TIMEOUT_S)
                else:
                    log.info("lockstep peer back: simulated time follows it again")
            if self.lockstep and not clock.in_fallback:  # type: ignore[union-attr]
                self.lockstep_ticks += 1
                # The next tick's telemetry and its TIMESYNC request leave in the same datagram(s).
                t0 = time.perf_counter()
                self._advance_to(target, flush=False)
                self.lockstep_busy_s += time.perf_counter() - t0
            else:
                self._advance_to(target)

    async def _wall_heartbeat(self) -> None:
        """A HEARTBEAT at least every wall second, whatever simulated time does (MAVSDK drops a link after
        3 s without one), e.g. while a lockstep vehicle holds for its peer."""
        from sitl.mav.telemetry import heartbeat

        v = self.vehicle
        while not self._stop.is_set():
            await self._sleep_or_stop(0.5)
            if isinstance(self.clock, LockstepClock) and self.clock.peer_active:
                continue  # a peer drives time: its ticks carry the heartbeats, and a run stays repeatable
            if time.monotonic() - self.server.last_heartbeat_wall >= 1.0:
                self.server.send_all_links(lambda c: heartbeat(v, c))
                self.flush()

    async def _sleep_or_stop(self, s: float) -> None:
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._stop.wait(), s)
