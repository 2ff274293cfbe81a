"""The vehicle's asyncio runner in lockstep, in this process, over real UDP sockets on loopback.

The peer is a thread with its own socket and a pymavlink codec, as any client. These tests check what the runner
owes while ticks wait for their replies: the other link is still served, and a datagram whose handling raises is
logged while every tick still runs.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl.airframe import load_airframe
from sitl.ports import LinkAddresses
from sitl.runner import VehicleRunner
from sitl.vehicle import Vehicle
from sitl.vehicle_params import make_param_table

TICK_US = 4000
RUN_S = 0.5  # simulated: 125 ticks
BOOM = b"boom"  # a datagram :class:`FaultyRunner` fails on


def _udp() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.05)
    return sock


class Peer(threading.Thread):
    """Registers with the first vehicle that streams to it, then answers every TIMESYNC request at once.

    Args:
        boom_every: every this many ticks, send :data:`BOOM` just before the reply (0: never).
    """

    def __init__(self, sock: socket.socket, boom_every: int = 0) -> None:
        super().__init__(daemon=True)
        self.sock = sock
        self.boom_every = boom_every
        self.codec = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.ticks = 0
        self.stop = threading.Event()

    def run(self) -> None:
        vehicle = None
        while not self.stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            if vehicle is None:
                vehicle = addr
                self.sock.sendto(self.codec.command_long_encode(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                                mavlink.MAVLINK_MSG_ID_TIMESYNC,
                                                                TICK_US, 0, 0, 0, 0, 0).pack(self.codec), vehicle)
            for msg in self.parser.parse_buffer(data) or []:
                if msg.get_type() == "TIMESYNC" and msg.tc1 == 0:
                    self.ticks += 1
                    if self.boom_every and self.ticks % self.boom_every == 0:
                        self.sock.sendto(BOOM, vehicle)
                    self.sock.sendto(self.codec.timesync_encode(msg.ts1 + 1, msg.ts1).pack(self.codec), vehicle)


class FaultyRunner(VehicleRunner):
    """An injected fault in the vehicle's handling of a datagram: :data:`BOOM` raises."""

    def on_datagram(self, link: str, addr: tuple[str, int], data: bytes) -> None:
        if data == BOOM:
            raise RuntimeError("injected fault")
        super().on_datagram(link, addr, data)


def _runner(runner_cls: type[VehicleRunner], peer_sock: socket.socket, gcs_sock: socket.socket) -> VehicleRunner:
    af = load_airframe("paper")
    vehicle = Vehicle(af, make_param_table(af, lockstep=True))
    addresses = LinkAddresses(("127.0.0.1", 0), gcs_sock.getsockname(), ("127.0.0.1", 0), peer_sock.getsockname())
    return runner_cls(vehicle, 1, addresses, lockstep=True)


def _run(runner: VehicleRunner, peer: Peer) -> None:
    peer.start()
    try:
        asyncio.run(runner.run(duration_s=RUN_S))
    finally:
        peer.stop.set()
        peer.join(2.0)


@pytest.fixture
def sockets():
    peer_sock, gcs_sock = _udp(), _udp()
    yield peer_sock, gcs_sock
    peer_sock.close()
    gcs_sock.close()


def test_the_other_link_is_served_while_lockstep_ticks_wait_for_their_replies(sockets):
    peer_sock, gcs_sock = sockets
    runner = _runner(VehicleRunner, peer_sock, gcs_sock)
    peer = Peer(peer_sock)
    codec = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    acks: list = []
    parser = mavlink.MAVLink(None)

    def ground_station() -> None:  # asks once the peer drives the ticks; reads the vehicle's answers
        deadline = time.monotonic() + 10.0
        while peer.ticks < 10 and time.monotonic() < deadline:
            time.sleep(0.001)
        request = codec.command_long_encode(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
        gcs_sock.sendto(request.pack(codec), ("127.0.0.1", runner.bound["gcs"][1]))
        while not peer.stop.is_set():
            try:
                data, _ = gcs_sock.recvfrom(65536)
            except TimeoutError:
                continue
            acks.extend((peer.ticks, m) for m in parser.parse_buffer(data) or []
                        if m.get_type() in ("COMMAND_ACK", "AUTOPILOT_VERSION"))

    gcs = threading.Thread(target=ground_station, daemon=True)
    gcs.start()
    _run(runner, peer)
    gcs.join(2.0)
    answered = {m.get_type(): ticks for ticks, m in acks}
    assert set(answered) == {"COMMAND_ACK", "AUTOPILOT_VERSION"}
    assert answered["COMMAND_ACK"] < peer.ticks  # while the ticks went on, not once the run had ended


def test_a_datagram_whose_handling_raises_is_logged_and_every_tick_runs(sockets, caplog):
    peer_sock, gcs_sock = sockets
    runner = _runner(FaultyRunner, peer_sock, gcs_sock)
    peer = Peer(peer_sock, boom_every=5)
    with caplog.at_level(logging.ERROR, logger="sitl.runner"):
        _run(runner, peer)
    assert runner.vehicle.t_s == pytest.approx(RUN_S)  # every tick ran
    failures = [r for r in caplog.records if r.getMessage() == "receive on offboard failed"]
    booms = peer.ticks // peer.boom_every
    assert booms - 1 <= len(failures) <= booms  # each BOOM logged once (the last may come after the run ended)
    assert runner.core.lockstep.resends == 0  # and no tick waited for a lost reply
