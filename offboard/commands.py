"""MAVLink commands and parameter reads as sans-IO state machines: the ONE retry rule of the offboard.

* :class:`CommandSender` sends COMMAND_LONG / COMMAND_INT one at a time (a FIFO, as the vehicle acknowledges
  a command id without its parameters, two commands of one id in flight could not be told apart), resends the
  one in flight every :data:`COMMAND_RETRY` ``timeout_s`` (COMMAND_LONG with the confirmation field counting
  the attempts) up to ``attempts`` sends, and resolves it on a COMMAND_ACK of its command id from the bound
  vehicle (the caller routes only those here). MAV_RESULT_IN_PROGRESS keeps it waiting (no resend) for the
  remaining attempts' time. Every command ends in a :class:`CommandResult`: the MAV_RESULT, or ``None`` when
  the attempts ran out.
* :class:`ParamReader` reads parameters by name (PARAM_REQUEST_READ, index -1): it asks for every missing name,
  asks again every :data:`PARAM_RETRY_S` for those still missing, and is done when all came or its deadline
  passed.

Both take the time as an argument (wall or vehicle seconds: their owner's clock) and return the messages to
send; they never touch a socket. The connect phase (:mod:`offboard.connect`) and the flight
(:mod:`offboard.session`) use the same classes, so the same rule.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from offboard import messages as msgs

logger = logging.getLogger(__name__)

#: build(confirmation) -> the command message (the confirmation counts resends: 0 first, then 1, 2, ...)
CommandBuilder = Callable[[int], mavlink.MAVLink_message]


@dataclass(frozen=True)
class RetryRule:
    """Resend a command whose ACK has not come after ``timeout_s``, ``attempts`` sends in all."""

    timeout_s: float = 0.5
    attempts: int = 5


#: the offboard's one command-retry rule (MAVSDK's is 0.5 s and 4 sends)
COMMAND_RETRY = RetryRule()
#: parameter reads: the names still missing are asked for again after this long, s
PARAM_RETRY_S = 0.35


@dataclass(frozen=True)
class CommandResult:
    """How a command ended: its MAV_RESULT, or None when no ACK came in ``attempts`` sends."""

    command: int
    result: int | None
    attempts: int

    @property
    def accepted(self) -> bool:
        """True for MAV_RESULT_ACCEPTED."""
        return self.result == msgs.RESULT_ACCEPTED


@dataclass
class _InFlight:
    command: int
    build: CommandBuilder
    label: str
    sent_s: float
    attempts: int = 1
    in_progress: bool = False


class CommandSender:
    """One command in flight at a time, resent by :data:`COMMAND_RETRY` (module docstring).

    Args:
        rule: the retry rule (the module's one by default).
    """

    def __init__(self, rule: RetryRule = COMMAND_RETRY) -> None:
        self.rule = rule
        self._queue: deque[tuple[int, CommandBuilder, str]] = deque()
        self._current: _InFlight | None = None
        self._done: deque[CommandResult] = deque()

    @property
    def busy(self) -> bool:
        """True while a command is in flight or queued."""
        return self._current is not None or bool(self._queue)

    def send(self, command: int, build: CommandBuilder, label: str = "") -> None:
        """Queue a command; it goes out on the next :meth:`poll`."""
        self._queue.append((command, build, label or str(command)))

    def cancel(self) -> None:
        """Forget the command in flight and the queue (no result is reported for them)."""
        self._queue.clear()
        self._current = None

    def on_ack(self, command: int, result: int) -> None:
        """A COMMAND_ACK from the vehicle: resolves the command in flight if it is of this id."""
        cur = self._current
        if cur is None or command != cur.command:
            return
        if result == msgs.RESULT_IN_PROGRESS:
            cur.in_progress = True
            return
        self._done.append(CommandResult(command, result, cur.attempts))
        self._current = None

    def poll(self, now_s: float) -> list[mavlink.MAVLink_message]:
        """The messages to send at time now_s: a first send, or a resend of a command whose ACK is late."""
        out: list[mavlink.MAVLink_message] = []
        cur = self._current
        rule = self.rule
        if cur is not None and now_s - cur.sent_s >= rule.timeout_s:
            if cur.in_progress and now_s - cur.sent_s < rule.timeout_s * (rule.attempts - cur.attempts + 1):
                pass  # accepted for execution: wait, do not resend
            elif cur.attempts >= rule.attempts:
                logger.warning("no answer to %s after %d sends", cur.label, cur.attempts)
                self._done.append(CommandResult(cur.command, None, cur.attempts))
                self._current = cur = None
            else:
                cur.attempts += 1
                cur.sent_s = now_s
                out.append(cur.build(min(255, cur.attempts - 1)))
        if cur is None and self._queue:
            command, build, label = self._queue.popleft()
            self._current = _InFlight(command, build, label, now_s)
            out.append(build(0))
        return out

    def results(self) -> list[CommandResult]:
        """The commands that ended since the last call, in order."""
        out = list(self._done)
        self._done.clear()
        return out


class ParamReader:
    """Read named parameters of the vehicle (module docstring).

    Args:
        build: name -> the PARAM_REQUEST_READ message.
    """

    def __init__(self, build: Callable[[str], mavlink.MAVLink_message]) -> None:
        self._build = build
        self.values: dict[str, float] = {}
        self._wanted: tuple[str, ...] = ()
        self._asked_s = -math.inf
        self._deadline_s = -math.inf

    def start(self, names: tuple[str, ...], now_s: float, timeout_s: float) -> None:
        """Read ``names`` within timeout_s from now_s (the requests go out on the next :meth:`poll`)."""
        self._wanted = tuple(names)
        self._asked_s = -math.inf
        self._deadline_s = now_s + timeout_s

    @property
    def missing(self) -> list[str]:
        """The wanted names not read yet."""
        return [n for n in self._wanted if n not in self.values]

    def done(self, now_s: float) -> bool:
        """True when every wanted name came or the deadline passed."""
        return not self.missing or now_s >= self._deadline_s

    def on_value(self, name: str, value: float) -> None:
        """A PARAM_VALUE from the vehicle."""
        self.values[name] = value

    def poll(self, now_s: float) -> list[mavlink.MAVLink_message]:
        """The requests to send now: every missing name, at most every PARAM_RETRY_S."""
        if self.done(now_s) or now_s - self._asked_s < PARAM_RETRY_S:
            return []
        self._asked_s = now_s
        return [self._build(n) for n in self.missing]
