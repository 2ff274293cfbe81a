"""What a sweep is: axes, fixed options and seeds, read from a TOML file or the command line, expanded into tasks.

A sweep file::

    [sweep]
    name = "noise-vs-estimator"     # optional: names the run folder
    seeds = 3                       # 3 -> seeds 0, 1, 2; or a list [0, 5, 9]
    link = "memory"                 # memory (both cores in one worker process, default) | udp (two processes)

    [fixed]                         # options every flight shares
    trajectory = "circle"
    duration_s = 15

    [axes]                          # every combination of these values is one cell
    noise_var = [0, 0.001, 0.005, 0.009]
    estimator = ["ekf", "none"]

    [summary]                       # optional: the metrics the summary table and plots show
    metrics = ["x", "y", "z"]

Every option name is one of :data:`OPTIONS` (a flight option of ``quad-sitl`` or ``quad-offboard``); a wrong
name, type or value is a :class:`SweepError` naming the file, the key and what is allowed, before anything runs.
A task is one flight: the option values of its cell, one seed and the link. Its key (:attr:`Task.key`) is a hash
of exactly those, so a re-run of the same sweep recognises the flights it has already stored.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

LINKS = ("memory", "udp")
#: the link a sweep uses unless it says otherwise
DEFAULT_LINK = "memory"


class SweepError(ValueError):
    """A sweep definition is wrong; the message says where and what is allowed."""


@dataclass(frozen=True)
class Option:
    """One flight option a sweep may set.

    Attributes:
        kind: the Python type of its values (float, int or str).
        default: the value a flight takes when the sweep does not set it (the CLIs' defaults, except that a
            sweep flight ends hovering: only its tracking window is scored).
        side: which process takes it: 'vehicle' (``quad-sitl``) or 'offboard' (``quad-offboard``).
        flag: the command-line flag that carries it (``--noise-var``).
        choices: the allowed values of a str option (empty: any, e.g. a trajectory file).
        check: extra validation of a number, ``check(value) -> None or reason``.
        help: one line for ``quad-sweep --list-options``.
    """

    kind: type
    default: Any
    side: str
    flag: str
    help: str
    choices: tuple[str, ...] = ()
    check: Callable[[float], str | None] | None = None


def _non_negative(v: float) -> str | None:
    return None if math.isfinite(v) and v >= 0 else "must be a finite number >= 0"


def _positive(v: float) -> str | None:
    return None if math.isfinite(v) and v > 0 else "must be a finite number > 0"


def _variance(v: float) -> str | None:
    return None if math.isfinite(v) and 0 <= v <= 10 else "must be in [0, 10]"


#: Every option a sweep can set, with the defaults a single ``quad-fly --lockstep`` flight would use.
OPTIONS: dict[str, Option] = {
    "airframe": Option(str, "paper", "vehicle", "--airframe", "paper | realistic | PATH to an airframe TOML"),
    "noise_var": Option(float, 0.0, "vehicle", "--noise-var",
                        "variance of the position (m^2) and attitude (rad^2) telemetry noise", check=_variance),
    "trajectory": Option(str, "circle", "offboard", "--trajectory",
                         "hover | step | circle | helix | figure8 | fast_circle | S1..S5 | FILE.csv"),
    "radius_m": Option(float, None, "offboard", "--radius", "circle radius / figure-8 amplitude (m)", check=_positive),
    "period_s": Option(float, None, "offboard", "--period", "circle / figure-8 period (s)", check=_positive),
    "altitude_m": Option(float, None, "offboard", "--altitude", "altitude above home (m)", check=_positive),
    "duration_s": Option(float, None, "offboard", "--duration", "tracking time (s)", check=_positive),
    "hold_s": Option(float, 0.5, "offboard", "--hold", "hold before the transfer to the reference (s)",
                     check=_non_negative),
    "estimator": Option(str, "ekf", "offboard", "--estimator", "the offboard's estimator",
                        choices=("ekf", "ukf", "none")),
    "ekf_fuse": Option(str, "config", "offboard", "--ekf-fuse", "what the EKF fuses",
                       choices=("config", "all", "paper")),
    "ekf_noise": Option(str, "vehicle", "offboard", "--ekf-noise", "where the EKF's R comes from",
                        choices=("vehicle", "config")),
    "controller": Option(str, "nlqt", "offboard", "--controller", "nlqt (the paper's) or px4 (the vehicle's cascade)",
                         choices=("nlqt", "px4")),
    "output": Option(str, "actuators", "offboard", "--output", "the NLQT's setpoint message",
                     choices=("actuators", "attitude")),
    "end": Option(str, "hover", "offboard", "--end",
                  "after tracking: hover (a sweep's default: only tracking is scored, a fifth less CPU) or land",
                  choices=("hover", "land")),
    "rate_hz": Option(float, 250.0, "offboard", "--rate", "control and telemetry rate (Hz)", check=_positive),
    "noise_profile": Option(str, "paper", "vehicle", "--noise-profile", "which signals the vehicle noises",
                            choices=("paper", "full", "full-50hz")),
    "wind_speed_m_s": Option(float, None, "vehicle", "--wind-speed", "mean wind speed (m/s)", check=_non_negative),
    "wind_dir_deg": Option(float, None, "vehicle", "--wind-dir", "direction the wind blows FROM (deg)"),
    "wind_turb_m_s": Option(float, None, "vehicle", "--wind-turb", "Dryden turbulence sigma_w (m/s)",
                            check=_non_negative),
    "disturbance_observer": Option(float, None, "offboard", "--disturbance-observer",
                                   "disturbance observer bandwidth (rad/s, 0 off)", check=_non_negative),
    "model_mass_scale": Option(float, 1.0, "offboard", "--model-mass-scale", "design-model mass scale",
                               check=_positive),
    "model_inertia_scale": Option(float, 1.0, "offboard", "--model-inertia-scale", "design-model inertia scale",
                                  check=_positive),
    "config": Option(str, None, "offboard", "--config", "the offboard's design-model / gains TOML"),
}


@dataclass(frozen=True)
class Task:
    """One flight of a sweep.

    Attributes:
        options: every option of :data:`OPTIONS` that the sweep sets (fixed values and this cell's axis values);
            options it leaves out take their defaults when the flight runs.
        seed: the noise seed.
        link: 'memory' or 'udp'.
    """

    options: tuple[tuple[str, Any], ...]
    seed: int
    link: str

    @property
    def key(self) -> str:
        """A hash of the task (options, seed, link): equal for the same flight in any run of any sweep."""
        text = json.dumps({"options": dict(self.options), "seed": self.seed, "link": self.link}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def value(self, name: str) -> Any:
        """The value of option ``name`` in this flight (its default if the sweep does not set it)."""
        return dict(self.options).get(name, OPTIONS[name].default)

    def label(self) -> str:
        """A short human name: the option values and the seed."""
        parts = [f"{k}={v}" for k, v in self.options]
        return ", ".join([*parts, f"seed={self.seed}"])


@dataclass(frozen=True)
class Sweep:
    """A whole sweep: cells (the product of the axes) times seeds.

    Attributes:
        name: names the run folder.
        axes: option -> the values it takes, in the given order.
        fixed: option -> the value every flight takes.
        seeds: the seeds of every cell.
        link: 'memory' or 'udp'.
        metrics: the metrics the summary shows (report keys such as 'x', 'y', 'z').
    """

    name: str
    axes: dict[str, tuple[Any, ...]]
    fixed: dict[str, Any]
    seeds: tuple[int, ...]
    link: str = DEFAULT_LINK
    metrics: tuple[str, ...] = ("x", "y", "z")
    source: str = "<command line>"

    def cells(self) -> list[dict[str, Any]]:
        """Every combination of the axes' values, in order (the first axis varies slowest)."""
        names = list(self.axes)
        return [dict(zip(names, combo, strict=True)) for combo in itertools.product(*self.axes.values())]

    def tasks(self) -> list[Task]:
        """Every flight: each cell with each seed."""
        return [Task(tuple(sorted({**self.fixed, **cell}.items())), seed, self.link)
                for cell in self.cells() for seed in self.seeds]

    def describe(self) -> dict:
        """JSON-friendly definition (written beside the results)."""
        return {"name": self.name, "axes": {k: list(v) for k, v in self.axes.items()}, "fixed": self.fixed,
                "seeds": list(self.seeds), "link": self.link, "metrics": list(self.metrics), "source": self.source}


def _convert(name: str, value: Any, where: str) -> Any:
    """``value`` checked and converted for option ``name``; SweepError naming ``where`` otherwise."""
    opt = OPTIONS.get(name)
    if opt is None:
        raise SweepError(f"{where}: unknown option {name!r}; options are: {', '.join(sorted(OPTIONS))}")
    if opt.kind is str:
        if not isinstance(value, str):
            raise SweepError(f"{where}: {name} wants a string, got {value!r}")
        if opt.choices and value not in opt.choices:
            raise SweepError(f"{where}: {name} = {value!r}: choose one of {', '.join(opt.choices)}")
        return value
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise SweepError(f"{where}: {name} wants a number, got {value!r}")
    converted = opt.kind(value)
    if opt.kind is int and converted != value:
        raise SweepError(f"{where}: {name} wants a whole number, got {value!r}")
    if opt.check is not None:
        reason = opt.check(float(converted))
        if reason:
            raise SweepError(f"{where}: {name} = {value!r} {reason}")
    return converted


def _seeds(value: Any, where: str) -> tuple[int, ...]:
    if isinstance(value, int) and not isinstance(value, bool):
        if not 1 <= value <= 100000:
            raise SweepError(f"{where}: seeds = {value}: give a count from 1 to 100000 or a list of seeds")
        return tuple(range(value))
    if isinstance(value, list) and value and all(isinstance(s, int) and not isinstance(s, bool) and s >= 0
                                                 for s in value):
        if len(set(value)) != len(value):
            raise SweepError(f"{where}: seeds {value} repeat a seed")
        return tuple(value)
    raise SweepError(f"{where}: seeds wants a count (3) or a list of non-negative whole numbers ([0, 4, 7])")


def build_sweep(axes: Mapping[str, Sequence[Any]], fixed: Mapping[str, Any], seeds: Any, *, name: str = "sweep",
                link: str = DEFAULT_LINK, metrics: Sequence[str] = ("x", "y", "z"),
                source: str = "<command line>") -> Sweep:
    """A checked :class:`Sweep` (raises :class:`SweepError` naming ``source`` and the key at fault)."""
    if link not in LINKS:
        raise SweepError(f"{source}: link = {link!r}: choose one of {', '.join(LINKS)}")
    checked_axes: dict[str, tuple[Any, ...]] = {}
    for key, values in axes.items():
        if not isinstance(values, list | tuple) or not values:
            raise SweepError(f"{source}: axes.{key} wants a non-empty list of values")
        conv = tuple(_convert(key, v, f"{source}: axes.{key}") for v in values)
        if len(set(conv)) != len(conv):
            raise SweepError(f"{source}: axes.{key} repeats a value: {list(values)}")
        checked_axes[key] = conv
    checked_fixed = {k: _convert(k, v, f"{source}: fixed.{k}") for k, v in fixed.items()}
    both = set(checked_axes) & set(checked_fixed)
    if both:
        raise SweepError(f"{source}: {', '.join(sorted(both))} is both an axis and fixed: keep one")
    if not isinstance(name, str) or not name or any(c in name for c in "/\\\0"):
        raise SweepError(f"{source}: sweep.name = {name!r}: a plain, non-empty name (it names a folder)")
    metrics = tuple(metrics)
    if not metrics or not all(isinstance(m, str) for m in metrics):
        raise SweepError(f"{source}: summary.metrics wants a non-empty list of metric names")
    return Sweep(name, checked_axes, checked_fixed, _seeds(seeds, f"{source}: sweep.seeds"), link, metrics, source)


def load_sweep(path: Path) -> Sweep:
    """Read a sweep file (module docstring). Raises :class:`SweepError` naming the file and the key."""
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise SweepError(f"{path}: cannot read the sweep file: {exc.strerror or exc}") from exc
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise SweepError(f"{path}: not valid TOML: {exc}") from exc
    unknown = set(data) - {"sweep", "fixed", "axes", "summary"}
    if unknown:
        raise SweepError(f"{path}: unknown table(s) {', '.join(sorted(unknown))}; use [sweep], [fixed], [axes], "
                         "[summary]")
    head = data.get("sweep", {})
    bad = set(head) - {"name", "seeds", "link"}
    if bad:
        raise SweepError(f"{path}: [sweep] has unknown key(s) {', '.join(sorted(bad))}; use name, seeds, link")
    summary = data.get("summary", {})
    if set(summary) - {"metrics"}:
        raise SweepError(f"{path}: [summary] takes only 'metrics'")
    return build_sweep(data.get("axes", {}), data.get("fixed", {}), head.get("seeds", 1),
                       name=head.get("name", Path(path).stem), link=head.get("link", DEFAULT_LINK),
                       metrics=summary.get("metrics", ("x", "y", "z")), source=str(path))


def parse_assignment(text: str, many: bool) -> tuple[str, Any]:
    """``name=value`` (``many``: ``name=v1,v2,...``) from the command line, values as TOML scalars."""
    name, sep, rest = text.partition("=")
    name = name.strip()
    if not sep or not name or not rest.strip():
        raise SweepError(f"{text!r}: write NAME=VALUE{',VALUE...' if many else ''}")
    values = [_scalar(v.strip()) for v in rest.split(",")] if many else _scalar(rest.strip())
    return name, values


def _scalar(text: str) -> Any:
    """A number if ``text`` reads as one, else the string itself."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text
