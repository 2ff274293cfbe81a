"""An in-memory vehicle for the offboard's sans-IO tests: it answers MAVLink like the SITL vehicle does on its
offboard link and flies a simple model, with no socket and no sitl import (the separation the architecture
test checks).

:class:`ScriptedVehicle` takes the offboard's datagrams (:meth:`receive`) and makes its own (:meth:`poll`, given
the test's wall clock). It answers HEARTBEAT, PARAM_REQUEST_READ (SIM_* params, INT32 bytewise), COMMAND_LONG /
COMMAND_INT (SET_MESSAGE_INTERVAL incl. the lockstep registration, arm, take-off, OFFBOARD only while setpoints
come, land) with COMMAND_ACK, and streams HEARTBEAT, LOCAL_POSITION_NED, ATTITUDE and ODOMETRY (the truth).
In lockstep (SIM_LOCKSTEP 1) it holds at t = 0 until a peer registers, then every tick sends its telemetry and
a TIMESYNC request and advances only when the reply comes. Take-off, hold and landing are kinematic (its own
controller's job); in OFFBOARD it integrates tests/quad_plant.py under the SET_ACTUATOR_CONTROL_TARGET wrench.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable

import numpy as np
import quad_plant
from pymavlink.dialects.v20 import common as mavlink

from offboard.config import DesignModel

MODE_TAKEOFF, MODE_LOITER, MODE_LAND, MODE_OFFBOARD = 0x02040000, 0x03040000, 0x06040000, 0x00060000
TICK_S = 0.004


class ScriptedVehicle:
    """The in-memory vehicle (module docstring).

    Args:
        dm: the airframe it flies (the tests use the offboard's own design model: a matched plant).
        sysid: its system id; address: where its datagrams come from (the test delivers them so).
        lockstep: SIM_LOCKSTEP.
    """

    def __init__(self, dm: DesignModel, sysid: int = 1, address: tuple[str, int] = ("10.0.0.1", 14581),
                 lockstep: bool = True) -> None:  # fmt: skip
        self.dm, self.sysid, self.address = dm, sysid, address
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.params = {"SIM_LOCKSTEP": 1 if lockstep else 0, "SIM_THRUST_MAX": 4 * dm.thrust_coeff_n_s2 * 1200.0**2,
                       "SIM_TRQ_R_MAX": 0.75, "SIM_TRQ_P_MAX": 0.75, "SIM_TRQ_Y_MAX": 0.44, "SIM_POS_NOISE": 0.0,
                       "SIM_ATT_NOISE": 0.0, "SIM_VEL_NOISE": 0.0, "SIM_GYR_NOISE": 0.0, "SIM_SEED": 0,
                       "SIM_POS_RATE": 250.0, "SIM_ATT_RATE": 250.0, "SYS_AUTOSTART": 4001, "COM_OF_LOSS_T": 1.0,
                       "MAV_SYS_ID": sysid}  # fmt: skip
        self.lockstep = lockstep
        self.t_s = 0.0
        self.x = np.zeros(12)  # on the ground at the origin
        self.mode, self.armed = MODE_LOITER, False
        self.controls = [0.0, 0.0, 0.0, 0.0]
        self.last_setpoint_t_s = -math.inf
        self.peer_registered = False
        self.awaited_ns: int | None = None
        self.heartbeat_period_s = 1.0
        self._next_heartbeat_sim_s = 0.0
        self._next_wall_heartbeat_s = 0.0
        self._takeoff_alt_m = 1.0
        self._out: list[mavlink.MAVLink_message] = []
        self.received: list[mavlink.MAVLink_message] = []  # everything the offboard sent, in order

    # ------------------------------------------------------------------ the offboard's datagrams
    def receive(self, data: bytes) -> None:
        """One datagram from the offboard."""
        for m in self.parser.parse_buffer(data) or []:
            if isinstance(m, mavlink.MAVLink_bad_data):
                continue
            self.received.append(m)
            handler = getattr(self, "_on_" + m.get_type().lower(), None)
            if handler is not None:
                handler(m)

    def _ack(self, command: int, result: int = 0) -> None:
        self._out.append(self.mav.command_ack_encode(command, result, 0, 0, 0, 0))

    def _on_param_request_read(self, m: mavlink.MAVLink_message) -> None:
        name = m.param_id
        if name not in self.params:
            return
        value = self.params[name]
        if isinstance(value, int):  # INT32, bytewise in the float
            bits = struct.unpack("<f", struct.pack("<i", value))[0]
            self._out.append(self.mav.param_value_encode(name.encode(), bits, 6, len(self.params), 0))
        else:
            self._out.append(self.mav.param_value_encode(name.encode(), value, 9, len(self.params), 0))

    def _on_command_long(self, m: mavlink.MAVLink_message) -> None:
        self._command(m.command, m.param1, m.param2, m.param7)

    def _on_command_int(self, m: mavlink.MAVLink_message) -> None:
        self._command(m.command, m.param1, m.param2, m.z)

    def _command(self, command: int, p1: float, p2: float, p7: float) -> None:
        if command == 511:  # SET_MESSAGE_INTERVAL
            if int(p1) == 111:
                if not self.lockstep:
                    return self._ack(command, 4)
                self.peer_registered = True
            elif int(p1) == 0 and p2 > 0:
                self.heartbeat_period_s = p2 * 1e-6
            return self._ack(command)
        if command == 400:
            self.armed = bool(p1)
            return self._ack(command)
        if command == 22:
            if not self.armed:
                return self._ack(command, 2)
            self._takeoff_alt_m = p7 if p7 == p7 else 1.0
            self.mode = MODE_TAKEOFF
            return self._ack(command)
        if command == 176:
            if self.t_s - self.last_setpoint_t_s > 0.5:
                return self._ack(command, 2)  # no offboard signal
            self.mode = MODE_OFFBOARD
            return self._ack(command)
        if command == 21:
            self.mode = MODE_LAND
            return self._ack(command)
        return self._ack(command, 3)

    def _on_set_actuator_control_target(self, m: mavlink.MAVLink_message) -> None:
        self.controls = list(m.controls[:4])
        self.last_setpoint_t_s = self.t_s

    def _on_timesync(self, m: mavlink.MAVLink_message) -> None:
        if m.tc1 == 0:  # a request: answered with the vehicle's time, as the SITL vehicle does
            self._out.append(self.mav.timesync_encode(int(round(self.t_s * 1e9)), m.ts1))
            return
        if m.tc1 != 0 and self.awaited_ns is not None and m.ts1 == self.awaited_ns:
            self.awaited_ns = None
            self._advance()

    # ------------------------------------------------------------------ the vehicle's side
    def poll(self, wall_s: float) -> list[bytes]:
        """Datagrams the vehicle sends at the test's wall time (its replies, a wall heartbeat while it holds,
        and in real time (no lockstep) a tick of telemetry per call)."""
        if wall_s >= self._next_wall_heartbeat_s:  # as the SITL vehicle: a heartbeat every wall second
            self._next_wall_heartbeat_s = wall_s + 1.0
            self._out.append(self._heartbeat())
        if self.lockstep:
            if self.peer_registered and self.awaited_ns is None:
                self._telemetry()
                self.awaited_ns = int(round(self.t_s * 1e9))
                self._out.append(self.mav.timesync_encode(0, self.awaited_ns))
        else:
            self._advance()
            self._telemetry()
        out = [b"".join(m.pack(self.mav) for m in self._out)] if self._out else []
        self._out = []
        return out

    def _heartbeat(self) -> mavlink.MAVLink_message:
        return self.mav.heartbeat_encode(2, 12, 1 | (128 if self.armed else 0), self.mode, 4)

    def _telemetry(self) -> None:
        x, ms = self.x, int(round(self.t_s * 1000))
        if self.t_s >= self._next_heartbeat_sim_s:
            self._next_heartbeat_sim_s = self.t_s + self.heartbeat_period_s
            self._out.append(self._heartbeat())
        self._out.append(self.mav.local_position_ned_encode(ms, *x[0:6]))
        self._out.append(self.mav.attitude_encode(ms, *x[6:12]))
        cov = [math.nan] + [0.0] * 20
        self._out.append(self.mav.odometry_encode(int(round(self.t_s * 1e6)), 1, 12, *x[0:3],
                                                  quad_plant.euler_to_quat(*x[6:9]), *x[3:6], *x[9:12], cov, cov,
                                                  0, 6, 100))  # fmt: skip

    def _advance(self) -> None:
        """One tick of the vehicle: its own controller (take-off, hold, land: kinematic) or the plant."""
        dt = TICK_S
        x = self.x
        if self.mode == MODE_OFFBOARD and self.armed:
            c = self.controls
            u = np.array([c[3] * self.params["SIM_THRUST_MAX"], c[0] * self.params["SIM_TRQ_R_MAX"],
                          c[1] * self.params["SIM_TRQ_P_MAX"], c[2] * self.params["SIM_TRQ_Y_MAX"]])  # fmt: skip
            for _ in range(4):
                x = quad_plant.rk4(self.dm, x, u, dt / 4)
        else:
            x = x.copy()
            x[3:12] = 0.0
            if self.mode == MODE_TAKEOFF:
                x[5] = -0.5
                x[2] = max(x[2] - 0.5 * dt, -self._takeoff_alt_m)
                if x[2] <= -self._takeoff_alt_m:
                    self.mode = MODE_LOITER
            elif self.mode == MODE_LAND:
                x[5] = 0.5
                x[2] = min(x[2] + 0.5 * dt, 0.0)
                if x[2] >= 0.0:
                    self.armed, self.mode = False, MODE_LOITER
        self.x = x
        self.t_s = round(self.t_s + dt, 9)


WALL_STEP_S = 0.001


def fly(core, vehicles: list[ScriptedVehicle], wall_limit_s: float = 300.0,
        extra: Callable[[float], list[tuple[bytes, tuple[str, int]]]] | None = None,
        stop: Callable[[float], bool] | None = None) -> dict[tuple[str, int], list[bytes]]:  # fmt: skip
    """Run an offboard core (offboard.core.OffboardCore) against the vehicles on a wall clock of WALL_STEP_S per
    round, no socket: every round each vehicle gets what was sent to its address and sends what it has, and
    ``extra(wall)`` (strangers) is delivered too. Returns every datagram the core sent, by address."""
    sent: dict[tuple[str, int], list[bytes]] = {}
    wall = 0.0

    def deliver() -> None:
        by_addr = {v.address: v for v in vehicles}
        for out, dest in core.datagrams_to_send():
            sent.setdefault(dest, []).append(out)
            if dest in by_addr:
                by_addr[dest].receive(out)

    core.handle_timer(wall)
    while not core.finished and wall < wall_limit_s and not (stop is not None and stop(wall)):
        incoming = [(d, v.address) for v in vehicles for d in v.poll(wall)] + (extra(wall) if extra else [])
        for data, addr in incoming:
            core.receive_datagram(data, addr, wall)
            deliver()
        wall = round(wall + WALL_STEP_S, 6)
        core.handle_timer(wall)
        deliver()
    return sent
