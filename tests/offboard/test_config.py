"""Config: defaults = paper Table 1, partial overrides, errors naming file/field/range, no sitl import."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from offboard.config import DEFAULT_CONFIG_PATH, ConfigError, load_config


def test_defaults_are_the_paper_airframe() -> None:
    dm = load_config().design_model
    assert (dm.mass_kg, dm.arm_length_m, dm.drag_coeff_n_m_s2, dm.thrust_coeff_n_s2) == (
        0.530,
        0.232,
        1.516e-7,
        2.247e-6,
    )
    assert (dm.rotor_inertia_kg_m2, dm.ixx_kg_m2, dm.iyy_kg_m2, dm.izz_kg_m2) == (
        1.125e-7,
        6.228e-3,
        6.228e-3,
        1.125e-2,
    )
    assert dm.gravity_m_s2 == 9.81
    assert (dm.rotor_speed_min_rad_s, dm.rotor_speed_max_rad_s) == (0.0, 1200.0)
    assert load_config().nlqt.horizon_s >= 1.0


def test_every_default_field_has_a_comment() -> None:
    for line in DEFAULT_CONFIG_PATH.read_text().splitlines():
        if "=" in line and not line.lstrip().startswith("#"):
            assert "#" in line, f"field without unit/source comment: {line}"


def test_partial_override(tmp_path: Path) -> None:
    p = tmp_path / "u.toml"
    p.write_text("[design_model]\nmass_kg = 1.0\n[nlqt]\nhorizon_s = 2.0\n")
    cfg = load_config(p)
    assert cfg.design_model.mass_kg == 1.0 and cfg.nlqt.horizon_s == 2.0
    assert cfg.design_model.ixx_kg_m2 == 6.228e-3 and cfg.source == str(p)


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        (
            "[design_model]\nmass_kg = -1.0\n",
            r"\[design_model\] mass_kg = -1.0: out of range, allowed \(0, 100\]",
        ),
        ("[nlqt]\nhorizon_s = 0.5\n", r"\[nlqt\] horizon_s = 0.5: out of range, allowed \[1, 30\]"),
        ("[nlqt]\nhorizon_nodes = 2.5\n", r"horizon_nodes = 2.5: must be an integer"),
        ('[nlqt]\nq_x = "big"\n', r"q_x = 'big': must be a number"),
        ("[attitude_lqt]\nfeedforward_gyro = 1\n", r"feedforward_gyro = 1: must be true or false"),
        ("[ekf]\nnoise = 1.0\n", r"\[ekf\] noise: unknown field"),
        ("[wind]\nspeed = 1.0\n", r"\[wind\]: unknown section"),
        ("[design_model\n", r"not valid TOML"),
        ("[design_model]\nrotor_speed_max_rad_s = 500.0\n", r"cannot lift the weight"),
        ("[ekf]\ngate_probability = nan\n", r"gate_probability = nan: out of range"),
    ],
)
def test_errors_name_file_field_and_range(tmp_path: Path, text: str, pattern: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=pattern) as info:
        load_config(p)
    assert str(p) in str(info.value)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.toml")


def test_offboard_does_not_import_sitl() -> None:
    code = (
        "import sys, offboard.config, offboard.frames, offboard.trajectories, offboard.nlqt, offboard.lqt, "
        "offboard.ekf, offboard.controller; "
        "print(any(m == 'sitl' or m.startswith('sitl.') for m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
