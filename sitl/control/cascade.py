"""The onboard cascade: setpoint types, output type, and the fail-safe wrapper around the pure loops.

Pipeline (PX4's multicopter stack, in one call)::

    Setpoint (pos / vel / acc / yaw / yaw rate, NaN = unset)  --PositionControl-->  thrust vector
        --thrust_to_attitude-->  AttitudeSetpoint (quaternion + normalised thrust)
        --AttitudeControl-->  body-rate setpoint  --RateControl-->  normalised torques
        --ActuatorScale-->  U1 (N), U2..U4 (N m)  --Allocator (desaturation) + Mixer.inverse-->  rotor speeds

An :class:`AttitudeSetpoint` enters at the attitude (or, quaternion unset, the rate) loop, as
SET_ATTITUDE_TARGET does; a :class:`TorqueSetpoint` bypasses the loops (SET_ACTUATOR_CONTROL_TARGET).

Thrust normalisation: ``thrust_norm = U1 / T_max`` with ``T_max = 4 b Om_max^2`` (linear in thrust, as a
mixer with thrust-linearised motors). The hover thrust is therefore ``m g / T_max``
(:func:`hover_thrust_norm`, 0.402 for the shipped airframes); ``MPC_THR_HOVER`` should be set to it
(:meth:`ControlParams.for_airframe`), a mismatch is absorbed by the vertical velocity integrator.

:class:`Cascade` is the wrapper: it validates every input, clamps ``dt`` to [0.2 ms, 50 ms], never raises,
and fails safe: a setpoint with inf, or with nothing set, is rejected and the last good one (else
"hold velocity zero") is used; a non-finite position/velocity levels the vehicle at hover thrust; a
non-finite attitude or rate commands hover thrust with zero torque. ``ControlOutput.failsafe`` and
``reason`` say so. No sockets, clocks or globals.
"""

from __future__ import annotations

import logging
import math
import operator
from typing import NamedTuple, Protocol

from sitl.airframe import Airframe
from sitl.control.attitude import AttitudeControl, qnormalize, quat_from_yaw, thrust_to_attitude, yaw_of
from sitl.control.params import ControlParams
from sitl.control.position import PositionControl
from sitl.control.rate import ActuatorScale, Allocation, Allocator, RateControl
from sitl.mixer import Mixer

log = logging.getLogger(__name__)

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
NAN = float("nan")
NAN3: Vec3 = (NAN, NAN, NAN)
NAN4: Quat = (NAN, NAN, NAN, NAN)
DT_MIN_S = 2e-4
DT_MAX_S = 0.05


def hover_thrust_norm(airframe: Airframe) -> float:
    """Normalised hover thrust ``m g / T_max`` of an airframe (-)."""
    return airframe.body.mass_kg * airframe.body.gravity_m_s2 / airframe.max_thrust_n


class StateLike(Protocol):
    """What the controller reads of the vehicle state (:class:`sitl.dynamics.PlantState` fits)."""

    @property
    def pos_ned_m(self) -> tuple[float, float, float]: ...
    @property
    def vel_ned_m_s(self) -> tuple[float, float, float]: ...
    @property
    def quat_wxyz(self) -> tuple[float, float, float, float]: ...
    @property
    def rate_frd_rad_s(self) -> tuple[float, float, float]: ...


class VehicleState(NamedTuple):
    """A state estimate: position NED (m), velocity NED (m/s), attitude [w,x,y,z], rates FRD (rad/s)."""

    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
    quat_wxyz: Quat
    rate_frd_rad_s: Vec3


class Setpoint(NamedTuple):
    """Trajectory setpoint, like SET_POSITION_TARGET_LOCAL_NED (any subset; NaN = not set).

    Attributes:
        pos_ned_m: position NED (m), shape (3,).
        vel_ned_m_s: velocity NED (m/s); with a position it is a feedforward.
        acc_ned_m_s2: acceleration feedforward NED (m/s^2).
        yaw_rad: heading (rad); unset: hold (or integrate ``yaw_rate_rad_s``).
        yaw_rate_rad_s: world yaw rate (rad/s), feedforward when ``yaw_rad`` is set.
    """

    pos_ned_m: Vec3 = NAN3
    vel_ned_m_s: Vec3 = NAN3
    acc_ned_m_s2: Vec3 = NAN3
    yaw_rad: float = NAN
    yaw_rate_rad_s: float = NAN


class AttitudeSetpoint(NamedTuple):
    """Attitude or body-rate setpoint with normalised thrust, like SET_ATTITUDE_TARGET.

    Attributes:
        thrust_norm: collective thrust 0..1 (``U1 / T_max``).
        quat_wxyz: attitude [w, x, y, z]; NaN: track ``rate_frd_rad_s`` instead. With a quaternion, as in
            PX4, the roll and pitch rates are ignored and the yaw rate (if finite) is a yaw-speed feedforward about
            the world's down axis (PX4's ``yaw_sp_move_rate``).
        rate_frd_rad_s: body rates FRD (rad/s).
    """

    thrust_norm: float
    quat_wxyz: Quat = NAN4
    rate_frd_rad_s: Vec3 = NAN3


class TorqueSetpoint(NamedTuple):
    """Direct collective thrust (N) and body torques FRD (N m): the paper's U1..U4, bypassing the loops."""

    u1_n: float
    torque_frd_n_m: Vec3

    @classmethod
    def from_normalised(cls, scale: ActuatorScale, thrust: float, roll: float, pitch: float,
                        yaw: float) -> TorqueSetpoint:
        """From SET_ACTUATOR_CONTROL_TARGET-style inputs: thrust 0..1, torques -1..1 of the maxima."""
        t = scale.torque_max_n_m
        return cls(thrust * scale.thrust_max_n, (roll * t[0], pitch * t[1], yaw * t[2]))


AnySetpoint = Setpoint | AttitudeSetpoint | TorqueSetpoint


class ControlOutput(NamedTuple):
    """One controller step's result (a NamedTuple: one is built every control tick).

    Attributes:
        u1_n: collective thrust the rotor commands produce (N).
        torque_frd_n_m: body torques (U2, U3, U4) the rotor commands produce (N m).
        rotor_speed_cmd_rad_s: the four rotor speed commands (rad/s), inside the rotor limits.
        rotor_saturated: per rotor, the unconstrained allocation was outside the rotor limits.
        torque_sat_pos, torque_sat_neg: per axis, produced torque below / above the request.
        mode: ``position``, ``attitude``, ``rates``, ``torque`` or ``failsafe``.
        q_sp_wxyz: attitude setpoint tracked (NaN in rate/torque modes).
        thrust_norm_sp: collective setpoint 0..1 before allocation.
        rate_sp_frd_rad_s: body-rate setpoint (rad/s; NaN in torque mode).
        pos_sp_ned_m, vel_sp_ned_m_s, acc_sp_ned_m_s2: trajectory setpoints used (NaN where unset).
        yaw_sp_rad, yaw_rate_sp_rad_s: heading setpoint used (rad, rad/s).
        failsafe: an input was rejected or the state was not finite; ``reason`` says which.
    """

    u1_n: float
    torque_frd_n_m: Vec3
    rotor_speed_cmd_rad_s: Quat
    rotor_saturated: tuple[bool, bool, bool, bool]
    torque_sat_pos: tuple[bool, bool, bool]
    torque_sat_neg: tuple[bool, bool, bool]
    mode: str
    q_sp_wxyz: Quat = NAN4
    thrust_norm_sp: float = NAN
    rate_sp_frd_rad_s: Vec3 = NAN3
    pos_sp_ned_m: Vec3 = NAN3
    vel_sp_ned_m_s: Vec3 = NAN3
    acc_sp_ned_m_s2: Vec3 = NAN3
    yaw_sp_rad: float = NAN
    yaw_rate_sp_rad_s: float = NAN
    failsafe: bool = False
    reason: str = ""

    @property
    def saturated(self) -> bool:
        """True when any rotor or torque axis saturated."""
        return any(self.rotor_saturated) or any(self.torque_sat_pos) or any(self.torque_sat_neg)



def _finite(v: tuple[float, ...]) -> bool:
    return all(map(math.isfinite, v))


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class Cascade:
    """PX4-style cascaded controller for one airframe, with a fail-safe wrapper.

    Args:
        airframe: the vehicle (mixer, thrust/torque scale, gravity).
        params: controller parameters; default :meth:`ControlParams.for_airframe`.
    """

    def __init__(self, airframe: Airframe, params: ControlParams | None = None) -> None:
        self.airframe = airframe
        self.params = params or ControlParams.for_airframe(airframe)
        self.scale = ActuatorScale.from_airframe(airframe)
        self.allocator = Allocator(Mixer(airframe))
        self.pos = PositionControl(self.params, airframe.body.gravity_m_s2)
        self.att = AttitudeControl(self.params)
        self.rate = RateControl(self.params)
        self.rejected_count = 0
        self.reset()

    def set_params(self, params: ControlParams) -> None:
        """Adopt new parameters in flight (integrators kept)."""
        self.params = params
        self.pos.set_params(params)
        self.att.set_params(params)
        self.rate.set_params(params)

    def reset(self) -> None:
        """Forget integrators, filters, held yaw and the last good setpoint (call on arming)."""
        self.pos.reset()
        self.rate.reset()
        self._yaw_hold: float | None = None
        self._last_sp: AnySetpoint | None = None
        self._dt = 0.004
        self._failsafe_reason = ""

    # ------------------------------------------------------------------ public step
    def update(self, dt_s: float, state: StateLike, setpoint: AnySetpoint | None,
               landed: bool = False) -> ControlOutput:
        """One control step; never raises.

        Args:
            dt_s: time since the previous call (s); clamped to [0.2 ms, 50 ms], non-finite -> previous.
            state: vehicle state estimate (:class:`StateLike`).
            setpoint: what to track; ``None`` or invalid -> the last good setpoint, else hold velocity 0.
            landed: the vehicle is on the ground (land detector): integrators are held at zero.
        """
        try:
            return self._update(dt_s, state, setpoint, landed)
        except Exception:  # the control loop must not die: level the vehicle and say why
            log.exception("controller step failed; commanding hover thrust with zero torque")
            return self._safe_output("internal error")

    # ------------------------------------------------------------------ internals
    def _update(self, dt_s: float, state: StateLike, sp: AnySetpoint | None, landed: bool) -> ControlOutput:
        dt = float(dt_s) if isinstance(dt_s, int | float) and math.isfinite(dt_s) else self._dt
        dt = min(DT_MAX_S, max(DT_MIN_S, dt))
        self._dt = dt
        q = tuple(map(float, state.quat_wxyz))
        rates = tuple(map(float, state.rate_frd_rad_s))
        if (len(q) != 4 or len(rates) != 3 or not _finite(q + rates)
                or not 0.5 < math.fsum(map(operator.mul, q, q)) < 2.0):
            return self._safe_output("attitude or rate estimate not finite")
        q = qnormalize(q)  # type: ignore[arg-type]
        if landed:
            self.pos.reset()
            self.rate.reset()
        if self._yaw_hold is None:
            self._yaw_hold = yaw_of(q)

        reason = ""
        if not self._valid(sp):
            if sp is not None:
                self.rejected_count += 1
                reason = "setpoint rejected (inf, bad thrust or nothing set)"
            sp = self._last_sp if self._last_sp is not None else Setpoint(vel_ned_m_s=(0.0, 0.0, 0.0))
        else:
            self._last_sp = sp

        if isinstance(sp, TorqueSetpoint):
            self.pos.reset()
            self.rate.reset()
            self._yaw_hold = yaw_of(q)
            t = sp.torque_frd_n_m
            alloc = self.allocator.allocate(max(0.0, sp.u1_n), t[0], t[1], t[2])
            return self._output(alloc, "torque", reason, thrust_norm_sp=sp.u1_n / self.scale.thrust_max_n)

        if isinstance(sp, AttitudeSetpoint):
            self.pos.reset()
            thrust = min(1.0, max(0.0, sp.thrust_norm))
            if _finite(sp.quat_wxyz):
                q_sp = qnormalize(sp.quat_wxyz)
                r = sp.rate_frd_rad_s  # its yaw rate is a yaw-speed feedforward (PX4's yaw_sp_move_rate)
                yaw_ff = float(r[2]) if len(r) == 3 and math.isfinite(r[2]) else 0.0
                rate_sp = self.att.update(q, q_sp, yaw_ff)
                mode = "attitude"
            else:
                q_sp = NAN4
                m = self.att.rate_max
                r = sp.rate_frd_rad_s
                rate_sp = (min(m[0], max(-m[0], r[0])), min(m[1], max(-m[1], r[1])),
                           min(m[2], max(-m[2], r[2])))
                mode = "rates"
            self._yaw_hold = yaw_of(q)
            return self._rates_to_output(dt, q, rates, rate_sp, thrust, landed, mode, reason, q_sp=q_sp)

        # ---- trajectory setpoint (the only one that reads position and velocity)
        pos = tuple(map(float, state.pos_ned_m))
        vel = tuple(map(float, state.vel_ned_m_s))
        if not (len(pos) == 3 and len(vel) == 3 and _finite(pos + vel)):
            self.pos.reset()
            q_sp = quat_from_yaw(self._yaw_hold)
            rate_sp = self.att.update(q, q_sp)
            return self._rates_to_output(dt, q, rates, rate_sp, self.params.mpc_thr_hover, landed, "failsafe",
                                         "position/velocity estimate not finite: levelling", q_sp=q_sp,
                                         failsafe=True)
        pos_sp, vel_sp, acc_ff = list(sp.pos_ned_m), list(sp.vel_ned_m_s), list(sp.acc_ned_m_s2)
        for i in range(3):  # an axis with nothing set holds velocity zero
            if pos_sp[i] != pos_sp[i] and vel_sp[i] != vel_sp[i] and acc_ff[i] != acc_ff[i]:
                vel_sp[i] = 0.0
        yaw_rate = sp.yaw_rate_rad_s if math.isfinite(sp.yaw_rate_rad_s) else 0.0
        if math.isfinite(sp.yaw_rad):
            self._yaw_hold = _wrap_pi(sp.yaw_rad)
        elif yaw_rate != 0.0:
            self._yaw_hold = _wrap_pi(self._yaw_hold + yaw_rate * dt)
        yaw_sp = self._yaw_hold
        thr, vel_used, acc_used = self.pos.update(dt, pos, vel, tuple(pos_sp), tuple(vel_sp), tuple(acc_ff))  # type: ignore[arg-type]
        q_sp, thrust = thrust_to_attitude(thr, yaw_sp)
        rate_sp = self.att.update(q, q_sp, yaw_rate)
        return self._rates_to_output(dt, q, rates, rate_sp, thrust, landed, "position", reason, q_sp=q_sp,
                                     pos_sp_ned_m=tuple(pos_sp), vel_sp_ned_m_s=vel_used, acc_sp_ned_m_s2=acc_used,
                                     yaw_sp_rad=yaw_sp, yaw_rate_sp_rad_s=yaw_rate)

    def _rates_to_output(self, dt: float, q: Quat, rates: tuple[float, ...], rate_sp: Vec3,
                         thrust_norm: float, landed: bool, mode: str, reason: str, q_sp: Quat = NAN4,
                         failsafe: bool = False, **extra: object) -> ControlOutput:
        u = self.rate.update(dt, rates, rate_sp)  # type: ignore[arg-type]
        tm = self.scale.torque_max_n_m
        alloc = self.allocator.allocate(thrust_norm * self.scale.thrust_max_n, u[0] * tm[0], u[1] * tm[1],
                                        u[2] * tm[2])
        if not landed:
            self.rate.update_integral(dt, alloc.sat_pos, alloc.sat_neg)
        return self._output(alloc, mode, reason, q_sp_wxyz=q_sp, thrust_norm_sp=thrust_norm,
                            rate_sp_frd_rad_s=rate_sp, failsafe=failsafe or bool(reason), **extra)

    def _output(self, alloc: Allocation, mode: str, reason: str, q_sp_wxyz: Quat = NAN4, thrust_norm_sp: float = NAN,
                rate_sp_frd_rad_s: Vec3 = NAN3, pos_sp_ned_m: Vec3 = NAN3, vel_sp_ned_m_s: Vec3 = NAN3,
                acc_sp_ned_m_s2: Vec3 = NAN3, yaw_sp_rad: float = NAN, yaw_rate_sp_rad_s: float = NAN,
                failsafe: bool | None = None) -> ControlOutput:
        """The :class:`ControlOutput` of ``alloc`` (its optional fields as given, ``failsafe`` by default whether
        there is a ``reason``)."""
        a = alloc.mix.achieved
        if reason != self._failsafe_reason:
            if reason:
                log.warning("controller: %s", reason)
            self._failsafe_reason = reason
        return ControlOutput(
            u1_n=a[0], torque_frd_n_m=(a[1], a[2], a[3]), rotor_speed_cmd_rad_s=alloc.mix.speeds_rad_s,
            rotor_saturated=alloc.rotor_saturated, torque_sat_pos=alloc.sat_pos, torque_sat_neg=alloc.sat_neg,
            mode=mode, q_sp_wxyz=q_sp_wxyz, thrust_norm_sp=thrust_norm_sp, rate_sp_frd_rad_s=rate_sp_frd_rad_s,
            pos_sp_ned_m=pos_sp_ned_m, vel_sp_ned_m_s=vel_sp_ned_m_s, acc_sp_ned_m_s2=acc_sp_ned_m_s2,
            yaw_sp_rad=yaw_sp_rad, yaw_rate_sp_rad_s=yaw_rate_sp_rad_s,
            failsafe=bool(reason) if failsafe is None else failsafe, reason=reason)

    def _safe_output(self, reason: str) -> ControlOutput:
        """Hover thrust, zero torque: the best blind command."""
        self.rate.reset()
        self.pos.reset()
        u1 = self.params.mpc_thr_hover * self.scale.thrust_max_n
        alloc = self.allocator.allocate(u1, 0.0, 0.0, 0.0)
        return self._output(alloc, "failsafe", reason, thrust_norm_sp=self.params.mpc_thr_hover,
                            failsafe=True)

    @staticmethod
    def _valid(sp: AnySetpoint | None) -> bool:
        """Setpoint sanity: no inf anywhere, something set, thrust a finite number."""
        if isinstance(sp, Setpoint):
            vals = (*sp.pos_ned_m, *sp.vel_ned_m_s, *sp.acc_ned_m_s2, sp.yaw_rad, sp.yaw_rate_rad_s)
            if len(vals) != 11 or any(map(math.isinf, vals)):
                return False
            return any(v == v for v in vals[:9])  # something set (NaN: unset)
        if isinstance(sp, AttitudeSetpoint):
            if not math.isfinite(sp.thrust_norm) or not -0.01 <= sp.thrust_norm <= 1.01:
                return False
            if _finite(sp.quat_wxyz):
                return 0.5 < math.fsum(v * v for v in sp.quat_wxyz) < 2.0
            return len(sp.rate_frd_rad_s) == 3 and _finite(sp.rate_frd_rad_s)
        if isinstance(sp, TorqueSetpoint):
            return math.isfinite(sp.u1_n) and len(sp.torque_frd_n_m) == 3 and _finite(sp.torque_frd_n_m)
        return False
