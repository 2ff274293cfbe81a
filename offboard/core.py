"""The whole offboard process as one sans-IO core: datagrams and times in, datagrams out.

:class:`OffboardCore` is the companion computer from the first datagram to the landing, with no socket, no
clock and no event loop (the shape of aioquic's ``QuicConnection``): the runtime (:mod:`offboard.flight`, or a
test, or an in-process coupling with the vehicle) calls

* :meth:`OffboardCore.receive_datagram` ``(data, addr, now_s)`` for every datagram that arrives,
* :meth:`OffboardCore.handle_timer` ``(now_s)`` at :meth:`OffboardCore.next_timer_s` (or earlier),
* :meth:`OffboardCore.datagrams_to_send` after either, and sends each ``(data, addr)``,

with ``now_s`` the wall clock (s). Inside: the codec (:class:`offboard.link.MavCodec`), the vehicle binding
(:class:`offboard.binding.VehicleBinding`: only our vehicle's messages go further), the connect phase
(:class:`offboard.connect.Connector`), then the flight (:class:`offboard.session.FlightSession`), which runs
on the vehicle's clock: in lockstep every TIMESYNC request of the vehicle (tc1 = 0, ts1 = vehicle time, ns) is
one control tick, answered (tc1 = ts1) in the same datagram as its setpoint; in real time a tick is due every
1/rate_hz of wall time (:meth:`next_timer_s`) and runs at the vehicle time of the newest telemetry.

Real time: a tick's vehicle time is when its setpoint takes effect at the vehicle (:class:`offboard.vehicle_clock.
VehicleClock`: the vehicle's now from the measurements' stamps and arrivals, plus half the median round trip of
a TIMESYNC probe sent every :data:`PROBE_PERIOD_S`), and the EKF front-end waits the link's jitter to fuse
samples in stamp order.

Besides: a HEARTBEAT every wall second from the start (udpin needs one before the vehicle answers), and the
link watchdog: our vehicle silent for :data:`LINK_DOWN_S` (wall) is an outage, logged in :attr:`events`; the
flight goes on (the estimate predicted through it) and, when the link is back, a vehicle that failed safe
meanwhile is landed (:meth:`offboard.session.FlightSession.on_link_gap`, EXIT_LINK_LOST). Silent for
``link_timeout_s`` ends the run (EXIT_LINK_LOST). A restart of the vehicle (its heartbeat from a new address
after a silence, :mod:`offboard.binding`; or on its own address its clock starting again: a measurement, or the
answer to the TIMESYNC probe sent when the link is back, stamped :data:`RESTART_JUMP_S` before the newest) is
connected again from scratch (parameters, streams, lockstep registration) and the flight flown again, up to
:data:`MAX_RESTARTS` times.

(About 455 lines, a little over the project's 400-line guide: the datagram intake, the timers, the link
watchdog and the restart handling are one state machine over the same fields; the codec, binding, connect
phase, session and vehicle clock it drives are their own modules.)
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from offboard import messages as msgs
from offboard.binding import VehicleBinding
from offboard.config import OffboardConfig
from offboard.connect import Connector, ConnectSettings, ConnectState, actuator_scale, estimator_config
from offboard.estimation import MAX_REORDER_LAG_S, REORDER_LAG_FRACTION, make_estimator
from offboard.link import COMPANION_COMPID, Addr, Endpoint, MavCodec
from offboard.loop_stats import OVERLOAD_WINDOW_S, LoopTiming
from offboard.reference import Trajectory
from offboard.scoring import RowsSink
from offboard.session import EXIT_INTERRUPTED, EXIT_LINK_LOST, FlightSession, Phase, SessionSettings
from offboard.vehicle_clock import VehicleClock

logger = logging.getLogger(__name__)

#: our vehicle silent this long (wall s): the link is down (logged; the flight goes on, predicting)
LINK_DOWN_S = 0.5
#: our vehicle silent this long (wall s, default of ``--link-timeout``) ends the run: it fails safe on its own
LINK_LOSS_S = 10.0
#: a measurement stamped this far (s) before the newest one: the vehicle's clock began again (a restart)
RESTART_JUMP_S = 0.5
#: restarts of the vehicle the offboard flies again after; one more ends the run (EXIT_LINK_LOST)
MAX_RESTARTS = 3
HEARTBEAT_PERIOD_S = 1.0
#: real time: a loop missing more than this fraction of its recent deadlines ends the flight by landing
OVERLOAD_FRACTION = 0.5
#: real time: a TIMESYNC request this often (wall s) measures the round trip (the setpoints' lead)
PROBE_PERIOD_S = 0.1
#: how often the connect phase wants to be polled (its retries), wall s
CONNECT_POLL_S = 0.02


@dataclass(frozen=True)
class RunOptions:
    """Everything a run needs (the CLI fills it)."""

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
    sysid: int | None = None  # the vehicle's system id (--sysid); None: the first autopilot that answers
    link_timeout_s: float = LINK_LOSS_S  # our vehicle silent this long (wall s) ends the run (--link-timeout)
    progress: Callable[[float, OffboardCore], None] | None = None  # progress(t_s, core) every tick (dashboards)
    signing_key: bytes | None = field(default=None, repr=False)  # MAVLink 2 signing (offboard/signing.py)
    samples: RowsSink | None = None  # gets the scored per-sample rows as they are scored (the --csv writer)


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
    binding: dict = field(default_factory=dict)  # VehicleBinding.report(): our vehicle and the strangers
    events: list[dict] = field(default_factory=list)  # link outages and vehicle restarts (OffboardCore.events)
    restarts: int = 0  # vehicle restarts flown again after

    @property
    def realtime_factor(self) -> float | None:
        """Vehicle seconds flown per wall second (lockstep speed)."""
        return self.sim_s / self.wall_s if self.wall_s > 0 else None


class OffboardCore:
    """The offboard process, sans-IO (module docstring).

    Args:
        options: the run's options.
        cpu_clock: a monotonic clock (s) for the cycle-time statistics only (never for a decision).
    """

    def __init__(self, options: RunOptions, cpu_clock: Callable[[], float] = time.perf_counter) -> None:
        self.opt = options
        self.codec = MavCodec(signing_key=options.signing_key)
        self.binding = VehicleBinding(options.sysid)
        self.connector = self._new_connector()
        self.session: FlightSession | None = None
        self.timing = LoopTiming(1.0 / options.rate_hz)
        self.newest_stamp_s: float | None = None
        self.clock = VehicleClock()  # real time: the vehicle's "now" from the measurements' stamps
        self.ekf_meas_var: dict[str, float] | None = None
        self.exit_code: int | None = None
        self.message = ""
        self._cpu = cpu_clock
        self._out: list[tuple[bytes, Addr]] = []
        self._now_s = -math.inf
        self._next_heartbeat_s = -math.inf
        self._next_tick_s: float | None = None  # real time: the next control tick's deadline
        #: lockstep: the last tick request answered (its ts1, ns) and the messages that answered it
        self._answered: tuple[int, list] | None = None
        self._next_probe_s = -math.inf  # real time: the next TIMESYNC round-trip probe (wall s)
        self._probe_ns: int | None = None  # the probe in flight (its ts1: our wall time, ns)
        self._restarts_seen = 0
        self.restarts = 0  # vehicle restarts flown again after
        self.link_down_since_s: float | None = None  # wall s of the last message before the current outage
        self.events: list[dict] = []  # link outages and restarts: what, when (wall s), how long, the phase
        self._interrupts = 0
        self._first_tick: tuple[float, float] | None = None  # (wall, vehicle) s
        self._last_tick: tuple[float, float] | None = None

    def _new_connector(self) -> Connector:
        o = self.opt
        where = str(o.endpoint) + ("" if o.sysid is None else f" from system {o.sysid}")
        return Connector(ConnectSettings(o.rate_hz, o.lockstep, o.session.controller, o.session.output,
                                         o.timeout_s, where), self.codec.mav, self.binding)  # fmt: skip

    # ------------------------------------------------------------------ state
    @property
    def finished(self) -> bool:
        """True once the run has ended (:meth:`outcome` says how)."""
        return self.exit_code is not None

    @property
    def lockstep(self) -> bool:
        """True while the vehicle's clock ticks us (registered, or registering, as its lockstep peer)."""
        return self.connector.lockstep

    @property
    def polling(self) -> bool:
        """True when the runtime should keep its event loop polling instead of sleeping (lockstep ticks:
        waking a sleeping process costs ~100 us on a VM, twice per 4 ms tick)."""
        return self.lockstep and self.session is not None and not self.finished

    def _destination(self) -> Addr | None:
        if self.binding.address is not None:
            return self.binding.address
        ep = self.opt.endpoint
        return (ep.host, ep.port) if ep.mode == "udpout" else None

    def _send(self, messages: list[mavlink.MAVLink_message]) -> None:
        dest = self._destination()
        if messages and dest is not None:
            self._out.append((self.codec.encode(messages), dest))

    def datagrams_to_send(self) -> list[tuple[bytes, Addr]]:
        """The datagrams to send now, each to its address (emptied by the call)."""
        out, self._out = self._out, []
        return out

    def next_timer_s(self) -> float:
        """The wall time (s) by which :meth:`handle_timer` wants to be called next."""
        t = self._next_heartbeat_s
        if self._next_tick_s is not None:
            t = min(t, self._next_tick_s)
        if not self.connector.finished or self.lockstep:
            t = min(t, self._now_s + CONNECT_POLL_S)
        return t

    # ------------------------------------------------------------------ inputs
    def receive_datagram(self, data: bytes, addr: Addr, now_s: float) -> None:
        """One datagram from ``addr`` at wall time now_s. Never raises for bad input (counted)."""
        self._now_s = max(self._now_s, now_s)
        decoded = self.codec.decode(data)
        if decoded.bad_frames:
            self.binding.bad_datagram(addr, now_s)
        for msg in decoded.messages:
            if self.binding.accept(msg, addr, now_s):
                try:
                    self._on_vehicle_message(msg, now_s)
                except Exception:  # a bug must not stop the link
                    logger.exception("message %s failed", msg.get_type())
            if self.finished:
                return

    def handle_timer(self, now_s: float) -> None:
        """Wall time now_s: heartbeat, connect-phase steps and retries, the link watchdog, real-time ticks."""
        self._now_s = max(self._now_s, now_s)
        if self.finished:
            return
        if now_s >= self._next_heartbeat_s:
            self._next_heartbeat_s = now_s + HEARTBEAT_PERIOD_S
            self._send([msgs.heartbeat(self.codec.mav)])
        if not self.connector.finished:
            self._send(self.connector.poll(now_s))
            self._after_connect_step(now_s)
            if self.finished:
                return
        silent = self.binding.silent_for(now_s) if self.binding.sysid is not None else 0.0
        if silent > LINK_DOWN_S and self.link_down_since_s is None:
            self.link_down_since_s = now_s - silent
            self._event("link down", now_s, f"nothing from {self.binding.describe()} for {silent:.2f} s")
        if silent > self.opt.link_timeout_s:
            self._end(EXIT_LINK_LOST, f"link lost: nothing from vehicle {self.binding.sysid} for "
                                      f"{self.opt.link_timeout_s:g} s during phase {self._phase_name()}; the "
                                      "vehicle fails safe on its own (offboard-loss failsafe)")  # fmt: skip
            return
        if self._next_tick_s is not None and now_s >= self._next_probe_s:  # real time: measure the round trip
            self._probe(now_s)
        if self._next_tick_s is not None and now_s >= self._next_tick_s:
            period = 1.0 / self.opt.rate_hz
            lateness = now_s - self._next_tick_s
            skipped = int(lateness / period)  # woke this many periods late: run the newest due tick only
            self._next_tick_s += (skipped + 1) * period  # (on the same grid)
            self.timing.skip(skipped)
            if self.newest_stamp_s is not None:
                self._run_tick(self._vehicle_now(now_s), now_s, lateness - skipped * period)
                self._guard_overload()

    def _guard_overload(self) -> None:
        """Real time: a loop that missed more than :data:`OVERLOAD_FRACTION` of its deadlines over the last
        :data:`offboard.loop_stats.OVERLOAD_WINDOW_S` (starved of CPU) hands the vehicle to its own controller:
        the flight ends by landing (AUTO.LAND) rather than flying on setpoints that come too late."""
        s = self.session
        frac = self.timing.recent_missed_fraction
        if s is not None and frac > OVERLOAD_FRACTION and s.in_offboard_flight():
            s.abort_flight(f"the control loop missed {100 * frac:.0f} % of its deadlines over the last "
                           f"{OVERLOAD_WINDOW_S:g} s (starved of CPU?)")

    def request_land(self, reason: str = "interrupted") -> None:
        """Ctrl-C / SIGTERM: land first if airborne; a second request, or none in flight, ends the run now."""
        self._interrupts += 1
        s = self.session
        if self.finished:
            return
        if self._interrupts >= 2 or s is None or s.finished:
            logger.warning("%s: exiting now", reason)
            msg = (f"{reason} twice: exited without waiting for the landing" if s is not None and not s.finished
                   else f"{reason} before the flight started")  # fmt: skip
            self._end(EXIT_INTERRUPTED, msg)
            return
        s.request_land(reason)
        if s.finished:
            self._end(s.exit_code, s.result_message)

    # ------------------------------------------------------------------ the vehicle's messages
    def _on_vehicle_message(self, msg: mavlink.MAVLink_message, now_s: float) -> None:
        if self.link_down_since_s is not None:
            gap = now_s - self.link_down_since_s
            self.link_down_since_s = None
            self._event("link back", now_s, f"after {gap:.2f} s", gap)
            if self.session is not None:
                self.session.on_link_gap(gap)
            self._probe(now_s)  # its answer says whether the vehicle's clock began again
        mtype = msg.get_type()
        probe_answer = mtype == "TIMESYNC" and self._probe_ns is not None and msg.ts1 == self._probe_ns
        stamp_s = (msg.time_boot_ms * 1e-3 if mtype in ("LOCAL_POSITION_NED", "ATTITUDE") else
                   msg.tc1 * 1e-9 if probe_answer else None)  # fmt: skip
        if stamp_s is not None and self.newest_stamp_s is not None and stamp_s < self.newest_stamp_s - RESTART_JUMP_S:
            self.binding.note_restart(now_s)  # on the same address: its clock began again
        if self.binding.restarts != self._restarts_seen:
            self._restarts_seen = self.binding.restarts
            self._on_restart(now_s)
            if self.finished:
                return
        if mtype in ("LOCAL_POSITION_NED", "ATTITUDE"):
            t = msg.time_boot_ms * 1e-3
            if not self.lockstep:  # (in lockstep the ticks carry the vehicle's time: the clock is never read)
                self.clock.on_sample(t, now_s)
            if self.newest_stamp_s is None or t > self.newest_stamp_s:
                self.newest_stamp_s = t
        elif probe_answer:  # (tc1 = the vehicle's time, 0 for a vehicle holding at t = 0): the round trip
            self.clock.on_round_trip(now_s - msg.ts1 * 1e-9)
            self._probe_ns = None
            return
        elif mtype == "TIMESYNC" and msg.tc1 == 0:
            self._on_timesync_request(msg.ts1, now_s)
            return
        elif mtype == "TIMESYNC":
            return
        elif mtype == "COMMAND_ACK" and msg.target_component not in (0, COMPANION_COMPID):
            return  # an answer to another client of the vehicle
        if not self.connector.finished:
            self.connector.on_message(msg)
        if self.session is not None:
            self.session.on_message(msg, self.newest_stamp_s)

    def _on_timesync_request(self, ts1_ns: int, now_s: float) -> None:
        if self.lockstep:
            if self.session is None:
                self._send([msgs.timesync_reply(self.codec.mav, ts1_ns, ts1_ns)])
            elif self._answered is not None and self._answered[0] == ts1_ns:
                self._send(self._answered[1])  # the vehicle asked again (our answer lost?): the same answer
            elif not self.session.finished:
                self._run_tick(ts1_ns * 1e-9, now_s, reply_ns=ts1_ns)
            # (once finished no reply: the vehicle falls back to real time, landed or failing safe)
            return
        now_ns = int(round((self.newest_stamp_s or 0.0) * 1e9))
        self._send([msgs.timesync_reply(self.codec.mav, now_ns, ts1_ns)])

    def _probe(self, now_s: float) -> None:
        """A TIMESYNC request: its answer gives the round trip and the vehicle's clock."""
        self._next_probe_s = now_s + PROBE_PERIOD_S
        self._probe_ns = int(now_s * 1e9)
        self._send([msgs.timesync_request(self.codec.mav, self._probe_ns)])

    def _phase_name(self) -> str:
        return self.session.phase.value if self.session is not None else "connect"

    def _event(self, what: str, now_s: float, detail: str, duration_s: float | None = None) -> None:
        rec = {"event": what, "wall_s": now_s, "phase": self._phase_name(), "detail": detail}
        if duration_s is not None:
            rec["duration_s"] = duration_s
        if self.newest_stamp_s is not None:
            rec["vehicle_t_s"] = self.newest_stamp_s
        self.events.append(rec)
        logger.warning("%s: %s (phase %s)", what, detail, rec["phase"])

    def _on_restart(self, now_s: float) -> None:
        """The vehicle restarted (a new process: on the ground, disarmed, its clock from 0): connect again from
        scratch (parameters, streams, lockstep registration) and fly the flight again, up to MAX_RESTARTS."""
        s = self.session
        flown = s is not None and s.phase != Phase.WAIT_DATA
        self._event("vehicle restart", now_s, f"{self.binding.describe()} restarted during phase "
                                              f"{self._phase_name()}")  # fmt: skip
        if flown:
            self.restarts += 1
            if self.restarts > MAX_RESTARTS:
                self._end(EXIT_LINK_LOST, f"{self.binding.describe()} restarted {self.restarts} times (the last "
                                          f"during phase {self._phase_name()}); not flying again")  # fmt: skip
                return
        logger.warning("connecting to the restarted vehicle from scratch%s", "; the flight starts again" if flown
                       else "")  # fmt: skip
        self.connector = self._new_connector()
        self.session = None
        self._next_tick_s = None
        self._answered = None
        self.newest_stamp_s = None
        self.clock.reset()
        self._probe_ns = None

    # ------------------------------------------------------------------ connect -> flight
    def _after_connect_step(self, now_s: float) -> None:
        c = self.connector
        if c.state == ConnectState.FAILED:
            self._end(c.exit_code, c.message)
            return
        if self.binding.sysid is not None and self.codec.sysid != self.binding.sysid:
            self.codec.set_identity(self.binding.sysid)  # the vehicle's system id, our component 191
        if self.session is None and c.state in (ConnectState.STREAMS, ConnectState.LOCKSTEP, ConnectState.READY):
            self._start_session()
        if c.state == ConnectState.READY and not c.lockstep and self._next_tick_s is None:
            logger.info("real-time control loop at %.0f Hz", self.opt.rate_hz)
            self._next_tick_s = now_s + 1.0 / self.opt.rate_hz

    def _start_session(self) -> None:
        o = self.opt
        params = self.connector.params.values
        est_cfg = estimator_config(o.config, params, o.ekf_noise, o.ekf_fuse)
        e = est_cfg.ekf
        self.ekf_meas_var = {"position_m2": e.pos_meas_var_m2, "velocity_m2_s2": e.vel_meas_var_m2_s2,
                             "angle_rad2": e.angle_meas_var_rad2, "rate_rad2_s2": e.rate_meas_var_rad2_s2,
                             "fuse_velocity": e.fuse_velocity, "fuse_rates": e.fuse_rates}  # fmt: skip
        self.session = FlightSession(self.codec.mav, self.binding.sysid or 0, o.config, o.trajectory,
                                     make_estimator(o.estimator, est_cfg), actuator_scale(params), o.session,
                                     samples_sink=o.samples)

    # ------------------------------------------------------------------ ticks
    def _vehicle_now(self, now_s: float) -> float:
        """Real time: the vehicle time of a tick at wall time now_s (:class:`offboard.vehicle_clock.VehicleClock`),
        the time its setpoint takes effect, never before the newest stamp; the estimator's reorder lag follows the
        link's jitter (:data:`offboard.estimation.REORDER_LAG_FRACTION` of its delay spread)."""
        assert self.newest_stamp_s is not None
        if self.session is not None:
            self.session.estimator.reorder_lag_s = min(MAX_REORDER_LAG_S, REORDER_LAG_FRACTION * self.clock.jitter_s)
        return max(self.newest_stamp_s, self.clock.tick_time(now_s) or -math.inf)

    def _run_tick(self, t_s: float, now_s: float, lateness_s: float = 0.0, reply_ns: int | None = None) -> None:
        """One control cycle at vehicle time t_s; its messages leave in one datagram (with the lockstep TIMESYNC
        reply for ``reply_ns`` after the setpoint, so the vehicle applies the setpoint before it advances)."""
        s = self.session
        assert s is not None
        c0 = self._cpu()
        out = s.tick(t_s)
        if reply_ns is not None and not s.finished:
            out.append(msgs.timesync_reply(self.codec.mav, reply_ns, reply_ns))
            self._answered = (reply_ns, out)
        self._send(out)
        self.timing.add(self._cpu() - c0, lateness_s)
        if self._first_tick is None:
            self._first_tick = (now_s, t_s)
        self._last_tick = (now_s, t_s)
        if self.opt.progress is not None:
            self.opt.progress(t_s, self)
        if s.finished:
            self._end(s.exit_code, s.result_message)

    def _end(self, code: int, message: str) -> None:
        if self.exit_code is None:
            self.exit_code, self.message = code, message
            self._next_tick_s = None

    # ------------------------------------------------------------------ result
    def outcome(self) -> RunOutcome:
        """The run's outcome (call once :attr:`finished`)."""
        wall_s = sim_s = 0.0
        if self._first_tick is not None and self._last_tick is not None:
            wall_s = self._last_tick[0] - self._first_tick[0]
            sim_s = self._last_tick[1] - self._first_tick[1]
        return RunOutcome(self.exit_code if self.exit_code is not None else EXIT_INTERRUPTED, self.message,
                          self.session, self.codec, dict(self.connector.params.values), self.lockstep,
                          self.timing, self.binding.sysid, wall_s, sim_s, dict(self.connector.stream_acks),
                          self.ekf_meas_var, self.binding.report(), list(self.events), self.restarts)  # fmt: skip
