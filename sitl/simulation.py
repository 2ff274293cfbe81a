"""The vehicle's physical side: one fixed pipeline per physics step (plant, sensors, battery), sans-IO.

Each :meth:`Simulation.step` integrates the plant (RK4), samples the sensors that are due from the true state
(noise from the seeded generator the caller passes in) and, every :data:`BATTERY_EVERY` steps, draws the
rotors' shaft power from the battery; with a wind set, every :data:`WIND_EVERY` steps it advances the wind
(:mod:`sitl.wind`: a mean wind plus Dryden turbulence, its own seeded generator) and hands it to the plant, whose
drag acts on the air-relative velocity. The SIM_* parameters (noise variances, sensor rates, SIM_WIND_SPD,
SIM_WIND_DIR, SIM_WIND_DIR_Z, SIM_WIND_TURB as in ArduPilot's SITL) configure it (:meth:`Simulation.apply_params`).
It knows nothing of modes, control or MAVLink.
"""

from __future__ import annotations

import logging

import numpy as np

from sitl.airframe import Airframe
from sitl.battery import Battery, BatteryReading
from sitl.dynamics import Quadrotor, TrueState
from sitl.params import ParamTable
from sitl.sensors import SensorConfig, SensorReadings, SensorSpec, SensorSuite
from sitl.wind import Wind, WindConfig

log = logging.getLogger(__name__)

#: Physics steps per battery update (100 Hz at the default 1 kHz).
BATTERY_EVERY = 10
#: Physics steps per wind update (100 Hz at the default 1 kHz: Dryden's bandwidth at a quadrotor's heights is a
#: few Hz; the wind is held in between).
WIND_EVERY = 10
#: The wind's generator is seeded with SIM_SEED + this (its own stream: the sensor noise stays as without wind).
WIND_SEED_OFFSET = 7919

#: sensor -> (SIM_* variance parameter, SIM_* rate parameter)
SENSOR_PARAMS: dict[str, tuple[str, str]] = {
    "position": ("SIM_POS_NOISE", "SIM_POS_RATE"), "velocity": ("SIM_VEL_NOISE", "SIM_POS_RATE"),
    "attitude": ("SIM_ATT_NOISE", "SIM_ATT_RATE"), "rates": ("SIM_GYR_NOISE", "SIM_ATT_RATE"),
    "accel": ("SIM_ACC_NOISE", "SIM_IMU_RATE"), "gyro": ("SIM_GYR_NOISE", "SIM_IMU_RATE"),
}


class Simulation:
    """Plant, sensors and battery of one vehicle.

    Args:
        airframe: the airframe simulated.
        params: the parameter table (its SIM_* entries are read).
        rng: the noise generator (seeded by the caller).
        dt_s: physics step (s).
    """

    def __init__(self, airframe: Airframe, params: ParamTable, rng: np.random.Generator, dt_s: float) -> None:
        self.params = params
        self.plant = Quadrotor(airframe, dt_s=dt_s)
        rates = {name: params[rate] for name, (_, rate) in SENSOR_PARAMS.items()}
        self.sensors = SensorSuite(SensorConfig(**{n: SensorSpec(0.0, hz) for n, hz in rates.items()}), rng)
        self.battery = Battery(airframe.battery)
        #: Latest battery reading (updated every BATTERY_EVERY steps).
        self.battery_reading: BatteryReading = self.battery.reading()
        #: Latest reading of every sensor.
        self.readings = SensorReadings.at_rest(airframe.body.gravity_m_s2)
        self.steps = 0
        self._truth: TrueState | None = None
        self._truth_step = -1
        #: the wind (None: calm, and the plant's wind stays zero)
        self.wind: Wind | None = None
        self._wind_config: WindConfig | None = None
        self.apply_params()

    def apply_params(self) -> None:
        """Adopt the SIM_* noise variances and sensor rates (after a parameter change)."""
        p = self.params
        for name, (variance, rate) in SENSOR_PARAMS.items():
            sensor = self.sensors.sensors[name]
            sensor.set_variance(p[variance])
            sensor.period_s = 1.0 / p[rate]
        self.sensors.next_due_s = self.plant.t_s  # re-plan the schedule at the next step
        self._battery_dt_s = self.plant.dt_s * BATTERY_EVERY * p["SIM_BAT_MULT"]  # charge drawn per update
        self._apply_wind()

    def _apply_wind(self) -> None:
        """Adopt SIM_WIND_SPD / _DIR / _DIR_Z / _TURB (a changed wind restarts its turbulence)."""
        p = self.params
        config = WindConfig(speed_m_s=p["SIM_WIND_SPD"], direction_deg=p["SIM_WIND_DIR"],
                            turbulence_m_s=p["SIM_WIND_TURB"], seed=int(p["SIM_SEED"]) + WIND_SEED_OFFSET,
                            elevation_deg=p["SIM_WIND_DIR_Z"])
        if config == self._wind_config:
            return
        self._wind_config = config
        if config.calm:
            self.wind = None
            self.plant.set_wind((0.0, 0.0, 0.0))
            return
        if not self.plant.has_drag:
            log.warning("wind set on the %s airframe, which has no drag: the wind has no effect on it",
                        self.plant.airframe.name)
        self.wind = Wind(config, self.plant.dt_s * WIND_EVERY)
        self.plant.set_wind(self.wind.step(-self.plant.x[2]))

    def step(self) -> None:
        """Advance one physics step: plant, the sensors that are due, the battery."""
        self.steps += 1
        plant = self.plant
        plant.step()
        if plant.t_s + 1e-9 >= self.sensors.next_due_s:
            self.readings = self.sensors.sample(self.truth(), self.readings)
        wind = self.wind
        if wind is not None and self.steps % WIND_EVERY == 0:
            plant.set_wind(wind.step(-plant.x[2]))  # height above the ground (down = 0)
        if self.steps % BATTERY_EVERY == 0:
            self.battery_reading = self.battery.update(self._battery_dt_s, plant.shaft_power_w())

    def truth(self) -> TrueState:
        """The true state after the latest step, computed once per step however many readers ask (a state written
        into the plant by hand between steps is seen after the next step)."""
        if self._truth_step != self.steps or self._truth is None:
            self._truth = self.plant.true_state()
            self._truth_step = self.steps
        return self._truth
