"""Wind: a mean wind plus Dryden turbulence (MIL-F-8785C / MIL-HDBK-1797, low-altitude form), seeded, pure.

The wind in NED is ``mean + R_w g``: ``mean`` blows from ``direction_deg`` (the meteorological convention:
0 = from the north, so it pushes the vehicle south) at ``speed_m_s``, at ``elevation_deg`` above the horizontal
(ArduPilot's SIM_WIND_DIR_Z: +90 a pure updraft, i.e. NED down component ``-speed sin(elevation)``);
``g`` = (u, v, w) is the turbulence in the wind's own axes (u along the mean wind, v across it, w down),
rotated into NED by ``R_w``. It acts on the vehicle through the airframe's drag model (the drag force is
taken on the air-relative velocity).

Dryden's spectra (frozen turbulence convected past the vehicle at the mean wind speed V, Taylor's hypothesis):

* u: ``Phi_u(w) = sigma_u^2 (2 L_u / (pi V)) / (1 + (L_u w / V)^2)``: a first-order Gauss-Markov process,
  autocorrelation ``R_u(tau) = sigma_u^2 exp(-V tau / L_u)``;
* v, w: ``Phi(w) = sigma^2 (L / (pi V)) (1 + 3 (L w / V)^2) / (1 + (L w / V)^2)^2``, autocorrelation
  ``R(tau) = sigma^2 (1 - V tau / (2 L)) exp(-V tau / L)``.

Low-altitude scales and intensities at height h (ft in the standard; converted here): ``L_w = h``,
``L_u = L_v = h / (0.177 + 0.000823 h)^1.2``, ``sigma_u / sigma_w = sigma_v / sigma_w = 1 / (0.177 + 0.000823
h)^0.4``. The heights a small quadrotor flies at are below the standard's 10 ft floor, so h is clamped to
``MIN_HEIGHT_M`` (10 ft); ``V`` is at least ``MIN_CONVECTION_M_S`` so that turbulence without mean wind still
evolves. ``sigma_w`` (``turbulence_m_s``) is the user's intensity: MIL-F-8785C's light / moderate / severe are
0.1 x W20 for W20 = 15 / 30 / 45 kt (0.77 / 1.54 / 2.31 m/s).

Each filter is discretised exactly for the step (first order: ``x+ = a x + sigma sqrt(1 - a^2) n``; second
order: the zero-order-hold state transition and the exact discrete noise covariance by Van Loan's method), so
the sampled process has Dryden's variance and autocorrelation at any step size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm, solve_continuous_lyapunov

FT = 0.3048  # m per ft
MIN_HEIGHT_M = 10 * FT
MIN_CONVECTION_M_S = 1.0


class WindError(ValueError):
    """A wind setting is out of range."""


@dataclass(frozen=True)
class WindConfig:
    """A wind field.

    Attributes:
        speed_m_s: mean wind speed (m/s, >= 0).
        direction_deg: where the mean wind blows FROM (deg, 0 = north, 90 = east).
        turbulence_m_s: Dryden vertical intensity sigma_w (m/s, >= 0; 0: no turbulence).
        seed: the turbulence's random seed.
        elevation_deg: the mean wind's angle above the horizontal (deg, -90..90; +90: updraft).
    """

    speed_m_s: float = 0.0
    direction_deg: float = 0.0
    turbulence_m_s: float = 0.0
    seed: int = 0
    elevation_deg: float = 0.0

    def __post_init__(self) -> None:
        for name in ("speed_m_s", "turbulence_m_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 <= v <= 50):
                raise WindError(f"{name} = {v!r}: a finite number in [0, 50] m/s")
        if not math.isfinite(self.direction_deg):
            raise WindError(f"direction_deg = {self.direction_deg!r}: a finite angle in degrees")
        if not (math.isfinite(self.elevation_deg) and -90 <= self.elevation_deg <= 90):
            raise WindError(f"elevation_deg = {self.elevation_deg!r}: an angle in [-90, 90] degrees")

    @property
    def calm(self) -> bool:
        """No wind at all."""
        return self.speed_m_s == 0.0 and self.turbulence_m_s == 0.0


def dryden_scales(height_m: float, turbulence_m_s: float) -> tuple[tuple[float, float, float], tuple[float, ...]]:
    """Low-altitude Dryden ((L_u, L_v, L_w) in m, (sigma_u, sigma_v, sigma_w) in m/s) at ``height_m``."""
    h_ft = max(height_m, MIN_HEIGHT_M) / FT
    k = 0.177 + 0.000823 * h_ft
    l_w = h_ft * FT
    l_uv = h_ft / k**1.2 * FT
    s_uv = turbulence_m_s / k**0.4
    return (l_uv, l_uv, l_w), (s_uv, s_uv, turbulence_m_s)


def dryden_autocorrelation(component: str, tau_s: float, sigma: float, length_m: float, speed_m_s: float) -> float:
    """Dryden's autocorrelation R(tau) of component 'u' (longitudinal) or 'v' / 'w' (the reference for tests)."""
    x = speed_m_s * abs(tau_s) / length_m
    if component == "u":
        return sigma**2 * math.exp(-x)
    return sigma**2 * (1.0 - 0.5 * x) * math.exp(-x)


def _second_order(length_m: float, speed_m_s: float, sigma: float, dt_s: float) -> tuple[np.ndarray, np.ndarray,
                                                                                          np.ndarray]:
    """(Phi (2, 2), chol(Qd) (2, 2), c (2,)) of the v/w shaping filter discretised exactly over ``dt_s``.

    Continuous filter driven by unit white noise: ``H(s) = K (1 + sqrt(3) T s) / (1 + T s)^2``, T = L / V,
    realised in controllable form x' = A x + B n, y = c x; the gain K is set from the stationary covariance
    (continuous Lyapunov equation) so that the output's variance is exactly sigma^2, whatever the convention of
    the spectral density.
    """
    t = length_m / speed_m_s
    a = np.array([[0.0, 1.0], [-1.0 / t**2, -2.0 / t]])
    b = np.array([0.0, 1.0])
    c_raw = np.array([1.0 / t**2, math.sqrt(3.0) / t])
    # Output variance for unit white noise: solve the continuous Lyapunov equation A P + P A^T + B B^T = 0.
    p = solve_continuous_lyapunov(a, -np.outer(b, b))
    c = c_raw * (sigma / math.sqrt(float(c_raw @ p @ c_raw)))
    # Van Loan: the exact discrete transition and noise covariance of x over dt.
    m = np.zeros((4, 4))
    m[:2, :2] = -a
    m[:2, 2:] = np.outer(b, b)
    m[2:, 2:] = a.T
    e = expm(m * dt_s)
    phi = e[2:, 2:].T
    qd = phi @ e[:2, 2:]
    qd = 0.5 * (qd + qd.T)
    return phi, np.linalg.cholesky(qd + 1e-18 * np.eye(2)), c


def _flat(f: tuple[np.ndarray, np.ndarray, np.ndarray]) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(a.reshape(-1).tolist()) for a in f)  # type: ignore[return-value]


class Wind:
    """The wind at the vehicle.

    Args:
        config: the wind field.
        dt_s: the turbulence's update step (s). Dryden's bandwidth at these heights is a few Hz, so the physics
            steps the wind at about 100 Hz and holds it in between.
    """

    def __init__(self, config: WindConfig, dt_s: float) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise WindError(f"dt_s = {dt_s!r} must be > 0")
        self.config = config
        self.dt_s = dt_s
        self._rng = np.random.default_rng(config.seed)
        frm = math.radians(config.direction_deg)
        self._axis = (-math.cos(frm), -math.sin(frm))  # the direction the wind blows TO (north, east)
        elev = math.radians(config.elevation_deg)
        horizontal = config.speed_m_s * math.cos(elev)
        self.mean_ned_m_s = (horizontal * self._axis[0], horizontal * self._axis[1],
                             -config.speed_m_s * math.sin(elev))
        self._u = 0.0
        self._xv = (0.0, 0.0)
        self._xw = (0.0, 0.0)
        self._height_key: float | None = None
        self.turbulence_uvw_m_s = (0.0, 0.0, 0.0)

    def _discretise(self, height_m: float) -> None:
        lengths, sigmas = dryden_scales(height_m, self.config.turbulence_m_s)
        v = max(self.config.speed_m_s, MIN_CONVECTION_M_S)
        self._a_u = math.exp(-v * self.dt_s / lengths[0])
        self._s_u = sigmas[0] * math.sqrt(1.0 - self._a_u**2)
        self._v = _flat(_second_order(lengths[1], v, sigmas[1], self.dt_s))
        self._w = _flat(_second_order(lengths[2], v, sigmas[2], self.dt_s))
        self._height_key = round(max(height_m, MIN_HEIGHT_M), 1)

    def step(self, height_m: float) -> tuple[float, float, float]:
        """Advance one step at ``height_m`` above ground; the wind in NED (m/s)."""
        if self.config.turbulence_m_s == 0.0:
            return self.mean_ned_m_s
        if self._height_key != round(max(height_m, MIN_HEIGHT_M), 1):
            self._discretise(height_m)
        n0, n1, n2, n3, n4 = self._rng.standard_normal(5).tolist()
        self._u = self._a_u * self._u + self._s_u * n0
        self._xv, v = _advance(self._v, self._xv, n1, n2)
        self._xw, w = _advance(self._w, self._xw, n3, n4)
        u = self._u
        self.turbulence_uvw_m_s = (u, v, w)
        an, ae = self._axis if self.mean_ned_m_s[:2] != (0.0, 0.0) else (1.0, 0.0)
        m = self.mean_ned_m_s
        # u along the mean wind, v to its right (90 deg clockwise seen from above), w down.
        return (m[0] + an * u - ae * v, m[1] + ae * u + an * v, m[2] + w)


def _advance(f: tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]], x: tuple[float, float],
             n1: float, n2: float) -> tuple[tuple[float, float], float]:
    """One step of a discretised second-order filter ``f`` = (Phi, chol(Qd), c) row-major: (x+, y+)."""
    (p00, p01, p10, p11), (l00, _, l10, l11), (c0, c1) = f
    x0 = p00 * x[0] + p01 * x[1] + l00 * n1
    x1 = p10 * x[0] + p11 * x[1] + l10 * n1 + l11 * n2
    return (x0, x1), c0 * x0 + c1 * x1
