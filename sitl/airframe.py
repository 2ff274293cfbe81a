"""Airframes: commented TOML data loaded into frozen, bounds-checked dataclasses.

Two airframes ship with the package (``sitl/airframes/*.toml``):

* ``paper``: the paper's Table 1 exactly, rotor speeds 0..1200 rad/s, no motor lag, no drag.
* ``realistic``: the same frame plus first-order motor lag, a realistic rotor inertia, linear drag.

Any other TOML file with the same fields can be passed by path. A bad file raises
:class:`AirframeError` naming the file, the field and the allowed range.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

AIRFRAME_DIR = Path(__file__).resolve().parent / "airframes"


class AirframeError(ValueError):
    """An airframe file is missing, unreadable, or has a field out of its allowed range."""


@dataclass(frozen=True)
class BodyParams:
    """Rigid-body parameters (SI)."""

    mass_kg: float
    arm_length_m: float
    ixx_kg_m2: float
    iyy_kg_m2: float
    izz_kg_m2: float
    gravity_m_s2: float


@dataclass(frozen=True)
class RotorParams:
    """Rotor/propeller/motor parameters, identical for all four rotors (SI)."""

    thrust_coeff_n_s2: float
    drag_coeff_n_m_s2: float
    inertia_kg_m2: float
    speed_min_rad_s: float
    speed_max_rad_s: float
    time_constant_s: float


@dataclass(frozen=True)
class DragParams:
    """Linear aerodynamic drag, body FRD axes: F_body = -linear_n_s_m * v_body (N)."""

    linear_n_s_m: tuple[float, float, float]


@dataclass(frozen=True)
class BatteryParams:
    """A simple LiPo pack model for telemetry (capacity, open-circuit voltage, sag)."""

    cells: int
    capacity_mah: float
    cell_full_v: float
    cell_empty_v: float
    internal_resistance_ohm: float
    efficiency: float
    avionics_current_a: float


@dataclass(frozen=True)
class Airframe:
    """A complete airframe description."""

    name: str
    body: BodyParams
    rotor: RotorParams
    drag: DragParams
    battery: BatteryParams
    source: str = "<builtin>"

    @property
    def hover_speed_rad_s(self) -> float:
        """Rotor speed at which the four rotors carry the weight (rad/s)."""
        return math.sqrt(self.body.mass_kg * self.body.gravity_m_s2 / (4.0 * self.rotor.thrust_coeff_n_s2))

    @property
    def max_thrust_n(self) -> float:
        """Total thrust with every rotor at its maximum speed (N)."""
        return 4.0 * self.rotor.thrust_coeff_n_s2 * self.rotor.speed_max_rad_s**2

    @property
    def thrust_to_weight(self) -> float:
        """Maximum thrust over weight (-)."""
        return self.max_thrust_n / (self.body.mass_kg * self.body.gravity_m_s2)


# (section, field) -> (min, max) inclusive. Every numeric field must be finite and inside its range.
_BOUNDS: dict[tuple[str, str], tuple[float, float]] = {
    ("body", "mass_kg"): (1e-3, 1e3),
    ("body", "arm_length_m"): (1e-3, 10.0),
    ("body", "ixx_kg_m2"): (1e-7, 1e3),
    ("body", "iyy_kg_m2"): (1e-7, 1e3),
    ("body", "izz_kg_m2"): (1e-7, 1e3),
    ("body", "gravity_m_s2"): (0.0, 30.0),
    ("rotor", "thrust_coeff_n_s2"): (1e-10, 1.0),
    ("rotor", "drag_coeff_n_m_s2"): (0.0, 1.0),
    ("rotor", "inertia_kg_m2"): (0.0, 1.0),
    ("rotor", "speed_min_rad_s"): (0.0, 1e4),
    ("rotor", "speed_max_rad_s"): (1.0, 1e4),
    ("rotor", "time_constant_s"): (0.0, 1.0),
    ("drag", "linear_n_s_m"): (0.0, 100.0),
    ("battery", "cells"): (1, 24),
    ("battery", "capacity_mah"): (1.0, 1e6),
    ("battery", "cell_full_v"): (1.0, 5.0),
    ("battery", "cell_empty_v"): (1.0, 5.0),
    ("battery", "internal_resistance_ohm"): (0.0, 10.0),
    ("battery", "efficiency"): (0.05, 1.0),
    ("battery", "avionics_current_a"): (0.0, 100.0),
}

_SECTIONS: dict[str, type] = {
    "body": BodyParams,
    "rotor": RotorParams,
    "drag": DragParams,
    "battery": BatteryParams,
}


def _check_number(where: str, key: tuple[str, str], value: Any) -> float:
    lo, hi = _BOUNDS[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise AirframeError(f"{where}: field '{key[0]}.{key[1]}' must be a number, got {value!r}")
    if not math.isfinite(value) or not lo <= value <= hi:
        raise AirframeError(
            f"{where}: field '{key[0]}.{key[1]}' = {value!r} is outside the allowed range [{lo:g}, {hi:g}]"
        )
    return value


def airframe_from_dict(data: dict[str, Any], where: str = "<dict>") -> Airframe:
    """Build an :class:`Airframe` from parsed TOML data, checking every field.

    Args:
        data: the parsed TOML document.
        where: the file name used in error messages.
    Raises:
        AirframeError: a section or field is missing, unknown, of the wrong type or out of range.
    """
    sections: dict[str, Any] = {}
    unknown = set(data) - set(_SECTIONS) - {"name"}
    if unknown:
        raise AirframeError(f"{where}: unknown section(s) {sorted(unknown)}; allowed: {sorted(_SECTIONS)}")
    for sec, cls in _SECTIONS.items():
        raw = data.get(sec)
        if not isinstance(raw, dict):
            raise AirframeError(f"{where}: missing section [{sec}]")
        names = [f.name for f in fields(cls)]
        extra = set(raw) - set(names)
        if extra:
            raise AirframeError(f"{where}: unknown field(s) {sorted(extra)} in [{sec}]; allowed: {names}")
        values: dict[str, Any] = {}
        for name in names:
            if name not in raw:
                lo, hi = _BOUNDS[(sec, name)]
                raise AirframeError(f"{where}: missing field '{sec}.{name}' (allowed range [{lo:g}, {hi:g}])")
            value = raw[name]
            if sec == "drag":
                if not isinstance(value, list) or len(value) != 3:
                    raise AirframeError(
                        f"{where}: field 'drag.{name}' must be a list of 3 numbers (FRD axes)")
                values[name] = tuple(float(_check_number(where, (sec, name), v)) for v in value)
            elif sec == "battery" and name == "cells":
                if not isinstance(value, int) or isinstance(value, bool):
                    raise AirframeError(f"{where}: field 'battery.cells' must be an integer, got {value!r}")
                values[name] = int(_check_number(where, (sec, name), value))
            else:
                values[name] = float(_check_number(where, (sec, name), value))
        sections[sec] = cls(**values)
    rotor: RotorParams = sections["rotor"]
    if rotor.speed_min_rad_s >= rotor.speed_max_rad_s:
        raise AirframeError(
            f"{where}: field 'rotor.speed_min_rad_s' = {rotor.speed_min_rad_s} must be below "
            f"'rotor.speed_max_rad_s' = {rotor.speed_max_rad_s}"
        )
    bat: BatteryParams = sections["battery"]
    if bat.cell_empty_v >= bat.cell_full_v:
        raise AirframeError(f"{where}: field 'battery.cell_empty_v' must be below 'battery.cell_full_v'")
    name = data.get("name", Path(where).stem)
    if not isinstance(name, str) or not name:
        raise AirframeError(f"{where}: field 'name' must be a non-empty string")
    af = Airframe(name=name, source=where, **sections)
    if af.thrust_to_weight <= 1.0:
        raise AirframeError(
            f"{where}: thrust/weight {af.thrust_to_weight:.2f} <= 1: raise 'rotor.speed_max_rad_s' "
            f"or 'rotor.thrust_coeff_n_s2', or lower 'body.mass_kg'"
        )
    return af


def load_airframe(name_or_path: str | Path) -> Airframe:
    """Load a built-in airframe by name (``paper``, ``realistic``) or any airframe TOML file by path.

    Raises:
        AirframeError: the file does not exist, is not valid TOML, or a field is bad.
    """
    text = str(name_or_path)
    path = Path(text)
    if not path.suffix and (AIRFRAME_DIR / f"{text}.toml").is_file():
        path = AIRFRAME_DIR / f"{text}.toml"
    if not path.is_file():
        builtins = sorted(p.stem for p in AIRFRAME_DIR.glob("*.toml"))
        raise AirframeError(f"{text}: no such airframe file (built-in airframes: {', '.join(builtins)})")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise AirframeError(f"{path}: cannot read airframe: {exc}") from exc
    return airframe_from_dict(data, where=str(path))
