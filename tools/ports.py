"""Free vehicle instances for tools that start their own vehicles."""

from __future__ import annotations

import socket


def instance_ports(n: int) -> tuple[int, int, int, int]:
    """The UDP ports of vehicle instance ``n``: GCS bind and destination, offboard bind and destination."""
    return 18570 + n, 14550 + n, 14580 + n, 14540 + n


def ports_free(n: int) -> bool:
    """True when every port of instance ``n`` can be bound on loopback now."""
    for port in instance_ports(n):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                return False
    return True


def free_instance(lo: int, hi: int) -> int:
    """The first instance in ``[lo, hi)`` whose ports are free.

    The "+N on every port" scheme makes instance N stream its offboard link to 14540 + N, which is both the
    offboard bind port of instance N - 40 and where instance N - 10 streams its GCS link: keep concurrently
    running instances fewer than 10 apart (or use ``hi - lo <= 10``) when they all stream.
    """
    for n in range(lo, hi):
        if ports_free(n):
            return n
    raise RuntimeError(f"no free vehicle instance in {lo}..{hi - 1} (other vehicles running?)")
