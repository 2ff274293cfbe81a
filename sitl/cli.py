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
from sitl.mav.signing import SigningConfig, SigningKeyError, load_key
from sitl.params import ParamError
from sitl.ports import LinkAddresses
from sitl.runner import VehicleRunner
from sitl.vehicle import Vehicle, VehicleConfig
from sitl.vehicle_params import make_param_table

log = logging.getLogger("quad-sitl")

#: ``--noise-profile`` -> the SIM_* values it sets besides SIM_POS_NOISE = SIM_ATT_NOISE = --noise-var.
#: paper: noise on position and attitude angles only (the paper's setting; velocity and body rates clean).
#: full: also velocity noise (sigma 0.1 m/s, a GNSS receiver's typical velocity accuracy) and body-rate noise
#: (sigma 0.01 rad/s, a MEMS gyro's white noise at 250 Hz), all at 250 Hz.
#: full-50hz: full with position and velocity at 50 Hz (a fast RTK / motion-capture rate; attitude stays 250 Hz).
NOISE_PROFILES: dict[str, dict[str, float]] = {
    "paper": {"SIM_VEL_NOISE": 0.0, "SIM_GYR_NOISE": 0.0},
    "full": {"SIM_VEL_NOISE": 0.01, "SIM_GYR_NOISE": 1e-4},
    "full-50hz": {"SIM_VEL_NOISE": 0.01, "SIM_GYR_NOISE": 1e-4, "SIM_POS_RATE": 50.0},
}


def _home(text: str) -> Home:
    try:
        lat, lon, alt = (float(x) for x in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--home wants LAT,LON,ALT (deg, deg, m AMSL), got {text!r}") from exc
    if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)):
        raise argparse.ArgumentTypeError(f"--home {text!r}: latitude/longitude out of range")
    return Home(lat, lon, alt)


def _address(text: str) -> tuple[str | None, int]:
    """``HOST:PORT`` or ``PORT`` (host: --host); port 0..65535 (a bind port 0: any free port)."""
    host, sep, port = text.rpartition(":")
    try:
        n = int(port)
    except ValueError:
        n = -1
    if not 0 <= n <= 65535:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT or PORT (port 0..65535), got {text!r}")
    return (host or None) if sep else None, n


def _positive(text: str) -> float:
    v = float(text)
    if not (v > 0):
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return v


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="quad-sitl",
        description="Simulated quadrotor (the paper's plant) speaking MAVLink 2 like a PX4 SITL vehicle. "
                    "PX4's ports (N = --instance): the GCS link binds 18570+N and streams to 14550 (one ground "
                    "station sees every instance); the API (offboard) link binds 14580+N and streams to 14540+N, "
                    "14549 from N = 10 on. --gcs-bind/--gcs-remote/--api-bind/--api-remote set any of them.")
    p.add_argument("--instance", type=int, default=0, help="instance N: PX4's ports of instance N, system id N+1 "
                                                           "(default 0)")
    p.add_argument("--sysid", type=int, default=None, help="MAVLink system id 1..255 (default instance + 1)")
    for link, what in (("gcs", "GCS"), ("api", "API (offboard)")):
        p.add_argument(f"--{link}-bind", type=_address, default=None, metavar="HOST:PORT",
                       help=f"where the {what} link binds (port 0: any free port, logged once bound; default "
                            f"PX4's port of the instance)")
        p.add_argument(f"--{link}-remote", type=_address, default=None, metavar="HOST:PORT",
                       help=f"where the {what} link streams before anyone is heard (default PX4's)")
    p.add_argument("--gcs-streams", choices=("always", "when-heard"), default="always",
                   help="always (PX4's, default): the GCS link streams its default telemetry from the start; "
                        "when-heard: only HEARTBEAT until a ground station is heard on it (QGroundControl, "
                        "MAVProxy and MAVSDK send heartbeats), which spares many vehicles the CPU of telemetry "
                        "nobody reads (quad-fleet uses it)")
    p.add_argument("--airframe", default="paper", help="paper | realistic | PATH to an airframe TOML")
    p.add_argument("--speedup", type=_positive, default=1.0, help="simulated s per wall s (default 1)")
    p.add_argument("--lockstep", action="store_true",
                   help="advance simulated time only as the lockstep peer keeps up (see README)")
    p.add_argument("--home", type=_home, default=Home(), help="LAT,LON,ALT home (default 47.397742,8.545594,488.0)")
    p.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    p.add_argument("--noise-var", type=float, default=0.0,
                   help="variance added to position (m^2) and attitude (rad^2) telemetry (default 0); "
                        "finer control through SIM_* params")
    p.add_argument("--noise-profile", choices=tuple(NOISE_PROFILES), default="paper",
                   help="which signals are noised: paper (position and attitude angles, the paper's setting; "
                        "default), full (also velocity, variance 0.01 (m/s)^2, and body rates, 1e-4 (rad/s)^2), "
                        "full-50hz (full with position and velocity at 50 Hz); --param overrides any of them")
    p.add_argument("--wind-speed", type=float, default=None, metavar="M_S",
                   help="mean wind speed (m/s; sets SIM_WIND_SPD, default 0); acts through the airframe's drag "
                        "(the realistic airframe has drag, the paper's none)")
    p.add_argument("--wind-dir", type=float, default=None, metavar="DEG",
                   help="direction the wind blows FROM (deg, 0 north, 90 east; sets SIM_WIND_DIR)")
    p.add_argument("--wind-turb", type=float, default=None, metavar="M_S",
                   help="Dryden turbulence intensity sigma_w (m/s; sets SIM_WIND_TURB; MIL-F-8785C light 0.77, "
                        "moderate 1.54, severe 2.31)")
    p.add_argument("--log", type=Path, default=None, metavar="DIR", help="write a .tlog and a truth CSV to DIR")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="set a parameter at start (repeatable; applied after --param-file)")
    p.add_argument("--param-file", type=Path, default=None,
                   help="load params from this QGC .params file at start (if it exists) and save on exit")
    p.add_argument("--duration", type=float, default=None, help="stop after this many simulated seconds")
    p.add_argument("--signing-key", default=None, metavar="HEX",
                   help="MAVLink 2 signing: the 32-byte key as 64 hex digits (visible to other users in the process "
                        "list: prefer --signing-key-file). The vehicle then signs everything it sends and refuses "
                        "what is not signed with the key (see README, security)")
    p.add_argument("--signing-key-file", type=Path, default=None, metavar="PATH",
                   help="MAVLink 2 signing: read the key from PATH (64 hex digits, or 32 raw bytes)")
    p.add_argument("--signing-allow-unsigned-readonly", action="store_true",
                   help="with a key: still let unsigned ground stations read (heartbeat, parameter and mission "
                        "reads, REQUEST_MESSAGE); every write stays refused")
    p.add_argument("--signing-accept-setup", action="store_true",
                   help="without a key: accept a first SETUP_SIGNING from anyone (trust on first use, as PX4 "
                        "does); off by default, since anyone on the network could then lock everyone out")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to bind and stream to where an address gives no host (default 127.0.0.1)")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    return p


class UsageError(ValueError):
    """A command-line value the vehicle cannot run with (the message says which and why)."""


def _addresses(args: argparse.Namespace) -> LinkAddresses:
    """PX4's addresses of the instance, each replaced by the one given on the command line."""
    px4 = LinkAddresses.for_instance(args.instance, args.host)
    chosen = {}
    for name in ("gcs_bind", "gcs_remote", "api_bind", "api_remote"):
        given = getattr(args, name)
        chosen[name] = getattr(px4, name) if given is None else (given[0] or args.host, given[1])
    return LinkAddresses(**chosen)


def build_signing(args: argparse.Namespace) -> SigningConfig:
    """The vehicle's signing for these parsed arguments (no key: unsigned, until a SETUP_SIGNING sets one).

    Raises:
        UsageError: the key is malformed or unreadable (the message never holds the key).
    """
    try:
        key = load_key(args.signing_key, args.signing_key_file)
    except SigningKeyError as exc:
        raise UsageError(str(exc)) from None
    if key is None and args.signing_allow_unsigned_readonly:
        raise UsageError("--signing-allow-unsigned-readonly needs --signing-key or --signing-key-file")
    return SigningConfig(key, args.signing_allow_unsigned_readonly, args.signing_accept_setup)


def build_vehicle(args: argparse.Namespace) -> tuple[Vehicle, int]:
    """The vehicle ``quad-sitl`` flies for these parsed arguments, and its system id (--sysid, or instance + 1):
    the airframe, the parameter table (seed, lockstep, noise, --param-file, --param) and the vehicle wired to it.
    The UDP runner and an in-memory transport (:mod:`tools.sweep.memory_link`) build it alike.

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
    sysid = args.instance + 1 if args.sysid is None else args.sysid
    if not 1 <= sysid <= 255:
        raise UsageError("the system id must be in 1..255 (--sysid, or --instance below 255)")
    params = make_param_table(airframe, sysid=sysid, seed=args.seed, lockstep=args.lockstep)
    params.set("SIM_POS_NOISE", args.noise_var)
    params.set("SIM_ATT_NOISE", args.noise_var)
    for name, value in NOISE_PROFILES[args.noise_profile].items():
        params.set(name, value)
    for flag, name in (("wind_speed", "SIM_WIND_SPD"), ("wind_dir", "SIM_WIND_DIR"), ("wind_turb", "SIM_WIND_TURB")):
        value = getattr(args, flag)
        if value is not None:
            try:
                params.set(name, value % 360.0 if name == "SIM_WIND_DIR" and math.isfinite(value) else value)
            except ParamError as exc:
                raise UsageError(f"--{flag.replace('_', '-')} {value:g}: {exc}") from exc
    if args.param_file is not None and args.param_file.exists():
        try:
            params.load(args.param_file)
        except ParamError as exc:
            raise UsageError(str(exc)) from exc
    for item in args.param:
        name, sep, value = item.partition("=")
        try:
            if not sep:
                raise ParamError(f"--param {item!r}: expected NAME=VALUE")
            params.set(name.strip(), float(value))
        except (ParamError, ValueError) as exc:
            raise UsageError(f"--param {item}: {exc}") from exc
    vehicle = Vehicle(airframe, params, VehicleConfig(home=args.home, seed=args.seed))
    params.on_change = lambda name, value: vehicle.on_param_change(name, value)
    return vehicle, sysid


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        vehicle, sysid = build_vehicle(args)
        signing = build_signing(args)
        addresses = _addresses(args)
        if addresses.gcs_remote[1] == 0 or addresses.api_remote[1] == 0:
            raise UsageError("a remote port must be 1..65535 (port 0 is for binding only)")
    except UsageError as exc:
        log.error("%s", exc)
        return 2
    params, airframe = vehicle.params, vehicle.airframe
    runner = VehicleRunner(vehicle, sysid, addresses, speedup=args.speedup, lockstep=args.lockstep, log_dir=args.log,
                           gcs_quiet=args.gcs_streams == "when-heard", signing=signing)
    log.info("vehicle %d (%s airframe, seed %d, noise var %g, %s profile, wind %g m/s from %g deg, turbulence %g "
             "m/s)%s%s", sysid, airframe.name, args.seed, args.noise_var, args.noise_profile, params["SIM_WIND_SPD"],
             params["SIM_WIND_DIR"], params["SIM_WIND_TURB"],
             " in lockstep" if args.lockstep else f" at {args.speedup:g}x real time",
             "" if signing.key is None else ", MAVLink 2 signing on"
             + (" (unsigned read-only allowed)" if signing.allow_unsigned_readonly else ""))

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
