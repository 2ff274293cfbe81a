"""The vehicle's parameter table: PX4-style names, INT32/REAL32 types (MAV_PARAM_TYPE 6 and 9).

A :class:`ParamTable` is built from :class:`ParamSpec` declarations. Index order is the
sorted name order, as PX4 lists its parameters. Values persist for the life of the process and can be
loaded from / saved to a QGroundControl-format ``.params`` file (``sysid compid NAME VALUE TYPE``).
Every declared parameter always has a value: read it as ``table[name]``. The MAVLink parameter protocol
(bytewise encoding, pacing) is :mod:`sitl.mav.parameters`.
"""

from __future__ import annotations

import logging
import math
import struct
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

log = logging.getLogger(__name__)

MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9
_TYPE_OF_KIND = {"INT32": MAV_PARAM_TYPE_INT32, "REAL32": MAV_PARAM_TYPE_REAL32}


class ParamError(ValueError):
    """A parameter is unknown, or a value is not a finite number of the right type inside its range."""


@dataclass(frozen=True)
class ParamSpec:
    """Declaration of one parameter.

    Attributes:
        name: PX4-style name, at most 16 characters (MAVLink's param_id).
        default: default value (in ``unit``).
        min: smallest allowed value.
        max: largest allowed value.
        unit: unit string (``m/s``, ``deg``, ``norm`` ...), ``""`` for dimensionless gains.
        kind: MAVLink type, ``INT32`` or ``REAL32``.
        description: one line for a ground station.
        read_only: set by the vehicle only (e.g. published normalisation maxima).
    """

    name: str
    default: float
    min: float
    max: float
    unit: str
    kind: Literal["INT32", "REAL32"]
    description: str
    read_only: bool = False

    def __post_init__(self) -> None:
        if not 0 < len(self.name) <= 16 or not self.name.isascii():
            raise ParamError(f"parameter name {self.name!r} must be 1..16 ASCII characters")
        if self.kind not in ("INT32", "REAL32"):
            raise ParamError(f"{self.name}: kind must be 'INT32' or 'REAL32', got {self.kind!r}")
        if not self.min <= self.default <= self.max:
            raise ParamError(f"{self.name}: default {self.default} outside [{self.min}, {self.max}]")

    def check(self, value: float) -> float:
        """``value`` as a float if finite and in range (INT32: integral); else raise ParamError."""
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ParamError(f"{self.name}: value must be a number, got {value!r}")
        v = float(value)
        if not math.isfinite(v) or not self.min <= v <= self.max:
            raise ParamError(f"{self.name} = {value!r} is outside [{self.min:g}, {self.max:g}] {self.unit}".rstrip())
        if self.kind == "INT32" and v != int(v):
            raise ParamError(f"{self.name} = {value!r} must be an integer")
        return v


class ParamTable:
    """Parameter values with checked sets.

    Args:
        specs: parameter declarations; names must be unique and at most 16 characters.
        on_change: called as ``on_change(name, value)`` after every accepted change.
    """

    def __init__(self, specs: Iterable[ParamSpec], on_change: Callable[[str, float], None] | None = None) -> None:
        self.specs: dict[str, ParamSpec] = {}
        for spec in specs:
            if spec.name in self.specs:
                raise ValueError(f"parameter {spec.name!r} declared twice")
            self.specs[spec.name] = spec
        self.names: list[str] = sorted(self.specs)
        self.index_of: dict[str, int] = {n: i for i, n in enumerate(self.names)}
        self.values: dict[str, float] = {n: float(self.specs[n].default) for n in self.names}
        self.on_change = on_change

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def mav_type(self, name: str) -> int:
        """MAV_PARAM_TYPE of ``name``."""
        return _TYPE_OF_KIND[self.specs[name].kind]

    def set(self, name: str, value: float, mav_type: int | None = None) -> float:
        """Set ``name`` to ``value`` after checking type and range; returns the stored value.

        Raises:
            ParamError: unknown name, wrong declared type, non-finite, out of range, or read-only.
        """
        spec = self.specs.get(name)
        if spec is None:
            raise ParamError(f"unknown parameter {name!r}")
        if mav_type is not None and mav_type != _TYPE_OF_KIND[spec.kind]:
            want = spec.kind
            raise ParamError(f"{name} is {want}: PARAM_SET with type {mav_type} refused")
        if spec.read_only:
            raise ParamError(f"{name} is read-only")
        value = spec.check(value)
        value = float(int(value)) if spec.kind == "INT32" else struct.unpack("<f", struct.pack("<f", value))[0]
        old = self.values[name]
        self.values[name] = value
        if value != old and self.on_change is not None:
            self.on_change(name, value)
        return value

    def force(self, name: str, value: float) -> None:
        """Set a (possibly read-only) value from inside the vehicle, without range checks."""
        self.values[name] = float(value)

    # ------------------------------------------------------------------ files
    def save(self, path: Path, sysid: int = 1, compid: int = 1) -> None:
        """Write all values in QGroundControl's .params format."""
        lines = ["# Onboard parameters", "#", "# Vehicle-Id Component-Id Name Value Type"]
        for n in self.names:
            spec = self.specs[n]
            v = self.values[n]
            text = str(int(v)) if spec.kind == "INT32" else repr(float(v))
            lines.append(f"{sysid}\t{compid}\t{n}\t{text}\t{_TYPE_OF_KIND[spec.kind]}")
        Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")

    def load(self, path: Path) -> list[str]:
        """Load values from a .params file (QGC format, or ``NAME VALUE`` / ``NAME,VALUE`` lines).

        Every line is checked before anything is applied: a bad file changes nothing.
        Returns the names that were set.
        Raises:
            ParamError: naming the file, line and problem.
        """
        try:
            text = Path(path).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ParamError(f"{path}: cannot read parameter file: {exc}") from exc
        pending: list[tuple[str, float]] = []
        for lineno, raw in enumerate(text.splitlines(), 1):
            line = raw.split("#", 1)[0].strip()
            if not line:
                continue
            parts = line.replace(",", " ").split()
            if len(parts) >= 4:
                name, value_text = parts[2], parts[3]
            elif len(parts) == 2:
                name, value_text = parts
            else:
                raise ParamError(f"{path}:{lineno}: expected 'SYSID COMPID NAME VALUE TYPE' or 'NAME VALUE'")
            try:
                value = float(value_text)
            except ValueError as exc:
                raise ParamError(f"{path}:{lineno}: {name}: {value_text!r} is not a number") from exc
            if name not in self.specs:
                raise ParamError(f"{path}:{lineno}: unknown parameter {name!r}")
            spec = self.specs[name]
            try:
                spec.check(value)
            except ParamError as exc:
                raise ParamError(f"{path}:{lineno}: {exc}") from exc
            if not spec.read_only:
                pending.append((name, value))
        for name, value in pending:
            self.set(name, value)
        log.info("loaded %d parameters from %s", len(pending), path)
        return [n for n, _ in pending]
