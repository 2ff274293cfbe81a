"""Many vehicles at once: PX4's port layout (docs/mavlink.md "Links and ports"), one ground station for all,
explicit addresses, and offboards on a shared port that each fly their own vehicle (issue 19)."""

from __future__ import annotations

import asyncio
import contextlib
import socket
import time
from concurrent.futures import ThreadPoolExecutor

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl.cli import _addresses as cli_addresses
from sitl.cli import build_parser
from sitl.ports import HeldPort, LinkAddresses
from sitl.testing import start

pytestmark = pytest.mark.integration

#: PX4's px4-rc.mavlink for instance N: (GCS bind, GCS remote, API bind, API remote)
PX4_TABLE = {0: (18570, 14550, 14580, 14540), 1: (18571, 14550, 14581, 14541), 9: (18579, 14550, 14589, 14549),
             10: (18580, 14550, 14590, 14549), 15: (18585, 14550, 14595, 14549), 42: (18612, 14550, 14622, 14549)}


@pytest.mark.parametrize("n", sorted(PX4_TABLE))
def test_px4_port_layout(n):
    a = LinkAddresses.for_instance(n)
    assert (a.gcs_bind[1], a.gcs_remote[1], a.api_bind[1], a.api_remote[1]) == PX4_TABLE[n]


def test_explicit_addresses_replace_each_default_alone():
    args = build_parser().parse_args(["--instance", "3", "--api-bind", ":0", "--gcs-remote", "10.0.0.7:14999",
                                      "--host", "127.0.0.2"])
    a = cli_addresses(args)
    assert a == LinkAddresses(("127.0.0.2", 18573), ("10.0.0.7", 14999), ("127.0.0.2", 0), ("127.0.0.2", 14543))
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--api-bind", "host:70000"])


def _held_default_ports(n_vehicles: int) -> list[HeldPort]:
    """Hold every default port of instances 0..n-1 (and 14550) to prove they are free; fails clearly if not."""
    ports = {14550}
    for n in range(n_vehicles):
        a = LinkAddresses.for_instance(n)
        ports |= {a.gcs_bind[1], a.api_bind[1], a.api_remote[1]}
    held = []
    try:
        for p in sorted(ports):
            held.append(HeldPort("127.0.0.1", p))
    except OSError as exc:
        for h in held:
            h.release()
        pytest.fail(f"PX4's default ports must be free for this test (another vehicle or ground station?): {exc}")
    return held


def _drain(sock: socket.socket) -> None:
    sock.setblocking(False)
    with contextlib.suppress(BlockingIOError):
        while True:
            sock.recv(65536)
    sock.setblocking(True)


def _recv_all(sock: socket.socket, parser: mavlink.MAVLink, seconds: float, until=None):
    """(message, source address) of everything received within ``seconds`` (or until ``until(out)``)."""
    out: list = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and not (until and until(out)):
        sock.settimeout(max(0.01, deadline - time.monotonic()))
        try:
            data, addr = sock.recvfrom(65536)
        except TimeoutError:
            break
        out.extend((m, addr) for m in parser.parse_buffer(data) or [] if not isinstance(m, mavlink.MAVLink_bad_data))
    return out


def test_ten_vehicles_on_px4_default_ports_one_ground_station_and_mavsdk_per_instance(tmp_path):
    """Acceptance of issue 15: instances 0..9 on their default ports; one ground station on 14550 sees ten system
    ids, commands one by system id (sent to every vehicle) and only that one arms; MAVSDK on 14540+N reaches the
    vehicle of system id N+1."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

    held = _held_default_ports(10)
    for h in held:
        h.release()
    vehicles = []
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        gcs.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)  # ten vehicles' GCS streams
        gcs.bind(("127.0.0.1", 14550))
        with ThreadPoolExecutor(10) as pool:  # started side by side
            futures = [pool.submit(start, instance=n, log_path=tmp_path / f"v{n}.log", startup_timeout_s=60)
                       for n in range(10)]
            vehicles = [f.result() for f in futures]
        _drain(gcs)  # what arrived while they started
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        codec = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        where: dict[int, tuple] = {}
        def all_ten(out: list) -> bool:
            return len({m.get_srcSystem() for m, _ in out if m.get_type() == "HEARTBEAT"}) == 10

        for m, addr in _recv_all(gcs, parser, 10.0, all_ten):
            if m.get_type() == "HEARTBEAT":
                where[m.get_srcSystem()] = addr
        assert sorted(where) == list(range(1, 11))
        assert all(where[n + 1] == ("127.0.0.1", 18570 + n) for n in range(10))  # each from its own GCS port
        target = 4
        cmd = codec.command_long_encode(target, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(codec)  # arm
        for addr in where.values():  # to every vehicle: only the addressed one may act
            gcs.sendto(cmd, addr)
        acks, armed = {}, {}  # the ACKs, and each vehicle's heartbeats after the target's ACK

        def settled(out: list) -> bool:
            for m, _ in out[settled.seen:]:
                if m.get_type() == "COMMAND_ACK" and m.command == 400:
                    acks[m.get_srcSystem()] = m.result
                elif m.get_type() == "HEARTBEAT" and acks:
                    armed[m.get_srcSystem()] = bool(m.base_mode & 128)
            settled.seen = len(out)
            return len(armed) == 10

        settled.seen = 0
        _recv_all(gcs, parser, 15.0, settled)
        for m, _ in _recv_all(gcs, parser, 1.5):  # any late ACK from another vehicle
            if m.get_type() == "COMMAND_ACK":
                acks[m.get_srcSystem()] = m.result
        assert acks == {target: 0}
        assert sorted(armed) == list(range(1, 11))
        assert [s for s, a in armed.items() if a] == [target]

        async def sysid_on(port: int) -> int:
            async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
                await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
                drone = await sdk.first_autopilot(timeout_s=10)
                assert drone is not None, f"MAVSDK on {port}: no autopilot"
                return await drone.get_system_id()

        async def all_ports() -> list[int]:
            return list(await asyncio.gather(*(sysid_on(14540 + n) for n in range(10))))

        assert asyncio.run(asyncio.wait_for(all_ports(), 60)) == [n + 1 for n in range(10)]
    finally:
        gcs.close()
        for v in vehicles:
            v.stop()


def test_two_vehicles_on_one_shared_port_each_offboard_flies_its_own(tmp_path):
    """Issue 19's second acceptance test, as PX4 instances from 10 on share 14549: two lockstep vehicles stream
    their API links to ONE port. Offboard A listens there (``--sysid 1``) and hears both; offboard B speaks to
    its vehicle first (``udpout`` to its bound port, ``--sysid 2``), so vehicle B streams to it too. Each flies
    its own vehicle (its ground truth tracks the circle), and A reports B's vehicle as a stranger."""
    import json
    import subprocess
    import sys

    with HeldPort() as shared:
        a = start(lockstep=True, sysid=1, api_remote=shared.addr, log_path=tmp_path / "va.log")
        b = start(lockstep=True, sysid=2, api_remote=shared.addr, log_path=tmp_path / "vb.log")
    try:
        procs = {}
        for name, connect, sysid in (("a", f"udpin://127.0.0.1:{shared.port}", 1),
                                     ("b", f"udpout:127.0.0.1:{b.api_bind[1]}", 2)):
            procs[name] = subprocess.Popen(
                [sys.executable, "-m", "offboard.cli", "--connect", connect, "--sysid", str(sysid), "--duration", "3",
                 "--report", str(tmp_path / f"{name}.json"), "--quiet"],
                stdout=subprocess.DEVNULL, stderr=(tmp_path / f"{name}.log").open("w"))
        codes = {name: p.wait(120) for name, p in procs.items()}
        logs = {name: (tmp_path / f"{name}.log").read_text()[-2000:] for name in procs}
        assert codes == {"a": 0, "b": 0}, logs
        reports = {name: json.loads((tmp_path / f"{name}.json").read_text()) for name in procs}
    finally:
        a.stop()
        b.stop()
    for name, sysid in (("a", 1), ("b", 2)):
        r = reports[name]
        assert r["link"]["binding"]["vehicle_sysid"] == sysid and r["link"]["binding"]["restarts"] == 0
        rmse = r["tracking_rmse"]
        assert rmse["x"] < 0.01 and rmse["y"] < 0.01 and rmse["z"] < 0.01, (name, rmse)  # docs/paper.md Table 2
    strangers = reports["a"]["link"]["binding"]["strangers"]
    assert [s["sysid"] for s in strangers] == [2] and strangers[0]["messages"] > 100
    assert reports["b"]["link"]["binding"]["strangers"] == []
