"""The quadrotor plant: Bresciani's rigid-body model (docs/paper.md), full rotation, fixed-step RK4.

(About 490 lines, over the project's 400-line guide: the model, its derivative, the integrator and the
drag/wind and motor-lag terms are read together when checking the physics against the paper.)

State (world NED, body FRD, SI):

=========  ======  ==========================================
index      name    meaning
=========  ======  ==========================================
0..2       pos     position NED (m)
3..5       vel     velocity NED (m/s)
6..9       quat    attitude quaternion [w, x, y, z], body -> world
10..12     rate    body rates p, q, r FRD (rad/s)
=========  ======  ==========================================

plus the four rotor speeds (rad/s), which follow their commands through a first-order lag solved exactly
over each step (``time_constant_s = 0`` makes them follow instantly).

Equations (docs/paper.md, paper eqs 1-6 converted to NED/FRD, no small-angle shortcut):

* ``m a = [0, 0, m g] + R(q) [0, 0, -U1] + R(q) F_drag_body``, ``F_drag_body = -diag(c) R(q)^T (v - w)``: linear
  drag on the air-relative velocity, ``w`` the wind in NED (:meth:`Quadrotor.set_wind`, :mod:`sitl.wind`); an
  airframe without drag (the paper's) feels no wind
* ``I w' = tau - w x (I w) - w x (0, 0, h_z)``, ``tau = (U2, U3, U4)``, ``h_z = Jr sum(s_i Om_i)``
  (the gyroscopic term, signs from the spin table in :mod:`sitl.mixer`)
* ``q' = 1/2 q (x) [0, p, q, r]``

Ground: the ground is the plane ``down = 0``. A vehicle on the ground rests there (no falling through it)
until its thrust's vertical component exceeds its weight. Everything here is pure: no clocks, no I/O,
no globals; the hot path uses plain floats and :mod:`math`, which beat numpy for a 13-element state.

The module is a little over 400 lines because :meth:`Quadrotor.step` spells RK4 out over plain floats (the
four stage derivatives unpacked into locals, the derivative a closure over the airframe's constants). That
fast path pays for quad-bench's ``rotorpy_step_ratio``: the same step written as loops over 13-element lists
takes 29-30 us instead of 12.4 us on the paper airframe (45-46 vs 25 us realistic), i.e. the ratio to RotorPy
drops 2.4x, and ``lockstep_rtf`` falls ~9 % (3.1x vs 3.4x); measured A/B interleaved, 2026-12-17.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

from sitl.airframe import Airframe
from sitl.mixer import ROTORS, Mixer

N_RIGID = 13

#: simulated time is kept on a nanosecond grid (the lockstep's TIMESYNC unit): a running sum of 1 ms steps drifts
#: (-2.3e-8 s after 2139 s), past the 1e-9 s tolerances of the sensor schedule and of time_boot_ms, so from
#: 41 s on each sensor sampled twice per period and from 334 s every stamp was 1 ms early (the hour-long soak)
TIME_DECIMALS = 9


def on_time_grid(t_s: float) -> float:
    """``t_s`` (s) on the nanosecond grid: ``k / 1e9`` for the nearest integer ``k``, the double nearest ``k`` ns.

    That is the value ``round(t_s, TIME_DECIMALS)`` returns (both correctly rounded), at a third of its cost (the
    decimal round converts through a string; the plant and every sensor call this each step or sample). They differ
    only where ``t_s`` lies within float error of a half nanosecond (a sensor period of an odd number of half
    nanoseconds, such as 1/1024 s): there each gives one of the two neighbouring nanoseconds.
    """
    try:
        return round(t_s * 1e9) / 1e9
    except (OverflowError, ValueError):  # inf (a disabled sensor's next sample) and NaN stay as they are
        return t_s


class PlantState(NamedTuple):
    """A snapshot of the true state (never noised). A NamedTuple: the vehicle takes several a tick."""

    t_s: float
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    quat_wxyz: tuple[float, float, float, float]
    rate_frd_rad_s: tuple[float, float, float]
    rotor_speed_rad_s: tuple[float, float, float, float]
    accel_ned_m_s2: tuple[float, float, float]
    on_ground: bool


class TrueState(NamedTuple):
    """The true state at one instant with the views its readers need (sensors, telemetry), each computed once.

    Attributes:
        state: the state itself.
        euler_rad: ZYX Euler angles (phi, theta, psi) of ``state.quat_wxyz`` (rad).
        specific_force_frd_m_s2: what an ideal accelerometer reads, ``R^T (a - g)`` (m/s^2, body FRD).
        vel_frd_m_s: the velocity in body FRD axes, ``R^T v`` (m/s).
        wind_ned_m_s: the wind at the vehicle, NED (m/s): where the air moves (mean + turbulence).
    """

    state: PlantState
    euler_rad: tuple[float, float, float]
    specific_force_frd_m_s2: tuple[float, float, float]
    vel_frd_m_s: tuple[float, float, float]
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)


def quat_from_euler(phi: float, theta: float, psi: float) -> tuple[float, float, float, float]:
    """ZYX Euler angles (rad) -> quaternion [w, x, y, z] (body -> world)."""
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def rotation_matrix(q: Sequence[float]) -> tuple[float, ...]:
    """R(q) body -> NED, row-major (r11, r12, r13, r21, ..., r33), for a unit quaternion [w, x, y, z].

    (The derivative's drag branch inlines the same entries: it is the simulator's hot path.)
    """
    qw, qx, qy, qz = q
    return (1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy - qw * qz), 2.0 * (qx * qz + qw * qy),
            2.0 * (qx * qy + qw * qz), 1.0 - 2.0 * (qx * qx + qz * qz), 2.0 * (qy * qz - qw * qx),
            2.0 * (qx * qz - qw * qy), 2.0 * (qy * qz + qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy))


def ned_to_body(q: Sequence[float], v_ned: Sequence[float]) -> tuple[float, float, float]:
    """``R(q)^T v``: a NED vector in body FRD axes."""
    return _transpose_times(rotation_matrix(q), v_ned)


def _transpose_times(r: Sequence[float], v: Sequence[float]) -> tuple[float, float, float]:
    """``R^T v`` for ``r`` = R row-major (as :func:`rotation_matrix` returns it)."""
    r11, r12, r13, r21, r22, r23, r31, r32, r33 = r
    a, b, c = v
    return (r11 * a + r21 * b + r31 * c, r12 * a + r22 * b + r32 * c, r13 * a + r23 * b + r33 * c)


def euler_from_quat(q: Sequence[float]) -> tuple[float, float, float]:
    """Quaternion [w, x, y, z] -> ZYX Euler angles (phi, theta, psi) in rad."""
    w, x, y, z = q
    phi = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    theta = math.asin(max(-1.0, min(1.0, s)))
    psi = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return phi, theta, psi


def _rigid_body_derivative(mass_kg: float, gravity_m_s2: float, ixx: float, iyy: float, izz: float,
                           drag_per_mass: tuple[float, float, float] | None,
                           wind_ned_m_s: list[float] | None = None) -> Callable[..., tuple[float, ...]]:
    """The derivative of (vel, quat, rates) for one airframe, shape (10,): the plant's hot path.

    ``f(vn, ve, vd, qw, qx, qy, qz, p, q, r, wrench)`` with ``wrench`` = (U1, U2, U3, U4, h_z). The airframe's
    constants are bound in a closure (no attribute look-ups per call) and the drag branch is chosen once
    (``drag_per_mass`` = -c/m per body axis, None without drag); the arithmetic is the same either way.
    ``wind_ned_m_s`` (3,) is read at every call (the plant writes it in place): the drag acts on ``v - wind``.
    """
    m, g = mass_kg, gravity_m_s2
    iyy_izz, izz_ixx, ixx_iyy = iyy - izz, izz - ixx, ixx - iyy

    def f(vn: float, ve: float, vd: float, qw: float, qx: float, qy: float, qz: float,
          p: float, q: float, r: float, wrench: Sequence[float]) -> tuple[float, ...]:
        u1, u2, u3, u4, hz = wrench
        # Third column of R(q) (body z axis in NED), and thrust acceleration along -z body.
        a = -u1 / m
        return (
            a * 2.0 * (qx * qz + qw * qy),
            a * 2.0 * (qy * qz - qw * qx),
            a * (1.0 - 2.0 * (qx * qx + qy * qy)) + g,
            0.5 * (-qx * p - qy * q - qz * r),
            0.5 * (qw * p + qy * r - qz * q),
            0.5 * (qw * q - qx * r + qz * p),
            0.5 * (qw * r + qx * q - qy * p),
            (iyy_izz * q * r - q * hz + u2) / ixx,
            (izz_ixx * p * r + p * hz + u3) / iyy,
            (ixx_iyy * p * q + u4) / izz,
        )

    if drag_per_mass is None:
        return f
    kx, ky, kz = drag_per_mass
    wind = wind_ned_m_s if wind_ned_m_s is not None else [0.0, 0.0, 0.0]

    def f_drag(vn: float, ve: float, vd: float, qw: float, qx: float, qy: float, qz: float,
               p: float, q: float, r: float, wrench: Sequence[float]) -> tuple[float, ...]:
        base = f(vn, ve, vd, qw, qx, qy, qz, p, q, r, wrench)
        # Linear body-frame drag on the air-relative velocity: a += R diag(-c/m) R^T (v - wind).
        vn, ve, vd = vn - wind[0], ve - wind[1], vd - wind[2]
        r11 = 1.0 - 2.0 * (qy * qy + qz * qz)
        r12 = 2.0 * (qx * qy - qw * qz)
        r13 = 2.0 * (qx * qz + qw * qy)
        r21 = 2.0 * (qx * qy + qw * qz)
        r22 = 1.0 - 2.0 * (qx * qx + qz * qz)
        r23 = 2.0 * (qy * qz - qw * qx)
        r31 = 2.0 * (qx * qz - qw * qy)
        r32 = 2.0 * (qy * qz + qw * qx)
        r33 = 1.0 - 2.0 * (qx * qx + qy * qy)
        fx = kx * (r11 * vn + r21 * ve + r31 * vd)
        fy = ky * (r12 * vn + r22 * ve + r32 * vd)
        fz = kz * (r13 * vn + r23 * ve + r33 * vd)
        return (
            base[0] + (r11 * fx + r12 * fy + r13 * fz),
            base[1] + (r21 * fx + r22 * fy + r23 * fz),
            base[2] + (r31 * fx + r32 * fy + r33 * fz),
        ) + base[3:]

    return f_drag


class Quadrotor:
    """The plant: integrates the rigid body with fixed-step RK4 (default 1 kHz).

    Args:
        airframe: the airframe to simulate.
        dt_s: integration step (s), default 0.001.
        pos_ned_m, vel_ned_m_s, quat_wxyz, rate_frd_rad_s: initial state (default: at rest at the origin).
        rotor_speed_rad_s: initial rotor speeds (default 0).
        ground: simulate ground contact at down = 0 (default True).
    """

    def __init__(
        self,
        airframe: Airframe,
        dt_s: float = 0.001,
        pos_ned_m: Sequence[float] = (0.0, 0.0, 0.0),
        vel_ned_m_s: Sequence[float] = (0.0, 0.0, 0.0),
        quat_wxyz: Sequence[float] = (1.0, 0.0, 0.0, 0.0),
        rate_frd_rad_s: Sequence[float] = (0.0, 0.0, 0.0),
        rotor_speed_rad_s: Sequence[float] = (0.0, 0.0, 0.0, 0.0),
        ground: bool = True,
    ) -> None:
        if not (0.0 < dt_s <= 0.02) or not math.isfinite(dt_s):
            raise ValueError(f"dt_s = {dt_s!r} must be in (0, 0.02] s")
        self.airframe = airframe
        self.mixer = Mixer(airframe)
        self.ground = ground
        self.t_s = 0.0
        self.x: list[float] = [*map(float, pos_ned_m), *map(float, vel_ned_m_s), *map(float, quat_wxyz),
                               *map(float, rate_frd_rad_s)]
        if len(self.x) != N_RIGID or not all(math.isfinite(v) for v in self.x):
            raise ValueError("initial state must be 3 + 3 + 4 + 3 finite numbers")
        self._normalise()
        self.rotor_speed_rad_s: list[float] = [float(w) for w in rotor_speed_rad_s]
        self.rotor_cmd_rad_s: list[float] = list(self.rotor_speed_rad_s)
        self.accel_ned_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)
        body, rotor = airframe.body, airframe.rotor
        self._m = body.mass_kg
        self._g = body.gravity_m_s2
        self._ixx, self._iyy, self._izz = body.ixx_kg_m2, body.iyy_kg_m2, body.izz_kg_m2
        self._jr_spin = tuple(rotor.inertia_kg_m2 * r.spin for r in ROTORS)
        self._mix = self.mixer._m
        self._drag = tuple(airframe.drag.linear_n_s_m)
        self._has_drag = any(c != 0.0 for c in self._drag)
        self._drag_per_mass = tuple(-c / body.mass_kg for c in self._drag)
        #: the wind at the vehicle, NED (m/s); written in place by :meth:`set_wind`, read by the drag
        self.wind_ned_m_s: list[float] = [0.0, 0.0, 0.0]
        self._f = _rigid_body_derivative(self._m, self._g, self._ixx, self._iyy, self._izz,
                                         self._drag_per_mass if self._has_drag else None,  # type: ignore[arg-type]
                                         self.wind_ned_m_s)
        self._tau = rotor.time_constant_s
        self._w_lo, self._w_hi = rotor.speed_min_rad_s, rotor.speed_max_rad_s
        self.on_ground = ground and self.x[2] >= 0.0
        self._stop_cmd_rad_s = [0.0 if self._w_lo <= 0.0 <= self._w_hi else self._w_lo] * 4  # stop_rotors' command
        self.set_dt(dt_s)
        self._cmd_wrench: tuple[float, float, float, float, float] | None = None  # of rotor_cmd_rad_s, once

    # ------------------------------------------------------------------ configuration
    def set_dt(self, dt_s: float) -> None:
        """Change the integration step (s)."""
        self.dt_s = dt_s
        if self._tau > 0.0:
            self._lag_half = math.exp(-0.5 * dt_s / self._tau)
            self._lag_full = math.exp(-dt_s / self._tau)
        else:
            self._lag_half = self._lag_full = 0.0

    @property
    def has_drag(self) -> bool:
        """True when the airframe has aerodynamic drag (and so feels the wind)."""
        return self._has_drag

    def set_wind(self, wind_ned_m_s: Sequence[float]) -> None:
        """The wind at the vehicle from now on, NED (m/s): the drag acts on the air-relative velocity. An
        airframe without drag (the paper's) feels no wind."""
        w = self.wind_ned_m_s
        w[0], w[1], w[2] = (float(c) for c in wind_ned_m_s)

    # ------------------------------------------------------------------ physics (pure)
    def wrench(self, speeds: Sequence[float]) -> tuple[float, float, float, float, float]:
        """Rotor speeds (rad/s) -> (U1 N, U2 N m, U3 N m, U4 N m, h_z kg m^2/s)."""
        w1, w2, w3, w4 = speeds
        s1, s2, s3, s4 = w1 * w1, w2 * w2, w3 * w3, w4 * w4
        m = self._mix
        j = self._jr_spin
        return (
            m[0][0] * s1 + m[0][1] * s2 + m[0][2] * s3 + m[0][3] * s4,
            m[1][0] * s1 + m[1][1] * s2 + m[1][2] * s3 + m[1][3] * s4,
            m[2][0] * s1 + m[2][1] * s2 + m[2][2] * s3 + m[2][3] * s4,
            m[3][0] * s1 + m[3][1] * s2 + m[3][2] * s3 + m[3][3] * s4,
            j[0] * w1 + j[1] * w2 + j[2] * w3 + j[3] * w4,
        )

    def thrust(self, speeds: Sequence[float]) -> float:
        """Rotor speeds (rad/s) -> collective thrust U1 (N): the first element of :meth:`wrench`."""
        w1, w2, w3, w4 = speeds
        m = self._mix[0]
        return m[0] * (w1 * w1) + m[1] * (w2 * w2) + m[2] * (w3 * w3) + m[3] * (w4 * w4)

    def derivative(self, x: Sequence[float], wrench: Sequence[float]) -> list[float]:
        """The rigid-body derivative ``xdot = f(x, u)``.

        Args:
            x: rigid state, shape (13,) (see module docstring).
            wrench: (U1 N, U2 N m, U3 N m, U4 N m, h_z kg m^2/s), e.g. from :meth:`wrench`.
        Returns:
            xdot, shape (13,).
        """
        d = self._f(*x[3:13], wrench)
        return [x[3], x[4], x[5], *d]

    # ------------------------------------------------------------------ stepping
    def command_speeds(self, speeds_rad_s: Sequence[float]) -> None:
        """Set the four rotor speed commands (rad/s); clamped to the airframe's limits, NaN and inf -> minimum."""
        lo, hi = self._w_lo, self._w_hi
        self.rotor_cmd_rad_s = [w if lo <= w <= hi else (hi if hi < w < math.inf else lo) for w in speeds_rad_s]
        self._cmd_wrench = None  # computed by the first step that needs it

    def stop_rotors(self) -> None:
        """Command every rotor to zero speed (clamped: the airframe's lowest), as :meth:`command_speeds` does; a
        disarmed vehicle asks this every control tick, so nothing is done while that is the command already."""
        if self.rotor_cmd_rad_s != self._stop_cmd_rad_s:
            self.command_speeds((0.0, 0.0, 0.0, 0.0))

    def step(self, dt_s: float | None = None) -> None:
        """Advance the plant by one RK4 step (``dt_s``, default the configured step).

        Without motor lag the rotors sit at their commands, so the wrench is computed once per command
        (:meth:`command_speeds` clears it), not once per step: that buys quad-bench's ``plant_step_us`` (paper
        airframe) and so ``rotorpy_step_ratio`` 10-20 %: 6.79 vs 7.96 us (thread time, min of 7x5000 steps,
        medians of 6 interleaved rounds, ratio 1.21; 55.0k vs 62.2k instructions per step under callgrind,
        1.13), 2026-12-17.
        """
        if dt_s is not None and dt_s != self.dt_s:
            self.set_dt(dt_s)
        h = self.dt_s
        x = self.x
        w0 = self.rotor_speed_rad_s
        cmd = self.rotor_cmd_rad_s
        lag = self._tau > 0.0
        if lag:
            lf = self._lag_full
            cw1, cw2, cw3, cw4 = cmd
            ow1, ow2, ow3, ow4 = w0
            w_end = [cw1 + (ow1 - cw1) * lf, cw2 + (ow2 - cw2) * lf, cw3 + (ow3 - cw3) * lf, cw4 + (ow4 - cw4) * lf]
            ue = None
        else:  # the rotors sit at their commands for the whole step: one wrench per command, not per step
            w_end = list(cmd)
            ue = self._cmd_wrench
            if ue is None:
                ue = self._cmd_wrench = self.wrench(w_end)

        if self.on_ground and not self._lifts_off(self.thrust(w_end) if ue is None else ue[0]):
            self._rest_on_ground()
            self.rotor_speed_rad_s = w_end
            self.t_s = on_time_grid(self.t_s + h)
            return
        self.on_ground = False
        if ue is None:  # motor lag: the wrench at the end, the start and (for the two middle stages) half-way through
            lh = self._lag_half
            w_half = (cw1 + (ow1 - cw1) * lh, cw2 + (ow2 - cw2) * lh, cw3 + (ow3 - cw3) * lh, cw4 + (ow4 - cw4) * lh)
            ue, u0, uh = self.wrench(w_end), self.wrench(w0), self.wrench(w_half)
        else:
            u0 = uh = ue

        # RK4 on the 10 states that feed the derivative (vel, quat, rates); position integrates the stage
        # velocities. Unrolled over plain floats (this is the simulator's hot path): aI, bI, cI, dI are element I
        # of the four stage derivatives (0..2 velocity NED, 3..6 quaternion, 7..9 body rates).
        f = self._f
        pn, pe, pd, vn, ve, vd, qw, qx, qy, qz, p, q, r = x
        h2 = 0.5 * h
        a0, a1, a2, a3, a4, a5, a6, a7, a8, a9 = f(vn, ve, vd, qw, qx, qy, qz, p, q, r, u0)
        vn2, ve2, vd2 = vn + h2 * a0, ve + h2 * a1, vd + h2 * a2
        b0, b1, b2, b3, b4, b5, b6, b7, b8, b9 = f(vn2, ve2, vd2, qw + h2 * a3, qx + h2 * a4, qy + h2 * a5,
                                                   qz + h2 * a6, p + h2 * a7, q + h2 * a8, r + h2 * a9, uh)
        vn3, ve3, vd3 = vn + h2 * b0, ve + h2 * b1, vd + h2 * b2
        c0, c1, c2, c3, c4, c5, c6, c7, c8, c9 = f(vn3, ve3, vd3, qw + h2 * b3, qx + h2 * b4, qy + h2 * b5,
                                                   qz + h2 * b6, p + h2 * b7, q + h2 * b8, r + h2 * b9, uh)
        vn4, ve4, vd4 = vn + h * c0, ve + h * c1, vd + h * c2
        d0, d1, d2, d3, d4, d5, d6, d7, d8, d9 = f(vn4, ve4, vd4, qw + h * c3, qx + h * c4, qy + h * c5,
                                                   qz + h * c6, p + h * c7, q + h * c8, r + h * c9, ue)
        h6 = h / 6.0
        an = (a0 + 2.0 * (b0 + c0) + d0) / 6.0
        ae = (a1 + 2.0 * (b1 + c1) + d1) / 6.0
        ad = (a2 + 2.0 * (b2 + c2) + d2) / 6.0
        qw1 = qw + h6 * (a3 + 2.0 * (b3 + c3) + d3)
        qx1 = qx + h6 * (a4 + 2.0 * (b4 + c4) + d4)
        qy1 = qy + h6 * (a5 + 2.0 * (b5 + c5) + d5)
        qz1 = qz + h6 * (a6 + 2.0 * (b6 + c6) + d6)
        n = math.sqrt(qw1 * qw1 + qx1 * qx1 + qy1 * qy1 + qz1 * qz1)  # renormalise (as _normalise does)
        if n > 0.0:
            qw1, qx1, qy1, qz1 = qw1 / n, qx1 / n, qy1 / n, qz1 / n
        self.x = [
            pn + h6 * (vn + 2.0 * (vn2 + vn3) + vn4),
            pe + h6 * (ve + 2.0 * (ve2 + ve3) + ve4),
            pd + h6 * (vd + 2.0 * (vd2 + vd3) + vd4),
            vn + h * an, ve + h * ae, vd + h * ad,
            qw1, qx1, qy1, qz1,
            p + h6 * (a7 + 2.0 * (b7 + c7) + d7),
            q + h6 * (a8 + 2.0 * (b8 + c8) + d8),
            r + h6 * (a9 + 2.0 * (b9 + c9) + d9),
        ]
        self.accel_ned_m_s2 = (an, ae, ad)
        self.rotor_speed_rad_s = w_end
        self.t_s = on_time_grid(self.t_s + h)
        if self.ground and self.x[2] >= 0.0 and self.x[5] >= 0.0:
            self._touch_down()

    def run(self, duration_s: float) -> None:
        """Step for ``duration_s`` seconds with the current rotor commands."""
        for _ in range(round(duration_s / self.dt_s)):
            self.step()

    # ------------------------------------------------------------------ ground contact
    def _lifts_off(self, u1_n: float) -> bool:
        """True when the thrust's (``u1_n``) vertical component exceeds the weight."""
        qw, qx, qy, qz = self.x[6:10]
        r33 = 1.0 - 2.0 * (qx * qx + qy * qy)
        return u1_n * r33 > self._m * self._g

    def _rest_on_ground(self) -> None:
        """Hold the vehicle at rest on the ground: level, no motion (friction), yaw kept."""
        x = self.x
        x[2] = 0.0
        x[3] = x[4] = x[5] = 0.0
        x[10] = x[11] = x[12] = 0.0
        self.accel_ned_m_s2 = (0.0, 0.0, 0.0)

    def _touch_down(self) -> None:
        """Contact with the ground: stop on it, level the frame, keep the heading."""
        _, _, psi = euler_from_quat(self.x[6:10])
        self.x[6:10] = [math.cos(psi / 2), 0.0, 0.0, math.sin(psi / 2)]
        self._rest_on_ground()
        self.on_ground = True

    def _normalise(self) -> None:
        x = self.x
        n = math.sqrt(x[6] * x[6] + x[7] * x[7] + x[8] * x[8] + x[9] * x[9])
        if n > 0.0:
            x[6] /= n
            x[7] /= n
            x[8] /= n
            x[9] /= n

    # ------------------------------------------------------------------ views
    def snapshot(self) -> PlantState:
        """The true state as an immutable :class:`PlantState` (its fields in order: built positionally, several
        times a tick, at half the cost of keywords)."""
        pn, pe, pd, vn, ve, vd, qw, qx, qy, qz, p, q, r = self.x
        return PlantState(self.t_s, (pn, pe, pd), (vn, ve, vd), (qw, qx, qy, qz), (p, q, r),
                          tuple(self.rotor_speed_rad_s), self.accel_ned_m_s2, self.on_ground)

    def true_state(self) -> TrueState:
        """The current :class:`TrueState` (``R(q)`` computed once for both body-frame views; fields in order)."""
        state = self.snapshot()
        q = state.quat_wxyz
        r = rotation_matrix(q)
        an, ae, ad = self.accel_ned_m_s2
        return TrueState(state, euler_from_quat(q), _transpose_times(r, (an, ae, ad - self._g)),
                         _transpose_times(r, state.vel_ned_m_s), tuple(self.wind_ned_m_s))

    def body_to_ned(self) -> tuple[float, ...]:
        """``R(q)`` of the current attitude, row-major (:func:`rotation_matrix`)."""
        return rotation_matrix(self.x[6:10])

    def to_body(self, v_ned: Sequence[float]) -> tuple[float, float, float]:
        """``R(q)^T v``: a NED vector in body FRD axes at the current attitude (as :func:`ned_to_body`)."""
        return _transpose_times(self.body_to_ned(), v_ned)

    def euler_rad(self) -> tuple[float, float, float]:
        """Current (phi, theta, psi) in rad (:func:`euler_from_quat`)."""
        return euler_from_quat(self.x[6:10])

    def specific_force_frd_m_s2(self) -> tuple[float, float, float]:
        """What an ideal accelerometer reads: ``R^T (a - g)`` in body FRD (m/s^2)."""
        an, ae, ad = self.accel_ned_m_s2
        return self.to_body((an, ae, ad - self._g))

    def shaft_power_w(self) -> float:
        """Mechanical power the four rotors draw, ``sum(d Om_i^3)`` (W)."""
        w1, w2, w3, w4 = self.rotor_speed_rad_s
        return self.airframe.rotor.drag_coeff_n_m_s2 * (w1 * w1 * w1 + w2 * w2 * w2 + w3 * w3 * w3 + w4 * w4 * w4)
