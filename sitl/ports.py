"""UDP ports for programs that start vehicles of their own (tests, tools, :mod:`sitl.testing`): one allocator
that HOLDS what it hands out.

A vehicle started with explicit addresses binds its two links on port 0 (the operating system picks a free
port; the vehicle logs it) and streams to two *remote* ports where its clients will listen. Those remote ports
come from here: :func:`hold_port` binds a UDP socket (port 0: a free ephemeral port) and keeps it bound until
:meth:`HeldPort.release`, which its owner calls right before the client that binds the port starts. No other
program can take the port between the choice and the client's bind, so any number of vehicles and their
clients run side by side, however they were started. (PX4's fixed per-instance ports, for the few who run
vehicles by instance number, are :meth:`LinkAddresses.for_instance`.)
"""

from __future__ import annotations

import socket
from dataclasses import dataclass

Addr = tuple[str, int]

#: PX4's ports (``px4-rc.mavlink``, docs/mavlink.md "Links and ports"): instance N adds N to the bind ports
GCS_BIND_BASE, GCS_REMOTE_PORT, API_BIND_BASE, API_REMOTE_BASE, API_REMOTE_SHARED = 18570, 14550, 14580, 14540, 14549


@dataclass(frozen=True)
class LinkAddresses:
    """Where each link of one vehicle binds and where it streams first (``(host, port)``; a bind port 0 lets
    the operating system choose one, which the runner logs once bound)."""

    gcs_bind: Addr
    gcs_remote: Addr
    api_bind: Addr
    api_remote: Addr

    @classmethod
    def for_instance(cls, instance: int, host: str = "127.0.0.1") -> LinkAddresses:
        """PX4's layout for instance N: the GCS link binds 18570+N and streams to 14550 (every instance: one
        ground station sees them all, by system id); the API (offboard) link binds 14580+N and streams to
        14540+N up to N = 9, to 14549 from N = 10 on."""
        api_remote = API_REMOTE_BASE + instance if instance <= 9 else API_REMOTE_SHARED
        return cls((host, GCS_BIND_BASE + instance), (host, GCS_REMOTE_PORT), (host, API_BIND_BASE + instance),
                   (host, api_remote))


class HeldPort:
    """A UDP port bound by this process until :meth:`release`.

    Args:
        host: the address to bind (loopback by default).
        port: the port (0: any free one).

    Raises:
        OSError: the port is in use.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        self._sock: socket.socket | None = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((host, port))
        except OSError:
            self._sock.close()
            raise
        self.host, self.port = self._sock.getsockname()[:2]

    @property
    def addr(self) -> Addr:
        """``(host, port)``."""
        return self.host, self.port

    @property
    def held(self) -> bool:
        """Still bound by this process."""
        return self._sock is not None

    def release(self) -> int:
        """Unbind (idempotent), for the program about to bind it; the port."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        return self.port

    def __enter__(self) -> HeldPort:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def __repr__(self) -> str:
        return f"HeldPort({self.host}:{self.port}{'' if self.held else ', released'})"


def hold_port(host: str = "127.0.0.1", port: int = 0) -> HeldPort:
    """A free UDP port on ``host`` (or exactly ``port``), held until released."""
    return HeldPort(host, port)
