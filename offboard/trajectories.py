"""Reference trajectories in NED with analytic derivatives (the S1..S5 references of PAPER.md).

Every trajectory is defined on ``[0, duration_s]``; outside it the reference holds the nearest end point with
zero derivatives (so a controller previewing past the end sees a stop). Each starts ON the trajectory at
``t = 0``: the t = 0 sample is a point of the path with the path's own velocity, so a vehicle initialised at
``sample(0)`` has no position jump. Circles are centred on the NED origin (``center_ne_m``) with phase 0 at
``t = 0``: start at ``(center_n + r, center_e, -altitude)``, moving east (counter-clockwise seen from above in
a north-east plot, i.e. psi of the velocity increasing). Altitude is positive up: NED ``z = -altitude_m``.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import CubicSpline

FloatArray = NDArray[np.float64]


class TrajectoryError(ValueError):
    """A trajectory cannot be built (bad name, bad parameter, bad CSV file)."""


@dataclass(frozen=True)
class Reference:
    """One reference sample. Vectors are NED, shape (3,)."""

    t_s: float
    pos_ned_m: FloatArray
    vel_ned_m_s: FloatArray
    acc_ned_m_s2: FloatArray
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0
    jerk_ned_m_s3: FloatArray | None = None


@dataclass(frozen=True)
class HarmonicForm:
    """Closed form of a reference's flat outputs on a window of absolute time [t0_s, t_end_s] (s): the
    reference that gave it equals it on the whole window (its users may reuse it for any times there).

    ``flat(t) = const + slope s + sum_h cos_coef[h] cos(w_h s) + sin_coef[h] sin(w_h s)``, ``s = t - t0_s``.
    Every coefficient array is (4 derivative orders, 4 outputs [x, y, z NED m, psi rad]) (per s^order);
    ``cos_coef`` / ``sin_coef`` are (H, 4, 4) for the H angular frequencies ``freqs_rad_s``. The NLQT applies
    its feedforward FIR to this form exactly instead of sampling the horizon
    (:meth:`offboard.nlqt.NlqtTranslation.update`).
    """

    t0_s: float
    t_end_s: float
    const: FloatArray
    slope: FloatArray
    freqs_rad_s: tuple[float, ...] = ()
    cos_coef: FloatArray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    sin_coef: FloatArray = field(default_factory=lambda: np.zeros((0, 4, 4)))

    def flat(self, t_s: ArrayLike) -> FloatArray:
        """Flat outputs (4, N, 4) at absolute times t_s (N,) (no clamping to the window)."""
        s = np.atleast_1d(np.asarray(t_s, dtype=float)) - self.t0_s
        out = self.const[:, None, :] + self.slope[:, None, :] * s[None, :, None]
        for w, c, d in zip(self.freqs_rad_s, self.cos_coef, self.sin_coef, strict=True):
            out = out + c[:, None, :] * np.cos(w * s)[None, :, None] + d[:, None, :] * np.sin(w * s)[None, :, None]
        return out

    def covers(self, t_lo_s: float, t_hi_s: float) -> bool:
        """True if [t_lo_s, t_hi_s] lies in the window (and is finite)."""
        return self.t0_s <= t_lo_s and t_hi_s <= self.t_end_s and t_hi_s < math.inf

    def shifted(self, t0_s: float, t_end_s: float, yaw_offset_rad: float = 0.0) -> HarmonicForm:
        """The same reference started at absolute time t0_s (window [t0_s, t_end_s] intersected with this one's
        length), its yaw offset by ``yaw_offset_rad``."""
        const = self.const.copy()
        const[0, 3] += yaw_offset_rad
        length = self.t_end_s - self.t0_s
        end = min(t_end_s, t0_s + length)
        while end - t0_s > length:  # rounded up: then a time covered here could be past this form's own end
            end = math.nextafter(end, -math.inf)
        return HarmonicForm(t0_s, end, const, self.slope, self.freqs_rad_s, self.cos_coef, self.sin_coef)


def harmonic_window(trajectory: object, t_lo_s: float, t_hi_s: float) -> HarmonicForm | None:
    """The trajectory's :class:`HarmonicForm` valid on all of [t_lo_s, t_hi_s], or None (no closed form
    there: the caller samples :meth:`Trajectory.sample_flat_outputs` instead)."""
    fn = getattr(trajectory, "harmonic_window", None)
    return fn(t_lo_s, t_hi_s) if fn is not None else None


@runtime_checkable
class Trajectory(Protocol):
    """A reference known in advance (the LQT feedforward previews it).

    Optionally also ``harmonic_window(t_lo_s, t_hi_s) -> HarmonicForm | None``: the reference in closed form
    where it is a sum of a line and sinusoids (circle, helix, figure eight, hover), which lets the NLQT apply
    its feedforward without sampling (:func:`harmonic_window`).
    """

    @property
    def duration_s(self) -> float:
        """Nominal length of the trajectory, s."""
        ...

    def sample(self, t_s: float) -> Reference:
        """Reference at time ``t_s`` (s)."""
        ...

    def sample_flat_outputs(self, t_s: ArrayLike) -> FloatArray:
        """Vectorised flat outputs [x, y, z (NED m), psi (rad)] and their derivatives at times ``t_s`` (N,).

        Returns array (4, N, 4): [derivative order 0..3, sample, output]. Orders above 1 of psi may be zero.
        """
        ...


def _reference_from_flat(t_s: float, d: FloatArray) -> Reference:
    """Build a Reference from one (4, 4) flat-output sample."""
    return Reference(
        t_s=float(t_s),
        pos_ned_m=d[0, :3].copy(),
        vel_ned_m_s=d[1, :3].copy(),
        acc_ned_m_s2=d[2, :3].copy(),
        yaw_rad=float(d[0, 3]),
        yaw_rate_rad_s=float(d[1, 3]),
        jerk_ned_m_s3=d[3, :3].copy(),
    )


class _Base:
    """Shared clamping logic: subclasses implement ``_flat`` on times inside [0, duration]."""

    duration_s: float
    yaw_rad: float = 0.0

    def _flat(self, t: FloatArray) -> FloatArray:  # (4, N, 4)
        raise NotImplementedError

    def sample_flat_outputs(self, t_s: ArrayLike) -> FloatArray:
        t = t_s if isinstance(t_s, np.ndarray) and t_s.ndim == 1 and t_s.dtype == np.float64 else \
            np.atleast_1d(np.asarray(t_s, dtype=float))  # fmt: skip
        tl = t.tolist() if t.ndim == 1 else t.ravel().tolist()  # (plain min/max: a third of numpy's on ~30 values)
        if tl and min(tl) >= 0.0 and max(tl) <= self.duration_s:
            return self._flat(t)
        out = self._flat(np.clip(t, 0.0, self.duration_s))
        outside = (t < 0.0) | (t > self.duration_s)
        out[1:, outside, :] = 0.0
        return out

    def sample(self, t_s: float) -> Reference:
        return _reference_from_flat(t_s, self.sample_flat_outputs(np.array([t_s]))[:, 0, :])

    def harmonic_form(self) -> HarmonicForm | None:
        """The closed form on [0, duration_s] (None: there is none, e.g. a step)."""
        return None

    def harmonic_window(self, t_lo_s: float, t_hi_s: float) -> HarmonicForm | None:
        """:meth:`harmonic_form` if [t_lo_s, t_hi_s] lies in [0, duration_s] (the reference holds outside)."""
        form = self.__dict__.get("_harmonic")
        if form is None:
            form = self.harmonic_form()
            if form is None:
                return None
            object.__setattr__(self, "_harmonic", form)
        return form if form.covers(t_lo_s, t_hi_s) else None


def _constant_form(pos_ned_m: ArrayLike, yaw_rad: float, t_end_s: float) -> HarmonicForm:
    const = np.zeros((4, 4))
    const[0, :3] = pos_ned_m
    const[0, 3] = yaw_rad
    return HarmonicForm(0.0, t_end_s, const, np.zeros((4, 4)))


@dataclass(frozen=True)
class HoverTrajectory(_Base):
    """Hold ``pos_ned_m`` at yaw ``yaw_rad``."""

    pos_ned_m: tuple[float, float, float] = (0.0, 0.0, -1.0)
    duration_s: float = 15.0
    yaw_rad: float = 0.0

    def _flat(self, t: FloatArray) -> FloatArray:
        out = np.zeros((4, t.size, 4))
        out[0, :, :3] = self.pos_ned_m
        out[0, :, 3] = self.yaw_rad
        return out

    def harmonic_form(self) -> HarmonicForm:
        return _constant_form(self.pos_ned_m, self.yaw_rad, self.duration_s)


@dataclass(frozen=True)
class StepTrajectory(_Base):
    """S1: position step from ``start_ned_m`` to ``end_ned_m`` at ``t_step_s`` (derivatives zero)."""

    start_ned_m: tuple[float, float, float] = (0.0, 0.0, -1.0)
    end_ned_m: tuple[float, float, float] = (1.0, 1.0, -2.0)
    t_step_s: float = 1.0
    duration_s: float = 10.0
    yaw_rad: float = 0.0

    def _flat(self, t: FloatArray) -> FloatArray:
        out = np.zeros((4, t.size, 4))
        after = t >= self.t_step_s
        out[0, :, :3] = np.where(after[:, None], np.asarray(self.end_ned_m), np.asarray(self.start_ned_m))
        out[0, :, 3] = self.yaw_rad
        return out


@dataclass(frozen=True)
class CircleTrajectory(_Base):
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
        # [x; y] derivative rows = M @ [cos(wt); sin(wt)], rows ordered (order, axis)
        M = r * np.array(
            [[1, 0], [0, 1], [0, -w], [w, 0], [-w * w, 0], [0, -w * w], [0, w**3], [-(w**3), 0]], dtype=float
        )
        object.__setattr__(self, "_M", M)
        # the same as (order, output, [cos, sin]) (4, 4, 2): z and yaw rows are zero
        m4 = np.zeros((4, 4, 2))
        m4[:, :2, :] = M.reshape(4, 2, 2)
        object.__setattr__(self, "_M4", m4)
        const = np.zeros((4, 1, 4))  # (order, -, output): the centre, altitude and yaw
        const[0, 0, :3] = (self.center_ne_m[0], self.center_ne_m[1], -self.altitude_m)
        const[0, 0, 3] = self.yaw_rad
        object.__setattr__(self, "_const", const)

    def _flat(self, t: FloatArray) -> FloatArray:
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
        const = self._const[:, 0, :].copy()
        slope = np.zeros((4, 4))
        const[1, 2] = slope[0, 2] = -self.climb_rate_m_s
        w = 2.0 * math.pi / self.period_s
        return HarmonicForm(0.0, self.duration_s, const, slope, (w,), self._M4[None, :, :, 0].copy(),
                            self._M4[None, :, :, 1].copy())  # fmt: skip


@dataclass(frozen=True)
class FigureEightTrajectory(_Base):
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

    def _flat(self, t: FloatArray) -> FloatArray:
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
        w = 2.0 * math.pi / self.period_s
        a, b = self.amplitude_m, 0.5 * self.amplitude_m
        base = _constant_form((0.0, 0.0, -self.altitude_m), self.yaw_rad, self.duration_s)
        cos_c, sin_c = np.zeros((2, 4, 4)), np.zeros((2, 4, 4))
        sin_c[0, 0, 0], cos_c[0, 1, 0], sin_c[0, 2, 0], cos_c[0, 3, 0] = a, a * w, -a * w * w, -a * w**3
        sin_c[1, 0, 1], cos_c[1, 1, 1], sin_c[1, 2, 1], cos_c[1, 3, 1] = b, 2 * b * w, -4 * b * w * w, -8 * b * w**3
        return HarmonicForm(0.0, self.duration_s, base.const, base.slope, (w, 2.0 * w), cos_c, sin_c)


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
        return _reference_from_flat(t_s, d)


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


def make_trajectory(
    name: str,
    radius_m: float | None = None,
    period_s: float | None = None,
    altitude_m: float | None = None,
) -> Trajectory:
    """Build a standard reference by name.

    Args:
        name: ``S1``/``step``, ``S2``/``circle``, ``S3``/``helix``, ``S4``/``figure8``,
        ``S5``/``fast_circle``,
            ``hover``, or a path ending in ``.csv``. Case-insensitive.
        radius_m: circle radius (S2, S3, S5) or figure-eight x amplitude (S4), m.
        period_s: period of the circle / figure eight, s.
        altitude_m: altitude above the NED origin (positive up, z = -altitude), m.

    Raises:
        TrajectoryError: unknown name or invalid parameter.
    """
    key = name.strip().lower()
    if key.endswith(".csv"):
        return CsvTrajectory.from_file(name)
    for label, val in (("radius_m", radius_m), ("period_s", period_s), ("altitude_m", altitude_m)):
        if val is not None and not math.isfinite(val):
            raise TrajectoryError(f"{label} = {val!r}: must be finite")
    alt = 1.0 if altitude_m is None else altitude_m
    if key in ("s1", "step"):
        if radius_m is not None or period_s is not None:
            raise TrajectoryError("step (S1) takes only altitude_m (the start altitude)")
        return StepTrajectory(start_ned_m=(0.0, 0.0, -alt), end_ned_m=(1.0, 1.0, -alt - 1.0))
    if key == "hover":
        return HoverTrajectory(pos_ned_m=(0.0, 0.0, -alt))
    if key in ("s2", "circle"):
        return CircleTrajectory(radius_m=_or(radius_m, 1.0), period_s=_or(period_s, 5.0), altitude_m=alt)
    if key in ("s3", "helix"):
        return CircleTrajectory(
            radius_m=_or(radius_m, 1.0), period_s=_or(period_s, 5.0), altitude_m=alt, climb_rate_m_s=0.1
        )
    if key in ("s4", "figure8", "figure_eight"):
        return FigureEightTrajectory(
            amplitude_m=_or(radius_m, 1.0), period_s=_or(period_s, 8.0), altitude_m=alt
        )
    if key in ("s5", "fast_circle"):
        return CircleTrajectory(radius_m=_or(radius_m, 2.0), period_s=_or(period_s, 4.0), altitude_m=alt)
    raise TrajectoryError(
        f"unknown trajectory {name!r}: choose S1/step, S2/circle, S3/helix, S4/figure8, S5/fast_circle, "
        "hover or a .csv file"
    )
