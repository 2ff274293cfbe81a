"""Which vehicle the offboard talks to: binding by system id and address, and everybody else as a stranger.

A companion computer on a shared network, or beside other vehicles on a shared port, must never act on
traffic that is not its vehicle's. :class:`VehicleBinding` decides, for every message the link decodes, whether
it is OURS; the rules (documented choices):

1. **Candidate.** The first autopilot HEARTBEAT (component 1, autopilot != MAV_AUTOPILOT_INVALID) from a system
   id and address becomes the candidate; with ``--sysid N`` only system N qualifies. Everything we send goes to
   the candidate's address only (before any candidate, nothing is sent in udpin mode).
2. **Bound.** The candidate is bound once it answers our requests: its first PARAM_VALUE (the connect phase
   reads parameters first, :mod:`offboard.connect`). A candidate that does not answer within
   :data:`BIND_CONFIRM_S` is dropped (reported) and not taken again for :data:`RETRY_REJECTED_S`, so an
   impostor that only sends heartbeats cannot hold the link.
3. **Ours** = system id and component 1 of the bound (or candidate) vehicle, from its address. Only these
   messages reach the flight: measurements, acks, parameters, heartbeats, texts, the lockstep ticks.
4. **Strangers** = everything else, counted per (system id, address) and reported once each in the log and
   in the report (:meth:`report`): other systems; other components of our system; undecodable datagrams from
   another address (system id None); and our system id from another address: a second autopilot claiming
   our id is never used (we stay with the bound address), unless our vehicle has been silent for
   :data:`RESTART_SILENCE_S` and the newcomer's HEARTBEAT is an autopilot's: then it is our vehicle restarted
   on a new address (:attr:`restarts` counts it; the owner decides what a restart means for a flight). So the
   offboard never flies on two vehicles' data at once.

Pure: time is an argument (wall seconds of the caller), no I/O.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from offboard import messages as msgs
from offboard.link import AUTOPILOT_COMPID, Addr

logger = logging.getLogger(__name__)

#: a candidate that has not answered a parameter request this long after it was taken is dropped, s
BIND_CONFIRM_S = 1.5
#: a dropped candidate may be taken again after this long (it may only have been slow), s
RETRY_REJECTED_S = 3.0
#: our vehicle silent this long, then an autopilot HEARTBEAT with its system id from a new address: a restart, s
RESTART_SILENCE_S = 1.0
#: at most this many strangers are told apart; the rest are counted together under ``OTHERS``
MAX_STRANGERS = 64
OTHERS: tuple[int | None, str] = (None, "others")


def is_autopilot_heartbeat(msg: mavlink.MAVLink_message) -> bool:
    """A HEARTBEAT of an autopilot component (not a GCS, companion or our own kind)."""
    return (msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == AUTOPILOT_COMPID
            and msg.autopilot != msgs.MAV_AUTOPILOT_INVALID)  # fmt: skip


def address_text(addr: Addr) -> str:
    """'host:port'."""
    return f"{addr[0]}:{addr[1]}"


@dataclass
class Stranger:
    """Traffic we do not act on from one (system id, address)."""

    sysid: int | None
    address: str
    reason: str
    messages: int = 0
    bad_datagrams: int = 0
    by_type: Counter = field(default_factory=Counter)
    first_s: float = math.nan
    last_s: float = math.nan

    def as_dict(self) -> dict:
        """JSON-friendly copy."""
        return {"sysid": self.sysid, "address": self.address, "reason": self.reason, "messages": self.messages,
                "bad_datagrams": self.bad_datagrams, "by_type": dict(sorted(self.by_type.items())),
                "first_s": self.first_s, "last_s": self.last_s}  # fmt: skip


class VehicleBinding:
    """Our vehicle's identity and the strangers (module docstring).

    Args:
        sysid: the vehicle's system id if the user gave one (``--sysid``); None: the first autopilot.
    """

    def __init__(self, sysid: int | None = None) -> None:
        self.wanted_sysid = sysid
        self.sysid: int | None = None
        self.address: Addr | None = None
        self.confirmed = False
        self.restarts = 0
        self.messages_before_bind = 0
        self.strangers: dict[tuple[int | None, str], Stranger] = {}
        self._candidate_since_s = math.nan
        self._last_heard_s = math.nan
        self._rejected: dict[tuple[int, Addr], float] = {}  # (sysid, address) -> when it was dropped

    # ------------------------------------------------------------------ state
    @property
    def bound(self) -> bool:
        """True once the candidate answered our requests."""
        return self.confirmed

    def describe(self) -> str:
        """'vehicle 3 at 127.0.0.1:14583' (or 'no vehicle')."""
        if self.sysid is None or self.address is None:
            return "no vehicle"
        return f"vehicle {self.sysid} at {address_text(self.address)}"

    def silent_for(self, now_s: float) -> float:
        """Seconds since our vehicle's last message (inf before any)."""
        return now_s - self._last_heard_s if self._last_heard_s == self._last_heard_s else math.inf

    # ------------------------------------------------------------------ decisions
    def accept(self, msg: mavlink.MAVLink_message, addr: Addr, now_s: float) -> bool:
        """True if ``msg`` (from ``addr``) is our vehicle's; everything else is counted (module docstring)."""
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        if self.sysid is None:
            if is_autopilot_heartbeat(msg) and self._may_take(sysid, addr, now_s):
                self._take(sysid, addr, now_s)
                return True
            self.messages_before_bind += 1
            return False
        if sysid == self.sysid and addr == self.address:
            if compid != AUTOPILOT_COMPID:
                self._stranger(sysid, addr, now_s, f"component {compid} of our system (only 1 is used)", msg)
                return False
            self._last_heard_s = now_s
            return True
        if (sysid == self.sysid and is_autopilot_heartbeat(msg) and self.confirmed
                and self.silent_for(now_s) >= RESTART_SILENCE_S):  # fmt: skip
            self.restarts += 1
            logger.warning("vehicle %d silent for %.1f s, now heard at %s: taken as the vehicle restarted there",
                           sysid, self.silent_for(now_s), address_text(addr))  # fmt: skip
            self.address = addr
            self._last_heard_s = now_s
            return True
        reason = (f"our system id {sysid} from another address (a second autopilot?)" if sysid == self.sysid
                  else f"system {sysid}, not our vehicle")  # fmt: skip
        self._stranger(sysid, addr, now_s, reason, msg)
        return False

    def note_restart(self, now_s: float) -> None:
        """Our vehicle restarted at its address (its clock began again, as the caller saw): counted in
        :attr:`restarts` like a restart on a new address."""
        self.restarts += 1
        self._last_heard_s = now_s
        logger.warning("%s restarted (its clock began again)", self.describe())

    def bad_datagram(self, addr: Addr, now_s: float) -> None:
        """An undecodable datagram (garbage, bad CRC) from ``addr``: a stranger's unless it is our address."""
        if addr == self.address:
            return  # our link's own corruption: the link statistics count it
        st = self._stranger_entry(None, addr, now_s, "undecodable data")
        st.bad_datagrams += 1

    def confirm(self) -> None:
        """The candidate answered a request (its PARAM_VALUE): it is our vehicle."""
        if self.sysid is not None and not self.confirmed:
            self.confirmed = True
            logger.info("%s bound (it answers our requests)", self.describe())

    def check_candidate(self, now_s: float) -> bool:
        """Drop a candidate that has not answered within BIND_CONFIRM_S; True if it was dropped."""
        if self.sysid is None or self.confirmed or now_s - self._candidate_since_s < BIND_CONFIRM_S:
            return False
        assert self.address is not None
        logger.warning("%s did not answer our parameter requests within %.1f s: not our vehicle",
                       self.describe(), BIND_CONFIRM_S)  # fmt: skip
        self._rejected[(self.sysid, self.address)] = now_s
        self._stranger_entry(self.sysid, self.address, now_s, "autopilot heartbeat, but no answer to requests")
        self.sysid, self.address = None, None
        return True

    def _may_take(self, sysid: int, addr: Addr, now_s: float) -> bool:
        if self.wanted_sysid is not None and sysid != self.wanted_sysid:
            self._stranger(sysid, addr, now_s, f"system {sysid}, not the --sysid {self.wanted_sysid}", None)
            return False
        dropped = self._rejected.get((sysid, addr))
        return dropped is None or now_s - dropped >= RETRY_REJECTED_S

    def _take(self, sysid: int, addr: Addr, now_s: float) -> None:
        self.sysid, self.address = sysid, addr
        self._candidate_since_s = self._last_heard_s = now_s
        logger.info("vehicle %d heard at %s (autopilot heartbeat): asking it for its parameters", sysid,
                    address_text(addr))  # fmt: skip

    # ------------------------------------------------------------------ strangers
    def _stranger_entry(self, sysid: int | None, addr: Addr, now_s: float, reason: str) -> Stranger:
        key = (sysid, address_text(addr))
        st = self.strangers.get(key)
        if st is None:
            if len(self.strangers) >= MAX_STRANGERS:
                key = OTHERS
                st = self.strangers.get(key)
            if st is None:
                st = Stranger(key[0], key[1], reason if key != OTHERS else "more strangers", first_s=now_s)
                self.strangers[key] = st
                logger.warning("ignoring traffic from system %s at %s (%s); we talk to %s only", key[0], key[1],
                               st.reason, self.describe())  # fmt: skip
        st.last_s = now_s
        return st

    def _stranger(self, sysid: int, addr: Addr, now_s: float, reason: str,
                  msg: mavlink.MAVLink_message | None) -> None:  # fmt: skip
        st = self._stranger_entry(sysid, addr, now_s, reason)
        st.messages += 1
        if msg is not None:
            st.by_type[msg.get_type()] += 1

    def stranger_messages(self) -> int:
        """Messages and undecodable datagrams from strangers so far (the dashboard's count)."""
        return sum(s.messages + s.bad_datagrams for s in self.strangers.values())

    def report(self) -> dict:
        """The report's ``link.binding`` section."""
        return {
            "vehicle_sysid": self.sysid,
            "vehicle_address": None if self.address is None else address_text(self.address),
            "wanted_sysid": self.wanted_sysid,
            "bound": self.confirmed,
            "restarts": self.restarts,
            "messages_before_bind": self.messages_before_bind,
            "stranger_messages": self.stranger_messages(),
            "strangers": [s.as_dict() for s in self.strangers.values()],
        }
