"""Mixing and inverse mixing."""

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from sitl.airframe import load_airframe
from sitl.mixer import ROTORS, Mixer

AF = load_airframe("paper")
MIX = Mixer(AF)


def test_matrix_matches_paper_formulas():
    w = (700.0, 750.0, 800.0, 850.0)
    b, d, arm = 2.247e-6, 1.516e-7, 0.232
    s = [x * x for x in w]
    u1, u2, u3, u4 = MIX.mix(w)
    assert math.isclose(u1, b * sum(s))
    assert math.isclose(u2, arm * b * (s[3] - s[1]))
    assert math.isclose(u3, arm * b * (s[0] - s[2]))
    assert math.isclose(u4, d * (s[1] + s[3] - s[0] - s[2]))


def test_spin_table_is_plus_config_with_1_3_clockwise():
    assert [r.spin for r in ROTORS] == [1, -1, 1, -1]
    assert [(r.x, r.y) for r in ROTORS] == [(1, 0), (0, 1), (-1, 0), (0, -1)]


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(1.0, 1199.0), min_size=4, max_size=4))
def test_mix_then_inverse_is_identity_inside_limits(speeds):
    res = MIX.inverse(*MIX.mix(tuple(speeds)))
    assert not res.any_saturated
    for a, b in zip(res.speeds_rad_s, speeds, strict=True):
        assert math.isclose(a, b, rel_tol=1e-7, abs_tol=1e-6)


@settings(max_examples=300, deadline=None)
@given(st.floats(-50, 50), st.floats(-5, 5), st.floats(-5, 5), st.floats(-1, 1))
def test_inverse_clamps_outside_limits_and_reports_it(u1, u2, u3, u4):
    res = MIX.inverse(u1, u2, u3, u4)
    assert all(0.0 <= w <= 1200.0 for w in res.speeds_rad_s)
    exact_sq = [sum(r * u for r, u in zip(row, (u1, u2, u3, u4), strict=True)) for row in MIX._inv]
    for sq, sat in zip(exact_sq, res.saturated, strict=True):
        tol = 2e-9 * 1200.0**2  # the mixer forgives round-off of 1e-9 * Om_max^2
        if sq < -tol or sq > 1200.0**2 + tol:
            assert sat
        elif tol < sq < 1200.0**2 - tol:
            assert not sat
    assert [MIX.mix(res.speeds_rad_s)[i] == res.achieved[i] for i in range(4)] == [True] * 4


def test_nan_input_is_flagged_not_hidden():
    res = MIX.inverse(float("nan"), 0.0, 0.0, 0.0)
    assert res.any_saturated and all(math.isfinite(w) for w in res.speeds_rad_s)
