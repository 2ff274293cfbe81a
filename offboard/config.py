"""Offboard configuration: the companion computer's own design model and gains.

The packaged ``offboard/config/design_model.toml`` is the single source of defaults (every field there carries
its unit and source). A user file may override any subset; unknown fields, wrong types and out-of-range values
raise :class:`ConfigError` naming the file, the field and the allowed range. The offboard never imports
``sitl``: it owns its design model.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

DEFAULT_CONFIG_PATH = Path(__file__).with_name("config") / "design_model.toml"


class ConfigError(ValueError):
    """A configuration file is unreadable or a field is missing, unknown, mistyped or out of range."""


@dataclass(frozen=True)
class DesignModel:
    """Rigid-body + rotor design model (paper Table 1 by default). SI units as in the field names."""

    mass_kg: float
    arm_length_m: float
    drag_coeff_n_m_s2: float
    thrust_coeff_n_s2: float
    rotor_inertia_kg_m2: float
    ixx_kg_m2: float
    iyy_kg_m2: float
    izz_kg_m2: float
    gravity_m_s2: float
    rotor_speed_min_rad_s: float
    rotor_speed_max_rad_s: float
    drag_xy_n_s_m: float = 0.0
    drag_z_n_s_m: float = 0.0
    motor_time_constant_s: float = 0.0

    @property
    def inertia_kg_m2(self) -> tuple[float, float, float]:
        """Principal inertias (Ixx, Iyy, Izz) in kg m^2."""
        return (self.ixx_kg_m2, self.iyy_kg_m2, self.izz_kg_m2)

    @property
    def thrust_max_n(self) -> float:
        """Largest total thrust 4 b Om_max^2, N."""
        return 4.0 * self.thrust_coeff_n_s2 * self.rotor_speed_max_rad_s**2

    @property
    def thrust_min_n(self) -> float:
        """Smallest total thrust 4 b Om_min^2, N."""
        return 4.0 * self.thrust_coeff_n_s2 * self.rotor_speed_min_rad_s**2


@dataclass(frozen=True)
class NlqtConfig:
    """Translational NLQT weights (per axis) and feedforward settings; see design_model.toml."""

    q_x: float
    r_x: float
    q_y: float
    r_y: float
    q_z: float
    r_z: float
    horizon_s: float
    horizon_nodes: int
    z_gain_grid_points: int
    tilt_max_deg: float
    min_vertical_accel_m_s2: float


@dataclass(frozen=True)
class AttitudeLqtConfig:
    """Rotational LQT weights per axis and feedforward switches; see design_model.toml."""

    q_roll: float
    r_roll: float
    q_pitch: float
    r_pitch: float
    q_yaw: float
    r_yaw: float
    feedforward_gyro: bool
    feedforward_accel: bool


@dataclass(frozen=True)
class EkfConfig:
    """EKF noise settings; see design_model.toml."""

    pos_meas_var_m2: float
    vel_meas_var_m2_s2: float
    angle_meas_var_rad2: float
    rate_meas_var_rad2_s2: float
    accel_noise_psd_m2_s3: float
    ang_accel_noise_psd_rad2_s3: float
    init_pos_std_m: float
    init_vel_std_m_s: float
    init_angle_std_rad: float
    init_rate_std_rad_s: float
    gate_probability: float
    max_step_s: float
    fuse_velocity: bool = True
    fuse_rates: bool = True
    accel_noise_psd_unknown_input_m2_s3: float = 10.0
    ang_accel_noise_psd_unknown_input_rad2_s3: float = 100.0
    input_delay_s: float = 0.0
    disturbance_accel_psd_m2_s5: float = 0.0
    init_disturbance_std_m_s2: float = 2.0
    disturbance_feedforward_tau_s: float = 0.5


@dataclass(frozen=True)
class ControllerConfig:
    """Loop-wrapper settings; see design_model.toml."""

    dt_max_s: float
    disturbance_bandwidth_rad_s: float = 0.0


@dataclass(frozen=True)
class OffboardConfig:
    """Everything the offboard cores need."""

    design_model: DesignModel
    nlqt: NlqtConfig
    attitude_lqt: AttitudeLqtConfig
    ekf: EkfConfig
    controller: ControllerConfig
    source: str = "<defaults>"


_INF = math.inf
# (section, field) -> (lower, upper, lower_inclusive); upper is always inclusive.
_BOUNDS: dict[tuple[str, str], tuple[float, float, bool]] = {
    ("design_model", "mass_kg"): (0.0, 100.0, False),
    ("design_model", "arm_length_m"): (0.0, 5.0, False),
    ("design_model", "drag_coeff_n_m_s2"): (0.0, 1.0, False),
    ("design_model", "thrust_coeff_n_s2"): (0.0, 1.0, False),
    ("design_model", "rotor_inertia_kg_m2"): (0.0, 1.0, True),
    ("design_model", "ixx_kg_m2"): (0.0, 100.0, False),
    ("design_model", "iyy_kg_m2"): (0.0, 100.0, False),
    ("design_model", "izz_kg_m2"): (0.0, 100.0, False),
    ("design_model", "gravity_m_s2"): (0.0, 30.0, False),
    ("design_model", "rotor_speed_min_rad_s"): (0.0, 1.0e5, True),
    ("design_model", "rotor_speed_max_rad_s"): (0.0, 1.0e5, False),
    ("design_model", "drag_xy_n_s_m"): (0.0, 100.0, True),
    ("design_model", "drag_z_n_s_m"): (0.0, 100.0, True),
    ("design_model", "motor_time_constant_s"): (0.0, 1.0, True),
    ("nlqt", "q_x"): (0.0, 1.0e12, False),
    ("nlqt", "r_x"): (0.0, 1.0e12, False),
    ("nlqt", "q_y"): (0.0, 1.0e12, False),
    ("nlqt", "r_y"): (0.0, 1.0e12, False),
    ("nlqt", "q_z"): (0.0, 1.0e12, False),
    ("nlqt", "r_z"): (0.0, 1.0e12, False),
    ("nlqt", "horizon_s"): (1.0, 30.0, True),
    ("nlqt", "horizon_nodes"): (4, 2000, True),
    ("nlqt", "z_gain_grid_points"): (2, 1000, True),
    ("nlqt", "tilt_max_deg"): (0.0, 80.0, False),
    ("nlqt", "min_vertical_accel_m_s2"): (0.0, 30.0, False),
    ("attitude_lqt", "q_roll"): (0.0, 1.0e12, False),
    ("attitude_lqt", "r_roll"): (0.0, 1.0e12, False),
    ("attitude_lqt", "q_pitch"): (0.0, 1.0e12, False),
    ("attitude_lqt", "r_pitch"): (0.0, 1.0e12, False),
    ("attitude_lqt", "q_yaw"): (0.0, 1.0e12, False),
    ("attitude_lqt", "r_yaw"): (0.0, 1.0e12, False),
    ("ekf", "pos_meas_var_m2"): (0.0, 1.0e6, False),
    ("ekf", "vel_meas_var_m2_s2"): (0.0, 1.0e6, False),
    ("ekf", "angle_meas_var_rad2"): (0.0, 10.0, False),
    ("ekf", "rate_meas_var_rad2_s2"): (0.0, 1.0e3, False),
    ("ekf", "accel_noise_psd_m2_s3"): (0.0, 1.0e6, False),
    ("ekf", "ang_accel_noise_psd_rad2_s3"): (0.0, 1.0e6, False),
    ("ekf", "accel_noise_psd_unknown_input_m2_s3"): (0.0, 1.0e6, False),
    ("ekf", "ang_accel_noise_psd_unknown_input_rad2_s3"): (0.0, 1.0e6, False),
    ("ekf", "init_pos_std_m"): (0.0, 1.0e4, False),
    ("ekf", "init_vel_std_m_s"): (0.0, 1.0e3, False),
    ("ekf", "init_angle_std_rad"): (0.0, 10.0, False),
    ("ekf", "init_rate_std_rad_s"): (0.0, 100.0, False),
    ("ekf", "gate_probability"): (0.5, 1.0, True),
    ("ekf", "max_step_s"): (1.0e-5, 0.1, True),
    ("ekf", "input_delay_s"): (0.0, 0.5, True),
    ("ekf", "disturbance_accel_psd_m2_s5"): (0.0, 1.0e4, True),
    ("ekf", "init_disturbance_std_m_s2"): (0.0, 100.0, False),
    ("ekf", "disturbance_feedforward_tau_s"): (0.0, 10.0, True),
    ("controller", "dt_max_s"): (1.0e-4, 1.0, True),
    ("controller", "disturbance_bandwidth_rad_s"): (0.0, 100.0, True),
}

_SECTIONS: dict[str, type] = {
    "design_model": DesignModel,
    "nlqt": NlqtConfig,
    "attitude_lqt": AttitudeLqtConfig,
    "ekf": EkfConfig,
    "controller": ControllerConfig,
}


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read config file ({exc.strerror or exc})") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from exc


def _check_value(path: Path, section: str, name: str, kind: type, value: Any) -> Any:
    where = f"{path}: [{section}] {name}"
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} = {value!r}: must be true or false")
        return value
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{where} = {value!r}: must be a number")
    if kind is int and not isinstance(value, int):
        raise ConfigError(f"{where} = {value!r}: must be an integer")
    lo, hi, lo_incl = _BOUNDS[(section, name)]
    bracket = "[" if lo_incl else "("
    ok = math.isfinite(value) and (value >= lo if lo_incl else value > lo) and value <= hi
    if not ok:
        raise ConfigError(f"{where} = {value!r}: out of range, allowed {bracket}{lo:g}, {hi:g}]")
    return kind(value)


def _build(path: Path, merged: dict[str, dict[str, Any]]) -> OffboardConfig:
    sections: dict[str, Any] = {}
    for section, cls in _SECTIONS.items():
        table = merged.get(section, {})
        kwargs = {}
        for f in fields(cls):
            if f.name not in table:
                raise ConfigError(f"{path}: [{section}] {f.name}: missing")
            kind = {"float": float, "int": int, "bool": bool}[str(f.type)]
            kwargs[f.name] = _check_value(path, section, f.name, kind, table[f.name])
        sections[section] = cls(**kwargs)
    dm: DesignModel = sections["design_model"]
    if dm.rotor_speed_max_rad_s <= dm.rotor_speed_min_rad_s:
        raise ConfigError(
            f"{path}: [design_model] rotor_speed_max_rad_s = {dm.rotor_speed_max_rad_s}: must exceed "
            f"rotor_speed_min_rad_s = {dm.rotor_speed_min_rad_s}"
        )
    if dm.thrust_max_n <= dm.mass_kg * dm.gravity_m_s2:
        raise ConfigError(
            f"{path}: [design_model] rotor_speed_max_rad_s = {dm.rotor_speed_max_rad_s}: max thrust "
            f"{dm.thrust_max_n:.3f} N cannot lift the weight {dm.mass_kg * dm.gravity_m_s2:.3f} N"
        )
    nl: NlqtConfig = sections["nlqt"]
    if nl.min_vertical_accel_m_s2 >= dm.gravity_m_s2:
        raise ConfigError(
            f"{path}: [nlqt] min_vertical_accel_m_s2 = {nl.min_vertical_accel_m_s2}: "
            "allowed (0, gravity_m_s2)"
        )
    return OffboardConfig(**sections, source=str(path))


def load_config(path: str | Path | None = None) -> OffboardConfig:
    """Load the packaged defaults, overlaid with the user file ``path`` if given.

    Args:
        path: optional user TOML file; any subset of the packaged fields, same sections.

    Returns:
        A validated, frozen :class:`OffboardConfig`.

    Raises:
        ConfigError: naming the file, the field and the allowed range.
    """
    merged = {k: dict(v) for k, v in _read_toml(DEFAULT_CONFIG_PATH).items()}
    if path is None:
        return _build(DEFAULT_CONFIG_PATH, merged)
    user_path = Path(path)
    user = _read_toml(user_path)
    for section, table in user.items():
        if section not in _SECTIONS:
            raise ConfigError(f"{user_path}: [{section}]: unknown section, allowed {sorted(_SECTIONS)}")
        if not isinstance(table, dict):
            raise ConfigError(f"{user_path}: {section}: must be a table [{section}]")
        allowed = {f.name for f in fields(_SECTIONS[section])}
        for name, value in table.items():
            if name not in allowed:
                raise ConfigError(
                    f"{user_path}: [{section}] {name}: unknown field, allowed {sorted(allowed)}"
                )
            merged.setdefault(section, {})[name] = value
    return _build(user_path, merged)
