"""The vehicle's full parameter list: the controller's (``sitl.control.params``), the commander's and
navigator's failsafe settings, identity, and the simulation's own SIM_* settings.

SIM_THRUST_MAX and SIM_TRQ_*_MAX are read-only: they publish the normalisation of
SET_ACTUATOR_CONTROL_TARGET (controls 0..2 = U2, U3, U4 divided by them, control 3 = U1 / SIM_THRUST_MAX).
"""

from __future__ import annotations

from collections.abc import Callable

from sitl.airframe import AIRFRAME_DIR, Airframe
from sitl.control.params import CONTROL_PARAMS
from sitl.control.rate import ActuatorScale
from sitl.params import ParamSpec, ParamTable

# fmt: off
VEHICLE_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "s", "REAL32", "Offboard signal lost time-out"),
    ParamSpec("COM_OBL_RC_ACT", 0, 0, 7, "", "INT32",
              "Offboard loss action: 0 Position (Hold without RC), 3 Return, 4 Land, 5 Hold, 6 terminate, 7 disarm"),
    ParamSpec("NAV_RCL_ACT", 2, 0, 6, "", "INT32", "RC loss action (no RC in SITL: informational)"),
    ParamSpec("NAV_DLL_ACT", 0, 0, 6, "", "INT32",
              "GCS heartbeat loss action: 0 off, 1 Hold, 2 Return, 3 Land, 5 terminate, 6 disarm"),
    ParamSpec("COM_DL_LOSS_T", 10, 5, 300, "s", "INT32", "GCS heartbeat lost after this long"),
    ParamSpec("COM_DLL_EXCEPT", 0, 0, 7, "", "INT32",
              "GCS loss ignored in: bit 0 Mission, bit 1 Hold/Takeoff/Land/Return/Orbit, bit 2 Offboard"),
    ParamSpec("COM_DISARM_LAND", 2.0, -1.0, 20.0, "s", "REAL32", "Auto-disarm this long after landing (<=0 off)"),
    ParamSpec("COM_DISARM_PRFLT", 10.0, -1.0, 60.0, "s", "REAL32",
              "Auto-disarm if armed on the ground without taking off for this long (<=0 off)"),
    ParamSpec("COM_RCL_EXCEPT", 4, 0, 7, "", "INT32", "RC loss exceptions bitmask (informational)"),
    ParamSpec("BAT_LOW_THR", 0.15, 0.12, 0.5, "norm", "REAL32", "Low battery threshold (arming refused)"),
    ParamSpec("BAT_CRIT_THR", 0.07, 0.05, 0.5, "norm", "REAL32", "Critical battery threshold"),
    ParamSpec("BAT_EMERGEN_THR", 0.05, 0.03, 0.5, "norm", "REAL32", "Emergency battery threshold"),
    ParamSpec("COM_LOW_BAT_ACT", 0, 0, 3, "", "INT32",
              "Battery failsafe: 0 warning, 1 Return, 2 Land, 3 Return at critical and Land at emergency"),
    ParamSpec("FD_FAIL_R", 60, 0, 180, "deg", "INT32", "Failure detector: roll limit (0 off)"),
    ParamSpec("FD_FAIL_P", 60, 0, 180, "deg", "INT32", "Failure detector: pitch limit (0 off)"),
    ParamSpec("FD_FAIL_R_TTRI", 0.3, 0.02, 5.0, "s", "REAL32", "Failure detector: roll beyond its limit this long"),
    ParamSpec("FD_FAIL_P_TTRI", 0.3, 0.02, 5.0, "s", "REAL32",
              "Failure detector: pitch beyond its limit this long"),
    ParamSpec("COM_SPOOLUP_TIME", 1.0, 0.0, 5.0, "s", "REAL32",
              "Motor spool-up time (a failure detected before it + 3 s disarms rather than terminates)"),
    ParamSpec("CBRK_FLIGHTTERM", 0, 0, 999999, "", "INT32",
              "121212 disables flight termination by the failure detector (PX4's default; ours is 0)"),
    ParamSpec("SYS_FAILURE_EN", 0, 0, 1, "", "INT32", "Allow MAV_CMD_INJECT_FAILURE (1)"),
    ParamSpec("GF_ACTION", 2, 0, 5, "", "INT32",
              "Geofence breach action: 0 none, 1 warning, 2 Hold, 3 Return, 4 terminate, 5 Land"),
    ParamSpec("GF_MAX_HOR_DIST", 0.0, 0.0, 10000.0, "m", "REAL32",
              "Geofence max horizontal distance from home (0 off)"),
    ParamSpec("GF_MAX_VER_DIST", 0.0, 0.0, 10000.0, "m", "REAL32", "Geofence max height above home (0 off)"),
    ParamSpec("GF_PREDICT", 1, 0, 1, "", "INT32",
              "Geofence: act on the predicted stopping point (1) or on crossing (0)"),
    ParamSpec("COM_RC_LOSS_T", 0.5, 0.0, 35.0, "s", "REAL32",
              "MANUAL_CONTROL (virtual joystick) lost after this long: POSCTL holds"),
    ParamSpec("COM_MOT_TEST_EN", 1, 0, 1, "", "INT32", "DO_MOTOR_TEST allowed (on the ground, disarmed)"),
    ParamSpec("SYS_AUTOSTART", 10015, 0, 9999999, "", "INT32", "Airframe id (10015: PX4's SITL quadrotor)"),
    ParamSpec("MAV_SYS_ID", 1, 1, 250, "", "INT32", "MAVLink system id (set by --instance)", read_only=True),
    ParamSpec("MAV_COMP_ID", 1, 1, 250, "", "INT32", "MAVLink component id", read_only=True),
    ParamSpec("MAV_TYPE", 2, 0, 40, "", "INT32", "MAV_TYPE (2 quadrotor)", read_only=True),
    ParamSpec("SIM_POS_NOISE", 0.0, 0.0, 100.0, "m^2", "REAL32",
              "Variance of the noise on LOCAL_POSITION_NED / GLOBAL_POSITION_INT position"),
    ParamSpec("SIM_ATT_NOISE", 0.0, 0.0, 10.0, "rad^2", "REAL32",
              "Variance of the noise on ATTITUDE / ATTITUDE_QUATERNION angles"),
    ParamSpec("SIM_VEL_NOISE", 0.0, 0.0, 100.0, "(m/s)^2", "REAL32", "Variance of the velocity noise"),
    ParamSpec("SIM_GYR_NOISE", 0.0, 0.0, 10.0, "(rad/s)^2", "REAL32",
              "Variance of the body-rate noise (ATTITUDE rates, HIGHRES_IMU gyro)"),
    ParamSpec("SIM_ACC_NOISE", 0.0, 0.0, 100.0, "(m/s^2)^2", "REAL32", "Variance of the accelerometer noise"),
    ParamSpec("SIM_POS_RATE", 250.0, 1.0, 1000.0, "Hz", "REAL32", "Position/velocity sensor sample rate"),
    ParamSpec("SIM_ATT_RATE", 250.0, 1.0, 1000.0, "Hz", "REAL32", "Attitude/rate sensor sample rate"),
    ParamSpec("SIM_IMU_RATE", 250.0, 1.0, 1000.0, "Hz", "REAL32", "IMU sample rate"),
    ParamSpec("SIM_BAT_MULT", 1.0, 0.0, 10000.0, "", "REAL32",
              "Battery drain multiplier (1: the airframe's pack; more drains it faster, for failsafe tests)"),
    ParamSpec("SIM_WIND_SPD", 0.0, 0.0, 50.0, "m/s", "REAL32", "Mean wind speed (ArduPilot's SIM_WIND_SPD)"),
    ParamSpec("SIM_WIND_DIR", 0.0, 0.0, 360.0, "deg", "REAL32",
              "Direction the mean wind blows FROM (0 north, 90 east; ArduPilot's SIM_WIND_DIR)"),
    ParamSpec("SIM_WIND_DIR_Z", 0.0, -90.0, 90.0, "deg", "REAL32",
              "Mean wind's angle above the horizontal (+90 updraft; ArduPilot's SIM_WIND_DIR_Z)"),
    ParamSpec("SIM_WIND_TURB", 0.0, 0.0, 50.0, "m/s", "REAL32",
              "Dryden turbulence intensity sigma_w (MIL-F-8785C light 0.77, moderate 1.54, severe 2.31)"),
    ParamSpec("SIM_SEED", 0, 0, 2147483647, "", "INT32", "Noise seed (set by --seed)", read_only=True),
    ParamSpec("SIM_LOCKSTEP", 0, 0, 1, "", "INT32", "Lockstep enabled (set by --lockstep)", read_only=True),
    ParamSpec("SIM_AIRFRAME", 0, -1, 1, "", "INT32",
              "Airframe simulated: 0 paper, 1 realistic, -1 a custom file (--airframe)", read_only=True),
    ParamSpec("SIM_THRUST_MAX", 0.0, 0.0, 1e6, "N", "REAL32",
              "Thrust at actuator control 1.0 (4 b Om_max^2)", read_only=True),
    ParamSpec("SIM_TRQ_R_MAX", 0.0, 0.0, 1e6, "N m", "REAL32", "Roll torque at control 1.0 (l b Om_max^2)",
              read_only=True),
    ParamSpec("SIM_TRQ_P_MAX", 0.0, 0.0, 1e6, "N m", "REAL32", "Pitch torque at control 1.0 (l b Om_max^2)",
              read_only=True),
    ParamSpec("SIM_TRQ_Y_MAX", 0.0, 0.0, 1e6, "N m", "REAL32", "Yaw torque at control 1.0 (2 d Om_max^2)",
              read_only=True),
)
# fmt: on


def make_param_table(airframe: Airframe, sysid: int = 1, seed: int = 0, lockstep: bool = False,
                     on_change: Callable[[str, float], None] | None = None) -> ParamTable:
    """The vehicle's parameter table, with the read-only values filled in for ``airframe``."""
    table = ParamTable((*CONTROL_PARAMS, *VEHICLE_PARAMS), on_change=on_change)
    scale = ActuatorScale.from_airframe(airframe)
    table.force("SIM_THRUST_MAX", scale.thrust_max_n)
    table.force("SIM_TRQ_R_MAX", scale.torque_max_n_m[0])
    table.force("SIM_TRQ_P_MAX", scale.torque_max_n_m[1])
    table.force("SIM_TRQ_Y_MAX", scale.torque_max_n_m[2])
    table.force("MAV_SYS_ID", sysid)
    table.force("SIM_SEED", seed)
    table.force("SIM_LOCKSTEP", int(lockstep))
    table.force("SIM_AIRFRAME", {"paper": 0, "realistic": 1}.get(airframe.name, -1)
                if airframe.source.startswith(str(AIRFRAME_DIR)) or airframe.source == "<builtin>" else -1)
    if "MPC_THR_HOVER" in table.specs:
        from sitl.control.cascade import hover_thrust_norm

        table.force("MPC_THR_HOVER", round(hover_thrust_norm(airframe), 4))
    return table
