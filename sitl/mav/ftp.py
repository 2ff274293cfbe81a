"""MAVLink FTP, refused: every request is NAKed (FileNotFound) so that clients fall back at once.

MAVProxy fetches parameters over FTP first and waits ~6 s for an answer otherwise; QGC asks for component
metadata. TerminateSession and ResetSessions are ACKed (there is nothing to end).
"""

from __future__ import annotations

import struct
from typing import NamedTuple

from sitl.mav.codec import MAV, Message
from sitl.mav.links import Handler, Link, Peer, Send

OP_TERMINATE_SESSION, OP_RESET_SESSIONS = 1, 2
OP_ACK, OP_NAK = 128, 129
ERR_FILE_NOT_FOUND = 10
PAYLOAD_LEN = 251  # FILE_TRANSFER_PROTOCOL.payload


class FtpHeader(NamedTuple):
    """The header of an FTP payload (mavlink.io, "File Transfer Protocol"); ``data`` follows it."""

    seq_number: int
    session: int
    opcode: int
    size: int
    req_opcode: int
    burst_complete: int
    padding: int
    offset: int


_HEADER = struct.Struct("<HBBBBBBI")  # FtpHeader's fields, little-endian: 12 bytes


class FtpService:
    """FILE_TRANSFER_PROTOCOL -> ACK or NAK."""

    def __init__(self) -> None:
        self.handlers: dict[str, Handler] = {"FILE_TRANSFER_PROTOCOL": self.on_request}

    def on_request(self, link: Link, peer: Peer, msg: Message) -> list[Send]:
        request = bytes(msg.payload)
        if len(request) < _HEADER.size:
            return []
        req = FtpHeader._make(_HEADER.unpack_from(request))
        if req.opcode in (OP_TERMINATE_SESSION, OP_RESET_SESSIONS):
            opcode, data = OP_ACK, b""
        else:
            opcode, data = OP_NAK, bytes([ERR_FILE_NOT_FOUND])
        head = FtpHeader(seq_number=(req.seq_number + 1) % 65536, session=req.session, opcode=opcode,
                         size=len(data), req_opcode=req.opcode, burst_complete=0, padding=0, offset=0)
        payload = (_HEADER.pack(*head) + data).ljust(PAYLOAD_LEN, b"\x00")
        return [peer.reply(MAV.MAVLink_file_transfer_protocol_message(
            target_network=0, target_system=peer.sysid, target_component=peer.compid, payload=list(payload)))]
