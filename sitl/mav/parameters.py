"""The parameter microservice: PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET -> PARAM_VALUE.

Every PARAM_VALUE carries param_count and param_index (0..count-1, the table's sorted order). A list is paced
out, :data:`PARAMS_PER_TICK` values per link per tick, to the peer that asked. A PARAM_SET is always answered
with the value (the new one, or the unchanged one if refused), to every client of the link. Values travel
bytewise, as PX4 sends them (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE): the bits of an INT32 ride in
the float field, so ``1`` is sent as the float whose bit pattern is 0x00000001.
"""

from __future__ import annotations

import struct
from collections import deque
from collections.abc import Callable

from sitl.mav.codec import MAV, Message
from sitl.mav.links import Addr, Handler, Link, Peer, Send
from sitl.params import MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32, ParamError, ParamTable
from sitl.status import SEV_ERROR, SEV_WARNING

PARAMS_PER_TICK = 25
_F32, _I32 = struct.Struct("<f"), struct.Struct("<i")


def encode_bytewise(value: float, mav_type: int) -> float:
    """A parameter's value -> the float that goes into PARAM_VALUE.param_value."""
    if mav_type == MAV_PARAM_TYPE_INT32:
        return _F32.unpack(_I32.pack(int(value)))[0]
    return float(value)


def decode_bytewise(param_value: float, mav_type: int) -> float:
    """PARAM_SET.param_value -> the value, given the type the sender declared."""
    if mav_type == MAV_PARAM_TYPE_INT32:
        return float(_I32.unpack(_F32.pack(param_value))[0])
    return float(param_value)


def param_name(msg: Message) -> str:
    """The param_id of a PARAM_* message as text (trailing NULs removed)."""
    pid = msg.param_id
    if isinstance(pid, bytes):
        pid = pid.decode("utf-8", "replace")
    return pid.rstrip("\x00")


class ParameterService:
    """PARAM_* for one parameter table.

    Args:
        params: the table.
        say: the vehicle's STATUSTEXT (refusals say why).
    """

    def __init__(self, params: ParamTable, say: Callable[[int, str], None]) -> None:
        self.params = params
        self.say = say
        self._queues: dict[str, deque[tuple[int, Addr]]] = {}  # link -> (index, peer) still to send
        self._queued = 0  # their total
        self.handlers: dict[str, Handler] = {
            "PARAM_REQUEST_LIST": self.on_request_list,
            "PARAM_REQUEST_READ": self.on_request_read,
            "PARAM_SET": self.on_set,
        }

    @property
    def pacing(self) -> bool:
        """Some link still has parameters to pace out."""
        return self._queued > 0

    def value(self, name: str) -> Message:
        """PARAM_VALUE of ``name``."""
        p = self.params
        mav_type = p.mav_type(name)
        return MAV.MAVLink_param_value_message(param_id=name.encode(), param_value=encode_bytewise(p[name], mav_type),
                                               param_type=mav_type, param_count=len(p), param_index=p.index_of[name])

    def on_request_list(self, link: Link, peer: Peer, msg: Message) -> list[Send]:
        """Queue every parameter for ``peer`` (those already queued for it keep their place)."""
        queue = self._queues.setdefault(link.name, deque())
        queued = {i for i, a in queue if a == peer.addr}
        before = len(queue)
        queue.extend((i, peer.addr) for i in range(len(self.params)) if i not in queued)
        self._queued += len(queue) - before
        return []

    def pace(self, link: Link) -> list[Send]:
        """The next few queued PARAM_VALUEs of ``link`` (called once per tick)."""
        queue = self._queues.get(link.name)
        if not queue:
            return []
        names = self.params.names
        n = min(PARAMS_PER_TICK, len(queue))
        self._queued -= n
        return [Send(self.value(names[i]), addr) for i, addr in (queue.popleft() for _ in range(n))]

    def on_request_read(self, link: Link, peer: Peer, msg: Message) -> list[Send]:
        """By index (>= 0) or by name; unknown ones are said, not answered."""
        params = self.params
        if msg.param_index >= 0:
            if msg.param_index >= len(params):
                self.say(SEV_WARNING, f"Param index {msg.param_index} out of range")
                return []
            name = params.names[msg.param_index]
        else:
            name = param_name(msg)
            if name not in params.specs:
                self.say(SEV_WARNING, f"Unknown param {name!r}")
                return []
        return [peer.reply(self.value(name))]

    def on_set(self, link: Link, peer: Peer, msg: Message) -> list[Send]:
        """Set a known parameter (type and range checked); answer its value to the whole link."""
        params = self.params
        name = param_name(msg)
        if name not in params.specs:
            self.say(SEV_ERROR, f"Param set refused: unknown param {name!r}")
            return []
        try:
            if msg.param_type not in (MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32):
                raise ParamError(f"{name}: param type {msg.param_type} not supported (INT32 or REAL32)")
            params.set(name, decode_bytewise(msg.param_value, msg.param_type), msg.param_type)
        except ParamError as exc:
            self.say(SEV_ERROR, f"Param set refused: {exc}")
        return [Send(self.value(name), None)]
