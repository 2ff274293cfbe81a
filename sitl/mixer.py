"""Plus-configuration rotor geometry, mixing and inverse mixing.

Everything sign-related is derived from one table, :data:`ROTORS` (the paper's Fig. 1):

====== ======== ============== ==================================
rotor  position  (x, y) FRD     spin seen from above
====== ======== ============== ==================================
1      front    (+l, 0)        clockwise        (+z FRD, "down")
2      right    (0, +l)        anticlockwise    (-z FRD)
3      rear     (-l, 0)        clockwise
4      left     (0, -l)        anticlockwise
====== ======== ============== ==================================

Thrust ``T_i = b Om_i^2`` acts along -z body at the rotor position, so its torque is
``r_i x (0, 0, -T_i) = (-y_i T_i, x_i T_i, 0)``. A rotor spinning with angular velocity ``s_i Om_i`` about
+z body (``s_i = +1`` clockwise from above) drags the body the other way: yaw torque ``-s_i d Om_i^2``.
From this table:

* ``U1 = b sum(Om_i^2)``, ``U2 = l b (Om4^2 - Om2^2)``, ``U3 = l b (Om1^2 - Om3^2)``,
  ``U4 = d (Om2^2 + Om4^2 - Om1^2 - Om3^2)`` (docs/paper.md);
* the rotors' angular momentum along +z body is ``h_z = Jr sum(s_i Om_i) = -Jr Om`` with the paper's
  residual speed ``Om = Om2 + Om4 - Om1 - Om3``; the gyroscopic torque on the body is ``-w x (0, 0, h_z)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from sitl.airframe import Airframe


@dataclass(frozen=True)
class RotorGeometry:
    """One rotor: position in body FRD (units of arm length) and spin sign (+1 = clockwise from above)."""

    x: float
    y: float
    spin: int


#: The plus configuration of the paper's Fig. 1 (rotor 1 front, 2 right, 3 rear, 4 left).
ROTORS: tuple[RotorGeometry, ...] = (
    RotorGeometry(1.0, 0.0, +1),
    RotorGeometry(0.0, 1.0, -1),
    RotorGeometry(-1.0, 0.0, +1),
    RotorGeometry(0.0, -1.0, -1),
)

SPIN_SIGNS: tuple[int, int, int, int] = tuple(r.spin for r in ROTORS)  # type: ignore[assignment]


class MixResult(NamedTuple):
    """Output of inverse mixing (a NamedTuple: one is built every control tick).

    Attributes:
        speeds_rad_s: rotor speed commands, shape (4,), each inside the airframe's limits.
        saturated: per rotor, True when the exact solution was clamped to a limit.
        achieved: (U1 N, U2 N m, U3 N m, U4 N m) that the clamped speeds really produce.
    """

    speeds_rad_s: tuple[float, float, float, float]
    saturated: tuple[bool, bool, bool, bool]
    achieved: tuple[float, float, float, float]

    @property
    def any_saturated(self) -> bool:
        """True when at least one rotor was clamped."""
        return any(self.saturated)


class Mixer:
    """Maps squared rotor speeds to (U1, U2, U3, U4) and back, for one airframe.

    The 4x4 mixing matrix ``M`` (``[U1, U2, U3, U4]^T = M [Om1^2 .. Om4^2]^T``) is built from :data:`ROTORS`;
    inverse mixing uses ``M^-1`` and clamps each ``Om_i^2`` to ``[Om_min^2, Om_max^2]``.
    """

    def __init__(self, airframe: Airframe) -> None:
        b = airframe.rotor.thrust_coeff_n_s2
        d = airframe.rotor.drag_coeff_n_m_s2
        arm = airframe.body.arm_length_m
        rows = [
            [b for _ in ROTORS],
            [-r.y * arm * b for r in ROTORS],
            [r.x * arm * b for r in ROTORS],
            [-r.spin * d for r in ROTORS],
        ]
        self.matrix = np.array(rows, dtype=float)
        # With d = 0 there is no yaw authority: the pseudo-inverse splits the remaining freedom evenly.
        inv = np.linalg.pinv(self.matrix) if d == 0.0 else np.linalg.inv(self.matrix)
        self._m = tuple(tuple(float(v) for v in row) for row in self.matrix)
        self._inv = tuple(tuple(float(v) for v in row) for row in inv)
        self.speed_min_rad_s = airframe.rotor.speed_min_rad_s
        self.speed_max_rad_s = airframe.rotor.speed_max_rad_s
        self._sq_min = self.speed_min_rad_s**2
        self._sq_max = self.speed_max_rad_s**2

    def mix(self, speeds_rad_s: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
        """Rotor speeds (rad/s, shape (4,)) -> (U1 N, U2 N m, U3 N m, U4 N m)."""
        w1, w2, w3, w4 = speeds_rad_s
        s1, s2, s3, s4 = w1 * w1, w2 * w2, w3 * w3, w4 * w4
        u = []
        for row in self._m:  # (a plain loop: a generator costs twice as much, and this runs every control tick)
            u.append(row[0] * s1 + row[1] * s2 + row[2] * s3 + row[3] * s4)
        return tuple(u)  # type: ignore[return-value]

    def inverse(self, u1_n: float, u2_n_m: float, u3_n_m: float, u4_n_m: float) -> MixResult:
        """(U1 N, U2 N m, U3 N m, U4 N m) -> rotor speeds, clamped to the rotor limits.

        Non-finite inputs are treated as zero (the caller is expected to have rejected them already);
        the result is then flagged as saturated on every rotor so the event is never hidden.
        """
        u1, u2, u3, u4 = u1_n, u2_n_m, u3_n_m, u4_n_m
        bad = not all(map(math.isfinite, (u1, u2, u3, u4)))
        if bad:
            u1 = u2 = u3 = u4 = 0.0
        lo, hi = self._sq_min, self._sq_max
        speeds, sat = [], []
        for row in self._inv:
            s, saturated = _clamp(row[0] * u1 + row[1] * u2 + row[2] * u3 + row[3] * u4, lo, hi)
            speeds.append(math.sqrt(s))
            sat.append(saturated)
        sp = (speeds[0], speeds[1], speeds[2], speeds[3])
        return MixResult(sp, (True,) * 4 if bad else (sat[0], sat[1], sat[2], sat[3]), self.mix(sp))


def _clamp(s: float, lo: float, hi: float) -> tuple[float, bool]:
    """``s`` (a squared speed) clamped to [lo, hi], and whether that was a real saturation (a tiny excess from
    round-off at a limit is not)."""
    if s < lo:
        return lo, s < lo - 1e-9 * hi
    if s > hi:
        return hi, s > hi + 1e-9 * hi
    return s, False
