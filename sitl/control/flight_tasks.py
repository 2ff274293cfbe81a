"""Flight tasks: pure mode logic that turns a goal into a smooth :class:`Setpoint` every control tick.

Each task is built from the vehicle state when the mode is entered, then ``update(dt_s, state)`` returns a
:class:`TaskOutput` (the setpoint, and ``done`` when the task's goal is reached). Time is an argument; there
are no clocks. The mode owner decides what follows ``done`` (e.g. Takeoff -> Hold at ``target_ned_m``) and
uses the land detector to disarm after Land.

Setpoints are shaped by :class:`Shaper`, a reference that moves towards its target with limited speed and
acceleration and brakes on a square-root profile (ArduPilot's ``sqrt_controller``), and whose position,
velocity and acceleration are all sent (feedforward), so the vehicle follows without overshoot.
The jerk is not limited (``MPC_JERK_AUTO`` is declared but unused).

=============  ==========================================================================================
task           behaviour (PX4 equivalent)
=============  ==========================================================================================
HoldTask       hold the position where it was entered (or a given one), heading held (AUTO.LOITER)
TakeoffTask    climb vertically at ``MPC_TKO_SPEED`` to ``MIS_TAKEOFF_ALT`` above home; done there
LandTask       hold xy, descend: ``MPC_Z_V_AUTO_DN`` above ``MPC_LAND_ALT1``, ``MPC_LAND_SPEED`` below
               ``MPC_LAND_ALT2``, ``MPC_LAND_CRWL`` below ``MPC_LAND_ALT3`` (AUTO.LAND)
RtlTask        climb to ``RTL_RETURN_ALT`` if lower, fly home at ``MPC_XY_CRUISE``, descend to
               ``RTL_DESCEND_ALT``, land (AUTO.RTL)
PositionTask   fly to a position and hold it (DO_REPOSITION; POSCTL without RC)
VelocityTask   follow a velocity with limited acceleration
ManualTask     POSCTL with a (virtual) joystick: stick velocities, hold when centred
=============  ==========================================================================================

Heights are "above home": ``home_down_m - down``; the ground is at ``home_down_m`` (0 in the simulator).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from sitl.control.attitude import yaw_of
from sitl.control.cascade import NAN, Setpoint, StateLike
from sitl.control.params import ControlParams

Vec3 = tuple[float, float, float]
_BRAKE = 0.8  # brake on this fraction of the acceleration limit: the discrete reference never overshoots


class TaskOutput(NamedTuple):
    """What a task asks for this tick: the setpoint and whether its goal is reached."""

    setpoint: Setpoint
    done: bool = False


def sqrt_controller(error: float, gain: float, accel: float) -> float:
    """Speed towards a target ``error`` away: linear (``gain``, 1/s) near it, ``sqrt(2 a d)`` far away."""
    if accel <= 0.0 or gain <= 0.0:
        return gain * error
    lin = accel / (gain * gain)
    e = abs(error)
    if e <= lin:
        return gain * error
    return math.copysign(math.sqrt(2.0 * accel * (e - 0.5 * lin)), error)


class Shaper:
    """A speed- and acceleration-limited reference (horizontal as a 2-vector, vertical separately).

    The limited reference then passes through a critically damped second-order filter (``smoothing_rad_s``)
    whose position, velocity and acceleration are the outputs: they are consistent derivatives of one
    another, the acceleration (and so the tilt) changes with finite jerk, and a monotone reference gives a
    monotone output (the filter's impulse response ``w^2 t e^(-w t)`` is positive): no overshoot.
    The horizontal acceleration is sent ``lead_s`` early to make up for the attitude loop's lag.

    Args:
        pos_ned_m, vel_ned_m_s: initial reference (usually the vehicle state at mode entry).
        gain: linear-region gain of the braking profile (1/s).
        smoothing_rad_s: bandwidth of the output filter (rad/s).
    """

    def __init__(self, pos_ned_m: Vec3, vel_ned_m_s: Vec3, gain: float = 2.0, smoothing_rad_s: float = 4.0,
                 lead_s: float = 0.1) -> None:
        self.p = list(pos_ned_m)
        self.v = list(vel_ned_m_s)
        self.pf = list(pos_ned_m)
        self.vf = list(vel_ned_m_s)
        self.gain = gain
        self.w = smoothing_rad_s
        self.lead_s = lead_s
        self._af_prev: list[float] | None = None

    def to_position(self, dt: float, target: Vec3, v_xy: float, a_xy: float, v_up: float, v_dn: float,
                    a_z: float) -> tuple[Vec3, Vec3, Vec3]:
        """Advance towards ``target`` (NED m). Returns reference (pos m, vel m/s, acc m/s^2)."""
        ex, ey = target[0] - self.p[0], target[1] - self.p[1]
        d = math.hypot(ex, ey)
        s = min(v_xy, sqrt_controller(d, self.gain, _BRAKE * a_xy))
        vx, vy = (ex / d * s, ey / d * s) if d > 1e-9 else (0.0, 0.0)
        vz = sqrt_controller(target[2] - self.p[2], self.gain, _BRAKE * a_z)
        vz = min(v_dn, max(-v_up, vz))
        return self._advance(dt, vx, vy, vz, a_xy, a_z)

    def to_velocity(self, dt: float, vel: Vec3, a_xy: float, a_z: float) -> tuple[Vec3, Vec3, Vec3]:
        """Advance the reference velocity towards ``vel`` (NED m/s) at limited acceleration."""
        return self._advance(dt, vel[0], vel[1], vel[2], a_xy, a_z)

    def _advance(self, dt: float, vx: float, vy: float, vz: float, a_xy: float, a_z: float,
                 ) -> tuple[Vec3, Vec3, Vec3]:
        v = self.v
        dx, dy, dz = vx - v[0], vy - v[1], vz - v[2]
        dxy = math.hypot(dx, dy)
        if dxy > a_xy * dt:
            dx, dy = dx * a_xy * dt / dxy, dy * a_xy * dt / dxy
        dz = min(a_z * dt, max(-a_z * dt, dz))
        nv = (v[0] + dx, v[1] + dy, v[2] + dz)
        for i in range(3):
            self.p[i] += 0.5 * (v[i] + nv[i]) * dt
        self.v = list(nv)
        # critically damped filter, integrated exactly enough with a semi-implicit Euler step (w dt << 1)
        w = self.w
        pf, vf = self.pf, self.vf
        af = [0.0, 0.0, 0.0]
        for i in range(3):
            af[i] = w * w * (self.p[i] - pf[i]) + 2.0 * w * (self.v[i] - vf[i])
            vf[i] += af[i] * dt
            pf[i] += vf[i] * dt
        # horizontal acceleration sent ``lead_s`` early (first-order lead): the tilt, hence the horizontal
        # acceleration, follows its setpoint with about that lag; the vertical thrust has no such lag.
        prev = self._af_prev if self._af_prev is not None else af
        self._af_prev = af
        k = self.lead_s / dt
        ax, ay = af[0] + k * (af[0] - prev[0]), af[1] + k * (af[1] - prev[1])
        return (pf[0], pf[1], pf[2]), (vf[0], vf[1], vf[2]), (ax, ay, af[2])

    def at(self, target: Vec3, tol_m: float = 1e-3) -> bool:
        """True when the (filtered) reference rests at ``target``."""
        return (math.dist(self.pf, target) < tol_m) and math.hypot(*self.vf) < 1e-2


class _Task:
    """Common state: parameters, the shaper started at the entry state, the held heading."""

    def __init__(self, params: ControlParams, state: StateLike, yaw_rad: float = NAN) -> None:
        self.params = params
        self.shaper = Shaper(tuple(state.pos_ned_m), tuple(state.vel_ned_m_s))  # type: ignore[arg-type]
        self.yaw_rad = yaw_rad if math.isfinite(yaw_rad) else yaw_of(tuple(state.quat_wxyz))  # type: ignore[arg-type]

    def _goto(self, dt: float, target: Vec3, v_xy: float, v_up: float, v_dn: float) -> Setpoint:
        p = self.params
        a_z = min(p.mpc_acc_up_max, p.mpc_acc_down_max)
        pos, vel, acc = self.shaper.to_position(dt, target, min(v_xy, p.mpc_xy_vel_max), p.mpc_acc_hor,
                                                min(v_up, p.mpc_z_vel_max_up), min(v_dn, p.mpc_z_vel_max_dn),
                                                a_z)
        return Setpoint(pos_ned_m=pos, vel_ned_m_s=vel, acc_ned_m_s2=acc, yaw_rad=self.yaw_rad)


class HoldTask(_Task):
    """Hold a position (default: where the task was entered), heading held."""

    def __init__(self, params: ControlParams, state: StateLike, pos_ned_m: Vec3 | None = None) -> None:
        super().__init__(params, state)
        self.target_ned_m: Vec3 = tuple(pos_ned_m if pos_ned_m is not None else state.pos_ned_m)  # type: ignore[assignment]

    def update(self, dt_s: float, state: StateLike, ground_contact: bool = False) -> TaskOutput:
        """Setpoint for this tick (``done`` stays False: holding has no end)."""
        p = self.params
        return TaskOutput(self._goto(dt_s, self.target_ned_m, p.mpc_xy_cruise, p.mpc_z_v_auto_up,
                                     p.mpc_z_v_auto_dn))


class PositionTask(_Task):
    """Fly to ``target_ned_m`` at up to ``speed_m_s`` (default ``MPC_XY_CRUISE``) and hold it there."""

    def __init__(self, params: ControlParams, state: StateLike, target_ned_m: Vec3, yaw_rad: float = NAN,
                 speed_m_s: float = NAN) -> None:
        super().__init__(params, state, yaw_rad)
        self.target_ned_m = target_ned_m
        self.speed_m_s = speed_m_s if math.isfinite(speed_m_s) and speed_m_s > 0 else params.mpc_xy_cruise

    def update(self, dt_s: float, state: StateLike, ground_contact: bool = False) -> TaskOutput:
        """Setpoint; ``done`` once the reference is there and the vehicle within ``NAV_ACC_RAD``."""
        p = self.params
        sp = self._goto(dt_s, self.target_ned_m, self.speed_m_s, p.mpc_z_v_auto_up, p.mpc_z_v_auto_dn)
        near = math.dist(state.pos_ned_m, self.target_ned_m) < p.nav_acc_rad
        done = self.shaper.at(self.target_ned_m) and near
        return TaskOutput(sp, done)


class TakeoffTask(_Task):
    """Climb vertically at ``MPC_TKO_SPEED`` to ``altitude_m`` above home (default ``MIS_TAKEOFF_ALT``)."""

    def __init__(self, params: ControlParams, state: StateLike, altitude_m: float = NAN,
                 home_down_m: float = 0.0, tolerance_m: float = 0.1) -> None:
        super().__init__(params, state)
        alt = altitude_m if math.isfinite(altitude_m) else params.mis_takeoff_alt
        self.shaper.v = [0.0, 0.0, min(0.0, self.shaper.v[2])]
        self.target_ned_m: Vec3 = (state.pos_ned_m[0], state.pos_ned_m[1], home_down_m - alt)
        self.tolerance_m = tolerance_m

    def update(self, dt_s: float, state: StateLike, ground_contact: bool = False) -> TaskOutput:
        """Setpoint; ``done`` once the reference is at altitude and the vehicle within the tolerance."""
        p = self.params
        sp = self._goto(dt_s, self.target_ned_m, p.mpc_xy_cruise, p.mpc_tko_speed, p.mpc_z_v_auto_dn)
        done = (self.shaper.at(self.target_ned_m, 0.01)
                and abs(state.pos_ned_m[2] - self.target_ned_m[2]) < self.tolerance_m)
        return TaskOutput(sp, done)


class LandTask(_Task):
    """Hold xy where entered and descend, slowing down near the ground at ``ground_down_m``."""

    def __init__(self, params: ControlParams, state: StateLike, ground_down_m: float = 0.0,
                 xy_ned_m: tuple[float, float] | None = None) -> None:
        super().__init__(params, state)
        self.ground_down_m = ground_down_m
        self.xy = tuple(xy_ned_m) if xy_ned_m is not None else (state.pos_ned_m[0], state.pos_ned_m[1])

    def descent_speed(self, height_m: float) -> float:
        """Descent rate (m/s, positive down) at ``height_m`` above the ground."""
        p = self.params
        if height_m > p.mpc_land_alt1:
            return p.mpc_z_v_auto_dn
        if height_m > p.mpc_land_alt2:
            f = (height_m - p.mpc_land_alt2) / max(1e-6, p.mpc_land_alt1 - p.mpc_land_alt2)
            return p.mpc_land_speed + f * (p.mpc_z_v_auto_dn - p.mpc_land_speed)
        if height_m > p.mpc_land_alt3:
            return p.mpc_land_speed
        return min(p.mpc_land_crwl, p.mpc_land_speed)

    def update(self, dt_s: float, state: StateLike, ground_contact: bool = False) -> TaskOutput:
        """Setpoint: xy position, vertical velocity (no vertical position). Never ``done``: the land
        detector decides when the vehicle has landed.

        With ``ground_contact`` (from the land detector) the vertical setpoint becomes a downward
        acceleration of g, which drives the collective to ``MPC_THR_MIN`` at once (as PX4 does once it
        suspects a landing): the vehicle cannot bounce and the detector sees the low thrust.
        """
        p = self.params
        if ground_contact:
            pos = self.shaper.pf
            g = 9.81
            return TaskOutput(Setpoint(pos_ned_m=(pos[0], pos[1], NAN), vel_ned_m_s=(0.0, 0.0, NAN),
                                       acc_ned_m_s2=(0.0, 0.0, g), yaw_rad=self.yaw_rad))
        sh = self.shaper
        height = self.ground_down_m - state.pos_ned_m[2]
        vz = self.descent_speed(height)
        ex, ey = self.xy[0] - sh.p[0], self.xy[1] - sh.p[1]
        d = math.hypot(ex, ey)
        s = min(p.mpc_xy_cruise, sqrt_controller(d, sh.gain, _BRAKE * p.mpc_acc_hor))
        vx, vy = (ex / d * s, ey / d * s) if d > 1e-9 else (0.0, 0.0)
        pos, vel, acc = sh._advance(dt_s, vx, vy, vz, p.mpc_acc_hor, p.mpc_acc_down_max)
        return TaskOutput(Setpoint(pos_ned_m=(pos[0], pos[1], NAN), vel_ned_m_s=vel, acc_ned_m_s2=acc,
                                   yaw_rad=self.yaw_rad))


class VelocityTask(_Task):
    """Follow ``vel_ned_m_s`` (limited to the speed maxima) with limited acceleration, heading held."""

    def __init__(self, params: ControlParams, state: StateLike, vel_ned_m_s: Vec3,
                 yaw_rad: float = NAN) -> None:
        super().__init__(params, state, yaw_rad)
        self.set_velocity(vel_ned_m_s)

    def set_velocity(self, vel_ned_m_s: Vec3) -> None:
        """Change the velocity goal (NED m/s)."""
        p = self.params
        vx, vy, vz = vel_ned_m_s
        n = math.hypot(vx, vy)
        if n > p.mpc_xy_vel_max:
            vx, vy = vx * p.mpc_xy_vel_max / n, vy * p.mpc_xy_vel_max / n
        self.vel = (vx, vy, min(p.mpc_z_vel_max_dn, max(-p.mpc_z_vel_max_up, vz)))

    def update(self, dt_s: float, state: StateLike, ground_contact: bool = False) -> TaskOutput:
        """Setpoint: velocity and acceleration feedforward, no position."""
        p = self.params
        _, vel, acc = self.shaper.to_velocity(dt_s, self.vel, p.mpc_acc_hor_max,
                                              min(p.mpc_acc_up_max, p.mpc_acc_down_max))
        return TaskOutput(Setpoint(vel_ned_m_s=vel, acc_ned_m_s2=acc, yaw_rad=self.yaw_rad),
                          done=math.dist(vel, self.vel) < 1e-6)


class RtlTask(_Task):
    """Return to launch (PX4's RTL): climb to ``return_alt_m`` above home unless already higher, fly home at that
    altitude, descend to ``RTL_DESCEND_ALT`` (or stay, if lower), land. ``phase`` is climb/return/descend/land.

    Args:
        return_alt_m: the return altitude above home (m); NaN takes ``RTL_RETURN_ALT`` from ``params``.
    """

    def __init__(self, params: ControlParams, state: StateLike, home_ned_m: Vec3, return_alt_m: float = NAN) -> None:
        super().__init__(params, state)
        self.home = home_ned_m
        alt = home_ned_m[2] - state.pos_ned_m[2]
        wanted = return_alt_m if math.isfinite(return_alt_m) else params.rtl_return_alt
        self.return_alt_m = max(alt, wanted)
        x, y = state.pos_ned_m[0], state.pos_ned_m[1]
        self._climb = (x, y, home_ned_m[2] - self.return_alt_m)
        self._return = (home_ned_m[0], home_ned_m[1], self._climb[2])
        descend_alt = min(self.return_alt_m, params.rtl_descend_alt)
        self._descend = (home_ned_m[0], home_ned_m[1], home_ned_m[2] - descend_alt)
        self.phase = "climb"
        self._land: LandTask | None = None

    def update(self, dt_s: float, state: StateLike, ground_contact: bool = False) -> TaskOutput:
        """Setpoint for the current phase; never ``done`` (the land detector ends it)."""
        p = self.params
        tol = min(p.nav_acc_rad, 0.5)
        if self.phase == "land":
            assert self._land is not None
            return self._land.update(dt_s, state, ground_contact)
        target = {"climb": self._climb, "return": self._return, "descend": self._descend}[self.phase]
        sp = self._goto(dt_s, target, p.mpc_xy_cruise, p.mpc_z_v_auto_up, p.mpc_z_v_auto_dn)
        if self.shaper.at(target, 0.01) and math.dist(state.pos_ned_m, target) < tol:
            nxt = {"climb": "return", "return": "descend", "descend": "land"}[self.phase]
            self.phase = nxt
            if nxt == "land":
                self._land = LandTask(p, state, ground_down_m=self.home[2],
                                      xy_ned_m=(self.home[0], self.home[1]))
                self._land.yaw_rad = self.yaw_rad
                self._land.shaper = self.shaper
        return TaskOutput(sp)


class ManualTask(_Task):
    """POSCTL with sticks (MANUAL_CONTROL, a virtual joystick): PX4's position mode.

    Sticks are -1..1 (throttle 0..1, 0.5 centred); outside :data:`STICK_DEADZONE` the horizontal sticks ask for
    a velocity in the heading frame (forward, right) of up to ``MPC_VEL_MANUAL``, the throttle for a climb or
    descent rate of up to ``MPC_Z_VEL_MAX_UP`` / ``_DN``, the yaw stick for a yaw rate of up to ``MPC_MAN_Y_MAX``.
    Sticks centred: the vehicle brakes and holds where it comes to rest.
    """

    STICK_DEADZONE = 0.05

    def __init__(self, params: ControlParams, state: StateLike) -> None:
        super().__init__(params, state)
        self.sticks = (0.0, 0.0, 0.5, 0.0)
        self._hold: Vec3 | None = tuple(state.pos_ned_m)  # type: ignore[assignment]

    def set_sticks(self, forward: float, right: float, throttle: float, yaw: float) -> None:
        """The latest stick positions (forward/right/yaw -1..1, throttle 0..1)."""
        self.sticks = (forward, right, throttle, yaw)

    def update(self, dt_s: float, state: StateLike, ground_contact: bool = False) -> TaskOutput:
        """Velocity from the sticks, or hold."""
        p = self.params
        dz = self.STICK_DEADZONE
        fwd, right, thr, yaw = (0.0 if abs(x) < dz else x for x in
                                (self.sticks[0], self.sticks[1], self.sticks[2] - 0.5, self.sticks[3]))
        self.yaw_rad += math.radians(p.mpc_man_y_max) * yaw * dt_s
        if fwd == right == thr == 0.0:
            if self._hold is None:  # released: hold where braking at MPC_ACC_HOR brings the reference to rest
                sp, sv = self.shaper.p, self.shaper.v
                k = math.hypot(sv[0], sv[1]) / (2.0 * _BRAKE * p.mpc_acc_hor)
                self._hold = (sp[0] + sv[0] * k, sp[1] + sv[1] * k, sp[2])
            return TaskOutput(self._goto(dt_s, self._hold, p.mpc_xy_cruise, p.mpc_z_v_auto_up, p.mpc_z_v_auto_dn))
        self._hold = None
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        vf, vr = fwd * p.mpc_vel_manual, right * p.mpc_vel_manual
        vz = -2.0 * thr * (p.mpc_z_vel_max_up if thr > 0 else p.mpc_z_vel_max_dn)
        pos, vel, acc = self.shaper.to_velocity(dt_s, (c * vf - s * vr, s * vf + c * vr, vz), p.mpc_acc_hor_max,
                                                min(p.mpc_acc_up_max, p.mpc_acc_down_max))
        return TaskOutput(Setpoint(pos_ned_m=pos, vel_ned_m_s=vel, acc_ned_m_s2=acc, yaw_rad=self.yaw_rad))
