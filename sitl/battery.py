"""A simple battery model for telemetry: coulomb counting, linear open-circuit voltage, resistive sag.

The simulation (:mod:`sitl.simulation`) draws the rotors' shaft power from it at 100 Hz; the vehicle's
status carries the latest :class:`BatteryReading`.
"""

from __future__ import annotations

from typing import NamedTuple

from sitl.airframe import BatteryParams


class BatteryReading(NamedTuple):
    """Battery state for BATTERY_STATUS / SYS_STATUS (a NamedTuple: a new one at every update, 100 Hz)."""

    voltage_v: float
    current_a: float
    consumed_mah: float
    remaining_frac: float
    cells: int


class Battery:
    """Pack of ``cells`` LiPo cells; state of charge from the charge drawn.

    The shaft power of the rotors (``sum d Om^3``, W) divided by the motor efficiency, plus a constant
    avionics current, is drawn from the pack; the terminal voltage is the open-circuit voltage (linear in
    state of charge between ``cell_empty_v`` and ``cell_full_v``) minus ``I R``.
    """

    def __init__(self, params: BatteryParams) -> None:
        self.p = params
        self.consumed_mah = 0.0
        self.current_a = params.avionics_current_a
        self.voltage_v = params.cells * params.cell_full_v

    @property
    def remaining_frac(self) -> float:
        """State of charge in [0, 1]."""
        return max(0.0, 1.0 - self.consumed_mah / self.p.capacity_mah)

    def open_circuit_v(self) -> float:
        """Open-circuit pack voltage (V)."""
        p = self.p
        return p.cells * (p.cell_empty_v + (p.cell_full_v - p.cell_empty_v) * self.remaining_frac)

    def update(self, dt_s: float, shaft_power_w: float) -> BatteryReading:
        """Draw ``shaft_power_w`` (W) for ``dt_s`` seconds and return the new reading."""
        p = self.p
        ocv = self.open_circuit_v()
        current = max(0.0, shaft_power_w) / p.efficiency / max(ocv, 1e-3) + p.avionics_current_a
        self.current_a = current
        self.voltage_v = voltage = max(0.0, ocv - current * p.internal_resistance_ohm)
        self.consumed_mah = consumed = self.consumed_mah + current * dt_s / 3.6
        return BatteryReading(voltage, current, consumed, self.remaining_frac, p.cells)

    def reading(self) -> BatteryReading:
        """The last computed reading."""
        return BatteryReading(self.voltage_v, self.current_a, self.consumed_mah, self.remaining_frac, self.p.cells)
