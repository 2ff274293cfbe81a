"""Parameters of the onboard controller and flight tasks, PX4 names, units and defaults.

Every parameter is declared once, as a :class:`ParamSpec` in :data:`CONTROL_PARAMS` (name of at most 16
characters, PX4 style; default, min, max, unit, MAVLink type, description). :class:`ControlParams` is the
frozen, typed view the controller reads; build it with :meth:`ControlParams.from_values` from a
``{name: value}`` mapping (e.g. what the parameter server holds); missing names take their defaults.

Defaults are PX4's (PX4-Autopilot ``mc_pos_control``/``mc_att_control``/``mc_rate_control``/``navigator``/
``land_detector`` parameter files), except where our small airframe or our units demand otherwise; those
are marked "ours" in the description:

* ``MC_*RATE_P/I/D`` are PX4's normalised-torque gains; the torque they produce is
  ``torque_n_m = u_norm * torque_max_n_m`` per axis, with the airframe's published maxima
  (:class:`sitl.control.rate.ActuatorScale`: ``l b Om_max^2`` for roll and pitch, ``2 d Om_max^2`` for yaw).
  PX4's defaults (P 0.15, I 0.2, D 0.003) fly the paper airframe, a little softly; ours are P 0.25,
  D 0.004 for roll/pitch (no attitude overshoot on either shipped airframe, 25 ms motor lag included) and
  P 0.4, I 0.3 for yaw.
* ``MPC_THR_HOVER``: PX4's default is 0.5; the airframe's real value is ``m g / T_max`` (0.402 for both
  shipped airframes, see :func:`sitl.control.cascade.hover_thrust_norm`). :meth:`ControlParams.for_airframe`
  uses it unless the caller sets the parameter; a wrong value is absorbed by the vertical integrator.
* ``RTL_RETURN_ALT``/``RTL_DESCEND_ALT``/``NAV_ACC_RAD`` keep PX4's (large, outdoor) defaults.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from types import MappingProxyType
from typing import TYPE_CHECKING

from sitl.params import ParamError, ParamSpec

if TYPE_CHECKING:
    from sitl.airframe import Airframe




def _p(name: str, default: float, lo: float, hi: float, unit: str, desc: str,
       kind: str = "REAL32") -> ParamSpec:
    return ParamSpec(name, default, lo, hi, unit, kind, desc)  # type: ignore[arg-type]


#: Every parameter the controller, flight tasks and land detector read.
CONTROL_PARAMS: tuple[ParamSpec, ...] = (
    # ---- position / velocity loop (mc_pos_control)
    _p("MPC_XY_P", 0.95, 0.0, 2.0, "1/s", "Horizontal position gain: m/s per m of error"),
    _p("MPC_Z_P", 1.0, 0.1, 1.5, "1/s", "Vertical position gain: m/s per m of error"),
    _p("MPC_XY_VEL_P_ACC", 1.8, 1.2, 5.0, "1/s", "Horizontal velocity P: m/s^2 per m/s"),
    _p("MPC_XY_VEL_I_ACC", 0.4, 0.0, 60.0, "1/s^2", "Horizontal velocity I: m/s^2 per m"),
    _p("MPC_XY_VEL_D_ACC", 0.2, 0.1, 2.0, "", "Horizontal velocity D (on measurement): m/s^2 per m/s^2"),
    _p("MPC_Z_VEL_P_ACC", 4.0, 2.0, 15.0, "1/s", "Vertical velocity P: m/s^2 per m/s"),
    _p("MPC_Z_VEL_I_ACC", 2.0, 0.2, 3.0, "1/s^2", "Vertical velocity I: m/s^2 per m"),
    _p("MPC_Z_VEL_D_ACC", 0.0, 0.0, 2.0, "", "Vertical velocity D (on measurement): m/s^2 per m/s^2"),
    _p("MPC_VELD_LP", 5.0, 0.0, 50.0, "Hz", "Low-pass cutoff of the velocity derivative (0 = off)"),
    _p("MPC_XY_VEL_MAX", 12.0, 0.0, 20.0, "m/s", "Absolute maximum horizontal speed"),
    _p("MPC_XY_CRUISE", 5.0, 3.0, 20.0, "m/s", "Horizontal speed in autonomous modes (RTL, reposition)"),
    _p("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, "m/s", "Absolute maximum climb rate"),
    _p("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, "m/s", "Absolute maximum descent rate"),
    _p("MPC_Z_V_AUTO_UP", 3.0, 0.5, 8.0, "m/s", "Climb rate in autonomous modes"),
    _p("MPC_Z_V_AUTO_DN", 1.5, 0.5, 4.0, "m/s", "Descent rate in autonomous modes"),
    _p("MPC_ACC_HOR_MAX", 5.0, 2.0, 15.0, "m/s^2", "Maximum horizontal acceleration setpoint"),
    _p("MPC_ACC_HOR", 3.0, 2.0, 15.0, "m/s^2", "Horizontal acceleration of autonomous trajectories"),
    _p("MPC_ACC_UP_MAX", 4.0, 1.0, 15.0, "m/s^2", "Upward acceleration of autonomous trajectories"),
    _p("MPC_ACC_DOWN_MAX", 3.0, 1.0, 15.0, "m/s^2", "Downward acceleration of autonomous trajectories"),
    _p("MPC_JERK_AUTO", 4.0, 1.0, 80.0, "m/s^3", "Jerk limit of autonomous trajectories"),
    _p("MPC_TILTMAX_AIR", 45.0, 20.0, 89.0, "deg", "Maximum tilt angle in air"),
    _p("MPC_THR_HOVER", 0.5, 0.1, 0.8, "norm", "Hover thrust (normalised: T / T_max); see module doc"),
    _p("MPC_THR_MIN", 0.12, 0.05, 0.5, "norm", "Minimum collective thrust in climb-rate controlled modes"),
    _p("MPC_THR_MAX", 1.0, 0.0, 1.0, "norm", "Maximum collective thrust"),
    _p("MPC_THR_XY_MARG", 0.3, 0.0, 0.5, "norm", "Thrust margin kept for horizontal control"),
    _p("MPC_LAND_SPEED", 0.7, 0.6, 5.0, "m/s", "Landing descent rate (below MPC_LAND_ALT2)"),
    _p("MPC_LAND_ALT1", 10.0, 0.0, 122.0, "m", "Above: descend at MPC_Z_V_AUTO_DN; below: slow down"),
    _p("MPC_LAND_ALT2", 5.0, 0.0, 122.0, "m", "Below: descend at MPC_LAND_SPEED"),
    _p("MPC_LAND_ALT3", 1.0, 0.0, 122.0, "m", "Below: descend at MPC_LAND_CRWL (we always know the height)"),
    _p("MPC_LAND_CRWL", 0.3, 0.1, 5.0, "m/s", "Land crawl descent rate near the ground"),
    _p("MPC_TKO_SPEED", 1.5, 1.0, 5.0, "m/s", "Takeoff climb rate"),
    _p("MPC_YAWRAUTO_MAX", 60.0, 5.0, 360.0, "deg/s", "Yaw rate limit in autonomous modes"),
    # ---- attitude loop (mc_att_control)
    _p("MC_ROLL_P", 6.5, 0.0, 12.0, "1/s", "Roll attitude gain: rad/s per rad"),
    _p("MC_PITCH_P", 6.5, 0.0, 12.0, "1/s", "Pitch attitude gain: rad/s per rad"),
    _p("MC_YAW_P", 2.8, 0.0, 5.0, "1/s", "Yaw attitude gain: rad/s per rad"),
    _p("MC_YAW_WEIGHT", 0.4, 0.0, 1.0, "", "Yaw weight of the attitude error (roll/pitch have priority)"),
    # ---- rate loop (mc_rate_control); normalised torque per rad/s, see module doc
    _p("MC_ROLLRATE_P", 0.25, 0.01, 0.6, "norm s", "Roll rate P: per rad/s (ours; PX4 0.15)"),
    _p("MC_ROLLRATE_I", 0.2, 0.0, 10.0, "norm", "Roll rate I: normalised torque per rad"),
    _p("MC_ROLLRATE_D", 0.004, 0.0, 0.01, "norm s^2", "Roll rate D: per rad/s^2 (ours; PX4 0.003)"),
    _p("MC_PITCHRATE_P", 0.25, 0.01, 0.6, "norm s", "Pitch rate P: per rad/s (ours; PX4 0.15)"),
    _p("MC_PITCHRATE_I", 0.2, 0.0, 10.0, "norm", "Pitch rate I: normalised torque per rad"),
    _p("MC_PITCHRATE_D", 0.004, 0.0, 0.01, "norm s^2", "Pitch rate D: per rad/s^2 (ours; PX4 0.003)"),
    _p("MC_YAWRATE_P", 0.4, 0.0, 1.0, "norm s", "Yaw rate P: normalised torque per rad/s (ours; PX4 0.2)"),
    _p("MC_YAWRATE_I", 0.3, 0.0, 10.0, "norm", "Yaw rate I: normalised torque per rad (ours; PX4 0.1)"),
    _p("MC_YAWRATE_D", 0.0, 0.0, 0.01, "norm s^2", "Yaw rate D (on measurement): per rad/s^2"),
    _p("MC_RR_INT_LIM", 0.3, 0.0, 1.0, "norm", "Roll rate integrator limit"),
    _p("MC_PR_INT_LIM", 0.3, 0.0, 1.0, "norm", "Pitch rate integrator limit"),
    _p("MC_YR_INT_LIM", 0.3, 0.0, 1.0, "norm", "Yaw rate integrator limit"),
    _p("MC_ROLLRATE_MAX", 220.0, 0.0, 1800.0, "deg/s", "Maximum roll rate setpoint"),
    _p("MC_PITCHRATE_MAX", 220.0, 0.0, 1800.0, "deg/s", "Maximum pitch rate setpoint"),
    _p("MC_YAWRATE_MAX", 200.0, 0.0, 1800.0, "deg/s", "Maximum yaw rate setpoint"),
    _p("IMU_DGYRO_CUTOFF", 30.0, 0.0, 1000.0, "Hz", "Low-pass cutoff of the rate derivative (D term)"),
    # ---- navigator / flight tasks
    _p("MIS_TAKEOFF_ALT", 2.5, 0.0, 80.0, "m", "Takeoff altitude above home"),
    _p("RTL_RETURN_ALT", 60.0, 0.0, 150.0, "m", "RTL: climb to this altitude above home before returning"),
    _p("RTL_DESCEND_ALT", 30.0, 2.0, 100.0, "m", "RTL: descend to this altitude above home, then land"),
    _p("NAV_ACC_RAD", 10.0, 0.05, 200.0, "m", "Acceptance radius: a position target counts as reached"),
    _p("NAV_MC_ALT_RAD", 0.8, 0.05, 200.0, "m", "Vertical acceptance radius of mission items"),
    _p("MPC_VEL_MANUAL", 10.0, 3.0, 20.0, "m/s", "POSCTL: horizontal speed at full stick"),
    _p("MPC_MAN_Y_MAX", 150.0, 0.0, 400.0, "deg/s", "POSCTL: yaw rate at full stick"),
    _p("MC_ORBIT_RAD_MAX", 1000.0, 1.0, 10000.0, "m", "Largest orbit radius (DO_ORBIT)"),
    # ---- land detector (land_detector)
    _p("LNDMC_Z_VEL_MAX", 0.25, 0.1, 10.0, "m/s", "Land detector: maximum vertical speed when landed"),
    _p("LNDMC_XY_VEL_MAX", 1.5, 0.1, 10.0, "m/s", "Land detector: maximum horizontal speed when landed"),
    _p("LNDMC_ROT_MAX", 20.0, 5.0, 360.0, "deg/s", "Land detector: maximum body rate when landed"),
    _p("LNDMC_TRIG_TIME", 1.0, 0.1, 10.0, "s", "Land detector: time maybe-landed must hold to say landed"),
)

#: name -> spec, read-only.
PARAM_SPECS: Mapping[str, ParamSpec] = MappingProxyType({s.name: s for s in CONTROL_PARAMS})


@dataclass(frozen=True)
class ControlParams:
    """Typed, frozen view of :data:`CONTROL_PARAMS`; field ``mpc_xy_p`` is parameter ``MPC_XY_P``.

    Units are those of the specs (angles in deg, rates in deg/s as in PX4); the controller converts.
    """

    mpc_xy_p: float = 0.95
    mpc_z_p: float = 1.0
    mpc_xy_vel_p_acc: float = 1.8
    mpc_xy_vel_i_acc: float = 0.4
    mpc_xy_vel_d_acc: float = 0.2
    mpc_z_vel_p_acc: float = 4.0
    mpc_z_vel_i_acc: float = 2.0
    mpc_z_vel_d_acc: float = 0.0
    mpc_veld_lp: float = 5.0
    mpc_xy_vel_max: float = 12.0
    mpc_xy_cruise: float = 5.0
    mpc_z_vel_max_up: float = 3.0
    mpc_z_vel_max_dn: float = 1.5
    mpc_z_v_auto_up: float = 3.0
    mpc_z_v_auto_dn: float = 1.5
    mpc_acc_hor_max: float = 5.0
    mpc_acc_hor: float = 3.0
    mpc_acc_up_max: float = 4.0
    mpc_acc_down_max: float = 3.0
    mpc_jerk_auto: float = 4.0
    mpc_tiltmax_air: float = 45.0
    mpc_thr_hover: float = 0.5
    mpc_thr_min: float = 0.12
    mpc_thr_max: float = 1.0
    mpc_thr_xy_marg: float = 0.3
    mpc_land_speed: float = 0.7
    mpc_land_alt1: float = 10.0
    mpc_land_alt2: float = 5.0
    mpc_land_alt3: float = 1.0
    mpc_land_crwl: float = 0.3
    mpc_tko_speed: float = 1.5
    mpc_yawrauto_max: float = 60.0
    mc_roll_p: float = 6.5
    mc_pitch_p: float = 6.5
    mc_yaw_p: float = 2.8
    mc_yaw_weight: float = 0.4
    mc_rollrate_p: float = 0.25
    mc_rollrate_i: float = 0.2
    mc_rollrate_d: float = 0.004
    mc_pitchrate_p: float = 0.25
    mc_pitchrate_i: float = 0.2
    mc_pitchrate_d: float = 0.004
    mc_yawrate_p: float = 0.4
    mc_yawrate_i: float = 0.3
    mc_yawrate_d: float = 0.0
    mc_rr_int_lim: float = 0.3
    mc_pr_int_lim: float = 0.3
    mc_yr_int_lim: float = 0.3
    mc_rollrate_max: float = 220.0
    mc_pitchrate_max: float = 220.0
    mc_yawrate_max: float = 200.0
    imu_dgyro_cutoff: float = 30.0
    mis_takeoff_alt: float = 2.5
    rtl_return_alt: float = 60.0
    rtl_descend_alt: float = 30.0
    nav_acc_rad: float = 10.0
    nav_mc_alt_rad: float = 0.8
    mpc_vel_manual: float = 10.0
    mpc_man_y_max: float = 150.0
    mc_orbit_rad_max: float = 1000.0
    lndmc_z_vel_max: float = 0.25
    lndmc_xy_vel_max: float = 1.5
    lndmc_rot_max: float = 20.0
    lndmc_trig_time: float = 1.0

    @classmethod
    def from_values(cls, values: Mapping[str, float] | None = None) -> ControlParams:
        """Build from ``{PX4 name: value}``; names not given take their spec default.

        Raises:
            ParamError: an unknown name, or a value that is not finite or outside its spec's range.
        """
        values = dict(values or {})
        unknown = sorted(set(values) - set(PARAM_SPECS))
        if unknown:
            raise ParamError(f"unknown parameter(s) {unknown}; known: {sorted(PARAM_SPECS)}")
        kw = {s.name.lower(): (s.check(values[s.name]) if s.name in values else float(s.default))
              for s in CONTROL_PARAMS}
        return cls(**kw)

    @classmethod
    def for_airframe(cls, airframe: Airframe, values: Mapping[str, float] | None = None) -> ControlParams:
        """As :meth:`from_values`, with ``MPC_THR_HOVER`` defaulting to the airframe's ``m g / T_max``."""
        values = dict(values or {})
        if "MPC_THR_HOVER" not in values:
            hover = airframe.body.mass_kg * airframe.body.gravity_m_s2 / airframe.max_thrust_n
            spec = PARAM_SPECS["MPC_THR_HOVER"]
            values["MPC_THR_HOVER"] = min(spec.max, max(spec.min, hover))
        return cls.from_values(values)

    def as_values(self) -> dict[str, float]:
        """``{PX4 name: value}`` of every parameter (for a parameter server)."""
        return {f.name.upper(): getattr(self, f.name) for f in fields(self)}


def _check_defaults_match() -> None:
    """The dataclass defaults must equal the spec defaults (checked once at import)."""
    names = [f.name for f in fields(ControlParams)]
    specs = [s.name.lower() for s in CONTROL_PARAMS]
    if names != specs:
        raise ParamError(f"ControlParams fields and CONTROL_PARAMS differ: {set(names) ^ set(specs)}")
    for f in fields(ControlParams):
        if f.default != PARAM_SPECS[f.name.upper()].default:
            raise ParamError(f"ControlParams.{f.name} default differs from its spec")


_check_defaults_match()
