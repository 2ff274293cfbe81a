"""The vehicle process's I/O edge: UDP links, the asyncio loop that drives :class:`sitl.core.VehicleCore` in
real time, faster, or in lockstep (the handshake is :mod:`sitl.mav.lockstep`'s), and the logs.

Everything the vehicle decides is in the core; this module only moves datagrams between sockets and the core,
sleeps as the clocks say, and writes the .tlog and the truth CSV.
"""

from __future__ import annotations

import asyncio
import contextlib
import csv
import logging
import struct
import time
from collections.abc import Callable
from pathlib import Path

from sitl.clock import RealTimeClock
from sitl.core import VehicleCore
from sitl.mav.links import Addr
from sitl.mav.lockstep import WaitKind
from sitl.mav.signing import SigningConfig
from sitl.ports import LinkAddresses
from sitl.vehicle import Vehicle

log = logging.getLogger(__name__)

LOCKSTEP_SPIN_S = 0.002  # poll this long for the peer's reply before sleeping (a lockstep run trades CPU for speed)
LOCKSTEP_POLL_S = 0.005  # while holding at t = 0 for a peer to register
BATCH_S = 0.004  # real-time mode: physics steps per wake-up (sim seconds)
HEARTBEAT_CHECK_S = 0.5  # wall seconds between checks of the heartbeat floor (and flushes of the logs)


class _LinkProtocol(asyncio.DatagramProtocol):
    def __init__(self, runner: VehicleRunner, name: str) -> None:
        self.runner = runner
        self.name = name

    def datagram_received(self, data: bytes, addr: tuple) -> None:
        try:
            self.runner.on_datagram(self.name, (addr[0], addr[1]), data)
        except Exception:  # never let a datagram kill the loop
            log.exception("receive on %s failed", self.name)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable on loopback when nobody listens yet: normal for a vehicle that streams first.
        log.debug("%s link: %s", self.name, exc)


class TlogWriter:
    """MAVLink telemetry log: each packet preceded by its 64-bit big-endian timestamp (us since epoch)."""

    def __init__(self, path: Path, t0_unix_s: float, sim_time: Callable[[], float]) -> None:
        self.path = path
        self._f = path.open("wb")
        self.t0_us = int(t0_unix_s * 1e6)
        self.sim_time = sim_time

    def write(self, packet: bytes) -> None:
        self._f.write(struct.pack(">Q", self.t0_us + int(self.sim_time() * 1e6)) + packet)  # one write: whole records

    def flush(self) -> None:
        """Hand what is buffered to the OS: a SIGKILL then loses nothing written before (the runner calls it every
        :data:`HEARTBEAT_CHECK_S`)."""
        self._f.flush()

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

    def flush(self) -> None:
        """Hand what is buffered to the OS (as :meth:`TlogWriter.flush`)."""
        self._f.flush()

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._f.flush()
            self._f.close()


class VehicleRunner:
    """Runs one vehicle: binds its links, drives its core, logs.

    Args:
        vehicle: the vehicle.
        sysid: MAVLink system id.
        addresses: where each link binds and streams to (:meth:`LinkAddresses.for_instance`: PX4's).
        speedup: simulated seconds per wall second (real time: 1).
        lockstep: let a lockstep peer drive the clock (:mod:`sitl.mav.lockstep`).
        log_dir: where to write the .tlog and truth CSV (None: no logs).
        gcs_quiet: the GCS link streams only HEARTBEAT until a ground station is heard (``--gcs-streams
            when-heard``).
        signing: MAVLink 2 signing (:mod:`sitl.mav.signing`; default none).
    """

    def __init__(self, vehicle: Vehicle, sysid: int, addresses: LinkAddresses, speedup: float = 1.0,
                 lockstep: bool = False, log_dir: Path | None = None, gcs_quiet: bool = False,
                 signing: SigningConfig | None = None) -> None:
        self.vehicle = vehicle
        self.addresses = addresses
        #: link name -> the address it is bound to (known once :meth:`run` has bound the sockets)
        self.bound: dict[str, Addr] = {}
        self.lockstep = lockstep
        self.log_dir = log_dir
        dests = {"gcs": addresses.gcs_remote, "offboard": addresses.api_remote}
        self.core = VehicleCore(vehicle, sysid, dests, lockstep=lockstep, wall=time.monotonic,
                                quiet_links=frozenset({"gcs"} if gcs_quiet else ()), signing=signing)
        self.server = self.core.server
        self.clock = RealTimeClock(1.0 if lockstep else speedup)
        self._transports: dict[str, asyncio.DatagramTransport] = {}
        self._stop = asyncio.Event()
        self._grant: asyncio.Future[None] | None = None
        self._tlog: TlogWriter | None = None
        self._truth: TruthWriter | None = None
        self.lockstep_ticks = 0
        self.lockstep_busy_s = 0.0  # wall time spent simulating lockstep ticks (physics + control + telemetry)
        self.wall_start = time.monotonic()

    # ------------------------------------------------------------------ I/O
    def on_datagram(self, link: str, addr: Addr, data: bytes) -> None:
        """A datagram arrived: into the core, its answers out, and a waiting tick woken if the peer granted it."""
        grants = self.core.lockstep.grants
        self.core.receive(link, addr, data)
        self.flush()
        if self.core.lockstep.grants != grants and self._grant is not None and not self._grant.done():
            self._grant.set_result(None)

    def flush(self) -> None:
        """Send everything the core has queued."""
        for link, addr, datagram in self.core.datagrams():
            tr = self._transports.get(link)
            if tr is None:
                continue
            try:
                tr.sendto(datagram, addr)
            except OSError as exc:
                log.debug("send on %s failed: %s", link, exc)

    async def _open(self) -> None:
        loop = asyncio.get_running_loop()
        a = self.addresses
        for name, label, bind, remote in (("gcs", "GCS", a.gcs_bind, a.gcs_remote),
                                          ("offboard", "offboard", a.api_bind, a.api_remote)):
            try:
                tr, _ = await loop.create_datagram_endpoint(lambda n=name: _LinkProtocol(self, n), local_addr=bind)
            except OSError as exc:
                raise OSError(f"cannot bind the {label} link to {bind[0]}:{bind[1]}: {exc.strerror or exc} "
                              f"(is another vehicle running? use --instance N, or --gcs-bind/--api-bind "
                              f"HOST:0 for a free port)") from exc
            self._transports[name] = tr  # type: ignore[assignment]
            host, port = tr.get_extra_info("sockname")[:2]
            self.bound[name] = (host, port)
            # Tools and tests wait for these two lines (the offboard one last) and read the bound ports from them.
            log.info("%s link: bound %s:%d, streaming to %s:%d", label, host, port, *remote)
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            stamp = time.strftime("%Y%m%d-%H%M%S")
            self._tlog = TlogWriter(self.log_dir / f"vehicle-{stamp}.tlog", time.time(), lambda: self.vehicle.t_s)
            self._truth = TruthWriter(self.log_dir / f"truth-{stamp}.csv")
            self.server.tap = self._tlog.write
            log.info("logging to %s", self.log_dir)

    def stop(self) -> None:
        """Ask the loop to finish (signal handlers call this); a lockstep tick waiting for its peer's reply stops
        waiting at once."""
        self._stop.set()
        if self._grant is not None and not self._grant.done():
            self._grant.set_result(None)

    def flush_logs(self) -> None:
        """Flush the tlog and the truth CSV to the OS (a failing disk is logged, never raised)."""
        for writer in (self._tlog, self._truth):
            if writer is not None:
                try:
                    writer.flush()
                except (OSError, ValueError) as exc:
                    log.warning("cannot flush %s: %s", type(writer).__name__, exc)

    def close(self) -> None:
        """Close sockets and flush logs."""
        for tr in self._transports.values():
            tr.close()
        self._transports.clear()
        if self._tlog:
            self._tlog.close()
        if self._truth:
            self._truth.close()

    def behind_s(self) -> float:
        """How far (simulated s) the vehicle lags its real-time schedule (0 while a lockstep peer drives it)."""
        if self.lockstep and not self.core.lockstep.in_fallback:
            return 0.0
        return self.clock.behind_s(self.vehicle.t_s)

    # ------------------------------------------------------------------ simulation loop
    async def run(self, duration_s: float | None = None) -> None:
        """Run until :meth:`stop` (or ``duration_s`` of simulated time)."""
        await self._open()
        self.wall_start = time.monotonic()
        hb = asyncio.create_task(self._heartbeat_floor())
        try:
            await self._loop(duration_s)
        finally:
            self._stop.set()
            hb.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await hb
            self.close()

    def _advance_to(self, t_s: float) -> None:
        self.core.advance_to(t_s, self._truth.maybe_write if self._truth is not None else None)

    async def _loop(self, duration_s: float | None) -> None:
        v = self.vehicle
        ls = self.core.lockstep
        self.core.start()  # t = 0 telemetry
        self.flush()
        was_fallback = False
        while not self._stop.is_set():
            if duration_s is not None and v.t_s >= duration_s - 1e-9:
                break
            if not self.lockstep:
                target = v.t_s + BATCH_S
                await self.clock.wait_until(target)
                self._advance_to(target)
                self.flush()
                continue
            if ls.peer is None and ls.holding():
                await self._sleep_or_stop(LOCKSTEP_POLL_S)  # wait at t = 0 for a peer to register
                continue
            tick = self.core.request_tick()
            target = tick if tick is not None else v.t_s + BATCH_S
            self.flush()
            if not await self._lockstep_wait(target):
                break  # stopped while waiting for the peer: time stays where the peer left it
            if ls.in_fallback != was_fallback:
                was_fallback = ls.in_fallback
                if was_fallback:
                    log.warning("no lockstep peer for %.1f s: running in real time", ls.timeout_s)
                else:
                    log.info("lockstep peer back: simulated time follows it again")
            if not ls.in_fallback:
                self.lockstep_ticks += 1
                # The next tick's telemetry and its TIMESYNC request leave in the same datagram(s).
                t0 = time.perf_counter()
                self._advance_to(target)
                self.lockstep_busy_s += time.perf_counter() - t0
            else:
                self._advance_to(target)
                self.flush()

    async def _lockstep_wait(self, target_s: float) -> bool:
        """Wait until the lockstep state lets simulated time advance to ``target_s`` (or paces it in real time);
        False if :meth:`stop` came first."""
        ls = self.core.lockstep
        while True:
            if self._stop.is_set():
                return False
            w = ls.next_wait(target_s)
            if w.kind is WaitKind.ADVANCE:
                break
            if w.kind is WaitKind.REAL_TIME:
                if w.reanchor_at_s == w.reanchor_at_s:  # not NaN: the fallback starts here
                    self.clock.reanchor(w.reanchor_at_s)
                await self.clock.wait_until(target_s)
                break
            # Poll for the reply for a short while (the event loop still serves every socket) before sleeping on
            # it: waking a sleeping process costs ~100 us on a VM, several times a tick.
            if ls.peer_active():
                spin_until = time.monotonic() + LOCKSTEP_SPIN_S
                while target_s > ls.granted_until_s + 1e-9 and time.monotonic() < spin_until:
                    await asyncio.sleep(0)
                if target_s <= ls.granted_until_s + 1e-9:
                    continue
            await self._wait_grant(w.until_wall_s - time.monotonic())
            if target_s > ls.granted_until_s + 1e-9 and not self._stop.is_set():  # no reply yet: lost request?
                self.core.resend_tick_request()
                self.flush()
        ls.advanced(target_s)
        return True

    async def _wait_grant(self, timeout_s: float) -> None:
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[None] = loop.create_future()
        self._grant = fut
        timer = loop.call_later(max(1e-3, timeout_s), lambda: fut.done() or fut.set_result(None))
        try:
            await fut
        finally:
            timer.cancel()
            self._grant = None

    async def _heartbeat_floor(self) -> None:
        """Check the heartbeat floor and flush the logs twice a wall second, whatever simulated time does."""
        while not self._stop.is_set():
            await self._sleep_or_stop(HEARTBEAT_CHECK_S)
            self.core.heartbeat_floor()
            self.flush()
            self.flush_logs()

    async def _sleep_or_stop(self, s: float) -> None:
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._stop.wait(), s)
