"""Reference trajectories in NED with analytic derivatives (the S1..S5 references of docs/paper.md).

Every trajectory is defined on ``[0, duration_s]``; outside it the reference holds the nearest end point with
zero derivatives (so a controller previewing past the end sees a stop). Each starts ON the trajectory at
``t = 0``: the t = 0 sample is a point of the path with the path's own velocity, so a vehicle initialised at
``sample(0)`` has no position jump. Circles are centred on the NED origin (``center_ne_m``) with phase 0 at
``t = 0``: start at ``(center_n + r, center_e, -altitude)``, moving east (counter-clockwise seen from above in
a north-east plot, i.e. psi of the velocity increasing). Altitude is positive up: NED ``z = -altitude_m``.
What a trajectory is (the protocol, its closed form, the base class) is :mod:`offboard.reference`.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import CubicSpline

from offboard.reference import (
    HarmonicForm,
    Reference,
    Trajectory,
    TrajectoryBase,
    TrajectoryError,
    constant_form,
    reference_from_flat,
)

FloatArray = NDArray[np.float64]

__all__ = ["TRAJECTORIES", "CircleTrajectory", "CsvTrajectory", "FigureEightTrajectory", "HarmonicForm",
           "HoverTrajectory", "Reference", "StepTrajectory", "Trajectory", "TrajectoryBase", "TrajectoryError",
           "make_trajectory"]  # fmt: skip


@dataclass(frozen=True)
class HoverTrajectory(TrajectoryBase):
    """Hold ``pos_ned_m`` at yaw ``yaw_rad``."""

    pos_ned_m: tuple[float, float, float] = (0.0, 0.0, -1.0)
    duration_s: float = 15.0
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "_form", constant_form(self.pos_ned_m, self.yaw_rad))

    def flat_outputs(self, t: FloatArray) -> FloatArray:
        out = np.zeros((4, t.size, 4))
        out[0, :, :3] = self.pos_ned_m
        out[0, :, 3] = self.yaw_rad
        return out

    def harmonic_form(self) -> HarmonicForm:
        return self._form


@dataclass(frozen=True)
class StepTrajectory(TrajectoryBase):
    """S1: position step from ``start_ned_m`` to ``end_ned_m`` at ``t_step_s`` (derivatives zero)."""

    start_ned_m: tuple[float, float, float] = (0.0, 0.0, -1.0)
    end_ned_m: tuple[float, float, float] = (1.0, 1.0, -2.0)
    t_step_s: float = 1.0
    duration_s: float = 10.0
    yaw_rad: float = 0.0

    def flat_outputs(self, t: FloatArray) -> FloatArray:
        out = np.zeros((4, t.size, 4))
        after = t >= self.t_step_s
        out[0, :, :3] = np.where(after[:, None], np.asarray(self.end_ned_m), np.asarray(self.start_ned_m))
        out[0, :, 3] = self.yaw_rad
        return out


@dataclass(frozen=True)
class CircleTrajectory(TrajectoryBase):
    """S2 (circle), S3 (helix, ``climb_rate_m_s`` > 0 climbs), S5 (fast circle).

    pos = (c_n + r cos(w t), c_e + r sin(w t), -(altitude + climb t)), w = 2 pi / period.
    """

    radius_m: float = 1.0
    period_s: float = 5.0
    altitude_m: float = 1.0
    climb_rate_m_s: float = 0.0
    duration_s: float = 15.0
    center_ne_m: tuple[float, float] = (0.0, 0.0)
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        _require_positive("radius_m", self.radius_m)
        _require_positive("period_s", self.period_s)
        _require_positive("duration_s", self.duration_s)
        w, r = 2.0 * math.pi / self.period_s, self.radius_m
        # flat outputs = M4 @ [cos(wt), sin(wt)] + const: M4 (order, output, [cos, sin]), z and yaw rows zero
        m4 = np.zeros((4, 4, 2))
        m4[:, :2, :] = r * np.array([[[1, 0], [0, 1]], [[0, -w], [w, 0]], [[-w * w, 0], [0, -w * w]],
                                     [[0, w**3], [-(w**3), 0]]])  # fmt: skip
        const = np.zeros((4, 1, 4))  # (order, -, output): the centre, altitude and yaw
        const[0, 0, :3] = (self.center_ne_m[0], self.center_ne_m[1], -self.altitude_m)
        const[0, 0, 3] = self.yaw_rad
        object.__setattr__(self, "_M4", m4)
        object.__setattr__(self, "_const", const)
        form_const, slope = const[:, 0, :].copy(), np.zeros((4, 4))
        form_const[1, 2] = slope[0, 2] = -self.climb_rate_m_s
        object.__setattr__(self, "_form", HarmonicForm(0.0, form_const, slope, (w,), m4[None, :, :, 0],
                                                       m4[None, :, :, 1]))  # fmt: skip

    def flat_outputs(self, t: FloatArray) -> FloatArray:
        wt = (2.0 * math.pi / self.period_s) * t
        cs = np.empty((2, t.size))
        np.cos(wt, out=cs[0])
        np.sin(wt, out=cs[1])
        out = (self._M4 @ cs).transpose(0, 2, 1) + self._const  # (4, N, 4), a new array
        if self.climb_rate_m_s != 0.0:
            out[0, :, 2] -= self.climb_rate_m_s * t
            out[1, :, 2] = -self.climb_rate_m_s
        return out

    def harmonic_form(self) -> HarmonicForm:
        return self._form


@dataclass(frozen=True)
class FigureEightTrajectory(TrajectoryBase):
    """S4: x = A sin(w t), y = (A/2) sin(2 w t), z = -altitude; w = 2 pi / period. Starts at the crossing."""

    amplitude_m: float = 1.0
    period_s: float = 8.0
    altitude_m: float = 1.0
    duration_s: float = 16.0
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        _require_positive("amplitude_m", self.amplitude_m)
        _require_positive("period_s", self.period_s)
        _require_positive("duration_s", self.duration_s)
        w = 2.0 * math.pi / self.period_s
        a, b = self.amplitude_m, 0.5 * self.amplitude_m
        cos_c, sin_c = np.zeros((2, 4, 4)), np.zeros((2, 4, 4))
        sin_c[0, 0, 0], cos_c[0, 1, 0], sin_c[0, 2, 0], cos_c[0, 3, 0] = a, a * w, -a * w * w, -a * w**3
        sin_c[1, 0, 1], cos_c[1, 1, 1], sin_c[1, 2, 1], cos_c[1, 3, 1] = b, 2 * b * w, -4 * b * w * w, -8 * b * w**3
        base = constant_form((0.0, 0.0, -self.altitude_m), self.yaw_rad)
        object.__setattr__(self, "_form", HarmonicForm(0.0, base.const, None, (w, 2.0 * w), cos_c, sin_c))

    def flat_outputs(self, t: FloatArray) -> FloatArray:
        w = 2.0 * math.pi / self.period_s
        a, b = self.amplitude_m, 0.5 * self.amplitude_m
        s1, c1, s2, c2 = np.sin(w * t), np.cos(w * t), np.sin(2 * w * t), np.cos(2 * w * t)
        out = np.zeros((4, t.size, 4))
        out[0, :, 0], out[0, :, 1], out[0, :, 2] = a * s1, b * s2, -self.altitude_m
        out[1, :, 0], out[1, :, 1] = a * w * c1, 2 * b * w * c2
        out[2, :, 0], out[2, :, 1] = -a * w * w * s1, -4 * b * w * w * s2
        out[3, :, 0], out[3, :, 1] = -a * w**3 * c1, -8 * b * w**3 * c2
        out[0, :, 3] = self.yaw_rad
        return out

    def harmonic_form(self) -> HarmonicForm:
        return self._form


@dataclass(frozen=True)
class CsvTrajectory:
    """Waypoints from a CSV file with header ``t,x,y,z,yaw`` (s, NED m, rad), any column order.

    Interpolated by a clamped cubic spline (zero velocity at both ends, consistent with the hold outside
    [t_first, t_last]); velocity, acceleration, jerk and yaw rate are the spline's derivatives. Yaw is
    unwrapped
    before interpolation (and wrapped to [-pi, pi) in :meth:`sample`). ``duration_s`` is the last time stamp.
    """

    path: Path
    _t: FloatArray = field(repr=False)
    _spline: CubicSpline = field(repr=False)

    @classmethod
    def from_file(cls, path: str | Path) -> CsvTrajectory:
        """Parse and validate ``path``. Raises TrajectoryError naming the file, line and problem."""
        p = Path(path)
        t, xyz, yaw = _read_csv(p)
        return cls(path=p, _t=t, _spline=CubicSpline(t, np.column_stack([xyz, yaw]), bc_type="clamped"))

    @property
    def duration_s(self) -> float:
        return float(self._t[-1])

    def sample_flat_outputs(self, t_s: ArrayLike) -> FloatArray:
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        tc = np.clip(t, self._t[0], self._t[-1])
        out = np.stack([self._spline(tc, nu) for nu in range(4)])
        outside = (t < self._t[0]) | (t > self._t[-1])
        if outside.any():
            out[1:, outside, :] = 0.0
        return out

    def sample(self, t_s: float) -> Reference:
        d = self.sample_flat_outputs(np.array([t_s]))[:, 0, :]
        d[0, 3] = (d[0, 3] + math.pi) % (2 * math.pi) - math.pi
        return reference_from_flat(t_s, d)

    def closed_form(self, t_lo_s: float, t_hi_s: float) -> HarmonicForm | None:
        """None: a spline is sampled."""
        return None


_CSV_COLUMNS = ("t", "x", "y", "z", "yaw")


def _read_csv(path: Path) -> tuple[FloatArray, FloatArray, FloatArray]:
    try:
        with path.open(newline="") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise TrajectoryError(f"{path}: cannot read trajectory file ({exc.strerror or exc})") from exc
    if not rows:
        raise TrajectoryError(f"{path}:1: empty file, expected header {','.join(_CSV_COLUMNS)}")
    header = [h.strip().lower() for h in rows[0]]
    if sorted(header) != sorted(_CSV_COLUMNS):
        raise TrajectoryError(
            f"{path}:1: header {','.join(header)!r} must name exactly the columns {','.join(_CSV_COLUMNS)}"
        )
    idx = [header.index(c) for c in _CSV_COLUMNS]
    data: list[list[float]] = []
    for lineno, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise TrajectoryError(f"{path}:{lineno}: expected {len(header)} values, found {len(row)}")
        values = []
        for col in idx:
            try:
                v = float(row[col])
            except ValueError:
                raise TrajectoryError(
                    f"{path}:{lineno}: {header[col]} = {row[col]!r} is not a number"
                ) from None
            if not math.isfinite(v):
                raise TrajectoryError(f"{path}:{lineno}: {header[col]} = {row[col]!r} is not finite")
            values.append(v)
        if values[0] < 0.0:
            raise TrajectoryError(f"{path}:{lineno}: t = {values[0]} must be >= 0")
        if data and values[0] <= data[-1][0]:
            raise TrajectoryError(
                f"{path}:{lineno}: t = {values[0]} is not strictly greater than the previous "
                f"t = {data[-1][0]}"
            )
        data.append(values)
    if len(data) < 2:
        raise TrajectoryError(f"{path}: need at least 2 data rows, found {len(data)}")
    arr = np.asarray(data)
    return arr[:, 0], arr[:, 1:4], np.unwrap(arr[:, 4])


def _require_positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise TrajectoryError(f"{name} = {value!r}: must be a finite number > 0")


def _or(value: float | None, default: float) -> float:
    return default if value is None else float(value)


def _step(radius_m: float | None, period_s: float | None, altitude_m: float) -> Trajectory:
    if radius_m is not None or period_s is not None:
        raise TrajectoryError("step (S1) takes only altitude_m (the start altitude)")
    return StepTrajectory(start_ned_m=(0.0, 0.0, -altitude_m), end_ned_m=(1.0, 1.0, -altitude_m - 1.0))


#: name -> factory(radius_m | None, period_s | None, altitude_m) of the references ``--trajectory`` knows
#: (lower case; a path ending in .csv is read as waypoints). Add an entry to offer a new trajectory by name.
TRAJECTORIES: dict[str, Callable[[float | None, float | None, float], Trajectory]] = {
    "step": _step,
    "hover": lambda r, p, alt: HoverTrajectory(pos_ned_m=(0.0, 0.0, -alt)),
    "circle": lambda r, p, alt: CircleTrajectory(radius_m=_or(r, 1.0), period_s=_or(p, 5.0), altitude_m=alt),
    "helix": lambda r, p, alt: CircleTrajectory(radius_m=_or(r, 1.0), period_s=_or(p, 5.0), altitude_m=alt,
                                                climb_rate_m_s=0.1),
    "figure8": lambda r, p, alt: FigureEightTrajectory(amplitude_m=_or(r, 1.0), period_s=_or(p, 8.0),
                                                       altitude_m=alt),
    "fast_circle": lambda r, p, alt: CircleTrajectory(radius_m=_or(r, 2.0), period_s=_or(p, 4.0), altitude_m=alt),
}  # fmt: skip
#: the paper's names of the same references
ALIASES = {"s1": "step", "s2": "circle", "s3": "helix", "s4": "figure8", "figure_eight": "figure8",
           "s5": "fast_circle"}  # fmt: skip


def make_trajectory(
    name: str,
    radius_m: float | None = None,
    period_s: float | None = None,
    altitude_m: float | None = None,
) -> Trajectory:
    """Build a reference by name (:data:`TRAJECTORIES`, :data:`ALIASES`) or from a CSV file.

    Args:
        name: ``S1``/``step``, ``S2``/``circle``, ``S3``/``helix``, ``S4``/``figure8``, ``S5``/``fast_circle``,
            ``hover``, any other key of :data:`TRAJECTORIES`, or a path ending in ``.csv``. Case-insensitive.
        radius_m: circle radius (S2, S3, S5) or figure-eight x amplitude (S4), m.
        period_s: period of the circle / figure eight, s.
        altitude_m: altitude above the NED origin (positive up, z = -altitude), m (default 1).

    Raises:
        TrajectoryError: unknown name or invalid parameter.
    """
    key = name.strip().lower()
    if key.endswith(".csv"):
        return CsvTrajectory.from_file(name)
    for label, val in (("radius_m", radius_m), ("period_s", period_s), ("altitude_m", altitude_m)):
        if val is not None and not math.isfinite(val):
            raise TrajectoryError(f"{label} = {val!r}: must be finite")
    factory = TRAJECTORIES.get(ALIASES.get(key, key))
    if factory is None:
        raise TrajectoryError(
            f"unknown trajectory {name!r}: choose S1/step, S2/circle, S3/helix, S4/figure8, S5/fast_circle, "
            f"hover{''.join(', ' + k for k in TRAJECTORIES if k not in ALIASES.values() and k != 'hover')} "
            "or a .csv file"
        )
    return factory(radius_m, period_s, 1.0 if altitude_m is None else altitude_m)
