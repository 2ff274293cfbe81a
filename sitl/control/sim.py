"""A tiny closed-loop helper: the plant at its own step, the controller at a slower fixed rate (pure).

Used by the tests and handy for tuning; the real vehicle loop (clock, MAVLink) lives elsewhere.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from sitl.control.cascade import AnySetpoint, Cascade, ControlOutput
from sitl.dynamics import PlantState, Quadrotor

#: ``source(t_s, state) -> setpoint`` (and optionally ``landed``) called once per control step.
SetpointSource = Callable[[float, PlantState], AnySetpoint | None]


@dataclass(frozen=True)
class Sample:
    """One control step: the state the controller saw and what it commanded."""

    t_s: float
    state: PlantState
    out: ControlOutput


class ClosedLoop:
    """Plant + controller, zero-order hold on the rotor commands.

    Args:
        plant: the plant (its own ``dt_s``, e.g. 1 ms).
        controller: the cascade.
        control_dt_s: controller period (s), a multiple of the plant step (default 4 ms = 250 Hz).
    """

    def __init__(self, plant: Quadrotor, controller: Cascade, control_dt_s: float = 0.004) -> None:
        self.plant = plant
        self.controller = controller
        self.control_dt_s = control_dt_s
        self.substeps = max(1, round(control_dt_s / plant.dt_s))

    def run(self, duration_s: float, source: SetpointSource,
            landed: Callable[[float, PlantState, ControlOutput | None], bool] | None = None) -> list[Sample]:
        """Run for ``duration_s`` of simulated time; return one :class:`Sample` per control step."""
        out: list[Sample] = []
        last: ControlOutput | None = None
        for _ in range(round(duration_s / self.control_dt_s)):
            st = self.plant.snapshot()
            sp = source(st.t_s, st)
            is_landed = landed(st.t_s, st, last) if landed is not None else False
            last = self.controller.update(self.control_dt_s, st, sp, landed=is_landed)
            self.plant.command_speeds(last.rotor_speed_cmd_rad_s)
            for _ in range(self.substeps):
                self.plant.step()
            out.append(Sample(st.t_s, st, last))
        return out
