"""The command microservice: COMMAND_LONG / COMMAND_INT -> one COMMAND_ACK, through a table of handlers.

:class:`CommandService` decodes a command (COMMAND_INT's x and y become floats, its frame is kept), answers a
resend (same sender, command, parameters and a confirmation > 0, within :data:`RESEND_WINDOW_S`) with the same
ACK without acting again, runs the handler the table names for the command id (UNSUPPORTED if none) and
ACKs its :class:`Outcome` to the sender, with any messages the outcome carries (before or after the ACK).
A handler is ``handler(cmd: Command) -> Outcome``: adding a command is one function and one table entry. The
microservices bring their own entries (:mod:`sitl.mav.streams`: message intervals and requests); this module
holds the vehicle's own: arm/disarm, takeoff, land, return, mode (and the SET_MODE message); the fly view's
are :mod:`sitl.mav.flyview`'s.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from sitl.geodesy import Home
from sitl.mav.codec import MAV, Message
from sitl.mav.links import Command, CommandHandler, Handler, Link, Outcome, Peer, Send, refuse
from sitl.status import ACCEPTED, FAILED, SEV_ERROR, UNSUPPORTED
from sitl.vehicle import Vehicle

log = logging.getLogger(__name__)

#: A resend (confirmation > 0) within this long (simulated s) of the first gets the first's ACK again.
RESEND_WINDOW_S = 3.0
#: COMPONENT_ARM_DISARM param2 that forces arming/disarming (PX4's magic number).
FORCE_MAGIC = 21196
FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT = 0, 3, 5, 6

Say = Callable[[int, str], None]


@dataclass
class _Acked:
    params: tuple[float, ...]
    result: int
    t_s: float


class CommandService:
    """COMMAND_LONG and COMMAND_INT.

    Args:
        table: command id -> handler.
        vehicle: the vehicle (its clock, its command counter).
    """

    def __init__(self, table: Mapping[int, CommandHandler], vehicle: Vehicle) -> None:
        self.table = dict(table)
        self.vehicle = vehicle
        self._acks: dict[tuple[int, int, int], _Acked] = {}
        self.handlers: dict[str, Handler] = {"COMMAND_LONG": self.on_command, "COMMAND_INT": self.on_command}

    def on_command(self, link: Link, peer: Peer, msg: Message) -> list[Send]:
        is_int = msg.get_type() == "COMMAND_INT"
        if is_int:
            p = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        else:
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        key = (peer.sysid, peer.compid, msg.command)
        confirmation = 0 if is_int else msg.confirmation
        cached = self._acks.get(key)
        v = self.vehicle
        if confirmation > 0 and cached is not None and _same(cached.params, p) and v.t_s - cached.t_s < RESEND_WINDOW_S:
            return [peer.reply(_ack(peer, msg.command, cached.result))]  # a resend: same ACK, no second action
        v.count("commands")
        handler = self.table.get(msg.command)
        try:
            out = Outcome(UNSUPPORTED) if handler is None else handler(
                Command(msg.command, p, msg.frame if is_int else None, link, peer))
        except Exception:
            log.exception("command %d failed", msg.command)
            out = Outcome(FAILED, "internal error")
        if out.result != ACCEPTED and out.reason and out.result != UNSUPPORTED:
            log.info("command %d refused: %s", msg.command, out.reason)
        self._acks[key] = _Acked(p, out.result, v.t_s)
        ack = peer.reply(_ack(peer, msg.command, out.result))
        replies = [peer.reply(m) for m in out.replies]
        return [*replies, ack] if out.replies_first else [ack, *replies]


def _ack(peer: Peer, command: int, result: int) -> Message:
    return MAV.MAVLink_command_ack_message(command=command, result=result, progress=0, result_param2=0,
                                           target_system=peer.sysid, target_component=peer.compid)


def _same(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    return all((x == y) or (math.isnan(x) and math.isnan(y)) for x, y in zip(a, b, strict=True))


class VehicleCommands:
    """The vehicle's own commands (docs/mavlink.md's command table) and the SET_MODE message.

    Args:
        vehicle: the vehicle they command.
    """

    def __init__(self, vehicle: Vehicle) -> None:
        self.vehicle = vehicle
        self.table: dict[int, CommandHandler] = {
            400: self.arm_disarm,  # COMPONENT_ARM_DISARM
            22: self.takeoff,  # NAV_TAKEOFF
            21: lambda cmd: Outcome.of(vehicle.land()),  # NAV_LAND
            20: lambda cmd: Outcome.of(vehicle.return_to_launch()),  # NAV_RETURN_TO_LAUNCH
            176: self.set_mode,  # DO_SET_MODE
        }
        self.handlers: dict[str, Handler] = {"SET_MODE": self.on_set_mode}

    def _refuse(self, text: str) -> Outcome:
        return refuse(self.vehicle.say, text)

    def arm_disarm(self, cmd: Command) -> Outcome:
        """p1 1 arm / 0 disarm; p2 = FORCE_MAGIC skips the checks."""
        p = cmd.params
        force = math.isfinite(p[1]) and int(p[1]) == FORCE_MAGIC
        if p[0] == 1.0:
            return Outcome.of(self.vehicle.arm(force))
        if p[0] == 0.0:
            return Outcome.of(self.vehicle.disarm(force))
        return self._refuse("Arm/disarm refused: param1 must be 0 or 1")

    def takeoff(self, cmd: Command) -> Outcome:
        """p7 the altitude (see :func:`takeoff_altitude`)."""
        return Outcome.of(self.vehicle.takeoff(takeoff_altitude(cmd.params[6], cmd.frame, self.vehicle.home)))

    def set_mode(self, cmd: Command) -> Outcome:
        """p1 base mode (bit 0: custom), p2 PX4 main mode, p3 sub mode."""
        p = cmd.params
        if not all(math.isfinite(x) for x in p[:3]):
            return self._refuse("Mode change refused: base, main and sub mode must be numbers")
        if not int(p[0]) & 1:
            return self._refuse("Mode change refused: only PX4 custom modes (base_mode bit 0) are supported")
        return Outcome.of(self.vehicle.set_mode(int(p[1]), int(p[2])))

    def on_set_mode(self, link: Link, peer: Peer, msg: Message) -> list[Send]:
        """The SET_MODE message (no ACK; QGC sets PX4 modes this way and watches the heartbeat)."""
        if not msg.base_mode & 1:
            self.vehicle.say(SEV_ERROR, "SET_MODE refused: only PX4 custom modes are supported")
            return []
        self.vehicle.set_mode((msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF)
        return []


def takeoff_altitude(p7: float, frame: int | None, home: Home) -> float | None:
    """NAV_TAKEOFF's altitude above home (m), or None for MIS_TAKEOFF_ALT.

    Rule: NaN -> MIS_TAKEOFF_ALT. COMMAND_INT: its frame decides (GLOBAL* AMSL, *_RELATIVE_ALT relative).
    COMMAND_LONG: values at or above home's AMSL altitude are AMSL (QGC, MAVSDK send AMSL), smaller values are
    relative to home (MAVProxy's ``takeoff 3``).
    """
    if not math.isfinite(p7):
        return None
    if frame in (FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT):
        return p7
    if frame in (FRAME_GLOBAL, FRAME_GLOBAL_INT):
        return p7 - home.alt_amsl_m
    return p7 - home.alt_amsl_m if p7 >= home.alt_amsl_m and home.alt_amsl_m > 0 else p7
