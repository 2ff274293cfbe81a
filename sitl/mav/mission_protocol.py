"""The mission protocol's transfers (mavlink.io mission microservice, PX4's choices where it is silent), sans-IO.

:class:`MissionProtocol` is a state machine fed with decoded messages and the wall time; it returns the
messages to send, each addressed to a :class:`Partner`. It never sees a socket or a clock, and holds no plans:
the :class:`PlanStore` it is given does (the vehicle's navigator), and decides whether a plan is acceptable.

Upload (the client writes a plan of one mission_type): MISSION_COUNT -> MISSION_REQUEST_INT 0 -> MISSION_ITEM_INT
0 -> ... -> MISSION_ACK. One upload at a time, as in PX4:

* a MISSION_COUNT from anyone else during an upload gets MISSION_ACK ERROR (the upload goes on); the same
  partner's repeated MISSION_COUNT before item 0 arrived is a lost request (item 0 is requested again);
* an item for another mission_type, an item out of sequence (MAV_MISSION_INVALID_SEQUENCE; the previous item
  again is a duplicate and ignored), an item :meth:`PlanStore.check_item` refuses, a plan
  :meth:`PlanStore.commit` refuses: MISSION_ACK with that result, the upload ends and the stored plan is
  unchanged (a plan is replaced only by a complete, accepted upload);
* the request is sent again every :data:`RETRY_TIMEOUT_S` without an answer; after :data:`PROTOCOL_TIMEOUT_S`
  without one the upload is cancelled (MISSION_ACK OPERATION_CANCELLED, STATUSTEXT); PX4's timings
  (MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT, MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT);
* MISSION_COUNT 0 clears that plan; a count above :data:`sitl.navigator.plan.MAX_COUNT` is NO_SPACE.

Download (the client reads): MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT n -> MISSION_ITEM_INT n
... -> the client's MISSION_ACK. One download per partner, from a snapshot of the plan taken at
MISSION_REQUEST_LIST; a request out of range gets MISSION_ACK ERROR. The legacy MISSION_REQUEST / MISSION_ITEM
pair is answered in kind (float x/y). MISSION_CLEAR_ALL clears one type or all (255).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple, Protocol

from sitl.mav.codec import MAV, Message
from sitl.navigator.plan import (
    ACCEPTED,
    ALL,
    CANCELLED,
    ERROR,
    INVALID,
    INVALID_SEQUENCE,
    MAX_COUNT,
    NO_SPACE,
    PLAN_NAMES,
    PlanItem,
    Refusal,
    int_xy,
    item_from_message,
)
from sitl.status import SEV_ERROR, SEV_INFO, SEV_WARNING

log = logging.getLogger(__name__)

#: Resend the pending request after this long without the item (s, wall; PX4: 250 ms).
RETRY_TIMEOUT_S = 0.25
#: Abandon a transfer after this long without a message from the partner (s, wall; PX4: 5 s).
PROTOCOL_TIMEOUT_S = 5.0


class Partner(NamedTuple):
    """The other end of a transfer: the link and address it talks from and its MAVLink identity."""

    link: str
    addr: tuple[str, int]
    sysid: int
    compid: int


class Out(NamedTuple):
    """A message for ``to``."""

    to: Partner
    msg: Message


class PlanStore(Protocol):
    """Where the plans live (the vehicle's navigator)."""

    def items(self, mission_type: int) -> Sequence[PlanItem]:
        """The stored plan of that type."""

    def current_seq(self) -> int:
        """The mission's current item (the ``current`` flag of a download)."""

    def check_item(self, mission_type: int, item: PlanItem) -> Refusal | None:
        """Refuse one uploaded item on its own, or None."""

    def commit(self, mission_type: int, items: list[PlanItem]) -> Refusal | None:
        """Replace the plan by a complete upload, or refuse it (and keep the old one)."""


@dataclass
class _Upload:
    partner: Partner
    mission_type: int
    count: int
    last_recv_s: float
    last_sent_s: float
    int_mode: bool = True
    items: list[PlanItem] = field(default_factory=list)


@dataclass
class _Download:
    mission_type: int
    items: tuple[PlanItem, ...]
    last_recv_s: float


class MissionProtocol:
    """Uploads and downloads of plans.

    Args:
        store: the plans.
        say: the vehicle's STATUSTEXT.
        sysid, compid: this vehicle's identity (the target of nothing; replies target the partner).
    """

    def __init__(self, store: PlanStore, say: Callable[[int, str], None]) -> None:
        self.store = store
        self.say = say
        self.upload: _Upload | None = None
        self.downloads: dict[Partner, _Download] = {}
        self._last_done: tuple[Partner, int, int] | None = None  # (partner, type, count) of the latest upload

    # ------------------------------------------------------------------ upload
    def on_count(self, p: Partner, count: int, mission_type: int, now_s: float) -> list[Out]:
        """MISSION_COUNT: an upload of ``count`` items begins (0: clear the plan)."""
        up = self.upload
        if up is not None:
            if up.partner == p and up.mission_type == mission_type and not up.items:
                up.count, up.last_recv_s = count, now_s
                return [self._request(up, now_s)]  # our request was lost: ask again
            self.say(SEV_ERROR, f"Mission upload refused: another {PLAN_NAMES.get(up.mission_type, 'plan')} "
                                f"upload is in progress")
            return [_ack(p, ERROR, mission_type)]
        if mission_type not in MAX_COUNT:
            self.say(SEV_ERROR, f"Mission upload refused: unknown mission type {mission_type}")
            return [_ack(p, INVALID, mission_type)]
        if count > MAX_COUNT[mission_type]:
            self.say(SEV_ERROR, f"Mission upload refused: {count} items, at most {MAX_COUNT[mission_type]} "
                                f"{PLAN_NAMES[mission_type]} items")
            return [_ack(p, NO_SPACE, mission_type)]
        if count == 0:
            refusal = self.store.commit(mission_type, [])
            return [_ack(p, refusal.result if refusal else ACCEPTED, mission_type)]
        self.upload = _Upload(p, mission_type, count, now_s, now_s)
        return [self._request(self.upload, now_s)]

    def on_item(self, p: Partner, msg: Message, is_int: bool, now_s: float) -> list[Out]:
        """MISSION_ITEM_INT (``is_int``) or MISSION_ITEM."""
        up = self.upload
        if up is None:
            done = self._last_done
            if done is not None and done[0] == p and done[1] == msg.mission_type and msg.seq == done[2] - 1:
                return [_ack(p, ACCEPTED, msg.mission_type)]  # our final ACK was lost
            self.say(SEV_WARNING, f"Mission item {msg.seq} ignored: no upload in progress")
            return [_ack(p, ERROR, msg.mission_type)]
        if up.partner != p:
            self.say(SEV_ERROR, "Mission item refused: another client's upload is in progress")
            return [_ack(p, ERROR, msg.mission_type)]
        up.last_recv_s = now_s
        up.int_mode = is_int
        expected = len(up.items)
        if msg.mission_type != up.mission_type:
            return self._abort(ERROR, f"Mission upload aborted: item {msg.seq} is for mission type "
                                      f"{msg.mission_type}, the upload is of type {up.mission_type}")
        if msg.seq == expected - 1:
            return []  # a duplicate of the item we have (our next request crossed it)
        if msg.seq != expected:
            return self._abort(INVALID_SEQUENCE, f"Mission upload aborted: item {msg.seq} arrived, item "
                                                 f"{expected} expected")
        item = item_from_message(msg, is_int)
        refusal = self.store.check_item(up.mission_type, item)
        if refusal is not None:
            return self._abort(refusal.result, f"Mission refused: {refusal.text}")
        up.items.append(item)
        if len(up.items) < up.count:
            return [self._request(up, now_s)]
        self.upload = None
        refusal = self.store.commit(up.mission_type, up.items)
        if refusal is not None:
            self.say(SEV_ERROR, f"Mission refused: {refusal.text}")
            return [_ack(p, refusal.result, up.mission_type)]
        self._last_done = (p, up.mission_type, up.count)
        self.say(SEV_INFO, f"{PLAN_NAMES[up.mission_type].capitalize()} of {up.count} items accepted")
        return [_ack(p, ACCEPTED, up.mission_type)]

    def _request(self, up: _Upload, now_s: float) -> Out:
        up.last_sent_s = now_s
        seq = len(up.items)
        p = up.partner
        if up.int_mode:
            msg = MAV.MAVLink_mission_request_int_message(target_system=p.sysid, target_component=p.compid,
                                                          seq=seq, mission_type=up.mission_type)
        else:
            msg = MAV.MAVLink_mission_request_message(target_system=p.sysid, target_component=p.compid, seq=seq,
                                                      mission_type=up.mission_type)
        return Out(p, msg)

    def _abort(self, result: int, text: str) -> list[Out]:
        up = self.upload
        assert up is not None
        self.upload = None
        self.say(SEV_ERROR, f"{text}; the stored {PLAN_NAMES[up.mission_type]} is unchanged")
        return [_ack(up.partner, result, up.mission_type)]

    # ------------------------------------------------------------------ download
    def on_request_list(self, p: Partner, mission_type: int, now_s: float) -> list[Out]:
        """MISSION_REQUEST_LIST: a download begins with the number of items."""
        if mission_type not in MAX_COUNT:
            self.say(SEV_ERROR, f"Mission download refused: unknown mission type {mission_type}")
            return [_ack(p, INVALID, mission_type)]
        items = tuple(self.store.items(mission_type))
        self.downloads[p] = _Download(mission_type, items, now_s)
        return [Out(p, MAV.MAVLink_mission_count_message(target_system=p.sysid, target_component=p.compid,
                                                         count=len(items), mission_type=mission_type))]

    def on_request(self, p: Partner, seq: int, mission_type: int, is_int: bool, now_s: float) -> list[Out]:
        """MISSION_REQUEST_INT (``is_int``) or MISSION_REQUEST for item ``seq``."""
        d = self.downloads.get(p)
        if d is None or d.mission_type != mission_type:  # a request without a list: serve the stored plan
            d = self.downloads[p] = _Download(mission_type, tuple(self.store.items(mission_type)), now_s)
        d.last_recv_s = now_s
        if not 0 <= seq < len(d.items):
            del self.downloads[p]
            self.say(SEV_ERROR, f"Mission download: item {seq} requested, the "
                                f"{PLAN_NAMES.get(mission_type, 'plan')} has {len(d.items)}")
            return [_ack(p, ERROR, mission_type)]
        return [Out(p, self._item_message(p, d.items[seq], is_int))]

    def _item_message(self, p: Partner, it: PlanItem, is_int: bool) -> Message:
        current = int(it.mission_type == 0 and it.seq == self.store.current_seq())
        common = dict(target_system=p.sysid, target_component=p.compid, seq=it.seq, frame=it.frame,
                      command=it.command, current=current, autocontinue=it.autocontinue, param1=it.param1,
                      param2=it.param2, param3=it.param3, param4=it.param4, z=it.z, mission_type=it.mission_type)
        if is_int:
            x, y = int_xy(it)
            return MAV.MAVLink_mission_item_int_message(x=x, y=y, **common)
        return MAV.MAVLink_mission_item_message(x=it.x, y=it.y, **common)

    # ------------------------------------------------------------------ both
    def on_ack(self, p: Partner, result: int, mission_type: int) -> list[Out]:
        """The client's MISSION_ACK: its download is over; during its upload, it gives up (cancel)."""
        self.downloads.pop(p, None)
        up = self.upload
        if up is not None and up.partner == p and up.mission_type == mission_type:
            self.upload = None
            self.say(SEV_WARNING, f"{PLAN_NAMES[up.mission_type].capitalize()} upload cancelled by the client; "
                                  f"the stored one is unchanged")
        return []

    def on_clear_all(self, p: Partner, mission_type: int) -> list[Out]:
        """MISSION_CLEAR_ALL of one type (255: all); refused while that type is being uploaded."""
        up = self.upload
        if up is not None and mission_type in (up.mission_type, ALL):
            self.say(SEV_ERROR, "Mission clear refused: an upload is in progress")
            return [_ack(p, ERROR, mission_type)]
        types = tuple(MAX_COUNT) if mission_type == ALL else (mission_type,)
        if any(t not in MAX_COUNT for t in types):
            return [_ack(p, INVALID, mission_type)]
        for t in types:
            refusal = self.store.commit(t, [])
            if refusal is not None:
                self.say(SEV_ERROR, f"Mission clear refused: {refusal.text}")
                return [_ack(p, refusal.result, mission_type)]
        return [_ack(p, ACCEPTED, mission_type)]

    def poll(self, now_s: float) -> list[Out]:
        """Retries and time-outs (call a few times a second)."""
        out: list[Out] = []
        up = self.upload
        if up is not None:
            if now_s - up.last_recv_s > PROTOCOL_TIMEOUT_S:
                out += self._abort(CANCELLED, f"Mission upload timed out waiting for item {len(up.items)} of "
                                              f"{up.count}")
            elif now_s - up.last_sent_s > RETRY_TIMEOUT_S:
                out.append(self._request(up, now_s))
        for p in [p for p, d in self.downloads.items() if now_s - d.last_recv_s > PROTOCOL_TIMEOUT_S]:
            del self.downloads[p]
        return out


def _ack(p: Partner, result: int, mission_type: int) -> Out:
    return Out(p, MAV.MAVLink_mission_ack_message(target_system=p.sysid, target_component=p.compid, type=result,
                                                  mission_type=mission_type))
