"""MAV_CMD_INJECT_FAILURE (420) -> one COMMAND_ACK: param1 failure unit, param2 failure type, param3 instance.

DENIED while SYS_FAILURE_EN is 0 (PX4's default and rule); what each unit and type does is
:mod:`sitl.failure`'s table. The vehicle says what it did (or why not) in STATUSTEXT.
"""

from __future__ import annotations

import math

from sitl.mav.links import Command, CommandHandler, Outcome, refuse
from sitl.vehicle import Vehicle

MAV_CMD_INJECT_FAILURE = 420


class FailureCommands:
    """The failure-injection command.

    Args:
        vehicle: the vehicle it fails.
    """

    def __init__(self, vehicle: Vehicle) -> None:
        self.vehicle = vehicle
        self.table: dict[int, CommandHandler] = {MAV_CMD_INJECT_FAILURE: self.inject}

    def inject(self, cmd: Command) -> Outcome:
        """param1 FAILURE_UNIT, param2 FAILURE_TYPE, param3 instance (NaN: 0)."""
        unit, ftype, instance = cmd.params[0], cmd.params[1], cmd.params[2]
        if not (math.isfinite(unit) and math.isfinite(ftype)) or unit != int(unit) or ftype != int(ftype):
            return refuse(self.vehicle.say, "Failure injection refused: unit and type must be integers")
        if not math.isfinite(instance):
            instance = 0.0
        if instance != int(instance):
            return refuse(self.vehicle.say, "Failure injection refused: instance must be an integer")
        return Outcome.of(self.vehicle.inject_failure(int(unit), int(ftype), int(instance)))
