"""Failure injection (PX4's MAV_CMD_INJECT_FAILURE, allowed by SYS_FAILURE_EN), pure: which parts have failed
and how, and what that does to what the vehicle measures, drives and says.

======================================  ============================================================  ============
unit (param1), instance (param3)        effect (type OFF / STUCK / GARBAGE; OK restores)              health bit
======================================  ============================================================  ============
SENSOR_GPS 4, 0 or 1                    position and velocity: LOCAL_POSITION_NED and                  GPS
                                        GLOBAL_POSITION_INT stop, GPS_RAW_INT reports no fix (OFF);
                                        the value at injection repeated (STUCK); random (GARBAGE)
SENSOR_GYRO 0, 0 or 1                   attitude, rates and gyro (the attitude estimate rests on the   GYRO, AHRS
                                        gyro): ATTITUDE, ATTITUDE_QUATERNION, HIGHRES_IMU stop (OFF)
SENSOR_ACCEL 1, 0 or 1                  accelerometer: HIGHRES_IMU stops (OFF)                        ACCEL
SYSTEM_MOTOR 101, 1..4 (0: all)         OFF only: the rotor's command is zero, the plant loses its     MOTOR_OUTPUTS
                                        thrust (the vehicle flips: the failure detector acts)
SYSTEM_MAVLINK_SIGNAL 105, 0 or 1       OFF only: the offboard (API) link goes silent both ways from
                                        the next control tick on (send the command on the GCS link to
                                        restore it)
======================================  ============================================================  ============

Other units and types are UNSUPPORTED, other instances DENIED (PX4 does the same). The onboard controller
flies on the true state (as before), so a sensor failure changes what clients receive, not how the vehicle
flies; a motor failure changes the plant. STUCK keeps each reading's sample time moving (a stuck sensor still
reports); GARBAGE draws uniform values from a generator of its own (the sensor noise stream is untouched).
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field

from sitl.sensors import Reading, SensorReadings
from sitl.status import ACCEPTED, DENIED, UNSUPPORTED

# MAV_CMD_INJECT_FAILURE's FAILURE_UNIT and FAILURE_TYPE.
UNIT_GYRO, UNIT_ACCEL, UNIT_GPS = 0, 1, 4
UNIT_MOTOR, UNIT_MAVLINK_SIGNAL = 101, 105
TYPE_OK, TYPE_OFF, TYPE_STUCK, TYPE_GARBAGE = 0, 1, 2, 3
TYPE_NAMES = {TYPE_OK: "ok", TYPE_OFF: "off", TYPE_STUCK: "stuck", TYPE_GARBAGE: "garbage"}

#: sensor unit -> (name, the readings it produces)
SENSORS: dict[int, tuple[str, tuple[str, ...]]] = {
    UNIT_GPS: ("gps", ("pos_ned_m", "vel_ned_m_s")),
    UNIT_GYRO: ("gyro", ("euler_rad", "rate_frd_rad_s", "gyro_frd_rad_s")),
    UNIT_ACCEL: ("accel", ("accel_frd_m_s2",)),
}
#: GARBAGE's range per reading (+-, in the reading's unit)
GARBAGE_RANGE = {"pos_ned_m": 100.0, "vel_ned_m_s": 20.0, "euler_rad": 3.14, "rate_frd_rad_s": 10.0,
                 "gyro_frd_rad_s": 10.0, "accel_frd_m_s2": 50.0}
# MAV_SYS_STATUS_SENSOR bits cleared by a failure.
_HEALTH = {"gps": 32, "gyro": 1 | (1 << 21), "accel": 2}
HEALTH_MOTOR_OUTPUTS = 1 << 15
#: the link the MAVLINK_SIGNAL failure cuts
CUT_LINK = "offboard"


@dataclass(frozen=True)
class Injected:
    """An injection's outcome: a MAV_RESULT and what the vehicle says about it."""

    result: int
    text: str


@dataclass
class Failures:
    """The failures in force.

    Attributes:
        sensors: sensor name -> failure type (OFF, STUCK, GARBAGE).
        motors_off: indices (0..3) of the rotors switched off.
        link_cut: the offboard link is cut.
        silent: the sensors switched off (their messages are not sent).
        unhealthy: the MAV_SYS_STATUS_SENSOR bits the failures clear.
    """

    seed: int = 0
    sensors: dict[str, int] = field(default_factory=dict)
    motors_off: frozenset[int] = frozenset()
    link_cut: bool = False
    silent: frozenset[str] = frozenset()
    unhealthy: int = 0
    _stuck: dict[str, tuple[float, ...]] = field(default_factory=dict)
    _rng: random.Random = field(init=False)

    def __post_init__(self) -> None:
        self._rng = random.Random(self.seed)

    def _changed(self) -> None:
        """Recompute what the telemetry reads of the failures (once per injection, not per message)."""
        self.silent = frozenset(s for s, t in self.sensors.items() if t == TYPE_OFF)
        bits = HEALTH_MOTOR_OUTPUTS if self.motors_off else 0
        for sensor in self.sensors:
            bits |= _HEALTH[sensor]
        self.unhealthy = bits

    @property
    def any(self) -> bool:
        """Some failure is in force."""
        return bool(self.sensors or self.motors_off or self.link_cut)

    def inject(self, unit: int, ftype: int, instance: int, latest: SensorReadings) -> Injected:
        """MAV_CMD_INJECT_FAILURE (SYS_FAILURE_EN checked by the caller). ``latest``: the readings now (STUCK
        repeats them)."""
        out = self._inject(unit, ftype, instance, latest)
        self._changed()
        return out

    def _inject(self, unit: int, ftype: int, instance: int, latest: SensorReadings) -> Injected:
        name = TYPE_NAMES.get(ftype)
        if unit in SENSORS:
            sensor, fields = SENSORS[unit]
            if ftype not in (TYPE_OK, TYPE_OFF, TYPE_STUCK, TYPE_GARBAGE):
                return Injected(UNSUPPORTED, f"Failure injection: type {ftype} not supported for {sensor}")
            if instance not in (0, 1):
                return Injected(DENIED, f"Failure injection: no {sensor} instance {instance} (0 or 1)")
            if ftype == TYPE_OK:
                self.sensors.pop(sensor, None)
                for f in fields:
                    self._stuck.pop(f, None)
            else:
                self.sensors[sensor] = ftype
                for f in fields:
                    self._stuck[f] = getattr(latest, f).values
            return Injected(ACCEPTED, f"Failure injected: {sensor} {name}")
        if unit == UNIT_MOTOR:
            if ftype not in (TYPE_OK, TYPE_OFF):
                return Injected(UNSUPPORTED, f"Failure injection: motor failure type {ftype} not supported")
            if not 0 <= instance <= 4:
                return Injected(DENIED, f"Failure injection: no motor {instance} (1..4, 0 all)")
            which = frozenset(range(4)) if instance == 0 else frozenset({instance - 1})
            self.motors_off = (self.motors_off | which) if ftype == TYPE_OFF else (self.motors_off - which)
            what = "all motors" if instance == 0 else f"motor {instance}"
            return Injected(ACCEPTED, f"Failure injected: {what} {name}")
        if unit == UNIT_MAVLINK_SIGNAL:
            if ftype not in (TYPE_OK, TYPE_OFF):
                return Injected(UNSUPPORTED, f"Failure injection: link failure type {ftype} not supported")
            if instance not in (0, 1):
                return Injected(DENIED, f"Failure injection: no link instance {instance} (0 or 1: the offboard link)")
            self.link_cut = ftype == TYPE_OFF
            return Injected(ACCEPTED, f"Failure injected: {CUT_LINK} link {name}")
        return Injected(UNSUPPORTED, f"Failure injection: unit {unit} not supported")

    def clear(self) -> None:
        """Every failure restored (a reboot)."""
        self.sensors.clear()
        self._stuck.clear()
        self.motors_off = frozenset()
        self.link_cut = False
        self._changed()

    # ------------------------------------------------------------------ effects
    def readings(self, r: SensorReadings) -> SensorReadings:
        """``r`` as the failed sensors report it (OFF: the last value stays, its messages are not sent)."""
        if not self.sensors:
            return r
        changes: dict[str, Reading] = {}
        for sensor, fields in SENSORS.values():
            ftype = self.sensors.get(sensor)
            if ftype is None:
                continue
            for f in fields:
                t = getattr(r, f).t_s
                if ftype == TYPE_GARBAGE:
                    span = GARBAGE_RANGE[f]
                    changes[f] = Reading(t, tuple(self._rng.uniform(-span, span) for _ in range(3)))
                else:  # STUCK (and OFF: nothing is sent, but what is read stays put)
                    changes[f] = Reading(t, self._stuck[f])
        return r._replace(**changes)

    def rotor_commands(self, speeds_rad_s: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
        """Rotor speed commands with the failed motors at zero."""
        off = self.motors_off
        if not off:
            return speeds_rad_s
        return tuple(0.0 if i in off else w for i, w in enumerate(speeds_rad_s))  # type: ignore[return-value]
