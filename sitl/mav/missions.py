"""The mission microservice (mission_type 0 mission, 1 geofence, 2 rally points): a placeholder that holds
no plans yet.

It answers as a vehicle without plans does: MISSION_REQUEST_LIST -> MISSION_COUNT 0 of that type;
MISSION_COUNT 0 (an empty upload, i.e. a clear) and MISSION_CLEAR_ALL -> MISSION_ACK ACCEPTED; an upload of
items -> MISSION_ACK UNSUPPORTED, said in STATUSTEXT. The full protocol (upload with MISSION_REQUEST_INT /
MISSION_ITEM_INT and its time-outs and retries, download, MISSION_SET_CURRENT, MISSION_CURRENT and
MISSION_ITEM_REACHED while flying AUTO.MISSION; fence and rally) belongs here, over :attr:`MissionService.plans`.
"""

from __future__ import annotations

from collections.abc import Callable

from sitl.mav.codec import MAV, Message
from sitl.mav.links import Handler, Link, Peer, Send
from sitl.status import SEV_ERROR

MISSION, FENCE, RALLY = 0, 1, 2
MAV_MISSION_ACCEPTED, MAV_MISSION_UNSUPPORTED = 0, 3


class MissionService:
    """MISSION_* for the three plan types.

    Args:
        say: the vehicle's STATUSTEXT.
    """

    def __init__(self, say: Callable[[int, str], None]) -> None:
        self.say = say
        #: mission_type -> its items (none yet: uploads are refused)
        self.plans: dict[int, list[Message]] = {MISSION: [], FENCE: [], RALLY: []}
        self.handlers: dict[str, Handler] = {
            "MISSION_REQUEST_LIST": self.on_request_list,
            "MISSION_COUNT": self.on_count,
            "MISSION_CLEAR_ALL": self.on_clear_all,
        }

    def on_request_list(self, link: Link, peer: Peer, msg: Message) -> list[Send]:
        """The download starts with the number of items of that type."""
        count = len(self.plans.get(msg.mission_type, ()))
        return [peer.reply(MAV.MAVLink_mission_count_message(target_system=peer.sysid, target_component=peer.compid,
                                                             count=count, mission_type=msg.mission_type))]

    def on_count(self, link: Link, peer: Peer, msg: Message) -> list[Send]:
        """An upload of ``count`` items: 0 clears (accepted), anything else is refused for now."""
        result = MAV_MISSION_ACCEPTED
        if msg.count != 0:
            result = MAV_MISSION_UNSUPPORTED
            self.say(SEV_ERROR, "Mission upload not supported by this vehicle yet")
        return [self._ack(peer, result, msg.mission_type)]

    def on_clear_all(self, link: Link, peer: Peer, msg: Message) -> list[Send]:
        """Clear the plan of that type."""
        self.plans.get(msg.mission_type, []).clear()
        return [self._ack(peer, MAV_MISSION_ACCEPTED, msg.mission_type)]

    @staticmethod
    def _ack(peer: Peer, result: int, mission_type: int) -> Send:
        return peer.reply(MAV.MAVLink_mission_ack_message(target_system=peer.sysid, target_component=peer.compid,
                                                          type=result, mission_type=mission_type))
