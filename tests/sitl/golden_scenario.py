"""A scripted lockstep flight of the whole vehicle in one process: every datagram it sends, and its states.

This is a regression check of refactors against the code that recorded it, NOT a correctness oracle: it says
"the vehicle still sends exactly these bytes and flies exactly these states", right or wrong.

The script (simulated time; one tick = 4 ms; wall time follows simulated time):

* 0-0.4 s, no lockstep peer yet (the vehicle paces in 4 ms batches): a ground station on the GCS link says
  hello, lists the parameters, asks for AUTOPILOT_VERSION / PROTOCOL_VERSION / HOME_POSITION and an unknown
  message, the missions of every type, FTP, PING and TIMESYNC, sets and reads parameters (also refused ones),
  changes a stream rate, and sends garbage, truncated and unknown frames and a command for another system.
* from 0.4 s an offboard peer drives the clock (SET_MESSAGE_INTERVAL(TIMESYNC, 4000 us); a TIMESYNC reply per
  tick, after its setpoints in the same datagram). It turns the SIM_* noise on; the ground station arms
  (and resends the arm command with a confirmation), takes off, repositions; the peer streams position,
  attitude and actuator setpoints (bad ones among them), switches to OFFBOARD, stops (offboard loss ->
  Hold); then SET_MODE Land, RTL, Land and a forced disarm.

:func:`run` takes a *driver*, the thin adapter to the vehicle code under test (:class:`Driver`); the one for
this tree is :func:`current_driver`. The expected output lives in ``golden_lockstep.json.gz`` beside this file:
per tick a digest of every datagram sent and, every 5th tick, the plant state. Re-record it (after a change
that is meant to change the wire or the flight, saying why in the commit message) with::

    PYTHONPATH=. python tests/sitl/golden_scenario.py --record
"""

from __future__ import annotations

import argparse
import gzip
import hashlib
import json
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from pymavlink.dialects.v20 import common as mavlink

EXPECTED = Path(__file__).with_name("golden_lockstep.json.gz")
AIRFRAMES = ("paper", "realistic")
SYSID = 1
GCS_ADDR = ("127.0.0.1", 14550)
PEER_ADDR = ("127.0.0.1", 14540)
DESTS = {"gcs": GCS_ADDR, "offboard": PEER_ADDR}
TICK_S = 0.004
REGISTER_T_S = 0.4
END_T_S = 11.0
STATE_EVERY = 5

Addr = tuple[str, int]


class Driver(Protocol):
    """What the scenario needs from the vehicle code (everything in simulated time; wall = simulated)."""

    def t_s(self) -> float:
        """The vehicle's simulated time (s)."""

    def start(self) -> None:
        """The t = 0 telemetry (what the runner sends before its loop)."""

    def receive(self, link: str, addr: Addr, data: bytes) -> None:
        """A datagram from ``addr`` on ``link``, as the UDP edge hands it over."""

    def request_tick(self) -> float:
        """Lockstep: queue this tick's TIMESYNC request; the simulated time the tick advances to."""

    def advance_to(self, t_s: float, lockstep: bool) -> None:
        """Step to ``t_s``; lockstep ticks leave their telemetry queued for the next request."""

    def take_datagrams(self) -> list[tuple[str, Addr, bytes]]:
        """Everything sent since the last call: (link, destination, datagram)."""

    def state(self) -> list[float]:
        """The plant's rigid-body state (13) and rotor speeds (4)."""


@dataclass
class Recording:
    """What one airframe's run produced."""

    datagrams: list[tuple[int, str, Addr, bytes]] = field(default_factory=list)  # (tick, link, dest, data)
    states: list[tuple[int, float, list[float]]] = field(default_factory=list)  # (tick, t_s, state)

    def digests(self) -> list[str]:
        """Per tick with output: 'tick:sha256' of its datagrams (link, destination and bytes, in order)."""
        per_tick: dict[int, hashlib._Hash] = {}
        for tick, link, dest, data in self.datagrams:
            h = per_tick.setdefault(tick, hashlib.sha256())
            h.update(f"{link} {dest[0]}:{dest[1]} {len(data)}|".encode() + data)
        return [f"{tick}:{h.hexdigest()[:20]}" for tick, h in per_tick.items()]


class _Client:
    """A MAVLink client's sender (its own sequence numbers)."""

    def __init__(self, sysid: int, compid: int) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)

    def pack(self, *msgs: mavlink.MAVLink_message) -> bytes:
        out = b""
        for m in msgs:
            out += m.pack(self.mav)
            self.mav.seq = (self.mav.seq + 1) % 256
        return out

    def command(self, cmd: int, *params: float, confirmation: int = 0, target: int = SYSID) -> bytes:
        p = list(params) + [math.nan] * (7 - len(params))
        return self.pack(self.mav.command_long_encode(target, 1, cmd, confirmation, *p))

    def param_set(self, name: str, value: float, ptype: int = 9) -> bytes:
        return self.pack(self.mav.param_set_encode(SYSID, 1, name.encode(), value, ptype))


def _ftp(opcode: int, seq: int) -> list[int]:
    req = [0] * 251
    req[0], req[1], req[3] = seq & 0xFF, seq >> 8, opcode
    return req


def _gcs_script(g: _Client) -> dict[int, list[bytes]]:
    """Batch index (4 ms each, before the peer registers) -> datagrams the ground station sends then."""
    m = g.mav
    hb = g.pack(m.heartbeat_encode(6, 8, 0, 0, 0, 3))
    unknown = bytearray(hb)
    unknown[7:10] = (40000).to_bytes(3, "little")
    return {
        2: [hb, g.pack(m.param_request_list_encode(SYSID, 1))],
        5: [g.command(512, 148), g.command(519, 1), g.command(520, 1), g.command(512, 242), g.command(512, 435)],
        8: [g.pack(m.mission_request_list_encode(SYSID, 1, t)) for t in (0, 1, 2)]
           + [g.pack(m.mission_count_encode(SYSID, 1, 2, 0)), g.pack(m.mission_count_encode(SYSID, 1, 0, 1)),
              g.pack(m.mission_clear_all_encode(SYSID, 1, 2))],
        11: [g.pack(m.file_transfer_protocol_encode(0, SYSID, 1, _ftp(4, 7))),
             g.pack(m.file_transfer_protocol_encode(0, SYSID, 1, _ftp(1, 8))),
             g.pack(m.ping_encode(123, 9, 0, 0)), g.pack(m.timesync_encode(0, 555))],
        14: [b"\x00\xff garbage \xfd\x01", hb[:7], bytes(unknown), hb + hb[:-3],
             g.command(400, 1, target=42), g.command(400, math.nan), g.command(176, math.nan, 6, 0)],
        20: [g.param_set("MIS_TAKEOFF_ALT", 3.0), g.param_set("MIS_TAKEOFF_ALT", 7.0, ptype=6),
             g.param_set("NO_SUCH_PARAM", 1.0), g.param_set("COM_OF_LOSS_T", -5.0),
             g.pack(m.param_request_read_encode(SYSID, 1, b"SYS_AUTOSTART", -1)),
             g.pack(m.param_request_read_encode(SYSID, 1, b"", 3)),
             g.pack(m.param_request_read_encode(SYSID, 1, b"", 9999))],
        30: [g.command(511, 30, 100_000), g.command(510, 30), g.command(510, 24), g.command(511, 9999, 1000),
             g.command(511, 111, 4000), g.command(31000)],
        60: [g.command(511, 32, 0), g.command(511, 74, -1)],
    }


def _timesync_requests(data: bytes, parser: mavlink.MAVLink) -> list[int]:
    return [msg.ts1 for msg in parser.parse_buffer(data) or []
            if msg.get_type() == "TIMESYNC" and msg.tc1 == 0]


def run(make_driver: Callable[[str], Driver], airframe: str) -> Recording:
    """The scenario on ``airframe``; ``make_driver(airframe)`` builds the vehicle under test."""
    d = make_driver(airframe)
    rec = Recording()
    tick = 0

    def collect() -> list[bytes]:
        out = []
        for link, dest, data in d.take_datagrams():
            rec.datagrams.append((tick, link, dest, data))
            if link == "offboard" and dest == PEER_ADDR:
                out.append(data)
        return out

    gcs = _Client(255, 190)
    peer = _Client(SYSID, 191)
    script = _gcs_script(gcs)
    d.start()
    collect()
    # ---- before a peer registers: 4 ms batches in "real time"
    while d.t_s() < REGISTER_T_S - 1e-9:
        for data in script.get(tick, []):
            d.receive("gcs", GCS_ADDR, data)
            collect()
        d.advance_to(d.t_s() + TICK_S, lockstep=False)
        collect()
        tick += 1
        if tick % STATE_EVERY == 0:
            rec.states.append((tick, d.t_s(), d.state()))
    d.receive("offboard", PEER_ADDR, peer.command(511, 111, 4000))
    collect()
    # ---- lockstep: one tick per TIMESYNC reply
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    pm = peer.mav
    gm = gcs.mav
    while d.t_s() < END_T_S - 1e-9:
        target = d.request_tick()
        requests = [ts for data in collect() for ts in _timesync_requests(data, parser)]
        t = d.t_s()
        k = tick
        gcs_out: list[bytes] = []
        peer_cmds: list[bytes] = []
        setpoints: list[mavlink.MAVLink_message] = []
        if abs(t - 0.5) < 1e-6:
            peer_cmds += [peer.param_set("SIM_POS_NOISE", 0.0004), peer.param_set("SIM_ATT_NOISE", 0.0001),
                          peer.param_set("SIM_VEL_NOISE", 0.0009), peer.param_set("SIM_GYR_NOISE", 0.0001),
                          peer.param_set("SIM_ACC_NOISE", 0.01)]
        if abs(t - 0.6) < 1e-6:
            gcs_out += [gcs.command(400, 1)]
        if abs(t - 0.62) < 1e-6:
            gcs_out += [gcs.command(400, 1, confirmation=1), gcs.command(22)]
        if abs(t - 4.0) < 1e-6:
            lat = 47.397742 + math.degrees(1.0 / 6378137.0)
            gcs_out += [gcs.pack(gm.command_int_encode(SYSID, 1, 6, 192, 0, 0, -1, 0, 0, math.nan,
                                                       int(lat * 1e7), int(8.545594 * 1e7), 3.5))]
        if 5.0 <= t < 7.5:
            if t < 6.0 or t >= 6.8:
                frame = 6 if k % 13 == 5 else 1
                x = math.nan if k % 17 == 3 else 1.0 + 0.3 * math.sin(t)
                setpoints.append(pm.set_position_target_local_ned_encode(int(t * 1e3), SYSID, 1, frame, 2552, x,
                                                                         0.5, -3.0, 0, 0, 0, 0, 0, 0, 0.2, 0))
            elif t < 6.5:
                thrust = 1.5 if k % 11 == 2 else 0.45
                setpoints.append(pm.set_attitude_target_encode(int(t * 1e3), SYSID, 1, 0x07,
                                                               [0.9998, 0.02 * math.sin(3 * t), 0.0, 0.0],
                                                               0, 0, 0, thrust))
            else:
                controls = [0.01 * math.sin(5 * t), 0.0, 0.0, 0.41, 0, 0, 0, 0]
                if k % 7 == 4:
                    controls[0] = math.inf
                setpoints.append(pm.set_actuator_control_target_encode(int(t * 1e6), 0, SYSID, 1, controls))
        if abs(t - 5.1) < 1e-6:
            peer_cmds += [peer.command(176, 1, 6, 0)]
        if abs(t - 9.0) < 1e-6:
            gcs_out += [gcs.pack(gm.set_mode_encode(SYSID, 1, 0x06040000))]
        if abs(t - 9.3) < 1e-6:
            gcs_out += [gcs.param_set("RTL_RETURN_ALT", 4.0), gcs.command(20)]
        if abs(t - 10.0) < 1e-6:
            gcs_out += [gcs.command(21)]
        if abs(t - 10.6) < 1e-6:
            gcs_out += [gcs.command(400, 0), gcs.command(400, 0, 21196)]
        if k % 250 == 7:
            gcs_out += [gcs.pack(gm.heartbeat_encode(6, 8, 0, 0, 0, 3))]
        for data in gcs_out:
            d.receive("gcs", GCS_ADDR, data)
        for data in peer_cmds:
            d.receive("offboard", PEER_ADDR, data)
        replies = [pm.timesync_encode(ts + 1, ts) for ts in requests]
        d.receive("offboard", PEER_ADDR, peer.pack(*setpoints, *replies))
        collect()
        d.advance_to(target, lockstep=True)
        tick += 1
        if tick % STATE_EVERY == 0:
            rec.states.append((tick, d.t_s(), d.state()))
    d.request_tick()
    collect()
    return rec


# ---------------------------------------------------------------------------------------------- this tree
def current_driver(airframe: str) -> Driver:
    """The driver for the vehicle code in this tree."""
    from sitl.airframe import load_airframe
    from sitl.core import VehicleCore
    from sitl.mav.lockstep import WaitKind
    from sitl.vehicle import Vehicle
    from sitl.vehicle_params import make_param_table

    class _Current:
        def __init__(self) -> None:
            af = load_airframe(airframe)
            params = make_param_table(af, sysid=SYSID, seed=3, lockstep=True)
            self.vehicle = Vehicle(af, params)
            params.on_change = self.vehicle.on_param_change
            self.core = VehicleCore(self.vehicle, SYSID, DESTS, lockstep=True, wall=lambda: self.vehicle.t_s)
            self.sent: list[tuple[str, Addr, bytes]] = []

        def t_s(self) -> float:
            return self.vehicle.t_s

        def start(self) -> None:
            self.core.start()

        def receive(self, link: str, addr: Addr, data: bytes) -> None:
            self.core.receive(link, addr, data)
            self.sent += self.core.datagrams()  # as the runner does: a datagram's answers leave at once

        def request_tick(self) -> float:
            target = self.core.request_tick()
            assert target is not None, "no lockstep peer"
            return target

        def advance_to(self, t_s: float, lockstep: bool) -> None:
            if lockstep:
                assert self.core.lockstep.next_wait(t_s).kind is WaitKind.ADVANCE, "tick not granted by the reply"
                self.core.lockstep.advanced(t_s)
            self.core.advance_to(t_s)

        def take_datagrams(self) -> list[tuple[str, Addr, bytes]]:
            out, self.sent = self.sent + self.core.datagrams(), []
            return out

        def state(self) -> list[float]:
            p = self.vehicle.plant
            return [*p.x, *p.rotor_speed_rad_s]

    return _Current()


# ---------------------------------------------------------------------------------------------- files
def summary(rec: Recording) -> dict:
    """The stored form of a recording: digests per tick, states every STATE_EVERY ticks (float hex)."""
    return {"datagrams": len(rec.datagrams), "bytes": sum(len(d) for *_, d in rec.datagrams),
            "digests": rec.digests(),
            "states": [[tick, t.hex(), [v.hex() for v in s]] for tick, t, s in rec.states]}


def load_expected(path: Path = EXPECTED) -> dict[str, dict]:
    with gzip.open(path, "rt", encoding="utf-8") as f:
        return json.load(f)


def max_state_difference(a: dict, b: dict) -> float:
    """Largest absolute difference between the two summaries' recorded states (inf if their ticks differ)."""
    if [s[0] for s in a["states"]] != [s[0] for s in b["states"]]:
        return math.inf
    return max((abs(float.fromhex(x) - float.fromhex(y)) for sa, sb in zip(a["states"], b["states"], strict=True)
                for x, y in zip(sa[2], sb[2], strict=True)), default=0.0)


def record(make_driver: Callable[[str], Driver], path: Path) -> dict[str, dict]:
    """Run every airframe and write the summaries to ``path``."""
    out = {af: summary(run(make_driver, af)) for af in AIRFRAMES}
    with gzip.open(path, "wt", encoding="utf-8") as f:
        json.dump(out, f)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--record", action="store_true", help=f"re-record {EXPECTED.name} with this tree's code")
    args = ap.parse_args(argv)
    if args.record:
        out = record(current_driver, EXPECTED)
        for af, s in out.items():
            print(f"{af}: {s['datagrams']} datagrams, {s['bytes']} bytes, {len(s['digests'])} ticks with output")
        return 0
    expected = load_expected()
    for af in AIRFRAMES:
        got = summary(run(current_driver, af))
        same = got["digests"] == expected[af]["digests"]
        print(f"{af}: datagrams {'identical' if same else 'DIFFER'}; max state difference "
              f"{max_state_difference(got, expected[af]):.3g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
