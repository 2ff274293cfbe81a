"""The mission microservice (mission_type 0 mission, 1 geofence, 2 rally points) on the vehicle's links.

A thin adapter: MISSION_* messages go to the sans-IO transfer state machine
(:class:`sitl.mav.mission_protocol.MissionProtocol`) with the sender as its :class:`Partner`, whose plans are the
vehicle's navigator (:class:`sitl.navigator.navigator.Navigator`); its retries and time-outs run from
:meth:`MissionService.poll`. MISSION_SET_CURRENT and the commands DO_SET_MISSION_CURRENT (224) and
MISSION_START (300) move the mission's current item; :meth:`MissionService.reports` turns the navigator's
progress into MISSION_CURRENT (at once on a change; the stream sends it at 1 Hz too) and MISSION_ITEM_REACHED.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from sitl.mav.codec import MAV, Message
from sitl.mav.links import Command, CommandHandler, Handler, Link, Outcome, Peer, Send, refuse
from sitl.mav.mission_protocol import MissionProtocol, Out, Partner
from sitl.mav.telemetry import mission_current
from sitl.status import SEV_ERROR, Mode
from sitl.vehicle import Vehicle


class MissionService:
    """MISSION_* for the three plan types.

    Args:
        vehicle: the vehicle (its navigator holds the plans).
        wall: wall clock (s): the protocol's time-outs are the client's, in wall time.
    """

    def __init__(self, vehicle: Vehicle, wall: Callable[[], float]) -> None:
        self.vehicle = vehicle
        self.wall = wall
        self.protocol = MissionProtocol(vehicle.navigator, vehicle.say)
        self.handlers: dict[str, Handler] = {
            "MISSION_COUNT": self.on_count,
            "MISSION_ITEM_INT": self.on_item,
            "MISSION_ITEM": self.on_item,
            "MISSION_REQUEST_LIST": self.on_request_list,
            "MISSION_REQUEST_INT": self.on_request,
            "MISSION_REQUEST": self.on_request,
            "MISSION_ACK": self.on_ack,
            "MISSION_CLEAR_ALL": self.on_clear_all,
            "MISSION_SET_CURRENT": self.on_set_current,
        }
        self.commands: dict[int, CommandHandler] = {
            224: self.do_set_mission_current,  # DO_SET_MISSION_CURRENT
            300: self.mission_start,  # MISSION_START
        }

    # ------------------------------------------------------------------ transfers
    @staticmethod
    def _partner(link: Link, peer: Peer) -> Partner:
        return Partner(link.name, peer.addr, peer.sysid, peer.compid)

    @staticmethod
    def _sends(outs: list[Out]) -> list[Send]:
        return [Send(o.msg, o.to.addr) for o in outs]

    def on_count(self, link: Link, peer: Peer, msg: Message) -> list[Send]:
        return self._sends(self.protocol.on_count(self._partner(link, peer), msg.count, msg.mission_type,
                                                  self.wall()))

    def on_item(self, link: Link, peer: Peer, msg: Message) -> list[Send]:
        return self._sends(self.protocol.on_item(self._partner(link, peer), msg,
                                                 msg.get_type() == "MISSION_ITEM_INT", self.wall()))

    def on_request_list(self, link: Link, peer: Peer, msg: Message) -> list[Send]:
        return self._sends(self.protocol.on_request_list(self._partner(link, peer), msg.mission_type, self.wall()))

    def on_request(self, link: Link, peer: Peer, msg: Message) -> list[Send]:
        return self._sends(self.protocol.on_request(self._partner(link, peer), msg.seq, msg.mission_type,
                                                    msg.get_type() == "MISSION_REQUEST_INT", self.wall()))

    def on_ack(self, link: Link, peer: Peer, msg: Message) -> list[Send]:
        return self._sends(self.protocol.on_ack(self._partner(link, peer), msg.type, msg.mission_type))

    def on_clear_all(self, link: Link, peer: Peer, msg: Message) -> list[Send]:
        return self._sends(self.protocol.on_clear_all(self._partner(link, peer), msg.mission_type))

    def poll(self) -> list[tuple[str, Send]]:
        """Retries and time-outs due now: (link name, message)."""
        return [(o.to.link, Send(o.msg, o.to.addr)) for o in self.protocol.poll(self.wall())]

    # ------------------------------------------------------------------ current item
    def on_set_current(self, link: Link, peer: Peer, msg: Message) -> list[Send]:
        """MISSION_SET_CURRENT: answered with MISSION_CURRENT (PX4 sends no ACK); refused in STATUSTEXT."""
        nav = self.vehicle.navigator
        if not nav.set_current(msg.seq):
            self.vehicle.say(SEV_ERROR, f"Mission current item {msg.seq} refused: the mission has "
                                        f"{len(nav.mission)} items")
        return []

    def do_set_mission_current(self, cmd: Command) -> Outcome:
        """p1 the item (-1: keep the current one), p2 1: reset the mission (jump counters, completion)."""
        p1, p2 = cmd.params[0], cmd.params[1]
        nav = self.vehicle.navigator
        seq = nav.current_seq() if not math.isfinite(p1) or p1 == -1 else int(p1)
        if not nav.set_current(seq, reset=math.isfinite(p2) and p2 == 1):
            return refuse(self.vehicle.say, f"Mission current item {seq} refused: the mission has "
                                            f"{len(nav.mission)} items")
        return Outcome(0)

    def mission_start(self, cmd: Command) -> Outcome:
        """p1 the first item (NaN/0: the current one); switches to AUTO.MISSION."""
        nav = self.vehicle.navigator
        p1 = cmd.params[0]
        if nav.mission and math.isfinite(p1) and 0 < p1 < len(nav.mission):
            nav.set_current(int(p1))
        return Outcome.of(self.vehicle.set_mode(*Mode.MISSION.value))

    # ------------------------------------------------------------------ progress
    def reports(self) -> list[Message]:
        """MISSION_CURRENT / MISSION_ITEM_REACHED for the navigator's reports since the last call."""
        v = self.vehicle
        q = v.navigator.reports
        out: list[Message] = []
        while q:
            kind, seq = q.popleft()
            if kind == "reached":
                out.append(MAV.MAVLink_mission_item_reached_message(seq=seq))
            else:
                out.append(mission_current(v.navigator.progress(v.mode == Mode.MISSION)._replace(seq=seq)))
        return out
