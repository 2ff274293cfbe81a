"""Airframe files: the paper's Table 1 exactly, and clear errors for bad files."""

import tomllib

import pytest

from sitl.airframe import AIRFRAME_DIR, AirframeError, airframe_from_dict, load_airframe


def test_paper_airframe_is_table_1():
    af = load_airframe("paper")
    b, r = af.body, af.rotor
    assert (b.mass_kg, b.arm_length_m, b.ixx_kg_m2, b.iyy_kg_m2, b.izz_kg_m2) == (
        0.530, 0.232, 6.228e-3, 6.228e-3, 1.125e-2)
    assert (r.thrust_coeff_n_s2, r.drag_coeff_n_m_s2, r.inertia_kg_m2) == (2.247e-6, 1.516e-7, 1.125e-7)
    assert (r.speed_min_rad_s, r.speed_max_rad_s, r.time_constant_s) == (0.0, 1200.0, 0.0)
    assert af.drag.linear_n_s_m == (0.0, 0.0, 0.0)
    assert af.hover_speed_rad_s == pytest.approx(760.6, abs=0.1)
    assert af.thrust_to_weight == pytest.approx(2.49, abs=0.01)


def test_realistic_airframe_adds_lag_drag_and_real_rotor_inertia():
    af = load_airframe("realistic")
    assert af.rotor.time_constant_s == pytest.approx(0.025)
    assert af.rotor.inertia_kg_m2 > 100 * load_airframe("paper").rotor.inertia_kg_m2 - 1e-12
    assert all(c > 0 for c in af.drag.linear_n_s_m)


def _paper_dict():
    return tomllib.loads((AIRFRAME_DIR / "paper.toml").read_text())


def test_out_of_range_field_names_file_field_and_range(tmp_path):
    text = (AIRFRAME_DIR / "paper.toml").read_text().replace("mass_kg = 0.530", "mass_kg = -1.0")
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(AirframeError) as err:
        load_airframe(path)
    msg = str(err.value)
    assert str(path) in msg and "body.mass_kg" in msg and "[0.001, 1000]" in msg


@pytest.mark.parametrize(
    ("mutate", "needle"),
    [
        (lambda d: d["rotor"].pop("thrust_coeff_n_s2"), "missing field 'rotor.thrust_coeff_n_s2'"),
        (lambda d: d.pop("battery"), "missing section [battery]"),
        (lambda d: d["rotor"].update(speed_max_rad_s=float("nan")), "rotor.speed_max_rad_s"),
        (lambda d: d["rotor"].update(speed_max_rad_s="fast"), "must be a number"),
        (lambda d: d["rotor"].update(mystery=1.0), "unknown field"),
        (lambda d: d["drag"].update(linear_n_s_m=[0.1, 0.1]), "list of 3"),
        (lambda d: d["rotor"].update(speed_min_rad_s=1300.0), "must be below"),
        (lambda d: d["rotor"].update(speed_max_rad_s=500.0), "thrust/weight"),
    ],
)
def test_bad_fields_are_refused(mutate, needle):
    d = _paper_dict()
    mutate(d)
    with pytest.raises(AirframeError, match=None) as err:
        airframe_from_dict(d, where="x.toml")
    assert needle in str(err.value) and "x.toml" in str(err.value)


def test_unreadable_or_missing_file(tmp_path):
    with pytest.raises(AirframeError, match="no such airframe"):
        load_airframe(tmp_path / "nope.toml")
    bad = tmp_path / "broken.toml"
    bad.write_text("name = [unclosed")
    with pytest.raises(AirframeError, match="broken.toml: cannot read airframe"):
        load_airframe(bad)
