"""UDP ports for programs that start vehicles of their own (tests, tools, :mod:`sitl.testing`): one allocator
that HOLDS what it hands out.

A vehicle started with explicit addresses binds its two links on port 0 (the operating system picks a free
port; the vehicle logs it) and streams to two *remote* ports where its clients will listen. Those remote ports
come from here: :func:`hold_port` binds a UDP socket (port 0: a free ephemeral port) and keeps it bound until
:meth:`HeldPort.release`, which its owner calls right before the client that binds the port starts. No other
program can take the port between the choice and the client's bind, so any number of vehicles and their
clients run side by side, however they were started. (PX4's fixed per-instance ports, for the few who run
vehicles by instance number, are :meth:`sitl.runner.LinkAddresses.for_instance`.)
"""

from __future__ import annotations

import socket

Addr = tuple[str, int]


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
