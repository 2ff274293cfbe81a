"""The identity microservice: who the vehicle is and how it speaks (docs/mavlink.md, "Identity").

HEARTBEAT (PX4 quadrotor; base and custom mode, system status), AUTOPILOT_VERSION (capabilities we really
implement, reported as PX4 v1.15.0), PROTOCOL_VERSION (MAVLink 2), PING answers (target = sender), and the
vehicle's STATUSTEXT voice (split into 50-byte chunks, a chunked text numbered by its ``id``).
"""

from __future__ import annotations

from collections.abc import Callable

from sitl.mav.codec import MAV, Message, Outgoing, ProtocolVersionMessage, record
from sitl.mav.links import Handler, Link, Peer, Send
from sitl.status import Mode, VehicleStatus

# The records the builders build (sitl.mav.codec.record: light values the link's encoder packs).
Heartbeat = record(MAV.MAVLink_heartbeat_message)

MAV_TYPE_QUADROTOR = 2
MAV_AUTOPILOT_PX4 = 12
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_MODE_FLAG_GUIDED_ENABLED = 8
MAV_MODE_FLAG_AUTO_ENABLED = 4
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_STATE_STANDBY, MAV_STATE_ACTIVE, MAV_STATE_CRITICAL, MAV_STATE_EMERGENCY = 3, 4, 5, 6
MAV_TYPE_GCS = 6
BATTERY_EMERGENCY = 3  # VehicleStatus.battery_warning

# MAV_PROTOCOL_CAPABILITY bits we really implement.
CAPABILITIES = (
    1  # MISSION_FLOAT (the legacy MISSION_REQUEST / MISSION_ITEM are answered)
    | 4  # MISSION_INT (MISSION_REQUEST_INT / MISSION_ITEM_INT)
    | 8  # COMMAND_INT
    | 16  # PARAM_ENCODE_BYTEWISE
    | 64  # SET_ATTITUDE_TARGET
    | 128  # SET_POSITION_TARGET_LOCAL_NED
    | 2048  # FLIGHT_TERMINATION (DO_FLIGHTTERMINATION, GF_ACTION 4)
    | 8192  # MAVLINK2
    | 16384  # MISSION_FENCE (mission_type 1)
    | 32768  # MISSION_RALLY (mission_type 2)
)
PX4_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255  # v1.15.0, release
STATUSTEXT_CHUNK = 50  # bytes of text per STATUSTEXT


def base_mode(s: VehicleStatus) -> int:
    """HEARTBEAT base_mode: custom mode enabled, PX4's stabilize/guided/auto flags, armed."""
    flags = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED | MAV_MODE_FLAG_GUIDED_ENABLED
    if s.mode not in (Mode.POSCTL, Mode.ORBIT, Mode.OFFBOARD):
        flags |= MAV_MODE_FLAG_AUTO_ENABLED
    if s.armed:
        flags |= MAV_MODE_FLAG_SAFETY_ARMED
    return flags


def heartbeat(s: VehicleStatus) -> Outgoing:
    """HEARTBEAT: standby / active when armed / critical on a critical battery or while a failsafe flies the
    vehicle / emergency on an emergency battery level."""
    status = MAV_STATE_ACTIVE if s.armed else MAV_STATE_STANDBY
    if s.battery_critical or s.failsafe:
        status = MAV_STATE_CRITICAL
    if s.battery_warning >= BATTERY_EMERGENCY:
        status = MAV_STATE_EMERGENCY
    return Heartbeat(type=MAV_TYPE_QUADROTOR, autopilot=MAV_AUTOPILOT_PX4, base_mode=base_mode(s),
                                         custom_mode=s.mode.custom_mode, system_status=status, mavlink_version=3)


def autopilot_version_builder(sysid: int) -> Callable[[VehicleStatus], Message]:
    """AUTOPILOT_VERSION of the vehicle with system id ``sysid`` (its uid is derived from it)."""
    uid = 0x5155_4144_0000_0000 + sysid

    def build(s: VehicleStatus) -> Message:
        return MAV.MAVLink_autopilot_version_message(
            capabilities=CAPABILITIES, flight_sw_version=PX4_VERSION, middleware_sw_version=0, os_sw_version=0,
            board_version=0, flight_custom_version=[0] * 8, middleware_custom_version=[0] * 8,
            os_custom_version=[0] * 8, vendor_id=0, product_id=0, uid=uid)

    return build


def protocol_version(s: VehicleStatus) -> Message:
    """PROTOCOL_VERSION: MAVLink 2.0 supported (version 200, min 100, max 200), no hashes."""
    return ProtocolVersionMessage(version=200, min_version=100, max_version=200, spec_version_hash=[0] * 8,
                                  library_version_hash=[0] * 8)


class Identity:
    """HEARTBEAT and PING in; STATUSTEXT out.

    Args:
        on_gcs_heartbeat: called for every ground station's HEARTBEAT (MAV_TYPE_GCS): the data link is alive.
    """

    def __init__(self, on_gcs_heartbeat: Callable[[], None] | None = None) -> None:
        self.on_gcs_heartbeat = on_gcs_heartbeat
        self._text_id = 0  # the id of the latest chunked STATUSTEXT (1..65535; 0: not chunked)
        self.handlers: dict[str, Handler] = {"HEARTBEAT": self.on_heartbeat, "PING": self.on_ping}

    def on_heartbeat(self, link: Link, peer: Peer, msg: Message) -> list[Send]:
        """A client's heartbeat: nothing to answer (the link has noted the peer); a ground station's keeps the data
        link alive."""
        if msg.type == MAV_TYPE_GCS and self.on_gcs_heartbeat is not None:
            self.on_gcs_heartbeat()
        return []

    def on_ping(self, link: Link, peer: Peer, msg: Message) -> list[Send]:
        """A ping request (target 0; a reply would carry our id) is answered to its sender."""
        if msg.target_system != 0:
            return []
        return [peer.reply(MAV.MAVLink_ping_message(time_usec=msg.time_usec, seq=msg.seq,
                                                    target_system=peer.sysid, target_component=peer.compid))]

    def statustext(self, severity: int, text: str) -> list[Message]:
        """``text`` as STATUSTEXT messages of at most 50 bytes each (chunked ones share a new id)."""
        raw = text.encode("utf-8", "replace")
        chunks = [raw[i:i + STATUSTEXT_CHUNK] for i in range(0, len(raw), STATUSTEXT_CHUNK)] or [b""]
        msg_id = 0
        if len(chunks) > 1:
            self._text_id = self._text_id % 65535 + 1
            msg_id = self._text_id
        return [MAV.MAVLink_statustext_message(severity=severity, text=chunk, id=msg_id, chunk_seq=k)
                for k, chunk in enumerate(chunks)]
