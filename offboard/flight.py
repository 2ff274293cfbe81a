"""The offboard process's asyncio runtime: connect, read params, set streams, lockstep, tick, fail safe.

Sequence (wall-clock time-outs until the vehicle's clock drives us):

1. Open the link (:class:`offboard.link.UdpLink`), send HEARTBEAT at 1 Hz from the start (udpout needs it),
   wait up to ``timeout_s`` for the vehicle's HEARTBEAT (component 1) -> else exit 3.
2. Adopt the vehicle's system id (we are component 191), read SIM_* params by name (PARAM_REQUEST_READ,
   bytewise INT32), request ATTITUDE, LOCAL_POSITION_NED and ODOMETRY at ``rate_hz`` (SIM_STATE too if the
   vehicle has no ODOMETRY, else at 50 Hz) and
   HEARTBEAT at 10 Hz (mode changes seen quickly) with SET_MESSAGE_INTERVAL.
3. If SIM_LOCKSTEP == 1: register as the lockstep peer (SET_MESSAGE_INTERVAL(TIMESYNC, tick_us)); every
   TIMESYNC request (tc1 == 0, ts1 = vehicle time ns) is one tick: the session runs one control cycle on the
   telemetry received so far, its setpoint goes out, then the TIMESYNC reply (tc1 = tick ns, ts1 echoed).
   Otherwise a real-time timer ticks at ``rate_hz`` at the vehicle time of the newest telemetry.
4. A watchdog ends the run with exit 4 when nothing has come from the vehicle for ``LINK_LOSS_S`` (wall);
   the vehicle fails safe on its own. SIGINT / SIGTERM land first (a second one exits at once).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import gc
import logging
import signal
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from offboard import messages as msgs
from offboard.config import OffboardConfig
from offboard.estimation import make_estimator
from offboard.link import AUTOPILOT_COMPID, DECODED_IDS, Addr, Endpoint, MavCodec, UdpLink
from offboard.scoring import LoopTiming
from offboard.session import (
    EXIT_FLIGHT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_LINK_LOST,
    EXIT_NO_VEHICLE,
    FlightSession,
    SessionSettings,
)
from offboard.trajectories import Trajectory

logger = logging.getLogger(__name__)

LINK_LOSS_S = 2.0
PARAM_NAMES_REQUIRED_ACTUATORS = ("SIM_THRUST_MAX", "SIM_TRQ_R_MAX", "SIM_TRQ_P_MAX", "SIM_TRQ_Y_MAX")
PARAM_NAMES_INFO = ("SIM_LOCKSTEP", "SIM_POS_NOISE", "SIM_ATT_NOISE", "SIM_VEL_NOISE", "SIM_GYR_NOISE",
                    "SIM_SEED", "SIM_POS_RATE", "SIM_ATT_RATE", "SYS_AUTOSTART", "COM_OF_LOSS_T",
                    "MAV_SYS_ID")  # fmt: skip
HEARTBEAT_RATE_HZ = 10.0
SIM_STATE_RATE_HZ = 50.0  # while ODOMETRY carries the truth at the control rate
#: Streams of the offboard link we never read: stopped (SET_MESSAGE_INTERVAL -1) to lighten the lockstep tick.
UNUSED_STREAMS = {"ATTITUDE_QUATERNION": 31, "GLOBAL_POSITION_INT": 33, "HIGHRES_IMU": 105,
                  "SERVO_OUTPUT_RAW": 36, "ACTUATOR_OUTPUT_STATUS": 375, "ATTITUDE_TARGET": 83,
                  "POSITION_TARGET_LOCAL_NED": 85, "VFR_HUD": 74, "ALTITUDE": 141, "GPS_RAW_INT": 24}  # fmt: skip
EKF_VAR_FLOOR = 1e-6


class RunError(RuntimeError):
    """The run cannot go on; ``exit_code`` says why (see offboard.session EXIT_*)."""

    def __init__(self, message: str, exit_code: int) -> None:
        super().__init__(message)
        self.exit_code = exit_code


@dataclass(frozen=True)
class RunOptions:
    """Everything the runtime needs (the CLI fills it)."""

    endpoint: Endpoint
    config: OffboardConfig
    trajectory: Trajectory
    session: SessionSettings
    estimator: str = "ekf"
    rate_hz: float = 250.0
    spin_s: float | None = None  # real time: poll instead of sleeping this long before each tick (None: always)
    timeout_s: float = 10.0
    lockstep: str = "auto"  # auto: follow SIM_LOCKSTEP; off: never register
    ekf_noise: str = "vehicle"  # vehicle: EKF R from SIM_POS/VEL/ATT/GYR_NOISE; config: from the TOML
    ekf_fuse: str = "config"  # config: [ekf] fuse_velocity / fuse_rates; paper: position + angles; all: + vel, rates
    inbound_filter: Callable[[bytes], bytes] | None = None  # test hook at the codec boundary; None in the CLI
    progress: Callable[..., None] | None = None  # progress(t_s, session, timing, codec) each tick (dashboards)


@dataclass
class RunOutcome:
    """What happened, for the report."""

    exit_code: int
    message: str
    session: FlightSession | None
    codec: MavCodec
    params: dict[str, float]
    lockstep: bool
    timing: LoopTiming
    vehicle_sysid: int | None
    wall_s: float = 0.0
    sim_s: float = 0.0
    stream_acks: dict[str, int] = field(default_factory=dict)
    ekf_meas_var: dict[str, float] | None = None  # the EKF's R diagonal and what it fused

    @property
    def realtime_factor(self) -> float | None:
        """Vehicle seconds flown per wall second (lockstep speed)."""
        return self.sim_s / self.wall_s if self.wall_s > 0 else None


class OffboardRuntime:
    """One run of the offboard process (module docstring)."""

    def __init__(self, options: RunOptions) -> None:
        self.opt = options
        self.codec = MavCodec(decode_ids=DECODED_IDS)
        self.link = UdpLink(options.endpoint, self.codec, self._on_datagram, options.inbound_filter)
        self.session: FlightSession | None = None
        self.params: dict[str, float] = {}
        self.vehicle_sysid: int | None = None
        self.lockstep = False
        self.timing = LoopTiming(1.0 / options.rate_hz)
        self.newest_stamp_s: float | None = None
        self._heartbeat_seen = asyncio.Event()
        self._param_event = asyncio.Event()
        self._acks: dict[int, tuple[int, float]] = {}
        self._ack_event = asyncio.Event()
        self._done = asyncio.Event()
        self._signals = 0
        self._first_tick_wall: float | None = None
        self._first_tick_sim: float | None = None
        self._last_tick_sim: float | None = None
        self._lost = False
        self.stream_acks: dict[str, int] = {}
        self.ekf_meas_var: dict[str, float] | None = None

    # ------------------------------------------------------------------ receive path
    def _on_datagram(self, messages: list[mavlink.MAVLink_message], addr: Addr, t_wall: float) -> None:
        for msg in messages:
            try:
                self._on_message(msg)
            except Exception:
                logger.exception("message %s failed", msg.get_type())

    def _on_message(self, msg: mavlink.MAVLink_message) -> None:
        mtype = msg.get_type()
        src = msg.get_srcSystem()
        if self.vehicle_sysid is None:
            if mtype == "HEARTBEAT" and msg.get_srcComponent() == AUTOPILOT_COMPID and \
                    msg.autopilot != msgs.MAV_AUTOPILOT_INVALID:  # fmt: skip
                self.vehicle_sysid = src
                self.codec.set_identity(src)
                self._heartbeat_seen.set()
                logger.info("vehicle %d heard (autopilot %d, type %d)", src, msg.autopilot, msg.type)
            return
        if src != self.vehicle_sysid:
            return
        if mtype in ("LOCAL_POSITION_NED", "ATTITUDE"):
            t = msg.time_boot_ms * 1e-3
            if self.newest_stamp_s is None or t > self.newest_stamp_s:
                self.newest_stamp_s = t
        elif mtype == "PARAM_VALUE":
            name, value = msgs.decode_param_value(msg)
            self.params[name] = value
            self._param_event.set()
        elif mtype == "COMMAND_ACK":
            self._acks[msg.command] = (msg.result, time.monotonic())
            self._ack_event.set()
        elif mtype == "TIMESYNC" and msg.tc1 == 0:
            if self.lockstep:
                self._lockstep_tick(msg.ts1)
                return
            now_ns = int(round((self.newest_stamp_s or 0.0) * 1e9))
            self.link.send(self.codec.mav.timesync_encode(max(1, now_ns), msg.ts1))
        if self.session is not None:
            self.session.on_message(msg, self.newest_stamp_s)

    # ------------------------------------------------------------------ ticks
    def _run_tick(self, t_s: float, lateness_s: float = 0.0, reply_ns: int | None = None) -> None:
        """One control cycle; its messages leave in one datagram (with the lockstep TIMESYNC reply for
        ``reply_ns``, after the setpoint, so the vehicle applies the setpoint before it advances)."""
        assert self.session is not None
        c0 = time.perf_counter()
        out = self.session.tick(t_s)
        if reply_ns is not None and not self.session.finished:
            out.append(msgs.timesync_reply(self.codec.mav, reply_ns, reply_ns))
        if out:
            self.link.send_many(out)
        self.timing.add(time.perf_counter() - c0, lateness_s)
        if self.opt.progress is not None:
            self.opt.progress(t_s, self.session, self.timing, self.codec)
        if self._first_tick_wall is None:
            self._first_tick_wall, self._first_tick_sim = time.monotonic(), t_s
        self._last_tick_sim = t_s
        if self.session.finished:
            self._done.set()

    def _lockstep_tick(self, ts1_ns: int) -> None:
        t_s = ts1_ns * 1e-9
        if self.session is not None and not self.session.finished:
            self._run_tick(t_s, reply_ns=ts1_ns)  # (no reply once finished: the vehicle falls back to real time)
            return
        if self.session is not None and self.session.finished:
            return  # stop answering: the vehicle falls back to real time (it is landed, or failing safe)
        self.link.send(msgs.timesync_reply(self.codec.mav, ts1_ns, ts1_ns))

    async def _realtime_loop(self) -> None:
        """Tick at ``rate_hz`` on the wall clock.

        By default (``spin_s`` None) the event loop polls the whole time (it still serves the socket) instead of
        sleeping between ticks, and so costs one CPU core. Sleeping is what makes a real-time loop miss
        deadlines on a virtual machine: asyncio's sleep wakes up to 1 ms late (epoll's millisecond timeout), a
        halted virtual CPU sometimes takes several ms to run again, and the first microseconds after every
        wake-up run on cold caches (a 12x12 solve takes 80 us instead of 7). Measured on a 2-core VM, 250 Hz,
        three 20 s flights each (README): polling gave p99 0.53-0.63 ms and 0.02-0.07 % missed deadlines,
        sleeping 0.67-1.1 ms and 0.10-0.54 %. ``spin_s`` = x sleeps until x before each deadline and polls from
        there (0: sleeps all the way, the least CPU)."""
        loop = asyncio.get_running_loop()
        period = 1.0 / self.opt.rate_hz
        spin = period if self.opt.spin_s is None else min(max(0.0, self.opt.spin_s), period)
        next_t = loop.time()
        while not self._done.is_set():
            next_t += period
            delay = next_t - loop.time() - spin
            if delay > 0:
                await asyncio.sleep(delay)
            while loop.time() < next_t and not self._done.is_set():
                await asyncio.sleep(0)
            lateness = loop.time() - next_t
            if lateness > 5 * period:  # far behind (suspended?): re-anchor instead of bursting
                next_t = loop.time()
            if self.newest_stamp_s is not None:
                self._run_tick(self.newest_stamp_s, max(0.0, lateness))

    async def _poll_loop(self) -> None:
        """In lockstep, keep the event loop polling instead of sleeping between ticks: waking a sleeping
        process costs ~100 us on a VM, twice per 4 ms tick. A lockstep run trades this core's idle time for
        speed (real-time runs do not do this)."""
        while not self._done.is_set():
            await asyncio.sleep(0)

    async def _heartbeat_loop(self) -> None:
        while not self._done.is_set():
            self.link.send(msgs.heartbeat(self.codec.mav))
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._done.wait(), 1.0)

    async def _watchdog(self) -> None:
        loop = asyncio.get_running_loop()
        while not self._done.is_set():
            await asyncio.sleep(0.1)
            last = self.link.last_rx_wall_s
            if last is not None and loop.time() - last > LINK_LOSS_S:
                self._lost = True
                self._done.set()

    # ------------------------------------------------------------------ handshake helpers
    async def _read_params(self, names: tuple[str, ...], timeout_s: float) -> None:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while True:
            missing = [n for n in names if n not in self.params]
            if not missing or loop.time() >= deadline:
                return
            for n in missing:
                self.link.send(msgs.param_request_read(self.codec.mav, self.vehicle_sysid or 0, n))
            self._param_event.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._param_event.wait(), 0.3)
            await asyncio.sleep(0.05)  # collect the rest of the burst

    async def _command(self, build: Callable[[int], mavlink.MAVLink_message], command: int,
                       attempts: int = 3, wait_s: float = 0.5) -> int | None:  # fmt: skip
        """Send a command and wait (wall time) for its ACK; the MAV_RESULT or None."""
        for k in range(attempts):
            self._acks.pop(command, None)
            self.link.send(build(k))
            loop = asyncio.get_running_loop()
            deadline = loop.time() + wait_s
            while loop.time() < deadline:
                if command in self._acks:
                    return self._acks[command][0]
                self._ack_event.clear()
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._ack_event.wait(), deadline - loop.time())
        return None

    async def _wait_any(self, event: asyncio.Event, timeout_s: float) -> bool:
        """Wait for ``event`` or the end of the run (signal, link loss); True if ``event`` is set."""
        waiters = [asyncio.ensure_future(event.wait()), asyncio.ensure_future(self._done.wait())]
        try:
            await asyncio.wait(waiters, timeout=timeout_s, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for w in waiters:
                w.cancel()
        return event.is_set()

    async def _set_rate(self, name: str, msg_id: int, rate_hz: float | None) -> int | None:
        """SET_MESSAGE_INTERVAL for one stream (rate None: stop it)."""
        tgt = self.vehicle_sysid or 0
        interval = -1.0 if rate_hz is None else 1e6 / rate_hz
        res = await self._command(
            lambda c: msgs.command_long(self.codec.mav, tgt, msgs.CMD_SET_MESSAGE_INTERVAL, float(msg_id),
                                        interval, 0, 0, 0, 0, 0, confirmation=c),
            msgs.CMD_SET_MESSAGE_INTERVAL)  # fmt: skip
        self.stream_acks[name] = -1 if res is None else res
        if res != msgs.RESULT_ACCEPTED and rate_hz is not None:
            logger.warning("stream %s at %.0f Hz not accepted (result %s)", name, rate_hz, res)
        return res

    def estimator_config(self) -> OffboardConfig:
        """The EKF's config: measurement variances from the vehicle's SIM_* noise params (``ekf_noise`` =
        'vehicle', the sensor datasheet of the simulation: SIM_POS_NOISE, SIM_VEL_NOISE, SIM_ATT_NOISE,
        SIM_GYR_NOISE, each floored at EKF_VAR_FLOOR; a param the vehicle did not report keeps the TOML's value)
        or the TOML's (``ekf_noise`` = 'config'); ``ekf_fuse`` 'paper' / 'all' overrides [ekf] fuse_velocity
        and fuse_rates."""
        cfg = self.opt.config
        ekf = cfg.ekf
        if self.opt.ekf_noise == "vehicle":
            changes = {}
            for param, name in (("SIM_POS_NOISE", "pos_meas_var_m2"), ("SIM_VEL_NOISE", "vel_meas_var_m2_s2"),
                                ("SIM_ATT_NOISE", "angle_meas_var_rad2"), ("SIM_GYR_NOISE", "rate_meas_var_rad2_s2")):
                value = self.params.get(param)
                if value is not None and value == value:
                    changes[name] = max(float(value), EKF_VAR_FLOOR)
            ekf = dataclasses.replace(ekf, **changes)
        if self.opt.ekf_fuse in ("paper", "all"):
            full = self.opt.ekf_fuse == "all"
            ekf = dataclasses.replace(ekf, fuse_velocity=full, fuse_rates=full)
        return dataclasses.replace(cfg, ekf=ekf)

    # ------------------------------------------------------------------ main
    async def run(self) -> RunOutcome:
        """Run the whole flight; never raises for vehicle-side failures (they become exit codes)."""
        wall0 = time.monotonic()
        try:
            code, message = await self._run()
        finally:
            self.link.close()
        wall_s = 0.0 if self._first_tick_wall is None else time.monotonic() - self._first_tick_wall
        sim_s = 0.0
        if self._first_tick_sim is not None and self._last_tick_sim is not None:
            sim_s = self._last_tick_sim - self._first_tick_sim
        logger.debug("run took %.2f s wall", time.monotonic() - wall0)
        return RunOutcome(code, message, self.session, self.codec, dict(self.params), self.lockstep,
                          self.timing, self.vehicle_sysid, wall_s, sim_s, dict(self.stream_acks),
                          self.ekf_meas_var)  # fmt: skip

    async def _run(self) -> tuple[int, str]:
        opt = self.opt
        await self.link.open()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, self._on_signal, sig)
        tasks = [asyncio.ensure_future(self._heartbeat_loop())]
        try:
            if not await self._wait_any(self._heartbeat_seen, opt.timeout_s) and not self._signals:
                return EXIT_NO_VEHICLE, (
                    f"no vehicle heartbeat on {opt.endpoint} within {opt.timeout_s:g} s (is the vehicle "
                    "running? instance N streams to port 14540+N)"
                )
            if self._signals:
                return EXIT_INTERRUPTED, "interrupted before the flight started"
            tasks.append(asyncio.ensure_future(self._watchdog()))
            need_scale = opt.session.controller == "nlqt"
            await self._read_params(PARAM_NAMES_INFO + PARAM_NAMES_REQUIRED_ACTUATORS, 3.0)
            if need_scale:
                missing = [n for n in PARAM_NAMES_REQUIRED_ACTUATORS if n not in self.params]
                if "SIM_THRUST_MAX" in missing or (opt.session.output == "actuators" and missing):
                    return EXIT_FLIGHT_FAILED, (
                        f"the vehicle did not report {', '.join(missing)} (the actuator normalisation); "
                        "use --controller px4 with a vehicle that lacks them"
                    )
            scale = msgs.ActuatorScale(
                self.params.get("SIM_THRUST_MAX", 1.0),
                tuple(self.params.get(n, 1.0) for n in PARAM_NAMES_REQUIRED_ACTUATORS[1:]),  # type: ignore[arg-type]
            )
            est_cfg = self.estimator_config()
            e = est_cfg.ekf
            self.ekf_meas_var = {"position_m2": e.pos_meas_var_m2, "velocity_m2_s2": e.vel_meas_var_m2_s2,
                                 "angle_rad2": e.angle_meas_var_rad2, "rate_rad2_s2": e.rate_meas_var_rad2_s2,
                                 "fuse_velocity": e.fuse_velocity, "fuse_rates": e.fuse_rates}  # fmt: skip
            estimator = make_estimator(opt.estimator, est_cfg)
            self.session = FlightSession(self.codec.mav, self.vehicle_sysid or 0, opt.config, opt.trajectory,
                                         estimator, scale, opt.session)  # fmt: skip
            for name, mid in (("ATTITUDE", msgs.MSG_ATTITUDE), ("LOCAL_POSITION_NED", msgs.MSG_LOCAL_POSITION_NED),
                              ("ODOMETRY", msgs.MSG_ODOMETRY)):  # fmt: skip
                await self._set_rate(name, mid, opt.rate_hz)
            # SIM_STATE is the scorer's truth only without ODOMETRY (its lat/lon cannot resolve millimetres):
            # at the control rate then, else at SIM_STATE_RATE_HZ (a tick's decoding saved in lockstep)
            odometry = self.stream_acks.get("ODOMETRY") == msgs.RESULT_ACCEPTED
            await self._set_rate("SIM_STATE", msgs.MSG_SIM_STATE, SIM_STATE_RATE_HZ if odometry else opt.rate_hz)
            await self._set_rate("HEARTBEAT", 0, HEARTBEAT_RATE_HZ)
            for name, mid in UNUSED_STREAMS.items():
                await self._set_rate(name, mid, None)
            if self._lost:
                return self._lost_result()
            want_lockstep = opt.lockstep == "auto" and int(self.params.get("SIM_LOCKSTEP", 0)) == 1
            if want_lockstep:
                tick_us = round(1e6 / opt.rate_hz)
                tgt = self.vehicle_sysid or 0
                self.lockstep = True  # ticks may arrive before the ACK
                res = await self._command(
                    lambda c: msgs.command_long(self.codec.mav, tgt, msgs.CMD_SET_MESSAGE_INTERVAL,
                                                float(msgs.MSG_TIMESYNC), float(tick_us), 0, 0, 0, 0, 0,
                                                confirmation=c), msgs.CMD_SET_MESSAGE_INTERVAL)  # fmt: skip
                if res != msgs.RESULT_ACCEPTED:
                    self.lockstep = False
                    logger.warning("lockstep registration refused (result %s): flying in real time", res)
                else:
                    logger.info("lockstep peer registered, tick %d us", tick_us)
                    tasks.append(asyncio.ensure_future(self._poll_loop()))
            if not self.lockstep:
                logger.info("real-time control loop at %.0f Hz", opt.rate_hz)
                tasks.append(asyncio.ensure_future(self._realtime_loop()))
            if self._signals and self.session is not None:
                self.session.request_land("interrupted")
            await self._done.wait()
            if self._lost and not (self.session and self.session.finished):
                return self._lost_result()
            if self.session is None:
                return EXIT_INTERRUPTED, "interrupted"
            return self.session.exit_code, self.session.result_message
        finally:
            self._done.set()
            for t in tasks:
                t.cancel()
            for t in tasks:
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await t
            for sig in (signal.SIGINT, signal.SIGTERM):
                with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                    loop.remove_signal_handler(sig)

    def _lost_result(self) -> tuple[int, str]:
        phase = self.session.phase.value if self.session is not None else "connect"
        return EXIT_LINK_LOST, (
            f"link lost: nothing from vehicle {self.vehicle_sysid} for {LINK_LOSS_S:g} s during phase "
            f"{phase}; the vehicle fails safe on its own (offboard-loss failsafe)"
        )

    def _on_signal(self, sig: int) -> None:
        self._signals += 1
        name = signal.Signals(sig).name
        if self._signals >= 2 or self.session is None or self.session.finished:
            logger.warning("%s: exiting now", name)
            if self.session is not None and not self.session.finished:
                self.session.exit_code = EXIT_INTERRUPTED
                self.session.result_message = f"{name} twice: exited without waiting for the landing"
            self._done.set()
            return
        self.session.request_land(f"{name}")
        if self.session.finished:
            self._done.set()


@contextlib.contextmanager
def control_loop_gc() -> Iterator[None]:
    """The cyclic garbage collector tuned for a control loop (restored on exit).

    Everything allocated so far is frozen out of collection, young collections run every 20,000 net
    allocations instead of 700, and full collections (tens of ms once the scorer holds a flight's samples) are
    deferred to the end; reference counting still frees all acyclic garbage at once.
    """
    old = gc.get_threshold()
    gc.collect()
    gc.freeze()
    gc.set_threshold(20000, 50, 100000)
    try:
        yield
    finally:
        gc.set_threshold(*old)
        gc.unfreeze()


def run(options: RunOptions) -> RunOutcome:
    """Run a flight in a fresh event loop, with the garbage collector tuned for it (:func:`control_loop_gc`)."""
    with control_loop_gc():
        return asyncio.run(OffboardRuntime(options).run())

