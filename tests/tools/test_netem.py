"""quad-netem: the impairment core's statistics against their definitions, and the relay over real UDP."""

from __future__ import annotations

import math
import random
import socket
import subprocess
import sys
import time

import pytest

from tools.netem import Impairment, NetemError, Shaper, running_relay


def _binomial_ok(k: int, n: int, p: float, z: float = 5.0) -> bool:
    """``k`` successes of ``n`` within ``z`` standard deviations of a Binomial(n, p)."""
    return abs(k - n * p) <= z * math.sqrt(n * p * (1 - p)) + 1


def test_loss_duplicate_reorder_rates_follow_their_probabilities() -> None:
    shaper = Shaper(Impairment(loss_pct=20, duplicate_pct=5, reorder_pct=3, delay_ms=10), random.Random(1))
    n = 20000
    delivered = sum(len(shaper.submit(i * 0.004, 100)) for i in range(n))
    st = shaper.stats
    assert _binomial_ok(st.lost, n, 0.20)
    kept = n - st.lost
    assert _binomial_ok(st.duplicated, kept, 0.05)
    assert _binomial_ok(st.reordered, kept, 0.03)
    assert delivered == kept + st.duplicated


def test_delay_and_jitter_stay_in_their_band_and_are_uniform() -> None:
    shaper = Shaper(Impairment(delay_ms=20, jitter_ms=10), random.Random(2))
    delays = [shaper.submit(t, 50)[0] - t for t in (i * 0.001 for i in range(5000))]
    assert min(delays) >= 0.010 - 1e-12 and max(delays) <= 0.030 + 1e-12
    mean = sum(delays) / len(delays)
    var = sum((d - mean) ** 2 for d in delays) / len(delays)
    assert abs(mean - 0.020) < 0.0005
    assert abs(var - (0.020 ** 2) / 12) < 0.1 * (0.020 ** 2) / 12  # uniform on [10, 30] ms: variance w^2/12


def test_reordered_datagrams_are_overtaken() -> None:
    shaper = Shaper(Impairment(reorder_pct=100, reorder_ms=10), random.Random(3))
    first = shaper.submit(0.0, 10)[0]
    shaper.impairment = Impairment()  # the next datagram is not held
    second = shaper.submit(0.002, 10)[0]
    assert second < first


def test_rate_cap_serialises_and_tail_drops() -> None:
    # 80 kbit/s: a 1000-byte datagram takes 0.1 s on the wire; the queue holds at most 0.25 s of waiting.
    shaper = Shaper(Impairment(rate_kbit=80, queue_ms=250), random.Random(4))
    times = [shaper.submit(0.0, 1000) for _ in range(6)]
    assert [round(t[0], 6) for t in times[:3]] == [0.1, 0.2, 0.3]
    assert times[3] == [] or times[3][0] == pytest.approx(0.4)
    assert shaper.stats.queue_dropped >= 1  # the ones that would have waited > 250 ms


def test_outage_windows_drop_everything_inside_them() -> None:
    imp = Impairment(outages_s=((1.0, 0.5),), outage_every_s=(10.0, 1.0))
    shaper = Shaper(imp, random.Random(5))
    got = {t: bool(shaper.submit(t, 10)) for t in (0.5, 1.0, 1.49, 1.5, 9.99, 10.0, 10.99, 11.0)}
    assert got == {0.5: True, 1.0: False, 1.49: False, 1.5: True, 9.99: True, 10.0: False, 10.99: False, 11.0: True}


@pytest.mark.parametrize("kwargs", [dict(loss_pct=101), dict(delay_ms=-1), dict(delay_ms=5, jitter_ms=6),
                                    dict(outages_s=((1.0, 0.0),)), dict(outage_every_s=(1.0, 2.0))])
def test_bad_settings_are_refused_with_a_reason(kwargs: dict) -> None:
    with pytest.raises(NetemError):
        Impairment(**kwargs)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_relay_forwards_both_ways_over_real_udp_with_loss() -> None:
    """A 'vehicle' socket sends to the relay, a 'client' socket receives and answers; 30 % loss each way."""
    bind_port, client_port = _free_udp_port(), _free_udp_port()
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for s in (vehicle, client):  # small datagrams cost ~1 kB of buffer each: room for all, read after sending
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    vehicle.bind(("127.0.0.1", 0))
    client.bind(("127.0.0.1", client_port))
    client.settimeout(0.2)
    vehicle.settimeout(0.2)
    n = 400
    with running_relay(("127.0.0.1", bind_port), ("127.0.0.1", client_port), Impairment(loss_pct=30, delay_ms=2),
                       seed=7) as relay:
        got = []
        for i in range(n):
            vehicle.sendto(b"down%d" % i, ("127.0.0.1", bind_port))
            time.sleep(0.0005)
        client.settimeout(1.0)  # until the relay has had a second without delivering anything
        while len(got) < n:
            try:
                data, addr = client.recvfrom(100)
            except TimeoutError:
                break
            got.append(data)
            client.sendto(b"up" + data, addr)  # reply to where the datagram came from: the relay
        replies = []
        vehicle.settimeout(1.0)
        while True:
            try:
                replies.append(vehicle.recvfrom(100)[0])
            except TimeoutError:
                break
        stats = relay.stats()
    vehicle.close()
    client.close()
    assert stats["down"]["received"] == n
    assert len(got) == stats["down"]["delivered"] and _binomial_ok(n - len(got), n, 0.3)
    assert all(r.startswith(b"updown") for r in replies)
    assert len(replies) == stats["up"]["delivered"] and _binomial_ok(len(got) - len(replies), len(got), 0.3)


def test_cli_refuses_bad_settings_and_a_taken_port() -> None:
    r = subprocess.run([sys.executable, "-m", "tools.netem", "--bind", "127.0.0.1:1", "--to", "127.0.0.1:2",
                        "--loss", "150"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "percentage" in r.stderr
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        r = subprocess.run([sys.executable, "-m", "tools.netem", "--bind", f"127.0.0.1:{port}", "--to",
                            "127.0.0.1:2", "--duration", "1"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 1 and "cannot bind" in r.stderr
