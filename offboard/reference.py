"""What a reference trajectory is: the Trajectory protocol, its samples, its closed form, a base class.

A trajectory is known in advance on ``[0, duration_s]`` (outside it, it holds its end point with zero
derivatives): the NLQT previews it over its horizon through :meth:`Trajectory.sample_flat_outputs` (the flat
outputs [x, y, z NED m, yaw rad] and their first three derivatives), or through :meth:`Trajectory.closed_form`
where it is a line plus sinusoids (:class:`HarmonicForm`). :class:`TrajectoryBase` gives ``sample``, the hold
and ``closed_form`` to a subclass that defines ``duration_s`` and :meth:`TrajectoryBase.flat_outputs` (and
:meth:`TrajectoryBase.harmonic_form` if it has a closed form). The trajectories themselves and the registry
``--trajectory`` reads are :mod:`offboard.trajectories`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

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


class HarmonicForm:
    """A reference's flat outputs in closed form: a line plus sinusoids in ``s = t - t0_s`` (t absolute, s).

    ``flat(t) = const + slope s + sum_h cos_coef[h] cos(w_h s) + sin_coef[h] sin(w_h s)``. Every coefficient
    array is (4 derivative orders, 4 outputs [x, y, z NED m, psi rad]) (per s^order); ``cos_coef`` /
    ``sin_coef`` are (H, 4, 4) for the H angular frequencies ``freqs_rad_s``. A form carries no time window: the
    trajectory that gives it (:meth:`Trajectory.closed_form`) says where it holds. Forms compare (and hash) by
    value, so a consumer can keep what it precomputed for a form as long as it is handed an equal one.
    """

    __slots__ = ("t0_s", "const", "slope", "freqs_rad_s", "cos_coef", "sin_coef", "_key")

    def __init__(self, t0_s: float, const: ArrayLike, slope: ArrayLike | None = None,
                 freqs_rad_s: tuple[float, ...] = (), cos_coef: ArrayLike | None = None,
                 sin_coef: ArrayLike | None = None) -> None:  # fmt: skip
        h = len(freqs_rad_s)
        self.t0_s = float(t0_s)
        self.const = np.array(const, dtype=float).reshape(4, 4)
        self.slope = np.zeros((4, 4)) if slope is None else np.array(slope, dtype=float).reshape(4, 4)
        self.freqs_rad_s = tuple(float(w) for w in freqs_rad_s)
        self.cos_coef = np.zeros((h, 4, 4)) if cos_coef is None else np.array(cos_coef, dtype=float).reshape(h, 4, 4)
        self.sin_coef = np.zeros((h, 4, 4)) if sin_coef is None else np.array(sin_coef, dtype=float).reshape(h, 4, 4)
        self._key = (self.t0_s, self.freqs_rad_s, self.const.tobytes(), self.slope.tobytes(),
                     self.cos_coef.tobytes(), self.sin_coef.tobytes())  # fmt: skip

    def __eq__(self, other: object) -> bool:
        return other is self or (isinstance(other, HarmonicForm) and self._key == other._key)

    def __hash__(self) -> int:
        return hash(self._key)

    def flat(self, t_s: ArrayLike) -> FloatArray:
        """Flat outputs (4, N, 4) at absolute times t_s (N,)."""
        s = np.atleast_1d(np.asarray(t_s, dtype=float)) - self.t0_s
        out = self.const[:, None, :] + self.slope[:, None, :] * s[None, :, None]
        for w, c, d in zip(self.freqs_rad_s, self.cos_coef, self.sin_coef, strict=True):
            out = out + c[:, None, :] * np.cos(w * s)[None, :, None] + d[:, None, :] * np.sin(w * s)[None, :, None]
        return out

    def shifted(self, t0_s: float, yaw_offset_rad: float = 0.0) -> HarmonicForm:
        """The same reference started at absolute time t0_s, its yaw offset by ``yaw_offset_rad``."""
        const = self.const.copy()
        const[0, 3] += yaw_offset_rad
        return HarmonicForm(t0_s, const, self.slope, self.freqs_rad_s, self.cos_coef, self.sin_coef)


@runtime_checkable
class Trajectory(Protocol):
    """A reference known in advance (the LQT feedforward previews it). Subclass :class:`TrajectoryBase` to get
    ``sample``, the hold outside ``[0, duration_s]`` and ``closed_form`` from two methods."""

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

    def closed_form(self, t_lo_s: float, t_hi_s: float) -> HarmonicForm | None:
        """The reference in closed form (a line plus sinusoids) if it equals one on all of [t_lo_s, t_hi_s];
        None: sample it (:meth:`sample_flat_outputs`). The NLQT then applies its feedforward filter exactly,
        without sampling the horizon (:mod:`offboard.nlqt`)."""
        ...


def reference_from_flat(t_s: float, d: FloatArray) -> Reference:
    """A Reference from one (4, 4) flat-output sample (derivative order x [x, y, z, yaw])."""
    return Reference(
        t_s=float(t_s),
        pos_ned_m=d[0, :3].copy(),
        vel_ned_m_s=d[1, :3].copy(),
        acc_ned_m_s2=d[2, :3].copy(),
        yaw_rad=float(d[0, 3]),
        yaw_rate_rad_s=float(d[1, 3]),
        jerk_ned_m_s3=d[3, :3].copy(),
    )


class TrajectoryBase:
    """What every trajectory shares: subclasses define ``duration_s`` and :meth:`flat_outputs` on times inside
    ``[0, duration_s]`` (and :meth:`harmonic_form` if they have a closed form); outside that range the
    reference holds its end point with zero derivatives."""

    duration_s: float

    def flat_outputs(self, t: FloatArray) -> FloatArray:
        """Flat outputs (4, N, 4) at times t (N,), all inside [0, duration_s]."""
        raise NotImplementedError

    def harmonic_form(self) -> HarmonicForm | None:
        """The closed form on all of [0, duration_s], or None (the default: there is none, e.g. a step)."""
        return None

    def sample_flat_outputs(self, t_s: ArrayLike) -> FloatArray:
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        tl = t.ravel().tolist()
        if tl and min(tl) >= 0.0 and max(tl) <= self.duration_s:
            return self.flat_outputs(t)
        out = self.flat_outputs(np.clip(t, 0.0, self.duration_s))
        outside = (t < 0.0) | (t > self.duration_s)
        out[1:, outside, :] = 0.0
        return out

    def sample(self, t_s: float) -> Reference:
        return reference_from_flat(t_s, self.sample_flat_outputs(np.array([t_s]))[:, 0, :])

    def closed_form(self, t_lo_s: float, t_hi_s: float) -> HarmonicForm | None:
        """:meth:`harmonic_form` when [t_lo_s, t_hi_s] lies in [0, duration_s] (outside, the reference holds)."""
        if not (t_lo_s >= 0.0 and t_hi_s <= self.duration_s):  # (the test sample_flat_outputs makes)
            return None
        return self.harmonic_form()


def constant_form(pos_ned_m: ArrayLike, yaw_rad: float) -> HarmonicForm:
    """The closed form of holding one point (zero derivatives)."""
    const = np.zeros((4, 4))
    const[0, :3] = pos_ned_m
    const[0, 3] = yaw_rad
    return HarmonicForm(0.0, const)
