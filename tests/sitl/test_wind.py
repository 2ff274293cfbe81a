"""The wind model against Dryden's definitions: mean, variance and autocorrelation of each component."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.wind import Wind, WindConfig, WindError, dryden_autocorrelation, dryden_scales


def _series(cfg: WindConfig, dt: float, n: int, height_m: float = 1.0) -> np.ndarray:
    w = Wind(cfg, dt)
    out = np.empty((n, 3))
    for k in range(n):
        w.step(height_m)
        out[k] = w.turbulence_uvw_m_s
    return out


def _autocorr(x: np.ndarray, lag: int) -> float:
    x = x - x.mean()
    return float(np.dot(x[:-lag], x[lag:]) / (len(x) - lag)) if lag else float(np.dot(x, x) / len(x))


def test_mean_wind_blows_from_its_direction() -> None:
    north = Wind(WindConfig(speed_m_s=5.0, direction_deg=0.0), 0.001).step(1.0)
    east = Wind(WindConfig(speed_m_s=5.0, direction_deg=90.0), 0.001).step(1.0)
    assert north == pytest.approx((-5.0, 0.0, 0.0), abs=1e-12)  # from the north: pushes south
    assert east == pytest.approx((0.0, -5.0, 0.0), abs=1e-12)
    assert Wind(WindConfig(), 0.001).step(1.0) == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("dt", [0.01, 0.02])
def test_turbulence_has_drydens_variance_and_autocorrelation(dt: float) -> None:
    cfg = WindConfig(speed_m_s=5.0, turbulence_m_s=1.0, seed=3)
    (lu, lv, lw), (su, sv, sw) = dryden_scales(1.0, 1.0)
    x = _series(cfg, dt, 300_000)
    for i, (comp, length, sigma) in enumerate((("u", lu, su), ("v", lv, sv), ("w", lw, sw))):
        series = x[:, i]
        corr_time = length / 5.0
        n_eff = len(series) * dt / (2 * corr_time)  # independent samples, roughly
        assert abs(series.mean()) < 4 * sigma / math.sqrt(n_eff)
        assert _autocorr(series, 0) == pytest.approx(sigma**2, rel=6 / math.sqrt(n_eff))
        for tau in (0.5 * corr_time, corr_time, 2 * corr_time):
            lag = round(tau / dt)
            want = dryden_autocorrelation(comp, lag * dt, sigma, length, 5.0)
            assert _autocorr(series, lag) == pytest.approx(want, abs=4 * sigma**2 / math.sqrt(n_eff))


def test_low_altitude_scales_follow_the_standard() -> None:
    # at h = 100 ft: L_w = 100 ft, L_u = 100 / (0.177 + 0.0823)^1.2 ft, sigma_u / sigma_w = 1 / (0.2593)^0.4
    (lu, lv, lw), (su, sv, sw) = dryden_scales(100 * 0.3048, 1.0)
    assert lw == pytest.approx(30.48)
    assert lu == lv == pytest.approx(100 / 0.2593**1.2 * 0.3048, rel=1e-9)
    assert su == sv == pytest.approx(1 / 0.2593**0.4, rel=1e-9) and sw == 1.0
    assert dryden_scales(0.2, 1.0) == dryden_scales(3.048, 1.0)  # clamped at the standard's 10 ft


def test_same_seed_same_wind_other_seed_other_wind() -> None:
    a = _series(WindConfig(speed_m_s=3, turbulence_m_s=0.5, seed=1), 0.001, 500)
    b = _series(WindConfig(speed_m_s=3, turbulence_m_s=0.5, seed=1), 0.001, 500)
    c = _series(WindConfig(speed_m_s=3, turbulence_m_s=0.5, seed=2), 0.001, 500)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


@pytest.mark.parametrize("kw", [dict(speed_m_s=-1), dict(turbulence_m_s=float("nan")),
                                dict(direction_deg=float("inf"))])
def test_bad_settings_are_refused(kw: dict) -> None:
    with pytest.raises(WindError):
        WindConfig(**kw)
