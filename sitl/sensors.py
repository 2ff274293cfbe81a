"""Sensors: noisy, rate-limited readings taken from the true state.

Each sensor has its own Gaussian noise variance (per axis), its own sample rate (in simulated time) and
draws from a seeded :class:`numpy.random.Generator` that the caller passes in. A reading is a new tuple;
noise never touches the true state. The paper's variances (0, 0.001, 0.005, 0.009) are plain values of
``variance``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from sitl.dynamics import Quadrotor


@dataclass(frozen=True)
class SensorSpec:
    """Noise and rate of one sensor.

    Attributes:
        variance: noise variance per axis (unit^2), a scalar (same on all axes) or one per axis.
        rate_hz: samples per simulated second; 0 disables the sensor.
    """

    variance: float | tuple[float, ...] = 0.0
    rate_hz: float = 250.0

    def __post_init__(self) -> None:
        var = self.variance if isinstance(self.variance, tuple) else (self.variance,)
        if not all(math.isfinite(v) and v >= 0.0 for v in var):
            raise ValueError(f"sensor variance must be finite and >= 0, got {self.variance!r}")
        if not (math.isfinite(self.rate_hz) and 0.0 <= self.rate_hz <= 10000.0):
            raise ValueError(f"sensor rate_hz must be in [0, 10000], got {self.rate_hz!r}")


class NoisySensor:
    """One vector sensor: adds N(0, variance) to a truth vector, at most ``rate_hz`` times a second.

    Args:
        spec: noise and rate.
        dim: vector size.
        rng: the random generator (seeded by the caller; one seed gives one stream).
    """

    def __init__(self, spec: SensorSpec, dim: int, rng: np.random.Generator) -> None:
        var = spec.variance if isinstance(spec.variance, tuple) else (spec.variance,) * dim
        if len(var) != dim:
            raise ValueError(f"variance has {len(var)} values for a {dim}-axis sensor")
        self.spec = spec
        self.dim = dim
        self.rng = rng
        self._set_sigma(var)
        self.period_s = 1.0 / spec.rate_hz if spec.rate_hz > 0 else math.inf
        self.next_t_s = 0.0

    def set_variance(self, variance: float | Sequence[float]) -> None:
        """Change the noise variance (unit^2) at run time."""
        var = (variance,) * self.dim if isinstance(variance, int | float) else tuple(variance)
        if len(var) != self.dim or not all(math.isfinite(v) and v >= 0 for v in var):
            raise ValueError(f"bad variance {variance!r}")
        self._set_sigma(var)

    def _set_sigma(self, var: Sequence[float]) -> None:
        self.sigma = np.sqrt(np.asarray(var, dtype=float))
        self._sigma = tuple(self.sigma.tolist())  # the same values as Python floats (cheaper per sample)
        self._noisy = bool(np.any(self.sigma > 0.0))

    def due(self, t_s: float) -> bool:
        """True when a sample is due at simulated time ``t_s``; advances the schedule."""
        if t_s + 1e-9 < self.next_t_s:
            return False
        # Keep a fixed grid; skip missed slots rather than bursting.
        n = math.floor((t_s - self.next_t_s) / self.period_s + 1e-9) + 1
        self.next_t_s += n * self.period_s
        return True

    def measure(self, truth: Sequence[float]) -> tuple[float, ...]:
        """Truth plus noise, as a new tuple (the truth is not modified)."""
        if not self._noisy:
            return tuple(truth)
        # One standard-normal draw per axis, scaled by sigma: the same float64 arithmetic as numpy's, in floats.
        noise = self.rng.standard_normal(self.dim).tolist()
        if self.dim == 3:  # every sensor of the vehicle: unrolled
            t0, t1, t2 = truth
            n0, n1, n2 = noise
            s0, s1, s2 = self._sigma
            return (t0 + n0 * s0, t1 + n1 * s1, t2 + n2 * s2)
        return tuple(v + n * s for v, n, s in zip(truth, noise, self._sigma, strict=True))


@dataclass(frozen=True)
class SensorConfig:
    """The vehicle's sensor set. Variances in SI units squared (m^2, (m/s)^2, rad^2, ...)."""

    position: SensorSpec = field(default_factory=lambda: SensorSpec(0.0, 250.0))
    velocity: SensorSpec = field(default_factory=lambda: SensorSpec(0.0, 250.0))
    attitude: SensorSpec = field(default_factory=lambda: SensorSpec(0.0, 250.0))
    rates: SensorSpec = field(default_factory=lambda: SensorSpec(0.0, 250.0))
    accel: SensorSpec = field(default_factory=lambda: SensorSpec(0.0, 250.0))
    gyro: SensorSpec = field(default_factory=lambda: SensorSpec(0.0, 250.0))


@dataclass(frozen=True)
class Readings:
    """The sensor readings due at one instant (None: that sensor is not due)."""

    t_s: float
    pos_ned_m: tuple[float, ...] | None = None
    vel_ned_m_s: tuple[float, ...] | None = None
    euler_rad: tuple[float, ...] | None = None
    rate_frd_rad_s: tuple[float, ...] | None = None
    accel_frd_m_s2: tuple[float, ...] | None = None
    gyro_frd_rad_s: tuple[float, ...] | None = None


class SensorSuite:
    """All sensors of the vehicle, each with its own noise, rate and (shared, seeded) generator."""

    NAMES = ("position", "velocity", "attitude", "rates", "accel", "gyro")

    def __init__(self, config: SensorConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.sensors: dict[str, NoisySensor] = {
            name: NoisySensor(getattr(config, name), 3, rng) for name in self.NAMES
        }
        #: Earliest time any sensor is due (s): lets the caller skip :meth:`sample` cheaply.
        self.next_due_s = 0.0

    def sample(self, plant: Quadrotor) -> Readings:
        """Readings due at the plant's current time, from its true state (left untouched)."""
        out: dict[str, tuple[float, tuple[float, ...]]] = {}
        self.sample_into(plant, out)
        return Readings(t_s=plant.t_s, **{name: values for name, (_, values) in out.items()})

    def sample_into(self, plant: Quadrotor, latest: dict[str, tuple[float, tuple[float, ...]]]) -> None:
        """Store each reading due at the plant's current time in ``latest`` (a :class:`Readings` field name ->
        (sample time s, values)); readings not due are left as they are. The sensors sample (and draw their
        noise) in :attr:`NAMES` order."""
        t = plant.t_s
        if t + 1e-9 < self.next_due_s:
            return
        pos, vel, att, rates, accel, gyro = self.sensors.values()  # NAMES order
        x = plant.x
        if pos.due(t):
            latest["pos_ned_m"] = (t, pos.measure(x[0:3]))
        if vel.due(t):
            latest["vel_ned_m_s"] = (t, vel.measure(x[3:6]))
        if att.due(t):
            latest["euler_rad"] = (t, att.measure(plant.euler_rad()))
        if rates.due(t):
            latest["rate_frd_rad_s"] = (t, rates.measure(x[10:13]))
        if accel.due(t):
            latest["accel_frd_m_s2"] = (t, accel.measure(plant.specific_force_frd_m_s2()))
        if gyro.due(t):
            latest["gyro_frd_rad_s"] = (t, gyro.measure(x[10:13]))
        self.next_due_s = min(pos.next_t_s, vel.next_t_s, att.next_t_s, rates.next_t_s, accel.next_t_s,
                              gyro.next_t_s)
