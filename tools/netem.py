"""``quad-netem``: a UDP relay that impairs a MAVLink link, like Linux netem, in front of any client.

Put it between a vehicle and a client (QGroundControl, MAVSDK, MAVProxy, ``quad-offboard``)::

    quad-sitl                                             # streams its API link to 127.0.0.1:14540
    quad-netem --bind 127.0.0.1:14540 --to 127.0.0.1:14640 --loss 20 --delay 20 --jitter 10 --duplicate 1 --reorder 1
    quad-offboard --connect udpin://0.0.0.0:14640         # the client listens where the relay delivers

The relay binds the address the vehicle sends to (``--bind``) and delivers to the client (``--to``) from a
socket of its own; the client's replies go back to the vehicle from the bound address, so neither side needs to
know a relay is there. Each direction (``down``: vehicle -> client, ``up``: client -> vehicle) has its own
impairment; ``--loss`` etc. set both, ``--down-loss`` / ``--up-loss`` etc. one. Everything is seeded
(``--seed``): the same traffic with the same seed meets the same fate.

Impairments of one direction, applied to each datagram in this order:
* outage: a datagram arriving inside a scheduled outage window (``--outage START:DURATION``, seconds since
  the relay started, repeatable; ``--outage-every PERIOD:DURATION`` repeats one every PERIOD, the first
  PERIOD after the start) is dropped;
* loss: dropped with probability ``loss`` %;
* bandwidth: with ``--rate KBIT``, datagrams are serialised at that rate behind each other; one that would
  wait more than ``--queue-ms`` is dropped (tail drop);
* delay: delivered ``delay`` ms later, plus a uniform jitter in ±``jitter`` ms (jitter larger than the spacing
  of the datagrams reorders them, as netem's does);
* reorder: with probability ``reorder`` % a datagram is held ``reorder-ms`` longer, so later ones overtake it;
* duplicate: with probability ``duplicate`` % a second copy is delivered 1 ms after the first.

:class:`Impairment` is the sans-IO core (time in, delivery times out); :class:`Relay` the asyncio adapter;
:func:`running_relay` runs one in a background thread (for tests and scripts).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import heapq
import json
import logging
import math
import random
import signal
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field

log = logging.getLogger("quad-netem")

Addr = tuple[str, int]


class NetemError(ValueError):
    """A bad impairment setting or address; the message says which and what is allowed."""


@dataclass(frozen=True)
class Impairment:
    """What one direction does to datagrams (module docstring). Percentages 0..100, times in ms.

    Attributes:
        loss_pct, duplicate_pct, reorder_pct: probabilities in %.
        delay_ms, jitter_ms: base delay and the half-width of its uniform jitter.
        reorder_ms: extra hold of a reordered datagram.
        rate_kbit: bandwidth cap (kbit/s, 0: none); queue_ms: the longest a datagram may wait for it.
        outages_s: (start, duration) windows in seconds since the relay started.
        outage_every_s: (period, duration): an outage of ``duration`` at every whole multiple of ``period``
            (the first one ``period`` after the start).
    """

    loss_pct: float = 0.0
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    duplicate_pct: float = 0.0
    reorder_pct: float = 0.0
    reorder_ms: float = 10.0
    rate_kbit: float = 0.0
    queue_ms: float = 200.0
    outages_s: tuple[tuple[float, float], ...] = ()
    outage_every_s: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        for name in ("loss_pct", "duplicate_pct", "reorder_pct"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 <= v <= 100):
                raise NetemError(f"{name} = {v!r}: a percentage in [0, 100]")
        for name in ("delay_ms", "jitter_ms", "reorder_ms", "rate_kbit", "queue_ms"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise NetemError(f"{name} = {v!r}: a finite number >= 0")
        if self.jitter_ms > self.delay_ms:
            raise NetemError(f"jitter {self.jitter_ms} ms exceeds the delay {self.delay_ms} ms (a datagram cannot "
                             "arrive before it was sent)")
        for start, dur in self.outages_s:
            if not (math.isfinite(start) and math.isfinite(dur) and start >= 0 and dur > 0):
                raise NetemError(f"outage {start}:{dur}: START >= 0 and DURATION > 0 seconds")
        if self.outage_every_s is not None:
            period, dur = self.outage_every_s
            if not (math.isfinite(period) and math.isfinite(dur) and 0 < dur < period):
                raise NetemError(f"outage-every {period}:{dur}: 0 < DURATION < PERIOD seconds")

    def in_outage(self, t_s: float) -> bool:
        """True inside a scheduled outage window at ``t_s`` (seconds since the start)."""
        if any(start <= t_s < start + dur for start, dur in self.outages_s):
            return True
        if self.outage_every_s is not None:
            period, dur = self.outage_every_s
            return t_s >= period and t_s % period < dur
        return False


@dataclass
class DirectionStats:
    """What one direction did."""

    received: int = 0
    delivered: int = 0
    lost: int = 0
    outage_dropped: int = 0
    queue_dropped: int = 0
    duplicated: int = 0
    reordered: int = 0
    bytes_delivered: int = 0


@dataclass
class Shaper:
    """One direction's impairment state, sans-IO: ``submit`` says when (if ever) each copy is delivered.

    Args:
        impairment: what to do.
        rng: the random source (seeded by the caller).
    """

    impairment: Impairment
    rng: random.Random
    stats: DirectionStats = field(default_factory=DirectionStats)
    _busy_until_s: float = 0.0

    def submit(self, t_s: float, size_bytes: int) -> list[float]:
        """The delivery times (s, same clock as ``t_s``) of a datagram of ``size_bytes`` arriving at ``t_s``:
        [] when dropped, two when duplicated."""
        imp, rng, st = self.impairment, self.rng, self.stats
        st.received += 1
        if imp.in_outage(t_s):
            st.outage_dropped += 1
            return []
        if imp.loss_pct and rng.random() * 100 < imp.loss_pct:
            st.lost += 1
            return []
        leave = t_s
        if imp.rate_kbit > 0:
            start = max(t_s, self._busy_until_s)
            if (start - t_s) * 1000 > imp.queue_ms:
                st.queue_dropped += 1
                return []
            leave = start + size_bytes * 8 / (imp.rate_kbit * 1000)
            self._busy_until_s = leave
        delay = imp.delay_ms + (rng.uniform(-imp.jitter_ms, imp.jitter_ms) if imp.jitter_ms else 0.0)
        deliver = leave + delay / 1000
        if imp.reorder_pct and rng.random() * 100 < imp.reorder_pct:
            st.reordered += 1
            deliver += imp.reorder_ms / 1000
        times = [deliver]
        if imp.duplicate_pct and rng.random() * 100 < imp.duplicate_pct:
            st.duplicated += 1
            times.append(deliver + 0.001)
        return times


class Relay:
    """The asyncio relay (module docstring).

    Args:
        bind: the address the vehicle sends to (the relay binds it).
        to: the client's address (where the relay delivers).
        down, up: the impairments vehicle -> client and client -> vehicle.
        seed: the random seed of both directions.
    """

    def __init__(self, bind: Addr, to: Addr, down: Impairment, up: Impairment, seed: int = 0) -> None:
        self.bind_addr, self.to_addr = bind, to
        rng = random.Random(seed)
        self.down = Shaper(down, random.Random(rng.random()))
        self.up = Shaper(up, random.Random(rng.random()))
        self.vehicle_addr: Addr | None = None
        self._queue: list[tuple[float, int, str, bytes]] = []  # (due, order, direction, datagram)
        self._order = 0
        self._wake = asyncio.Event()
        self._vehicle_side: asyncio.DatagramTransport | None = None
        self._client_side: asyncio.DatagramTransport | None = None
        self._t0 = 0.0
        self.bound: Addr | None = None

    def _now(self) -> float:
        return time.monotonic() - self._t0

    def _on_datagram(self, direction: str, data: bytes, addr: Addr) -> None:
        if direction == "down":
            self.vehicle_addr = (addr[0], addr[1])
        shaper = self.down if direction == "down" else self.up
        for due in shaper.submit(self._now(), len(data)):
            heapq.heappush(self._queue, (due, self._order, direction, data))
            self._order += 1
        self._wake.set()

    async def start(self) -> None:
        """Bind both sockets and start delivering."""
        loop = asyncio.get_running_loop()
        self._t0 = time.monotonic()
        relay = self

        class _Side(asyncio.DatagramProtocol):
            def __init__(self, direction: str) -> None:
                self.direction = direction

            def datagram_received(self, data: bytes, addr: tuple) -> None:
                try:
                    relay._on_datagram(self.direction, data, addr)
                except Exception:  # never let one datagram stop the relay
                    log.exception("relay: datagram from %s", addr)

            def error_received(self, exc: Exception) -> None:
                log.debug("relay: %s", exc)

        try:
            self._vehicle_side, _ = await loop.create_datagram_endpoint(lambda: _Side("down"),
                                                                        local_addr=self.bind_addr)
        except OSError as exc:
            raise NetemError(f"cannot bind {self.bind_addr[0]}:{self.bind_addr[1]}: {exc.strerror or exc} "
                             "(is a client already listening there? move the client to another port)") from exc
        self._client_side, _ = await loop.create_datagram_endpoint(lambda: _Side("up"), local_addr=("127.0.0.1", 0))
        self.bound = self._vehicle_side.get_extra_info("sockname")[:2]
        log.info("relay %s:%d -> %s:%d", *self.bound, *self.to_addr)

    async def deliver_forever(self) -> None:
        """Send every datagram when it is due (until cancelled)."""
        while True:
            now = self._now()
            while self._queue and self._queue[0][0] <= now:
                _, _, direction, data = heapq.heappop(self._queue)
                self._send(direction, data)
            self._wake.clear()
            timeout = None if not self._queue else max(0.0, self._queue[0][0] - self._now())
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._wake.wait(), timeout)

    def _send(self, direction: str, data: bytes) -> None:
        shaper = self.down if direction == "down" else self.up
        try:
            if direction == "down" and self._client_side is not None:
                self._client_side.sendto(data, self.to_addr)
            elif direction == "up" and self._vehicle_side is not None and self.vehicle_addr is not None:
                self._vehicle_side.sendto(data, self.vehicle_addr)
            else:
                return
        except OSError as exc:
            log.debug("relay send failed: %s", exc)
            return
        shaper.stats.delivered += 1
        shaper.stats.bytes_delivered += len(data)

    def close(self) -> None:
        """Close both sockets."""
        for tr in (self._vehicle_side, self._client_side):
            if tr is not None:
                tr.close()

    def stats(self) -> dict:
        """Both directions' counters."""
        return {"down": asdict(self.down.stats), "up": asdict(self.up.stats)}


@contextlib.contextmanager
def running_relay(bind: Addr, to: Addr, down: Impairment, up: Impairment | None = None,
                  seed: int = 0) -> Iterator[Relay]:
    """A :class:`Relay` running in a background thread for the duration of the ``with`` block."""
    ready = threading.Event()
    holder: dict = {}

    def main() -> None:
        async def amain() -> None:
            relay = Relay(bind, to, down, up if up is not None else down, seed)
            try:
                await relay.start()
            except NetemError as exc:
                holder["error"] = exc
                ready.set()
                return
            holder["relay"], holder["loop"] = relay, asyncio.get_running_loop()
            task = asyncio.ensure_future(relay.deliver_forever())
            holder["task"] = task
            ready.set()
            with contextlib.suppress(asyncio.CancelledError):
                await task
            relay.close()

        asyncio.run(amain())

    thread = threading.Thread(target=main, name="quad-netem", daemon=True)
    thread.start()
    ready.wait(10)
    if "error" in holder:
        raise holder["error"]
    try:
        yield holder["relay"]
    finally:
        holder["loop"].call_soon_threadsafe(holder["task"].cancel)
        thread.join(5)


def _addr(text: str) -> Addr:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 < int(port) < 65536:
        raise argparse.ArgumentTypeError(f"{text!r}: write HOST:PORT (port 1..65535)")
    return host or "127.0.0.1", int(port)


def _window(text: str) -> tuple[float, float]:
    try:
        a, b = (float(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: write A:B in seconds, e.g. 5:2") from None
    return a, b


_SETTINGS = (("loss", "loss_pct", "%%"), ("delay", "delay_ms", "ms"), ("jitter", "jitter_ms", "ms"),
             ("duplicate", "duplicate_pct", "%%"), ("reorder", "reorder_pct", "%%"), ("reorder-ms", "reorder_ms", "ms"),
             ("rate", "rate_kbit", "kbit/s"), ("queue-ms", "queue_ms", "ms"))


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    p = argparse.ArgumentParser(prog="quad-netem", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="Example: quad-netem --bind 127.0.0.1:14540 --to 127.0.0.1:14640 "
                                       "--loss 20 --delay 20 --jitter 10 --duplicate 1 --reorder 1")
    p.add_argument("--bind", type=_addr, required=True, help="HOST:PORT the vehicle sends to (the relay binds it)")
    p.add_argument("--to", type=_addr, required=True, help="HOST:PORT of the client (where the relay delivers)")
    for flag, _, unit in _SETTINGS:
        p.add_argument(f"--{flag}", type=float, default=None, help=f"both directions ({unit})")
        p.add_argument(f"--down-{flag}", type=float, default=None, help=f"vehicle -> client only ({unit})")
        p.add_argument(f"--up-{flag}", type=float, default=None, help=f"client -> vehicle only ({unit})")
    for prefix, which in (("", "both directions"), ("down-", "vehicle -> client only"),
                          ("up-", "client -> vehicle only")):
        p.add_argument(f"--{prefix}outage", type=_window, action="append", default=[], metavar="START:DURATION",
                       help=f"drop everything from START for DURATION seconds, {which} (repeatable)")
        p.add_argument(f"--{prefix}outage-every", type=_window, default=None, metavar="PERIOD:DURATION",
                       help=f"an outage of DURATION at the start of every PERIOD seconds, {which}")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--stats", default=None, metavar="FILE.json", help="write the counters at exit")
    return p


def impairments(args: argparse.Namespace) -> tuple[Impairment, Impairment]:
    """The (down, up) impairments the command line sets."""
    out = []
    for direction in ("down", "up"):
        kw = {}
        for flag, name, _ in _SETTINGS:
            dest = flag.replace("-", "_")
            own = getattr(args, f"{direction}_{dest}")
            both = getattr(args, dest)
            value = own if own is not None else both
            if value is not None:
                kw[name] = value
        outages = (*args.outage, *getattr(args, f"{direction}_outage"))
        every = getattr(args, f"{direction}_outage_every") or args.outage_every
        out.append(Impairment(**kw, outages_s=tuple(outages), outage_every_s=every))
    return out[0], out[1]


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s")
    try:
        down, up = impairments(args)
    except NetemError as exc:
        log.error("%s", exc)
        return 2

    async def amain() -> dict:
        relay = Relay(args.bind, args.to, down, up, args.seed)
        await relay.start()
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        task = asyncio.ensure_future(relay.deliver_forever())
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stop.wait(), args.duration)
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        relay.close()
        return relay.stats()

    try:
        stats = asyncio.run(amain())
    except NetemError as exc:
        log.error("%s", exc)
        return 1
    log.info("down (vehicle -> client): %s", stats["down"])
    log.info("up (client -> vehicle): %s", stats["up"])
    if args.stats:
        with open(args.stats, "w", encoding="utf-8") as fh:
            json.dump(stats, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
