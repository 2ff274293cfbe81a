"""The vehicle's physical side: one fixed pipeline per physics step (plant, sensors, battery), sans-IO.

Each :meth:`Simulation.step` integrates the plant (RK4), samples the sensors that are due from the true state
(noise from the seeded generator the caller passes in) and, every :data:`BATTERY_EVERY` steps, draws the
rotors' shaft power from the battery. The SIM_* parameters (noise variances, sensor rates) configure it
(:meth:`Simulation.apply_params`). It knows nothing of modes, control or MAVLink.
"""

from __future__ import annotations

import numpy as np

from sitl.airframe import Airframe
from sitl.battery import Battery, BatteryReading
from sitl.dynamics import Quadrotor, TrueState
from sitl.params import ParamTable
from sitl.sensors import SensorConfig, SensorReadings, SensorSpec, SensorSuite

#: Physics steps per battery update (100 Hz at the default 1 kHz).
BATTERY_EVERY = 10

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

    def step(self) -> None:
        """Advance one physics step: plant, the sensors that are due, the battery."""
        self.steps += 1
        plant = self.plant
        plant.step()
        if plant.t_s + 1e-9 >= self.sensors.next_due_s:
            self.readings = self.sensors.sample(self.truth(), self.readings)
        if self.steps % BATTERY_EVERY == 0:
            self.battery_reading = self.battery.update(self._battery_dt_s, plant.shaft_power_w())

    def truth(self) -> TrueState:
        """The true state after the latest step, computed once per step however many readers ask (a state written
        into the plant by hand between steps is seen after the next step)."""
        if self._truth_step != self.steps or self._truth is None:
            self._truth = self.plant.true_state()
            self._truth_step = self.steps
        return self._truth
