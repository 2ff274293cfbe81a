"""Sensors: configured variance, determinism per seed, truth untouched, sample rate."""

import numpy as np
import pytest

from sitl.airframe import load_airframe
from sitl.dynamics import Quadrotor
from sitl.sensors import NoisySensor, SensorConfig, SensorReadings, SensorSpec, SensorSuite


@pytest.mark.parametrize("variance", [0.001, 0.005, 0.009])
def test_sample_variance_within_5_percent_over_100k(variance):
    sensor = NoisySensor(SensorSpec(variance, 1000.0), 3, np.random.default_rng(7))
    truth = (1.0, -2.0, 3.0)
    samples = np.array([sensor.measure(truth) for _ in range(100_000)]) - truth
    var = samples.var(axis=0)
    assert np.all(np.abs(var / variance - 1.0) < 0.05), var
    assert np.all(np.abs(samples.mean(axis=0)) < 4 * np.sqrt(variance / 100_000))


def test_zero_variance_is_exact_and_per_axis_variance_is_honoured():
    exact = NoisySensor(SensorSpec(0.0), 3, np.random.default_rng(1))
    assert exact.measure((1.0, 2.0, 3.0)) == (1.0, 2.0, 3.0)
    s = NoisySensor(SensorSpec((0.0, 0.004, 0.0)), 3, np.random.default_rng(1))
    x = np.array([s.measure((0.0, 0.0, 0.0)) for _ in range(20_000)])
    assert np.all(x[:, 0] == 0.0) and np.all(x[:, 2] == 0.0)
    assert x[:, 1].var() == pytest.approx(0.004, rel=0.05)


def test_one_seed_gives_one_stream():
    def stream(seed):
        s = NoisySensor(SensorSpec(0.009), 3, np.random.default_rng(seed))
        return [s.measure((0.0, 0.0, 0.0)) for _ in range(100)]

    assert stream(42) == stream(42)
    assert stream(42) != stream(43)


def test_noise_never_touches_true_state_and_rates_are_respected():
    af = load_airframe("paper")
    wh = af.hover_speed_rad_s
    quad = Quadrotor(af, pos_ned_m=(0, 0, -1), rotor_speed_rad_s=(wh,) * 4)
    quad.command_speeds((wh,) * 4)
    cfg = SensorConfig(position=SensorSpec(0.009, 250.0), attitude=SensorSpec(0.009, 100.0))
    suite = SensorSuite(cfg, np.random.default_rng(3))
    quad.step()
    latest = suite.sample(quad.true_state(), SensorReadings.at_rest(9.81))  # the t = 0 slot of every sensor
    n_pos = n_att = 0
    for _ in range(1000):  # t = 0.002 .. 1.001 s
        quad.step()
        before = list(quad.x)
        r = suite.sample(quad.true_state(), latest)
        assert quad.x == before
        if r.pos_ned_m is not latest.pos_ned_m:
            n_pos += 1
            assert r.pos_ned_m.t_s == quad.t_s and r.pos_ned_m.values != tuple(quad.x[0:3])
        n_att += r.euler_rad is not latest.euler_rad
        latest = r
    assert (n_pos, n_att) == (250, 100)
    assert quad.x[0:3] == pytest.approx([0.0, 0.0, -1.0], abs=1e-9)


def test_bad_spec_is_refused():
    with pytest.raises(ValueError, match="variance"):
        SensorSpec(-1.0)
    with pytest.raises(ValueError, match="rate_hz"):
        SensorSpec(0.0, float("nan"))
