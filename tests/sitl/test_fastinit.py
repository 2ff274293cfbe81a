"""frozen_constructor builds exactly the instance the dataclass's own __init__ builds."""

from __future__ import annotations

import dataclasses
import math

import pytest

from sitl.control.cascade import ControlOutput
from sitl.dynamics import PlantState
from sitl.fastinit import frozen_constructor

NAN = math.nan


@pytest.mark.parametrize(("cls", "values"), [
    (PlantState, (0.004, (1.0, 2.0, -3.0), (0.1, 0.2, 0.3), (1.0, 0.0, 0.0, 0.0), (0.0, NAN, 0.0),
                  (500.0, 501.0, 502.0, 503.0), (0.0, 0.0, 9.81), False)),
    (ControlOutput, (5.2, (0.1, 0.0, -0.1), (1.0, 2.0, 3.0, 4.0), (False,) * 4, (True, False, False),
                     (False,) * 3, "torque", (NAN,) * 4, 0.4, (NAN,) * 3, (NAN,) * 3, (NAN,) * 3, (NAN,) * 3,
                     NAN, NAN, False, "")),
])
def test_same_instance_as_init(cls, values):
    made = frozen_constructor(cls)(*values)
    built = cls(*values)
    assert type(made) is cls
    assert list(vars(made).items()) == list(vars(built).items())  # same fields, same order, same objects
    assert made == built and hash(made) == hash(built) and repr(made) == repr(built)
    with pytest.raises(dataclasses.FrozenInstanceError):
        made.mode = "x"  # type: ignore[misc]


def test_wrong_count_and_unsupported_classes_are_refused():
    with pytest.raises(ValueError):
        frozen_constructor(PlantState)(0.0, (0.0, 0.0, 0.0))

    @dataclasses.dataclass
    class Mutable:
        a: int

    @dataclasses.dataclass(frozen=True)
    class Checked:
        a: int

        def __post_init__(self) -> None:
            pass

    for cls in (Mutable, Checked, int):
        with pytest.raises(TypeError):
            frozen_constructor(cls)
