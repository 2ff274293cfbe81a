"""The onboard autopilot: PX4-style cascade + flight tasks + land detector, behind one small API.

The vehicle (:mod:`sitl.vehicle`) picks what to fly (a flight task for Hold/Takeoff/Land/RTL/reposition, or
the latest offboard target); this module turns that into rotor speed commands every control tick.
The onboard controller flies on the true state (PX4's EKF2 taken as ideal): measurement noise exists only
in the telemetry that offboard clients receive.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import NamedTuple

from sitl.airframe import Airframe
from sitl.control.cascade import (
    AttitudeSetpoint,
    Cascade,
    ControlOutput,
    Setpoint,
    TorqueSetpoint,
)
from sitl.control.flight_tasks import HoldTask, LandTask, PositionTask, RtlTask, TakeoffTask
from sitl.control.land_detector import LandDetector
from sitl.control.params import PARAM_SPECS, ControlParams
from sitl.control.rate import ActuatorScale
from sitl.dynamics import PlantState, euler_from_quat
from sitl.navigator.mission import Locate, MissionRun, MissionTask
from sitl.navigator.plan import PlanItem

Vec3 = tuple[float, float, float]

FRAME_LOCAL_NED, FRAME_LOCAL_OFFSET_NED, FRAME_BODY_NED, FRAME_BODY_OFFSET_NED = 1, 7, 8, 9


class PositionTarget(NamedTuple):
    """SET_POSITION_TARGET_LOCAL_NED, validated (NaN = ignored by the type mask)."""

    frame: int
    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
    acc_ned_m_s2: Vec3
    yaw_rad: float
    yaw_rate_rad_s: float


class AttitudeTarget(NamedTuple):
    """SET_ATTITUDE_TARGET, validated: quaternion (NaN: use rates) or body rates, thrust 0..1."""

    quat_wxyz: tuple[float, float, float, float]
    rate_frd_rad_s: Vec3
    thrust_norm: float


class ActuatorTarget(NamedTuple):
    """SET_ACTUATOR_CONTROL_TARGET group 0, validated: torques -1..1 of SIM_TRQ_*_MAX, thrust 0..1."""

    roll: float
    pitch: float
    yaw: float
    thrust: float


OffboardTarget = PositionTarget | AttitudeTarget | ActuatorTarget
Task = HoldTask | LandTask | PositionTask | RtlTask | TakeoffTask | MissionTask


def _control_values(params: Mapping[str, float]) -> dict[str, float]:
    """The controller's parameters (every one declared in ``params``) as ``{name: value}``."""
    return {n: float(params[n]) for n in PARAM_SPECS}


class Autopilot:
    """Onboard control for one airframe.

    Args:
        airframe: the vehicle's airframe (mixer, limits).
        params: the vehicle's parameter table (every controller parameter declared in it).
    """

    def __init__(self, airframe: Airframe, params: Mapping[str, float]) -> None:
        self.airframe = airframe
        self.params_source = params
        self.cp = ControlParams.for_airframe(airframe, _control_values(params))
        self.cascade = Cascade(airframe, self.cp)
        self.scale = ActuatorScale.from_airframe(airframe)
        self.land_detector = LandDetector(self.cp, landed=True)
        self.task: Task | None = None
        self.offboard_active = False
        self.offboard_sp: Setpoint | AttitudeSetpoint | TorqueSetpoint | None = None
        self.task_done = False
        self.last_output: ControlOutput = self._idle_output()
        self.last_position_sp = Setpoint()

    # ------------------------------------------------------------------ parameters
    def reload_params(self) -> None:
        """Adopt changed controller parameters (in flight; integrators kept)."""
        self.cp = ControlParams.for_airframe(self.airframe, _control_values(self.params_source))
        self.cascade.set_params(self.cp)
        self.land_detector.params = self.cp

    # ------------------------------------------------------------------ goals
    def reset(self) -> None:
        """Forget integrators (on arming)."""
        self.cascade.reset()

    def hold(self, state: PlantState, pos_ned_m: Vec3 | None = None) -> None:
        """Hold the current position (AUTO.LOITER), or ``pos_ned_m``."""
        self._task(HoldTask(self.cp, state, pos_ned_m))

    def takeoff(self, state: PlantState, altitude_m: float) -> None:
        """Climb to ``altitude_m`` above home."""
        self._task(TakeoffTask(self.cp, state, altitude_m))

    def land(self, state: PlantState) -> None:
        """Descend and land where we are."""
        self._task(LandTask(self.cp, state))

    def rtl(self, state: PlantState, return_alt_m: float, home_ned_m: Vec3 = (0.0, 0.0, 0.0)) -> None:
        """Return to ``home_ned_m`` at ``return_alt_m`` above it (or higher, if already higher), and land."""
        self._task(RtlTask(self.cp, state, home_ned_m, return_alt_m))

    def mission(self, state: PlantState, items: tuple[PlanItem, ...], run: MissionRun, locate: Locate,
                landed: bool) -> MissionTask:
        """Fly the mission from ``run.seq`` (AUTO.MISSION)."""
        task = MissionTask(self.cp, state, items, run, locate, landed)
        self._task(task)
        return task

    def goto(self, state: PlantState, pos_ned_m: Vec3, yaw_rad: float) -> None:
        """Fly to a position and hold it (DO_REPOSITION)."""
        self._task(PositionTask(self.cp, state, pos_ned_m, yaw_rad))

    def offboard(self) -> None:
        """Track the latest offboard target."""
        self.offboard_active = True
        self.task = None
        self.task_done = False

    def _task(self, task: Task) -> None:
        self.task = task
        self.task_done = False
        self.offboard_active = False

    @property
    def wants_climb(self) -> bool:
        """The current goal needs the vehicle off the ground (takeoff, reposition, offboard)."""
        if isinstance(self.task, MissionTask):
            return self.task.wants_climb
        return self.offboard_active or isinstance(self.task, TakeoffTask | PositionTask)

    @property
    def descending(self) -> bool:
        """Landing (AUTO.LAND, or RTL's final phases)."""
        if isinstance(self.task, LandTask):
            return True
        if isinstance(self.task, MissionTask):
            return self.task.descending
        return isinstance(self.task, RtlTask) and self.task.phase in ("descend", "land")

    # ------------------------------------------------------------------ offboard
    def set_offboard_target(self, target: OffboardTarget, state: PlantState | None) -> None:
        """Convert a validated offboard target to a controller setpoint (frames resolved now: a
        :class:`PositionTarget` needs the current ``state``, the other targets ignore it)."""
        if isinstance(target, ActuatorTarget):
            self.offboard_sp = TorqueSetpoint.from_normalised(self.scale, target.thrust, target.roll,
                                                              target.pitch, target.yaw)
        elif isinstance(target, AttitudeTarget):
            self.offboard_sp = AttitudeSetpoint(target.thrust_norm, target.quat_wxyz, target.rate_frd_rad_s)
        else:
            if state is None:
                raise ValueError("a position target needs the vehicle state")
            self.offboard_sp = _position_setpoint(target, state)

    # ------------------------------------------------------------------ control step
    def update(self, dt_s: float, state: PlantState, idle: bool) -> ControlOutput:
        """One control tick: rotor speed commands for the current goal. ``idle``: spin at idle on the ground."""
        landed = self.land_detector.landed
        if idle or (self.descending and state.on_ground):
            # On the ground (or touched down while landing): motors at idle, no attitude/yaw control, as PX4
            # does on ground contact; otherwise the yaw loop fighting ground friction makes the frame hop.
            out = self.cascade.update(dt_s, state, TorqueSetpoint(self.cp.mpc_thr_min * self.scale.thrust_max_n,
                                                                  (0.0, 0.0, 0.0)), landed=True)
            self.last_output = out
            return out
        if self.offboard_active and self.offboard_sp is not None:
            sp = self.offboard_sp
        elif self.task is not None:
            res = self.task.update(dt_s, state, ground_contact=state.on_ground)
            sp = res.setpoint
            self.task_done = self.task_done or res.done
        else:
            sp = Setpoint(vel_ned_m_s=(0.0, 0.0, 0.0))
        if isinstance(sp, Setpoint):
            self.last_position_sp = sp
        # Keep the integrators quiet while still sitting on the ground before a climb starts.
        out = self.cascade.update(dt_s, state, sp, landed=landed and state.on_ground)
        self.last_output = out
        return out

    def collective_norm(self) -> float:
        """The latest collective thrust target, 0..1 of the airframe's maximum (the setpoint where the loops
        produced one, else the thrust the rotor commands give)."""
        thrust = self.last_output.thrust_norm_sp
        return thrust if math.isfinite(thrust) else self.last_output.u1_n / self.scale.thrust_max_n

    def land_detector_landed(self, state: PlantState, armed: bool) -> bool:
        """Land detector verdict (disarmed: the plant's ground contact)."""
        if not armed:
            self.land_detector.reset(landed=state.on_ground)
            return state.on_ground
        self.land_detector.update(state.t_s, state.vel_ned_m_s, self.collective_norm(), state.rate_frd_rad_s,
                                  descent_commanded=self.descending, on_ground=state.on_ground)
        return self.land_detector.landed

    def _idle_output(self) -> ControlOutput:
        return ControlOutput(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0), (False,) * 4, (False,) * 3,
                             (False,) * 3, "idle", thrust_norm_sp=0.0)


def _position_setpoint(t: PositionTarget, state: PlantState) -> Setpoint:
    """Resolve BODY_NED / *_OFFSET_NED frames (PX4 semantics) to a local NED :class:`Setpoint`, axis by axis (an
    ignored axis stays NaN; in a body frame an ignored horizontal axis beside a used one counts as 0)."""
    pos, vel, acc = t.pos_ned_m, t.vel_ned_m_s, t.acc_ned_m_s2
    if t.frame in (FRAME_BODY_NED, FRAME_BODY_OFFSET_NED):
        psi = euler_from_quat(state.quat_wxyz)[2]
        c, s = math.cos(psi), math.sin(psi)

        def rot(v: Vec3) -> Vec3:
            x, y = v[0], v[1]
            if x != x and y != y:
                return v
            x, y = (0.0 if x != x else x), (0.0 if y != y else y)
            return (c * x - s * y, s * x + c * y, v[2])

        pos, vel, acc = rot(pos), rot(vel), rot(acc)
    if t.frame != FRAME_LOCAL_NED:
        p0 = state.pos_ned_m
        pos = (p0[0] + pos[0], p0[1] + pos[1], p0[2] + pos[2])  # NaN (ignored) stays NaN
    return Setpoint(pos_ned_m=pos, vel_ned_m_s=vel, acc_ned_m_s2=acc, yaw_rad=t.yaw_rad,
                    yaw_rate_rad_s=t.yaw_rate_rad_s)
