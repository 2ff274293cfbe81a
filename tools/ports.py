"""Vehicle instances for the tools and tests that start their own vehicles: ONE allocator, which holds the ports.

Instance N's UDP ports (PX4's scheme, sitl.cli): the GCS link binds 18570+N and streams to 14550+N, the
offboard link binds 14580+N and streams to 14540+N. :func:`reserve_instance` finds an instance whose four
ports can all be bound now and HOLDS them (bound sockets) in a :class:`Reservation`; its owner releases each
port just before the process that binds it starts (:meth:`Reservation.release`), so no other program can take
a port between the check and the bind. Instances whose ports coincide (N and N+10: N+10's offboard link
streams to 14550+N; N and N+40: 14580+N = 14540+(N+40)) are kept apart from those already reserved here.
"""

from __future__ import annotations

import socket
import threading
from collections.abc import Iterable

#: instances this far apart share a port (see the module docstring)
CLASHING_OFFSETS = (0, 10, 40)


def instance_ports(n: int) -> tuple[int, int, int, int]:
    """The UDP ports of vehicle instance ``n``: GCS bind and destination, offboard bind and destination."""
    return 18570 + n, 14550 + n, 14580 + n, 14540 + n


class Reservation:
    """The four ports of one instance, held (bound on loopback) by this process until released."""

    def __init__(self, instance: int, sockets: dict[int, socket.socket]) -> None:
        self.instance = instance
        self._sockets = sockets

    @property
    def held(self) -> tuple[int, ...]:
        """The ports still held."""
        return tuple(self._sockets)

    def release(self, *ports: int) -> None:
        """Hand ``ports`` (all if none given) back, right before the process that binds them starts."""
        for port in ports or tuple(self._sockets):
            s = self._sockets.pop(port, None)
            if s is not None:
                s.close()

    def __enter__(self) -> Reservation:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


_lock = threading.Lock()
_reserved: set[int] = set()  # instances reserved by this process (not forgotten: their vehicles may still run)


def _hold(port: int) -> socket.socket | None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", port))
    except OSError:
        s.close()
        return None
    return s


def reserve_instance(lo: int, hi: int, avoid: Iterable[int] = ()) -> Reservation:
    """The first instance in ``[lo, hi)`` whose four ports are free now and that shares no port with one reserved
    before by this process (or listed in ``avoid``), with its ports held.

    Raises:
        RuntimeError: no such instance (other vehicles running?).
    """
    with _lock:
        busy = _reserved | set(avoid)
        for n in range(lo, hi):
            if any(abs(n - m) in CLASHING_OFFSETS for m in busy):
                continue
            held: dict[int, socket.socket] = {}
            for port in instance_ports(n):
                s = _hold(port)
                if s is None:
                    break
                held[port] = s
            if len(held) == 4:
                _reserved.add(n)
                return Reservation(n, held)
            for s in held.values():
                s.close()
    raise RuntimeError(f"no free vehicle instance in {lo}..{hi - 1} (other vehicles running?)")


def forget(instance: int) -> None:
    """The vehicle of ``instance`` has stopped: its ports may be reserved again."""
    with _lock:
        _reserved.discard(instance)


def free_instance(lo: int, hi: int) -> int:
    """A free instance in ``[lo, hi)`` for a tool that starts its vehicle at once (the ports released now; the
    instance stays reserved against clashes until :func:`forget`)."""
    with reserve_instance(lo, hi) as res:
        return res.instance
