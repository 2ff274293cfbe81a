"""The wind in the plant: it acts through the airframe's drag on the air-relative velocity, the SIM_WIND_*
parameters set it as ArduPilot's do, and WIND_COV streams the truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.airframe import load_airframe
from sitl.dynamics import Quadrotor
from sitl.mav import streams as ids
from sitl.mav.telemetry import BUILDERS
from sitl.simulation import Simulation
from sitl.vehicle import Vehicle
from sitl.vehicle_params import make_param_table
from sitl.wind import dryden_scales


def _hovering(airframe_name: str) -> Quadrotor:
    af = load_airframe(airframe_name)
    plant = Quadrotor(af, ground=False)
    w = math.sqrt(af.body.mass_kg * af.body.gravity_m_s2 / (4 * af.rotor.thrust_coeff_n_s2))
    plant.rotor_speed_rad_s = [w] * 4
    plant.command_speeds([w] * 4)
    return plant


def test_a_steady_wind_pushes_a_level_vehicle_with_the_drag_force() -> None:
    af = load_airframe("realistic")
    plant = _hovering("realistic")
    plant.set_wind((0.0, 3.0, 0.0))  # from the west, blowing east
    plant.step()
    cy = af.drag.linear_n_s_m[1]
    # at rest in a 3 m/s wind: F = c (w - v) along body y (level, yaw 0: body y = east)
    assert plant.accel_ned_m_s2 == pytest.approx((0.0, cy * 3.0 / af.body.mass_kg, 0.0), rel=1e-3, abs=1e-9)
    # moving with the air: no drag
    plant.x[3:6] = [0.0, 3.0, 0.0]
    plant.step()
    assert plant.accel_ned_m_s2 == pytest.approx((0.0, 0.0, 0.0), abs=1e-3)
    assert plant.true_state().wind_ned_m_s == (0.0, 3.0, 0.0)


def test_the_paper_airframe_has_no_drag_and_feels_no_wind() -> None:
    plant = _hovering("paper")
    plant.set_wind((5.0, 5.0, 0.0))
    plant.run(0.1)
    assert plant.accel_ned_m_s2 == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)


def _simulation(**params: float) -> Simulation:
    af = load_airframe("realistic")
    table = make_param_table(af, seed=4)
    for name, value in params.items():
        table.set(name, value)
    return Simulation(af, table, np.random.default_rng(0), 0.001)


def test_sim_wind_params_set_the_mean_wind_from_its_direction() -> None:
    sim = _simulation(SIM_WIND_SPD=4.0, SIM_WIND_DIR=90.0)  # from the east: blows west
    sim.step()
    assert sim.plant.wind_ned_m_s == pytest.approx([0.0, -4.0, 0.0], abs=1e-6)
    sim.params.set("SIM_WIND_DIR_Z", 90.0)  # ArduPilot: +90 is a pure updraft (NED up = -z)
    sim.apply_params()
    sim.step()
    assert sim.plant.wind_ned_m_s == pytest.approx([0.0, 0.0, -4.0], abs=1e-6)
    sim.params.set("SIM_WIND_SPD", 0.0)
    sim.apply_params()
    assert sim.wind is None and sim.plant.wind_ned_m_s == [0.0, 0.0, 0.0]


def test_turbulence_in_the_plant_has_the_mean_and_drydens_vertical_variance() -> None:
    sim = _simulation(SIM_WIND_SPD=5.0, SIM_WIND_DIR=0.0, SIM_WIND_TURB=1.0)
    sim.plant.on_ground = False  # (the turbulence does not depend on the motion; the ground height is used)
    wind = sim.wind
    assert wind is not None
    samples = np.array([wind.step(0.0) for _ in range(100_000)])  # 1000 s at the plant's 100 Hz wind rate
    (lu, _, lw), (su, _, sw) = dryden_scales(0.0, 1.0)
    n_uv, n_w = 1000 / (2 * lu / 5.0), 1000 / (2 * lw / 5.0)  # independent samples, roughly
    assert samples[:, 0].mean() == pytest.approx(-5.0, abs=4 * su / math.sqrt(n_uv))  # from the north
    assert samples[:, 1].mean() == pytest.approx(0.0, abs=4 * su / math.sqrt(n_uv))
    assert samples[:, 2].mean() == pytest.approx(0.0, abs=4 * sw / math.sqrt(n_w))
    assert samples[:, 2].var() == pytest.approx(sw**2, rel=6 / math.sqrt(n_w))


def test_calm_leaves_the_sensor_noise_stream_unchanged() -> None:
    """The wind draws from its own generator: a vehicle's noise is the same with and without turbulence."""
    calm = _simulation(SIM_POS_NOISE=0.01)
    windy = _simulation(SIM_POS_NOISE=0.01, SIM_WIND_SPD=5.0, SIM_WIND_TURB=1.0)
    for _ in range(50):
        calm.step()
        windy.step()
    assert calm.readings.pos_ned_m == windy.readings.pos_ned_m  # on the ground: same truth, same noise


def test_wind_cov_streams_the_true_wind() -> None:
    af = load_airframe("realistic")
    params = make_param_table(af)
    params.set("SIM_WIND_SPD", 5.0)
    params.set("SIM_WIND_DIR", 180.0)  # from the south: blows north
    v = Vehicle(af, params)
    v.step()
    msg = BUILDERS[ids.WIND_COV](v.status())
    assert (msg.wind_x, msg.wind_y, msg.wind_z) == pytest.approx((5.0, 0.0, 0.0), abs=1e-6)
    assert msg.var_horiz == 0.0 and msg.get_msgId() == 231


@pytest.mark.parametrize(("profile", "want"), [
    ("paper", {"SIM_POS_NOISE": 0.004, "SIM_ATT_NOISE": 0.004, "SIM_VEL_NOISE": 0.0, "SIM_GYR_NOISE": 0.0,
               "SIM_POS_RATE": 250.0}),
    ("full", {"SIM_POS_NOISE": 0.004, "SIM_ATT_NOISE": 0.004, "SIM_VEL_NOISE": 0.01, "SIM_GYR_NOISE": 1e-4,
              "SIM_POS_RATE": 250.0}),
    ("full-50hz", {"SIM_VEL_NOISE": 0.01, "SIM_GYR_NOISE": 1e-4, "SIM_POS_RATE": 50.0}),
])
def test_noise_profiles_noise_what_they_say(profile: str, want: dict[str, float]) -> None:
    from sitl.cli import build_parser, build_vehicle

    vehicle, _ = build_vehicle(build_parser().parse_args(["--noise-var", "0.004", "--noise-profile", profile]))
    for name, value in want.items():
        assert vehicle.params[name] == pytest.approx(value, rel=1e-6), name
    # the readings really carry it: velocity noise only where the profile says so
    sim = vehicle.sim
    for _ in range(200):
        sim.step()
    vel = sim.readings.vel_ned_m_s.values
    assert (max(map(abs, vel)) > 0.0) == (want["SIM_VEL_NOISE"] > 0.0)


def test_wind_flags_set_the_params_and_bad_values_are_refused() -> None:
    from sitl.cli import UsageError, build_parser, build_vehicle

    vehicle, _ = build_vehicle(build_parser().parse_args(
        ["--airframe", "realistic", "--wind-speed", "5", "--wind-dir", "-90", "--wind-turb", "1.54"]))
    assert (vehicle.params["SIM_WIND_SPD"], vehicle.params["SIM_WIND_DIR"]) == (5.0, 270.0)
    assert vehicle.params["SIM_WIND_TURB"] == pytest.approx(1.54, rel=1e-6)
    assert vehicle.sim.wind is not None
    with pytest.raises(UsageError, match="--wind-speed"):
        build_vehicle(build_parser().parse_args(["--wind-speed", "80"]))
