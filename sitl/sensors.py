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
from typing import NamedTuple

import numpy as np

from sitl.dynamics import TrueState, on_time_grid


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
        self.sigma: tuple[float, ...] = tuple(math.sqrt(v) for v in var)  # standard deviation per axis
        self._noisy = any(s > 0.0 for s in self.sigma)  # a noise-free sensor reads the truth itself

    def due(self, t_s: float) -> bool:
        """True when a sample is due at simulated time ``t_s``; advances the schedule."""
        if t_s + 1e-9 < self.next_t_s:
            return False
        # A fixed grid: missed slots are skipped rather than burst.
        # Slots passed (t_s may be up to 1e-9 s before the slot: the quotient is then above -1, and int() truncates)
        n = int((t_s - self.next_t_s) / self.period_s + 1e-9) + 1
        self.next_t_s = on_time_grid(self.next_t_s + n * self.period_s)  # on the plant's time grid
        return True

    def measure(self, truth: Sequence[float]) -> tuple[float, ...]:
        """Truth plus noise, as a tuple (the truth is not modified; a noise-free sensor's reading is the truth's
        own tuple)."""
        if not self._noisy:
            return truth if type(truth) is tuple else tuple(truth)
        noise = self.rng.standard_normal(self.dim).tolist()  # one standard-normal draw per axis
        return tuple(v + n * s for v, n, s in zip(truth, noise, self.sigma, strict=True))


@dataclass(frozen=True)
class SensorConfig:
    """The vehicle's sensor set. Variances in SI units squared (m^2, (m/s)^2, rad^2, ...)."""

    position: SensorSpec = field(default_factory=lambda: SensorSpec(0.0, 250.0))
    velocity: SensorSpec = field(default_factory=lambda: SensorSpec(0.0, 250.0))
    attitude: SensorSpec = field(default_factory=lambda: SensorSpec(0.0, 250.0))
    rates: SensorSpec = field(default_factory=lambda: SensorSpec(0.0, 250.0))
    accel: SensorSpec = field(default_factory=lambda: SensorSpec(0.0, 250.0))
    gyro: SensorSpec = field(default_factory=lambda: SensorSpec(0.0, 250.0))


class Reading(NamedTuple):
    """One sensor's reading: its sample time (s) and values (the sensor's unit, shape (3,))."""

    t_s: float
    values: tuple[float, ...]


class SensorReadings(NamedTuple):
    """The latest reading of every sensor, each stamped with its own sample time (telemetry sends them so: a
    stream faster than its sensor repeats a stamp). A NamedTuple: a new one every sample."""

    pos_ned_m: Reading
    vel_ned_m_s: Reading
    euler_rad: Reading
    rate_frd_rad_s: Reading
    accel_frd_m_s2: Reading
    gyro_frd_rad_s: Reading

    @classmethod
    def at_rest(cls, gravity_m_s2: float) -> SensorReadings:
        """What the sensors of a vehicle at rest at the origin read before their first sample (t = 0)."""
        zero = Reading(0.0, (0.0, 0.0, 0.0))
        return cls(pos_ned_m=zero, vel_ned_m_s=zero, euler_rad=zero, rate_frd_rad_s=zero,
                   accel_frd_m_s2=Reading(0.0, (0.0, 0.0, -gravity_m_s2)), gyro_frd_rad_s=zero)


class SensorSuite:
    """All sensors of the vehicle, each with its own noise, rate and (shared, seeded) generator."""

    NAMES = ("position", "velocity", "attitude", "rates", "accel", "gyro")

    def __init__(self, config: SensorConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.sensors: dict[str, NoisySensor] = {
            name: NoisySensor(getattr(config, name), 3, rng) for name in self.NAMES
        }
        self._in_order = tuple(self.sensors.values())  # NAMES order = SensorReadings' field order
        #: Earliest time any sensor is due (s): lets the caller skip :meth:`sample` cheaply.
        self.next_due_s = 0.0

    def due(self, t_s: float) -> bool:
        """True when some sensor is due at ``t_s``."""
        return t_s + 1e-9 >= self.next_due_s

    def sample(self, truth: TrueState, latest: SensorReadings) -> SensorReadings:
        """``latest`` with the reading of every sensor due at ``truth``'s time replaced by a new one, taken from
        the true state (left untouched). The sensors sample (and draw their noise) in :attr:`NAMES` order."""
        t = truth.state.t_s
        if not self.due(t):
            return latest
        s = truth.state
        nxt = math.inf
        out = []
        for sensor, value, previous in zip(self._in_order, (s.pos_ned_m, s.vel_ned_m_s, truth.euler_rad,
                                                            s.rate_frd_rad_s, truth.specific_force_frd_m_s2,
                                                            s.rate_frd_rad_s), latest, strict=True):
            out.append(Reading(t, sensor.measure(value)) if sensor.due(t) else previous)
            if sensor.next_t_s < nxt:
                nxt = sensor.next_t_s
        self.next_due_s = nxt
        return SensorReadings._make(out)
