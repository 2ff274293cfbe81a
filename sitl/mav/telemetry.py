"""Telemetry builders: one function per streamed message, from the vehicle's state.

Noisy channels (ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED, GLOBAL_POSITION_INT, HIGHRES_IMU) use
the latest sensor readings, stamped with their sample time. SIM_STATE and ODOMETRY (estimator_type MOCAP)
carry the ground truth, never noised: ODOMETRY's float32 local position resolves sub-millimetre errors,
which SIM_STATE's lat/lon cannot.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from sitl.dynamics import quat_from_euler
from sitl.mav import streams as ids
from sitl.mav.codec import FastFrame
from sitl.vehicle import Mode, Vehicle

MAV_TYPE_QUADROTOR = 2
MAV_AUTOPILOT_PX4 = 12
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_MODE_FLAG_GUIDED_ENABLED = 8
MAV_MODE_FLAG_AUTO_ENABLED = 4
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_STATE_STANDBY, MAV_STATE_ACTIVE, MAV_STATE_CRITICAL = 3, 4, 5

# SYS_STATUS sensor bits (MAV_SYS_STATUS_SENSOR).
_GYRO, _ACCEL, _MAG, _BARO, _GPS = 1, 2, 4, 8, 32
_ANGULAR_RATE_CONTROL, _ATTITUDE_STAB, _YAW_POSITION = 1 << 10, 1 << 11, 1 << 12
_Z_ALTITUDE_CONTROL, _XY_POSITION_CONTROL, _MOTOR_OUTPUTS = 1 << 13, 1 << 14, 1 << 15
_AHRS, _BATTERY, _PREARM_CHECK = 1 << 21, 1 << 25, 1 << 28
SENSORS_PRESENT = (_GYRO | _ACCEL | _MAG | _BARO | _GPS | _ANGULAR_RATE_CONTROL | _ATTITUDE_STAB | _YAW_POSITION
                   | _Z_ALTITUDE_CONTROL | _XY_POSITION_CONTROL | _MOTOR_OUTPUTS | _AHRS | _BATTERY | _PREARM_CHECK)

#: ``build(vehicle, codec) -> frame``: a packed MAVLink 2 frame, using and advancing the codec's sequence.
Builder = Callable[[Vehicle, mavlink.MAVLink], bytes]

# Every streamed message is packed by a precompiled FastFrame (byte-identical to pymavlink's encoders).
_HEARTBEAT = FastFrame(mavlink.MAVLink_heartbeat_message)
_SYS_STATUS = FastFrame(mavlink.MAVLink_sys_status_message)
_ATTITUDE = FastFrame(mavlink.MAVLink_attitude_message)
_ATTITUDE_QUATERNION = FastFrame(mavlink.MAVLink_attitude_quaternion_message)
_LOCAL_POSITION_NED = FastFrame(mavlink.MAVLink_local_position_ned_message)
_GLOBAL_POSITION_INT = FastFrame(mavlink.MAVLink_global_position_int_message)
_GPS_RAW_INT = FastFrame(mavlink.MAVLink_gps_raw_int_message)
_VFR_HUD = FastFrame(mavlink.MAVLink_vfr_hud_message)
_ALTITUDE = FastFrame(mavlink.MAVLink_altitude_message)
_EXTENDED_SYS_STATE = FastFrame(mavlink.MAVLink_extended_sys_state_message)
_BATTERY_STATUS = FastFrame(mavlink.MAVLink_battery_status_message)
_HOME_POSITION = FastFrame(mavlink.MAVLink_home_position_message)
_HIGHRES_IMU = FastFrame(mavlink.MAVLink_highres_imu_message)
_SIM_STATE = FastFrame(mavlink.MAVLink_sim_state_message)
_ODOMETRY = FastFrame(mavlink.MAVLink_odometry_message)
_ATTITUDE_TARGET = FastFrame(mavlink.MAVLink_attitude_target_message)
_POSITION_TARGET_LOCAL_NED = FastFrame(mavlink.MAVLink_position_target_local_ned_message)
_SERVO_OUTPUT_RAW = FastFrame(mavlink.MAVLink_servo_output_raw_message)
_ACTUATOR_OUTPUT_STATUS = FastFrame(mavlink.MAVLink_actuator_output_status_message)


def base_mode(v: Vehicle) -> int:
    """HEARTBEAT base_mode: custom mode enabled, PX4's stabilize/guided/auto flags, armed."""
    flags = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED | MAV_MODE_FLAG_GUIDED_ENABLED
    if v.mode not in (Mode.POSCTL,):
        flags |= MAV_MODE_FLAG_AUTO_ENABLED if v.mode != Mode.OFFBOARD else 0
    if v.armed:
        flags |= MAV_MODE_FLAG_SAFETY_ARMED
    return flags


def heartbeat(v: Vehicle, c: mavlink.MAVLink) -> bytes:
    status = MAV_STATE_ACTIVE if v.armed else MAV_STATE_STANDBY
    if v.battery_reading.remaining_frac <= (v.params.get("BAT_CRIT_THR", 0.07) or 0.0):
        status = MAV_STATE_CRITICAL
    return _HEARTBEAT.pack(c, MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, base_mode(v), v.mode.custom_mode, status, 3)


def sys_status(v: Vehicle, c: mavlink.MAVLink) -> bytes:
    health = SENSORS_PRESENT
    if v.prearm_failure() and v.landed and not v.armed:
        health &= ~_PREARM_CHECK
    b = v.battery_reading
    if b.remaining_frac <= (v.params.get("BAT_LOW_THR", 0.15) or 0.0):
        health &= ~_BATTERY
    return _SYS_STATUS.pack(c, SENSORS_PRESENT, SENSORS_PRESENT, health, 100, int(b.voltage_v * 1000),
                            int(b.current_a * 100), int(round(b.remaining_frac * 100)), 0, 0, 0, 0, 0, 0)


def _euler(v: Vehicle) -> tuple[int, tuple[float, ...]]:
    t, e = v.meas["euler_rad"]
    return int(t * 1000 + 1e-6), e


def attitude(v: Vehicle, c: mavlink.MAVLink) -> bytes:
    t_ms, e = _euler(v)
    _, w = v.meas["rate_frd_rad_s"]
    return _ATTITUDE.pack(c, t_ms, e[0], e[1], e[2], w[0], w[1], w[2])


def attitude_quaternion(v: Vehicle, c: mavlink.MAVLink) -> bytes:
    t_ms, e = _euler(v)
    _, w = v.meas["rate_frd_rad_s"]
    q = quat_from_euler(*e)
    return _ATTITUDE_QUATERNION.pack(c, t_ms, q[0], q[1], q[2], q[3], w[0], w[1], w[2])


def local_position_ned(v: Vehicle, c: mavlink.MAVLink) -> bytes:
    t, p = v.meas["pos_ned_m"]
    _, vel = v.meas["vel_ned_m_s"]
    return _LOCAL_POSITION_NED.pack(c, int(t * 1000 + 1e-6), p[0], p[1], p[2], vel[0], vel[1], vel[2])


def _geodetic(v: Vehicle) -> tuple[float, float, float]:
    _, p = v.meas["pos_ned_m"]
    return v.home.to_geodetic((p[0], p[1], p[2]))


def global_position_int(v: Vehicle, c: mavlink.MAVLink) -> bytes:
    t, p = v.meas["pos_ned_m"]
    _, vel = v.meas["vel_ned_m_s"]
    lat, lon, alt = v.home.to_geodetic((p[0], p[1], p[2]))
    _, e = v.meas["euler_rad"]
    hdg = int(round(math.degrees(e[2]) % 360.0 * 100)) % 36000
    return _GLOBAL_POSITION_INT.pack(c, int(t * 1000 + 1e-6), int(round(lat * 1e7)), int(round(lon * 1e7)),
                                     int(round(alt * 1000)), int(round(-p[2] * 1000)),
                                     _cm(vel[0]), _cm(vel[1]), _cm(vel[2]), hdg)


def _cm(x: float) -> int:
    return max(-32768, min(32767, int(round(x * 100))))


def gps_raw_int(v: Vehicle, c: mavlink.MAVLink) -> bytes:
    lat, lon, alt = _geodetic(v)
    _, vel = v.meas["vel_ned_m_s"]
    gs = math.hypot(vel[0], vel[1])
    cog = int(round(math.degrees(math.atan2(vel[1], vel[0])) % 360 * 100)) % 36000 if gs > 0.1 else 65535
    return _GPS_RAW_INT.pack(c, int(v.t_s * 1e6), 3, int(round(lat * 1e7)), int(round(lon * 1e7)),
                             int(round(alt * 1000)), 70, 90, int(gs * 100), cog, 12)


def vfr_hud(v: Vehicle, c: mavlink.MAVLink) -> bytes:
    _, p = v.meas["pos_ned_m"]
    _, vel = v.meas["vel_ned_m_s"]
    _, e = v.meas["euler_rad"]
    gs = math.hypot(vel[0], vel[1])
    w = v.plant.rotor_speed_rad_s
    thr = sum(x * x for x in w) / (4 * v.airframe.rotor.speed_max_rad_s ** 2)
    return _VFR_HUD.pack(c, gs, gs, int(math.degrees(e[2]) % 360), int(round(100 * thr)),
                         v.home.alt_amsl_m - p[2], -vel[2])


def altitude(v: Vehicle, c: mavlink.MAVLink) -> bytes:
    _, p = v.meas["pos_ned_m"]
    amsl = v.home.alt_amsl_m - p[2]
    return _ALTITUDE.pack(c, int(v.t_s * 1e6), amsl, amsl, -p[2], -p[2], math.nan, -p[2])


def extended_sys_state(v: Vehicle, c: mavlink.MAVLink) -> bytes:
    return _EXTENDED_SYS_STATE.pack(c, 0, v.landed_state)


def battery_status(v: Vehicle, c: mavlink.MAVLink) -> bytes:
    b = v.battery_reading
    cells = v.airframe.battery.cells
    cell_mv = int(b.voltage_v / cells * 1000)
    voltages = [cell_mv] * cells + [65535] * (10 - cells)
    return _BATTERY_STATUS.pack(c, 0, 1, 1, 32767, voltages[:10], int(b.current_a * 100), int(b.consumed_mah),
                                -1, int(round(b.remaining_frac * 100)))


def home_position(v: Vehicle, c: mavlink.MAVLink) -> bytes:
    h = v.home
    return _HOME_POSITION.pack(c, int(round(h.lat_deg * 1e7)), int(round(h.lon_deg * 1e7)),
                               int(round(h.alt_amsl_m * 1000)), 0.0, 0.0, 0.0, (1.0, 0.0, 0.0, 0.0),
                               0.0, 0.0, 0.0, int(v.t_s * 1e6))


def highres_imu(v: Vehicle, c: mavlink.MAVLink) -> bytes:
    t, a = v.meas["accel_frd_m_s2"]
    _, g = v.meas["gyro_frd_rad_s"]
    _, p = v.meas["pos_ned_m"]
    alt = v.home.alt_amsl_m - p[2]
    pressure_hpa = 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588
    return _HIGHRES_IMU.pack(c, int(t * 1e6), a[0], a[1], a[2], g[0], g[1], g[2], 0.21, 0.0, 0.42,
                             pressure_hpa, 0.0, alt, 25.0, 0x1FFF, 0)


def sim_state(v: Vehicle, c: mavlink.MAVLink) -> bytes:
    plant = v.plant
    x = plant.x
    q = x[6:10]
    phi, th, psi = plant.euler_rad()
    lat, lon, alt = v.home.to_geodetic((x[0], x[1], x[2]))
    f = plant.specific_force_frd_m_s2()
    return _SIM_STATE.pack(c, q[0], q[1], q[2], q[3], phi, th, psi, f[0], f[1], f[2], x[10], x[11], x[12],
                           lat, lon, alt, 0.0, 0.0, x[3], x[4], x[5], int(round(lat * 1e7)), int(round(lon * 1e7)))


_NAN21 = (math.nan,) + (0.0,) * 20  # covariance unknown


def odometry_truth(v: Vehicle, c: mavlink.MAVLink) -> bytes:
    """Ground truth as ODOMETRY: frame LOCAL_NED, child BODY_FRD, estimator_type MOCAP (6)."""
    x = v.plant.x
    q = x[6:10]
    vb = v.plant.to_body(x[3:6])  # ODOMETRY's velocity is in the child frame (body FRD)
    return _ODOMETRY.pack(c, int(round(v.t_s * 1e6)), 1, 12, x[0], x[1], x[2], q,
                          vb[0], vb[1], vb[2], x[10], x[11], x[12], _NAN21, _NAN21, 0, 6, 100)


def attitude_target(v: Vehicle, c: mavlink.MAVLink) -> bytes:
    o = v.autopilot.last_output
    mask = 0
    q = o.q_sp_wxyz
    if not all(math.isfinite(a) for a in q):
        q, mask = (1.0, 0.0, 0.0, 0.0), mask | (1 << 7)
    r = o.rate_sp_frd_rad_s
    if not all(math.isfinite(a) for a in r):
        r, mask = (0.0, 0.0, 0.0), mask | 0b111
    thrust = o.thrust_norm_sp if math.isfinite(o.thrust_norm_sp) else o.u1_n / v.autopilot.scale.thrust_max_n
    return _ATTITUDE_TARGET.pack(c, v.time_boot_ms, mask, q, r[0], r[1], r[2], thrust)


def position_target_local_ned(v: Vehicle, c: mavlink.MAVLink) -> bytes:
    sp = v.autopilot.last_position_sp
    mask = 0
    vals = []
    for i, arr in enumerate((sp.pos_ned_m, sp.vel_ned_m_s, sp.acc_ned_m_s2)):
        if not all(math.isfinite(a) for a in arr):
            mask |= 0b111 << (3 * i)
            vals.extend((0.0, 0.0, 0.0))
        else:
            vals.extend(arr)
    yaw = sp.yaw_rad if math.isfinite(sp.yaw_rad) else 0.0
    if not math.isfinite(sp.yaw_rad):
        mask |= 1 << 10
    yaw_rate = sp.yaw_rate_rad_s if math.isfinite(sp.yaw_rate_rad_s) else 0.0
    if not math.isfinite(sp.yaw_rate_rad_s):
        mask |= 1 << 11
    return _POSITION_TARGET_LOCAL_NED.pack(c, v.time_boot_ms, 1, mask, *vals, yaw, yaw_rate)


def _pwm(v: Vehicle) -> list[int]:
    wmax = v.airframe.rotor.speed_max_rad_s
    if not v.armed:
        return [900] * 4
    return [int(round(1000 + 1000 * min(1.0, w / wmax))) for w in v.plant.rotor_speed_rad_s]


def servo_output_raw(v: Vehicle, c: mavlink.MAVLink) -> bytes:
    pwm = _pwm(v)
    return _SERVO_OUTPUT_RAW.pack(c, int(v.t_s * 1e6) & 0xFFFFFFFF, 0, *pwm, 0, 0, 0, 0)


def actuator_output_status(v: Vehicle, c: mavlink.MAVLink) -> bytes:
    wmax = v.airframe.rotor.speed_max_rad_s
    out = [w / wmax for w in v.plant.rotor_speed_rad_s] + _ZERO28
    return _ACTUATOR_OUTPUT_STATUS.pack(c, int(v.t_s * 1e6), 0b1111, out)


_ZERO28 = [0.0] * 28  # the unused actuator outputs


BUILDERS: dict[int, Builder] = {
    ids.HEARTBEAT: heartbeat,
    ids.SYS_STATUS: sys_status,
    ids.ATTITUDE: attitude,
    ids.ATTITUDE_QUATERNION: attitude_quaternion,
    ids.LOCAL_POSITION_NED: local_position_ned,
    ids.GLOBAL_POSITION_INT: global_position_int,
    ids.GPS_RAW_INT: gps_raw_int,
    ids.VFR_HUD: vfr_hud,
    ids.ALTITUDE: altitude,
    ids.EXTENDED_SYS_STATE: extended_sys_state,
    ids.BATTERY_STATUS: battery_status,
    ids.HOME_POSITION: home_position,
    ids.HIGHRES_IMU: highres_imu,
    ids.SIM_STATE: sim_state,
    ids.ODOMETRY: odometry_truth,
    ids.ATTITUDE_TARGET: attitude_target,
    ids.POSITION_TARGET_LOCAL_NED: position_target_local_ned,
    ids.SERVO_OUTPUT_RAW: servo_output_raw,
    ids.ACTUATOR_OUTPUT_STATUS: actuator_output_status,
}
