"""Telemetry builders: one function per streamed message, from the vehicle's frozen status alone.

Noisy channels (ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED, GLOBAL_POSITION_INT, HIGHRES_IMU) use the
latest sensor readings, stamped with their sample time. SIM_STATE and ODOMETRY (estimator_type MOCAP) carry
the ground truth, never noised: ODOMETRY's float32 local position resolves sub-millimetre errors, which
SIM_STATE's lat/lon cannot. WIND_COV carries the true wind at the vehicle (NED m/s, mean + turbulence; its
variances and accuracies 0: it is the truth, not an estimate), streamed on request only.
Every message is built with keyword fields; the link's encoder packs it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from sitl.dynamics import quat_from_euler
from sitl.mav import streams as ids
from sitl.mav.codec import MAV, Outgoing, record
from sitl.mav.identity import heartbeat
from sitl.mav.streams import Builder
from sitl.status import MissionProgress, VehicleStatus

# The records the builders build (sitl.mav.codec.record: light values the link's encoder packs).
ActuatorOutputStatus = record(MAV.MAVLink_actuator_output_status_message)
Altitude = record(MAV.MAVLink_altitude_message)
Attitude = record(MAV.MAVLink_attitude_message)
AttitudeQuaternion = record(MAV.MAVLink_attitude_quaternion_message)
AttitudeTarget = record(MAV.MAVLink_attitude_target_message)
BatteryStatus = record(MAV.MAVLink_battery_status_message)
ExtendedSysState = record(MAV.MAVLink_extended_sys_state_message)
GlobalPositionInt = record(MAV.MAVLink_global_position_int_message)
GpsRawInt = record(MAV.MAVLink_gps_raw_int_message)
HighresImu = record(MAV.MAVLink_highres_imu_message)
HomePosition = record(MAV.MAVLink_home_position_message)
LocalPositionNed = record(MAV.MAVLink_local_position_ned_message)
MissionCurrent = record(MAV.MAVLink_mission_current_message)
Odometry = record(MAV.MAVLink_odometry_message)
PositionTargetLocalNed = record(MAV.MAVLink_position_target_local_ned_message)
ServoOutputRaw = record(MAV.MAVLink_servo_output_raw_message)
SimState = record(MAV.MAVLink_sim_state_message)
SysStatus = record(MAV.MAVLink_sys_status_message)
VfrHud = record(MAV.MAVLink_vfr_hud_message)
WindCov = record(MAV.MAVLink_wind_cov_message)

# SYS_STATUS sensor bits (MAV_SYS_STATUS_SENSOR).
_GYRO, _ACCEL, _MAG, _BARO, _GPS = 1, 2, 4, 8, 32
_ANGULAR_RATE_CONTROL, _ATTITUDE_STAB, _YAW_POSITION = 1 << 10, 1 << 11, 1 << 12
_Z_ALTITUDE_CONTROL, _XY_POSITION_CONTROL, _MOTOR_OUTPUTS = 1 << 13, 1 << 14, 1 << 15
_GEOFENCE, _AHRS, _BATTERY, _PREARM_CHECK = 1 << 20, 1 << 21, 1 << 25, 1 << 28
SENSORS_PRESENT = (_GYRO | _ACCEL | _MAG | _BARO | _GPS | _ANGULAR_RATE_CONTROL | _ATTITUDE_STAB | _YAW_POSITION
                   | _Z_ALTITUDE_CONTROL | _XY_POSITION_CONTROL | _MOTOR_OUTPUTS | _GEOFENCE | _AHRS | _BATTERY
                   | _PREARM_CHECK)
GPS_NO_FIX = 1
_NAN21 = (math.nan,) + (0.0,) * 20  # a covariance that is not known
GPS_FIX_3D, GPS_EPH_CM, GPS_EPV_CM, GPS_SATELLITES = 3, 70, 90, 12


def _ms(t_s: float) -> int:
    """A sample time (s) as MAVLink's time_boot_ms."""
    return int(t_s * 1000 + 1e-6)


def _cm(x: float) -> int:
    """A speed (m/s) in int16 cm/s, saturated."""
    return max(-32768, min(32767, int(round(x * 100))))


def sys_status(s: VehicleStatus) -> Outgoing:
    """Present and enabled: every sensor and controller; health: cleared for a failed one (an injected failure),
    the geofence during a breach, the battery at BAT_LOW_THR, the pre-arm check while it fails."""
    health = SENSORS_PRESENT & ~s.unhealthy
    if s.prearm_failure and s.landed and not s.armed:
        health &= ~_PREARM_CHECK
    if s.battery_low:
        health &= ~_BATTERY
    b = s.battery
    return SysStatus(
        onboard_control_sensors_present=SENSORS_PRESENT, onboard_control_sensors_enabled=SENSORS_PRESENT,
        onboard_control_sensors_health=health, load=100, voltage_battery=int(b.voltage_v * 1000),
        current_battery=int(b.current_a * 100), battery_remaining=int(round(b.remaining_frac * 100)),
        drop_rate_comm=0, errors_comm=0, errors_count1=0, errors_count2=0, errors_count3=0, errors_count4=0)


def attitude(s: VehicleStatus) -> Outgoing | None:
    if "gyro" in s.silent:
        return None
    t, e = s.readings.euler_rad
    w = s.readings.rate_frd_rad_s.values
    return Attitude(time_boot_ms=_ms(t), roll=e[0], pitch=e[1], yaw=e[2], rollspeed=w[0],
                                        pitchspeed=w[1], yawspeed=w[2])


def attitude_quaternion(s: VehicleStatus) -> Outgoing | None:
    if "gyro" in s.silent:
        return None
    t, e = s.readings.euler_rad
    w = s.readings.rate_frd_rad_s.values
    q = quat_from_euler(*e)
    return AttitudeQuaternion(time_boot_ms=_ms(t), q1=q[0], q2=q[1], q3=q[2], q4=q[3],
                                                   rollspeed=w[0], pitchspeed=w[1], yawspeed=w[2])


def local_position_ned(s: VehicleStatus) -> Outgoing | None:
    if "gps" in s.silent:
        return None
    t, p = s.readings.pos_ned_m
    v = s.readings.vel_ned_m_s.values
    return LocalPositionNed(time_boot_ms=_ms(t), x=p[0], y=p[1], z=p[2], vx=v[0], vy=v[1],
                                                  vz=v[2])


def global_position_int(s: VehicleStatus) -> Outgoing | None:
    if "gps" in s.silent:
        return None
    t, p = s.readings.pos_ned_m
    v = s.readings.vel_ned_m_s.values
    lat, lon, alt = s.home.to_geodetic(p)  # type: ignore[arg-type]
    yaw = s.readings.euler_rad.values[2]
    return GlobalPositionInt(
        time_boot_ms=_ms(t), lat=int(round(lat * 1e7)), lon=int(round(lon * 1e7)), alt=int(round(alt * 1000)),
        relative_alt=int(round(-p[2] * 1000)), vx=_cm(v[0]), vy=_cm(v[1]), vz=_cm(v[2]),
        hdg=int(round(math.degrees(yaw) % 360.0 * 100)) % 36000)


def gps_raw_int(s: VehicleStatus) -> Outgoing:
    lat, lon, alt = s.home.to_geodetic(s.readings.pos_ned_m.values)  # type: ignore[arg-type]
    v = s.readings.vel_ned_m_s.values
    gs = math.hypot(v[0], v[1])
    cog = int(round(math.degrees(math.atan2(v[1], v[0])) % 360 * 100)) % 36000 if gs > 0.1 else 65535
    off = "gps" in s.silent
    return GpsRawInt(
        time_usec=int(s.t_s * 1e6), fix_type=GPS_NO_FIX if off else GPS_FIX_3D, lat=int(round(lat * 1e7)),
        lon=int(round(lon * 1e7)),
        alt=int(round(alt * 1000)), eph=GPS_EPH_CM, epv=GPS_EPV_CM, vel=int(gs * 100), cog=cog,
        satellites_visible=0 if off else GPS_SATELLITES)


def vfr_hud(s: VehicleStatus) -> Outgoing:
    p = s.readings.pos_ned_m.values
    v = s.readings.vel_ned_m_s.values
    yaw = s.readings.euler_rad.values[2]
    gs = math.hypot(v[0], v[1])
    throttle = sum(w * w for w in s.truth.state.rotor_speed_rad_s) / (4 * s.rotor_speed_max_rad_s ** 2)
    return VfrHud(airspeed=gs, groundspeed=gs, heading=int(math.degrees(yaw) % 360),
                                       throttle=int(round(100 * throttle)), alt=s.home.alt_amsl_m - p[2], climb=-v[2])


def altitude(s: VehicleStatus) -> Outgoing:
    down = s.readings.pos_ned_m.values[2]
    amsl = s.home.alt_amsl_m - down
    return Altitude(time_usec=int(s.t_s * 1e6), altitude_monotonic=amsl, altitude_amsl=amsl,
                                        altitude_local=-down, altitude_relative=-down, altitude_terrain=math.nan,
                                        bottom_clearance=-down)


def extended_sys_state(s: VehicleStatus) -> Outgoing:
    return ExtendedSysState(vtol_state=0, landed_state=s.landed_state)


def battery_status(s: VehicleStatus) -> Outgoing:
    b = s.battery
    cell_mv = int(b.voltage_v / b.cells * 1000)
    voltages = ([cell_mv] * b.cells + [65535] * (10 - b.cells))[:10]  # 65535: no such cell
    return BatteryStatus(
        id=0, battery_function=1, type=1, temperature=32767, voltages=voltages, current_battery=int(b.current_a * 100),
        current_consumed=int(b.consumed_mah), energy_consumed=-1, battery_remaining=int(round(b.remaining_frac * 100)))


def home_position(s: VehicleStatus) -> Outgoing:
    """Home: geodetic, and in the local frame (the frame's origin is where home was at boot)."""
    x, y, z = s.home_ned_m
    lat, lon, alt = s.home.to_geodetic(s.home_ned_m)
    return HomePosition(
        latitude=int(round(lat * 1e7)), longitude=int(round(lon * 1e7)),
        altitude=int(round(alt * 1000)), x=x, y=y, z=z, q=(1.0, 0.0, 0.0, 0.0), approach_x=0.0,
        approach_y=0.0, approach_z=0.0, time_usec=int(s.t_s * 1e6))


def highres_imu(s: VehicleStatus) -> Outgoing | None:
    if "gyro" in s.silent or "accel" in s.silent:
        return None
    t, a = s.readings.accel_frd_m_s2
    g = s.readings.gyro_frd_rad_s.values
    alt = s.home.alt_amsl_m - s.readings.pos_ned_m.values[2]
    pressure_hpa = 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588
    return HighresImu(
        time_usec=int(t * 1e6), xacc=a[0], yacc=a[1], zacc=a[2], xgyro=g[0], ygyro=g[1], zgyro=g[2], xmag=0.21,
        ymag=0.0, zmag=0.42, abs_pressure=pressure_hpa, diff_pressure=0.0, pressure_alt=alt, temperature=25.0,
        fields_updated=0x1FFF, id=0)


def sim_state(s: VehicleStatus) -> Outgoing:
    st = s.truth.state
    q, w, v = st.quat_wxyz, st.rate_frd_rad_s, st.vel_ned_m_s
    phi, theta, psi = s.truth.euler_rad
    f = s.truth.specific_force_frd_m_s2
    lat, lon, alt = s.home.to_geodetic(st.pos_ned_m)
    return SimState(
        q1=q[0], q2=q[1], q3=q[2], q4=q[3], roll=phi, pitch=theta, yaw=psi, xacc=f[0], yacc=f[1], zacc=f[2],
        xgyro=w[0], ygyro=w[1], zgyro=w[2], lat=lat, lon=lon, alt=alt, std_dev_horz=0.0, std_dev_vert=0.0, vn=v[0],
        ve=v[1], vd=v[2], lat_int=int(round(lat * 1e7)), lon_int=int(round(lon * 1e7)))


def odometry_truth(s: VehicleStatus) -> Outgoing:
    """Ground truth as ODOMETRY: frame LOCAL_NED, child BODY_FRD (its velocity in body axes), estimator MOCAP."""
    st = s.truth.state
    p, w = st.pos_ned_m, st.rate_frd_rad_s
    vb = s.truth.vel_frd_m_s
    return Odometry(
        time_usec=int(round(s.t_s * 1e6)), frame_id=1, child_frame_id=12, x=p[0], y=p[1], z=p[2], q=st.quat_wxyz,
        vx=vb[0], vy=vb[1], vz=vb[2], rollspeed=w[0], pitchspeed=w[1], yawspeed=w[2], pose_covariance=_NAN21,
        velocity_covariance=_NAN21, reset_counter=0, estimator_type=6, quality=100)


def wind_cov(s: VehicleStatus) -> Outgoing:
    """The true wind at the vehicle (NED, m/s) at the altitude it flies (m AMSL)."""
    w = s.truth.wind_ned_m_s
    return WindCov(
        time_usec=int(round(s.t_s * 1e6)), wind_x=w[0], wind_y=w[1], wind_z=w[2], var_horiz=0.0, var_vert=0.0,
        wind_alt=s.home.alt_amsl_m - s.truth.state.pos_ned_m[2], horiz_accuracy=0.0, vert_accuracy=0.0)


def attitude_target(s: VehicleStatus) -> Outgoing:
    o = s.control
    mask = 0
    q = o.q_sp_wxyz
    if not all(map(math.isfinite, q)):
        q, mask = (1.0, 0.0, 0.0, 0.0), mask | (1 << 7)
    r = o.rate_sp_frd_rad_s
    if not all(map(math.isfinite, r)):
        r, mask = (0.0, 0.0, 0.0), mask | 0b111
    return AttitudeTarget(time_boot_ms=s.time_boot_ms, type_mask=mask, q=q, body_roll_rate=r[0],
                                               body_pitch_rate=r[1], body_yaw_rate=r[2], thrust=s.collective_norm)


def position_target_local_ned(s: VehicleStatus) -> Outgoing:
    sp = s.position_target
    mask = 0
    vals: list[float] = []
    for i, vec in enumerate((sp.pos_ned_m, sp.vel_ned_m_s, sp.acc_ned_m_s2)):
        if all(map(math.isfinite, vec)):
            vals.extend(vec)
        else:
            mask |= 0b111 << (3 * i)
            vals.extend((0.0, 0.0, 0.0))
    if not math.isfinite(sp.yaw_rad):
        mask |= 1 << 10
    if not math.isfinite(sp.yaw_rate_rad_s):
        mask |= 1 << 11
    return PositionTargetLocalNed(
        time_boot_ms=s.time_boot_ms, coordinate_frame=1, type_mask=mask, x=vals[0], y=vals[1], z=vals[2],
        vx=vals[3], vy=vals[4], vz=vals[5], afx=vals[6], afy=vals[7], afz=vals[8],
        yaw=sp.yaw_rad if math.isfinite(sp.yaw_rad) else 0.0,
        yaw_rate=sp.yaw_rate_rad_s if math.isfinite(sp.yaw_rate_rad_s) else 0.0)


def servo_output_raw(s: VehicleStatus) -> Outgoing:
    """PWM 1000..2000 for 0..full rotor speed; 900 (motors off) while disarmed."""
    wmax = s.rotor_speed_max_rad_s
    pwm = ([int(round(1000 + 1000 * min(1.0, w / wmax))) for w in s.truth.state.rotor_speed_rad_s] if s.armed
           else [900] * 4)
    return ServoOutputRaw(
        time_usec=int(s.t_s * 1e6) & 0xFFFFFFFF, port=0, servo1_raw=pwm[0], servo2_raw=pwm[1], servo3_raw=pwm[2],
        servo4_raw=pwm[3], servo5_raw=0, servo6_raw=0, servo7_raw=0, servo8_raw=0)


def actuator_output_status(s: VehicleStatus) -> Outgoing:
    """The four rotor speeds as fractions of the maximum, the 28 unused outputs 0."""
    wmax = s.rotor_speed_max_rad_s
    out = [w / wmax for w in s.truth.state.rotor_speed_rad_s] + [0.0] * 28
    return ActuatorOutputStatus(time_usec=int(s.t_s * 1e6), active=0b1111, actuator=out)


def mission_current(p: MissionProgress) -> Outgoing:
    """MISSION_CURRENT from the mission's progress (streamed, and sent at once when the current item changes)."""
    return MissionCurrent(seq=p.seq, total=p.total, mission_state=p.state, mission_mode=p.mode)


def mission_current_status(s: VehicleStatus) -> Outgoing:
    return mission_current(s.mission)


#: message id -> builder, for every message the vehicle streams.
BUILDERS: Mapping[int, Builder] = {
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
    ids.WIND_COV: wind_cov,
    ids.ATTITUDE_TARGET: attitude_target,
    ids.POSITION_TARGET_LOCAL_NED: position_target_local_ned,
    ids.SERVO_OUTPUT_RAW: servo_output_raw,
    ids.ACTUATOR_OUTPUT_STATUS: actuator_output_status,
    ids.MISSION_CURRENT: mission_current_status,
}
