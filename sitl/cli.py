"""``quad-sitl``: run one simulated PX4-compatible quadrotor on MAVLink 2 / UDP."""

from __future__ import annotations

import argparse
import asyncio
import logging
import math
import signal
import sys
import time
from pathlib import Path

from sitl.airframe import AirframeError, load_airframe
from sitl.geodesy import Home
from sitl.params import ParamError
from sitl.runner import LinkPorts, VehicleRunner
from sitl.vehicle import Vehicle, VehicleConfig
from sitl.vehicle_params import make_param_table

log = logging.getLogger("quad-sitl")


def _home(text: str) -> Home:
    try:
        lat, lon, alt = (float(x) for x in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--home wants LAT,LON,ALT (deg, deg, m AMSL), got {text!r}") from exc
    if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)):
        raise argparse.ArgumentTypeError(f"--home {text!r}: latitude/longitude out of range")
    return Home(lat, lon, alt)


def _positive(text: str) -> float:
    v = float(text)
    if not (v > 0):
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return v


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="quad-sitl",
        description="Simulated quadrotor (the paper's plant) speaking MAVLink 2 like a PX4 SITL vehicle. "
                    "GCS link: binds 18570+N, streams to 14550+N; offboard link: binds 14580+N, streams to "
                    "14540+N (N = --instance).")
    p.add_argument("--instance", type=int, default=0, help="instance N: ports +N, system id N+1 (default 0)")
    p.add_argument("--airframe", default="paper", help="paper | realistic | PATH to an airframe TOML")
    p.add_argument("--speedup", type=_positive, default=1.0, help="simulated s per wall s (default 1)")
    p.add_argument("--lockstep", action="store_true",
                   help="advance simulated time only as the lockstep peer keeps up (see README)")
    p.add_argument("--home", type=_home, default=Home(), help="LAT,LON,ALT home (default 47.397742,8.545594,488.0)")
    p.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    p.add_argument("--noise-var", type=float, default=0.0,
                   help="variance added to position (m^2) and attitude (rad^2) telemetry (default 0); "
                        "finer control through SIM_* params")
    p.add_argument("--log", type=Path, default=None, metavar="DIR", help="write a .tlog and a truth CSV to DIR")
    p.add_argument("--param-file", type=Path, default=None,
                   help="load params from this QGC .params file at start (if it exists) and save on exit")
    p.add_argument("--duration", type=float, default=None, help="stop after this many simulated seconds")
    p.add_argument("--host", default="127.0.0.1", help="address to bind and stream to (default 127.0.0.1)")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    return p


class UsageError(ValueError):
    """A command-line value the vehicle cannot run with (the message says which and why)."""


def build_vehicle(args: argparse.Namespace) -> tuple[Vehicle, int]:
    """The vehicle ``quad-sitl`` flies for these parsed arguments, and its system id (instance + 1): the
    airframe, the parameter table (seed, lockstep, noise, --param-file) and the vehicle wired to it. The UDP
    runner and an in-memory transport (:mod:`tools.sweep.memory_link`) build it alike.

    Raises:
        UsageError: an argument is out of range, or the airframe / parameter file cannot be read.
    """
    if args.instance < 0 or args.instance > 200:
        raise UsageError("--instance must be in 0..200")
    if not (math.isfinite(args.noise_var) and 0 <= args.noise_var <= 10):
        raise UsageError("--noise-var must be in [0, 10]")
    try:
        airframe = load_airframe(args.airframe)
    except AirframeError as exc:
        raise UsageError(str(exc)) from exc
    sysid = args.instance + 1
    params = make_param_table(airframe, sysid=sysid, seed=args.seed, lockstep=args.lockstep)
    params.set("SIM_POS_NOISE", args.noise_var)
    params.set("SIM_ATT_NOISE", args.noise_var)
    if args.param_file is not None and args.param_file.exists():
        try:
            params.load(args.param_file)
        except ParamError as exc:
            raise UsageError(str(exc)) from exc
    vehicle = Vehicle(airframe, params, VehicleConfig(home=args.home, seed=args.seed))
    params.on_change = lambda name, value: vehicle.on_param_change(name, value)
    return vehicle, sysid


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        vehicle, sysid = build_vehicle(args)
    except UsageError as exc:
        log.error("%s", exc)
        return 2
    params, airframe = vehicle.params, vehicle.airframe
    runner = VehicleRunner(vehicle, sysid, LinkPorts.for_instance(args.instance), host=args.host,
                           speedup=args.speedup, lockstep=args.lockstep, log_dir=args.log)
    log.info("vehicle %d (%s airframe, seed %d, noise var %g)%s", sysid, airframe.name, args.seed, args.noise_var,
             " in lockstep" if args.lockstep else f" at {args.speedup:g}x real time")

    async def amain() -> None:
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, runner.stop)
        await runner.run(args.duration)

    try:
        asyncio.run(amain())
    except OSError as exc:
        log.error("%s", exc)
        return 1
    finally:
        if args.param_file is not None:
            try:
                params.save(args.param_file, sysid=sysid)
                log.info("saved params to %s", args.param_file)
            except OSError as exc:
                log.error("cannot save params: %s", exc)
    wall = time.monotonic() - runner.wall_start
    behind = runner.behind_s()
    log.info("vehicle stopped at t = %.3f s simulated after %.3f s wall (%.2fx real time; %.1f ms behind "
             "the pacing schedule)", vehicle.t_s, wall, vehicle.t_s / wall if wall > 0 else 0.0, behind * 1e3)
    if args.lockstep:
        n = max(1, runner.lockstep_ticks)
        log.info("lockstep: %d ticks driven by the peer; simulating a tick took %.0f us on average, the rest of "
                 "the wall time was the round trip and the peer", runner.lockstep_ticks,
                 runner.lockstep_busy_s / n * 1e6)
    return 0


if __name__ == "__main__":
    sys.exit(main())
