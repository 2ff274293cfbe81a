"""Fuzzing the vehicle's two links (the sans-IO core, as the UDP runner drives it; the same bytes a socket
delivers): random bytes, truncated frames, bad CRCs, MAVLink 1 frames, every message id of the dialect with
hostile field values and targets, floods, bit flips (tests/fuzz_inputs.py).

Whatever arrives: no handler raises (not even a caught exception is counted), the heartbeat goes on on both
links at 1 Hz, parameters and plans are unchanged, nothing arms, changes mode or moves, and memory stays flat.
A deep run: ``QUAD_FUZZ_INPUTS=100000 python -m pytest tests/sitl/test_fuzz_vehicle.py``.
"""

from __future__ import annotations

import math
import tracemalloc

from fuzz_inputs import HostileInput, fuzz_inputs
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from sitl.airframe import load_airframe
from sitl.core import VehicleCore
from sitl.vehicle import Vehicle, VehicleConfig
from sitl.vehicle_params import make_param_table

GCS_DEST, OFFBOARD_DEST = ("127.0.0.1", 14550), ("127.0.0.1", 14540)
#: the hostile senders' addresses (a bounded set: a flood from ever-new addresses is the peer table's test)
SENDERS = tuple((f"10.0.0.{i + 1}", 40000 + i) for i in range(16))


class Wall:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _vehicle(wall: Wall) -> VehicleCore:
    af = load_airframe("paper")
    params = make_param_table(af, seed=0)
    v = Vehicle(af, params, VehicleConfig(seed=0))
    params.on_change = v.on_param_change
    return VehicleCore(v, 1, {"gcs": GCS_DEST, "offboard": OFFBOARD_DEST}, lockstep=False, wall=wall)


def _state(core: VehicleCore) -> tuple:
    v = core.vehicle
    return v.armed, v.mode, v.landed_state


def _plan_counts(core: VehicleCore) -> list[int]:
    """What a clean ground station reads back of the mission, fence and rally plans (MISSION_COUNT each)."""
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    parser = mavlink.MAVLink(None)
    counts = []
    for mission_type in (0, 1, 2):
        core.datagrams()
        core.receive("gcs", ("127.0.0.1", 14999), gcs.mission_request_list_encode(1, 1, mission_type).pack(gcs))
        replies = [m for _, _, d in core.datagrams() for m in parser.parse_buffer(d) or []]
        counts += [m.count for m in replies if m.get_type() == "MISSION_COUNT" and m.mission_type == mission_type]
    return counts


def _heartbeat_gaps(times: list[float]) -> float:
    return max((b - a for a, b in zip(times, times[1:], strict=False)), default=math.inf)


def test_hostile_input_on_both_links_changes_nothing_and_the_heartbeat_goes_on() -> None:
    wall = Wall()
    core = _vehicle(wall)
    core.start()
    params_before = dict(core.vehicle.params.values)
    state_before = _state(core)
    plans_before = _plan_counts(core)
    assert plans_before == [0, 0, 0]
    received_before = {name: link.stats.datagrams_in for name, link in core.server.links.items()}
    parsers = {"gcs": mavlink.MAVLink(None), "offboard": mavlink.MAVLink(None)}
    heartbeats: dict[str, list[float]] = {"gcs": [], "offboard": []}
    gen = HostileInput(seed=1234, our_sysid=1)
    n = fuzz_inputs()
    warm = n // 5
    peak_pos_m = 0.0
    for i in range(n):
        if i == warm:
            tracemalloc.start()
            mem0 = tracemalloc.get_traced_memory()[0]
        for link in ("gcs", "offboard"):
            _, data = gen.datagram()
            core.receive(link, SENDERS[i % len(SENDERS)], data)
        wall.t += 0.002
        core.advance_to(core.vehicle.t_s + 0.002)  # the vehicle flies on (on the ground) between datagrams
        core.heartbeat_floor()
        for link, addr, d in core.datagrams():
            if addr in (GCS_DEST, OFFBOARD_DEST):  # its own streams (replies to the senders are theirs)
                for m in parsers[link].parse_buffer(d) or []:
                    if m.get_type() == "HEARTBEAT":
                        heartbeats[link].append(core.vehicle.t_s)
        x = core.vehicle.plant.x
        peak_pos_m = max(peak_pos_m, abs(x[0]), abs(x[1]), abs(x[2]))
    grown = tracemalloc.get_traced_memory()[0] - mem0
    tracemalloc.stop()

    stats = {name: link.stats for name, link in core.server.links.items()}
    assert all(s.handler_errors == 0 for s in stats.values()), stats
    assert all(s.datagrams_in == received_before[name] + n for name, s in stats.items())
    assert sum(gen.counts.values()) == 2 * n and min(gen.counts.values()) > 0, gen.counts
    for link in ("gcs", "offboard"):
        assert len(heartbeats[link]) >= int(core.vehicle.t_s) - 1, (link, len(heartbeats[link]), core.vehicle.t_s)
        assert _heartbeat_gaps(heartbeats[link]) <= 1.05, link
    assert dict(core.vehicle.params.values) == params_before
    assert _state(core) == state_before
    assert _plan_counts(core) == plans_before
    assert peak_pos_m < 1e-3  # it never moved off its spot on the ground
    assert grown < 2_000_000, f"memory grew by {grown} bytes over {n - warm} inputs per link"


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.lists(st.binary(max_size=400), min_size=1, max_size=8),
       splice=st.integers(min_value=0, max_value=2**31))  # fmt: skip
def test_any_bytes_before_or_inside_a_valid_command_never_raise(data: list[bytes], splice: int) -> None:
    """Hypothesis draws datagrams of arbitrary bytes, some with a valid frame spliced in at a random point: the
    server never counts a handler error, and a valid frame that survives whole after the noise still acts."""
    wall = Wall()
    core = _vehicle(wall)
    core.start()
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    frame = gcs.param_request_read_encode(1, 1, b"MPC_XY_VEL_MAX", -1).pack(gcs)
    for k, blob in enumerate(data):
        cut = splice % (len(blob) + 1)
        payload = blob[:cut] + frame + blob[cut:] if k % 2 else blob
        core.receive("gcs", SENDERS[0], payload)
    assert core.server.links["gcs"].stats.handler_errors == 0
    core.datagrams()
    core.receive("gcs", SENDERS[1], frame)  # a clean request on a fresh peer is answered
    parser = mavlink.MAVLink(None)
    replies = [m for _, _, d in core.datagrams() for m in parser.parse_buffer(d) or []]
    assert any(m.get_type() == "PARAM_VALUE" and m.param_id == "MPC_XY_VEL_MAX" for m in replies)


def test_a_flood_from_ever_new_addresses_neither_grows_the_peers_nor_multiplies_the_telemetry() -> None:
    """5000 heartbeats, each from a new (spoofed) address: the vehicle keeps at most MAX_PEERS peers per link,
    streams to at most that many destinations, and still answers the ground station that keeps talking."""
    from sitl.mav.links import MAX_PEERS

    wall = Wall()
    core = _vehicle(wall)
    core.start()
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    heartbeat = gcs.heartbeat_encode(6, 8, 0, 0, 4).pack(gcs)
    qgc = ("127.0.0.1", 14999)
    for i in range(5000):
        core.receive("gcs", (f"10.{i // 65536}.{i // 256 % 256}.{i % 256}", 50000), heartbeat)
        if i % 50 == 0:
            core.receive("gcs", qgc, heartbeat)  # the real ground station's 1 Hz heartbeat, among the flood
            wall.t += 0.02
            core.advance_to(core.vehicle.t_s + 0.004)
    link = core.server.links["gcs"]
    assert len(link.peers) <= MAX_PEERS and len(link.destinations) <= MAX_PEERS + 1
    assert link.stats.peers_replaced >= 5000 - MAX_PEERS
    core.datagrams()
    core.receive("gcs", qgc, gcs.param_request_read_encode(1, 1, b"SYS_AUTOSTART", -1).pack(gcs))
    parser = mavlink.MAVLink(None)
    replies = [m for _, a, d in core.datagrams() if a == qgc for m in parser.parse_buffer(d) or []]
    assert any(m.get_type() == "PARAM_VALUE" for m in replies)
