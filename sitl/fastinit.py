"""Cheap construction of frozen dataclasses on the simulator's hot paths.

A frozen dataclass's generated ``__init__`` sets every field with one ``object.__setattr__`` call (it must
bypass the class's own ``__setattr__``, which refuses). For the few value objects built several times per
control tick (:class:`sitl.dynamics.PlantState`, :class:`sitl.control.cascade.ControlOutput`) that is most of
their cost; :func:`frozen_constructor` builds the same instance by filling its ``__dict__`` at once.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")


def frozen_constructor(cls: type[T]) -> Callable[..., T]:
    """A function ``make(*values)`` returning an instance of the frozen dataclass ``cls`` with ``values`` for all
    its fields, positionally in definition order: the instance ``cls(*values)`` builds (same class, same
    ``__dict__`` in the same order), at about half the cost.

    Raises:
        TypeError: ``cls`` is not a plain frozen dataclass (``__post_init__``, ``__slots__`` or fields left out
            of ``__init__`` would make the two differ).
    """
    if not (dataclasses.is_dataclass(cls) and cls.__dataclass_params__.frozen):  # type: ignore[attr-defined]
        raise TypeError(f"{cls.__name__} is not a frozen dataclass")
    fields = dataclasses.fields(cls)
    if hasattr(cls, "__post_init__") or "__slots__" in cls.__dict__ or not all(f.init for f in fields):
        raise TypeError(f"{cls.__name__}: __post_init__, __slots__ or non-init fields are not supported")
    names = tuple(f.name for f in fields)
    new = object.__new__

    def make(*values: object) -> T:
        obj = new(cls)
        obj.__dict__.update(zip(names, values, strict=True))
        return obj

    make.__doc__ = f"A {cls.__name__} from all its fields, positionally (see sitl.fastinit)."
    return make
