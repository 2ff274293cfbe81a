"""``quad-offboard``: the companion computer. Flies the vehicle over MAVLink with EKF + NLQT/LQT (or streams
the reference to the vehicle's own PX4-style cascade) and reports how well it tracked.

Exit codes (:data:`EXIT_CODES`): 0 flight complete; 1 the flight failed (refusal, time-out, the vehicle left
OFFBOARD on its own); 2 bad usage or configuration; 3 no vehicle heartbeat within --timeout; 4 link lost: the
vehicle was silent for --link-timeout, or failed safe during a link outage (then the offboard landed it first),
or restarted more than 3 times; 130 interrupted (after landing).

A link outage is logged after 0.5 s of silence and the flight goes on (the estimate predicted through it); a
vehicle restart (its clock starting again, or its heartbeat from a new address after a silence) is connected
again from scratch (parameters, streams, lockstep registration) and the flight flown again. Both are in the
report's ``result.events``.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import sys
from pathlib import Path

from offboard.config import DEFAULT_CONFIG_PATH, ConfigError, OffboardConfig, load_config
from offboard.controller import CONTROLLERS
from offboard.core import LINK_LOSS_S, RunOptions, RunOutcome
from offboard.estimation import ESTIMATORS
from offboard.flight import run
from offboard.link import LinkError, parse_connect
from offboard.plan import with_duration
from offboard.progress import ProgressWriter
from offboard.report import CsvSampleWriter, build_report, print_summary, write_json
from offboard.session import EXIT_USAGE, SessionSettings
from offboard.signing import SigningKeyError, read_key
from offboard.trajectories import TRAJECTORIES, TrajectoryError, make_trajectory

logger = logging.getLogger("quad-offboard")

#: every exit code of quad-offboard and what it means (the --help epilog lists them)
EXIT_CODES = {
    0: "ok: flight complete, landed and disarmed",
    1: "flight failed (refusal, time-out, the vehicle left OFFBOARD on its own)",
    2: "bad usage or configuration",
    3: "no vehicle heartbeat within --timeout",
    4: "link lost: the vehicle silent for --link-timeout, failed safe during a link outage (landed first) or "
       "restarted more than 3 times",
    130: "interrupted (SIGINT / SIGTERM; after landing, or at once on a second one)",
}

#: Gains overlay used for --output attitude when no --config is given (see the file's header).
ATTITUDE_OUTPUT_CONFIG = DEFAULT_CONFIG_PATH.with_name("attitude_output.toml")
#: --ekf-fuse paper's design (position and angles only: the model trusted while our commands fly; its comments)
PAPER_SETTING_CONFIG = DEFAULT_CONFIG_PATH.with_name("paper_setting.toml")


def px4_api_port(instance: int) -> int:
    """Where PX4 instance N streams its API (offboard) link: 14540+N up to N = 9, then 14549 for all
    (docs/mavlink.md "Links and ports")."""
    return 14540 + instance if instance <= 9 else 14549


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return v


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    p = argparse.ArgumentParser(
        prog="quad-offboard",
        description="Offboard companion computer: EKF + NLQT/LQT over MAVLink 2 (paper: Nur et al. 2017). "
        "Arms, takes off, switches to OFFBOARD, tracks the reference, lands; writes a report.",
        epilog="Exit codes: " + "; ".join(f"{k} {v}" for k, v in EXIT_CODES.items()) + ".",
    )
    p.add_argument("--connect", default=None,
                   help="udpin://HOST:PORT (listen; default PX4's API port of --instance: udpin://0.0.0.0:14540+N, "
                        "14549 from N = 10 on, where several vehicles share the port: give --sysid) or "
                        "udpout:HOST:PORT")
    p.add_argument("--instance", type=int, default=0,
                   help="vehicle instance N: the default --connect port (PX4's: 14540+N, 14549 for N >= 10; "
                        "default 0)")
    p.add_argument("--sysid", type=int, default=None,
                   help="fly only the vehicle with this MAVLink system id (1..255; default: the first autopilot "
                        "that answers; instance N is system N+1)")
    p.add_argument("--timeout", type=_positive, default=10.0, help="wait this long for the vehicle (s, default 10)")
    p.add_argument("--link-timeout", type=_positive, default=LINK_LOSS_S,
                   help=f"end the run (exit 4) when the vehicle has been silent this long (s, default {LINK_LOSS_S:g}; "
                        "an outage is logged after 0.5 s and the flight goes on meanwhile)")
    p.add_argument("--trajectory", default="circle",
                   help=f"{' | '.join(TRAJECTORIES)} | S1..S5 | FILE.csv (default circle)")
    p.add_argument("--radius", type=_positive, default=None, help="circle radius / figure-8 amplitude (m)")
    p.add_argument("--period", type=_positive, default=None, help="circle / figure-8 period (s)")
    p.add_argument("--altitude", type=_positive, default=None, help="altitude above home (m, default 1)")
    p.add_argument("--duration", type=_positive, default=None,
                   help="tracking time (s; default the trajectory's own length)")
    p.add_argument("--end", choices=("land", "hover"), default="land",
                   help="after tracking: land and disarm (default), or finish hovering in OFFBOARD (sweeps: "
                        "only the tracking window is scored; the vehicle's offboard-loss failsafe follows)")
    p.add_argument("--hold", type=float, default=0.5,
                   help="hold at the OFFBOARD start point before the transfer to the reference (s, default 0.5): "
                        "time flown on our own commands before tracking, in which the EKF converges")
    p.add_argument("--estimator", choices=tuple(ESTIMATORS), default="ekf",
                   help="ekf (default), none (raw telemetry straight to the controller), or one registered in "
                        "offboard.estimation.ESTIMATORS")
    p.add_argument("--ekf-noise", choices=("vehicle", "config"), default="vehicle",
                   help="EKF measurement variances: vehicle = the vehicle's SIM_POS/VEL/ATT/GYR_NOISE "
                        "(floored at 1e-6; the simulation's sensor datasheet), config = the TOML's (default vehicle)")
    p.add_argument("--ekf-fuse", choices=("config", "all", "paper"), default="config",
                   help="EKF measurements: all = position + velocity and angles + rates, paper = position and "
                        "angles only (the paper's setting; without --config it uses offboard/config/"
                        "paper_setting.toml, the process-noise design for it), config = the TOML's [ekf] "
                        "fuse_velocity / fuse_rates (default config; the packaged TOML fuses all)")
    p.add_argument("--controller", choices=(*CONTROLLERS, "px4"), default="nlqt",
                   help="nlqt: the paper's NLQT + LQT; px4: stream the reference to the vehicle's cascade; or one "
                        "registered in offboard.controller.CONTROLLERS")
    p.add_argument("--output", choices=("actuators", "attitude"), default="actuators",
                   help="nlqt output: SET_ACTUATOR_CONTROL_TARGET (U1..U4) or SET_ATTITUDE_TARGET")
    p.add_argument("--attitude-rates", action="store_true",
                   help="with --output attitude: send desired body rates as feedforward (type_mask 0)")
    p.add_argument("--config", type=Path, default=None, help="design-model / gains TOML (offboard/config)")
    p.add_argument("--disturbance-observer", type=float, default=None, metavar="RAD_S",
                   help="the NLQT cancels an estimated unmodelled acceleration (wind, drag, mass error; "
                        "offboard/disturbance.py) with this observer bandwidth (rad/s, e.g. 4; 0 off; default the "
                        "config's [controller] disturbance_bandwidth_rad_s, 0)")
    p.add_argument("--model-mass-scale", type=float, default=1.0, metavar="K",
                   help="scale the design model's mass by K (0.5..2; model-mismatch studies, default 1)")
    p.add_argument("--model-inertia-scale", type=float, default=1.0, metavar="K",
                   help="scale the design model's Ixx, Iyy, Izz by K (0.5..2; default 1)")
    p.add_argument("--rate", type=_positive, default=250.0, help="control and telemetry rate (Hz, default 250)")
    p.add_argument("--spin-us", type=float, default=None,
                   help="real time: poll the socket for the last SPIN_US of each period instead of sleeping "
                        "(default: the whole period, which keeps ticks on time but uses one CPU core; 0 sleeps "
                        "between ticks, the least CPU, more missed deadlines on a VM)")
    p.add_argument("--no-lockstep", action="store_true",
                   help="never register as the lockstep peer (fly in real time even if SIM_LOCKSTEP = 1)")
    p.add_argument("--report", type=Path, default=None, metavar="FILE.json", help="write the JSON report")
    p.add_argument("--csv", type=Path, default=None, metavar="FILE.csv",
                   help="write per-sample reference / truth / estimate rows")
    p.add_argument("--progress", default=None, metavar="FILE",
                   help="write live progress as JSON lines (10 per vehicle second) to FILE, or - for stdout")
    p.add_argument("--signing-key", default=None, metavar="HEX",
                   help="MAVLink 2 signing with the vehicle's key (64 hex digits; visible in the process list: "
                        "prefer --signing-key-file): sign everything sent, ignore what is not signed with it")
    p.add_argument("--signing-key-file", type=Path, default=None, metavar="PATH",
                   help="MAVLink 2 signing: read the key from PATH (64 hex digits, or 32 raw bytes)")
    p.add_argument("--quiet", action="store_true", help="no summary table")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    return p  # fmt: skip


class UsageError(ValueError):
    """A command-line value the offboard cannot run with (the message says which and why)."""


def _adjusted(config: OffboardConfig, args: argparse.Namespace) -> OffboardConfig:
    """``config`` with the command line's disturbance observer and design-model scales (mass, inertia) applied.

    Raises:
        ConfigError: a value out of range.
    """
    for flag, k in (("--model-mass-scale", args.model_mass_scale), ("--model-inertia-scale", args.model_inertia_scale)):
        if not (math.isfinite(k) and 0.5 <= k <= 2.0):
            raise ConfigError(f"{flag} {k:g}: must be in [0.5, 2]")
    bw = args.disturbance_observer
    if bw is not None and not (math.isfinite(bw) and 0.0 <= bw <= 100.0):
        raise ConfigError(f"--disturbance-observer {bw:g}: must be in [0, 100] rad/s")
    dm = config.design_model
    if args.model_mass_scale != 1.0 or args.model_inertia_scale != 1.0:
        ki = args.model_inertia_scale
        dm = dataclasses.replace(dm, mass_kg=dm.mass_kg * args.model_mass_scale, ixx_kg_m2=dm.ixx_kg_m2 * ki,
                                 iyy_kg_m2=dm.iyy_kg_m2 * ki, izz_kg_m2=dm.izz_kg_m2 * ki)
        if dm.thrust_max_n <= dm.mass_kg * dm.gravity_m_s2:
            raise ConfigError(f"--model-mass-scale {args.model_mass_scale:g}: the design model's rotors cannot lift "
                              f"{dm.mass_kg:.3f} kg")
    ctl = config.controller if bw is None else dataclasses.replace(config.controller, disturbance_bandwidth_rad_s=bw)
    return dataclasses.replace(config, design_model=dm, controller=ctl)


def build_options(args: argparse.Namespace) -> tuple[RunOptions, dict]:
    """The run ``quad-offboard`` makes of these parsed arguments (without ``--progress``, which the caller
    opens), and the settings its report records. The UDP runtime and an in-memory transport
    (:mod:`tools.sweep.memory_link`) build it alike.

    Raises:
        UsageError: an argument is out of range, or the connect string, config or trajectory is bad.
    """
    if not 0 <= args.instance <= 200:
        raise UsageError("--instance must be in 0..200")
    if args.sysid is not None and not 1 <= args.sysid <= 255:
        raise UsageError("--sysid must be in 1..255")
    if not 1.0 <= args.rate <= 1000.0:
        raise UsageError("--rate must be in [1, 1000] Hz")
    if args.spin_us is not None and not 0.0 <= args.spin_us <= 1e6 / args.rate:
        raise UsageError(f"--spin-us must be in [0, {1e6 / args.rate:.0f}] (one period at --rate {args.rate:g} Hz)")
    try:
        endpoint = parse_connect(args.connect or f"udpin://0.0.0.0:{px4_api_port(args.instance)}")
        config_path = args.config
        if config_path is None and args.output == "attitude" and args.controller != "px4":
            config_path = ATTITUDE_OUTPUT_CONFIG  # slower translational loop around the vehicle's attitude loop
            logger.info("--output attitude: using %s (override with --config)", config_path)
        elif config_path is None and args.ekf_fuse == "paper":
            config_path = PAPER_SETTING_CONFIG  # the process-noise design for position and angles only
            logger.info("--ekf-fuse paper: using %s (override with --config)", config_path)
        config = _adjusted(load_config(config_path), args)
        traj = make_trajectory(args.trajectory, args.radius, args.period, args.altitude)
        signing_key = read_key(args.signing_key, args.signing_key_file)
    except SigningKeyError as exc:
        raise UsageError(str(exc)) from None  # (never chained: nothing of the key in a traceback)
    except (LinkError, ConfigError, TrajectoryError) as exc:
        raise UsageError(str(exc)) from exc
    duration = args.duration if args.duration is not None else traj.duration_s
    traj = with_duration(traj, duration)
    if not (math.isfinite(args.hold) and 0.0 <= args.hold <= 600.0):
        raise UsageError("--hold must be in [0, 600] s")
    settings = SessionSettings(controller=args.controller, output=args.output, track_duration_s=duration,
                               attitude_rates=args.attitude_rates, end=args.end, hold_s=args.hold)  # fmt: skip
    options = RunOptions(endpoint=endpoint, config=config, trajectory=traj, session=settings,
                         estimator=args.estimator, rate_hz=args.rate,
                         spin_s=None if args.spin_us is None else args.spin_us * 1e-6,
                         timeout_s=args.timeout,
                         lockstep="off" if args.no_lockstep else "auto", ekf_noise=args.ekf_noise,
                         ekf_fuse=args.ekf_fuse, sysid=args.sysid, signing_key=signing_key,
                         link_timeout_s=args.link_timeout)  # fmt: skip
    run_settings = {
        "connect": str(endpoint), "trajectory": args.trajectory, "radius_m": args.radius,
        "period_s": args.period, "altitude_m": args.altitude, "duration_s": duration, "hold_s": args.hold,
        "estimator": args.estimator, "ekf_noise": args.ekf_noise, "ekf_fuse": args.ekf_fuse,
        "controller": args.controller, "output": args.output, "end": args.end,
        "attitude_rates": args.attitude_rates, "rate_hz": args.rate, "spin_us": args.spin_us,
        "config": config.source, "sysid": args.sysid,
        "disturbance_bandwidth_rad_s": config.controller.disturbance_bandwidth_rad_s,
        "model_mass_scale": args.model_mass_scale, "model_inertia_scale": args.model_inertia_scale,
        "lockstep_requested": not args.no_lockstep, "timeout_s": args.timeout,
        "signing": signing_key is not None,
        "link_timeout_s": args.link_timeout,
        "trajectory_object": repr(traj)[:300],
    }  # fmt: skip
    return options, run_settings


class CsvOutput:
    """The ``--csv`` file, open for the whole flight (rows are written as they are scored)."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._fh = path.open("w", newline="")
        self.writer = CsvSampleWriter(self._fh)

    def close(self) -> None:
        """Flush and close (idempotent)."""
        if not self._fh.closed:
            self.writer.flush()
            self._fh.close()


def attach_csv(args: argparse.Namespace, options: RunOptions) -> tuple[RunOptions, CsvOutput | None]:
    """``options`` with its samples going to ``--csv`` as they are scored, and the open file (None without
    ``--csv``).

    Raises:
        UsageError: the file cannot be created.
    """
    if args.csv is None:
        return options, None
    try:
        out = CsvOutput(args.csv)
    except OSError as exc:
        raise UsageError(f"cannot write {args.csv}: {exc.strerror or exc}") from exc
    return dataclasses.replace(options, samples=out.writer.write_rows), out


def write_outputs(args: argparse.Namespace, outcome: RunOutcome, run_settings: dict,
                  csv_out: CsvOutput | None = None) -> dict:  # fmt: skip
    """The run's report (returned), written to ``--report``; the last samples go to ``--csv`` and it is closed.
    A file that cannot be written is logged, never raised."""
    report = build_report(outcome, run_settings)  # (scores the pending samples: their rows reach the CSV)
    if args.report is not None:
        try:
            write_json(report, args.report)
        except OSError as exc:
            logger.error("cannot write %s: %s", args.report, exc)
    if csv_out is not None:
        try:
            csv_out.close()
        except OSError as exc:
            logger.error("cannot write %s: %s", csv_out.path, exc)
    return report


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``quad-offboard``; returns the exit code."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")  # fmt: skip
    try:
        options, run_settings = build_options(args)
        options, csv_out = attach_csv(args, options)
    except UsageError as exc:
        logger.error("%s", exc)
        return EXIT_USAGE
    if args.progress is not None:
        try:
            stream = sys.stdout if args.progress == "-" else open(args.progress, "w", buffering=1)  # noqa: SIM115
        except OSError as exc:
            logger.error("cannot write progress to %s: %s", args.progress, exc)
            if csv_out is not None:
                csv_out.close()
            return EXIT_USAGE
        options = dataclasses.replace(options, progress=ProgressWriter(stream).update)
    logger.info("connecting %s; trajectory %s for %.2f s; %s -> %s, estimator %s, %.0f Hz", options.endpoint,
                args.trajectory, run_settings["duration_s"], args.controller, args.output, args.estimator,
                args.rate)  # fmt: skip
    try:
        outcome = run(options)
    except LinkError as exc:
        logger.error("%s", exc)
        if csv_out is not None:
            csv_out.close()
        return EXIT_USAGE
    report = write_outputs(args, outcome, run_settings, csv_out)
    if not args.quiet:
        print_summary(report)
    if outcome.exit_code != 0:
        logger.error("%s", outcome.message)
    else:
        logger.info("%s", outcome.message)
    return outcome.exit_code


if __name__ == "__main__":
    sys.exit(main())
