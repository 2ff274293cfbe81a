"""Properties (Given/When/Then) of the pure controller pieces, and parameter declarations."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl.airframe import load_airframe
from sitl.control.attitude import thrust_to_attitude
from sitl.control.cascade import AttitudeSetpoint, Cascade, Setpoint, TorqueSetpoint, VehicleState
from sitl.control.params import CONTROL_PARAMS, ControlParams, ParamError
from sitl.control.position import PositionControl
from sitl.dynamics import quat_from_euler

AF = load_airframe("realistic")
PRM = ControlParams.for_airframe(AF)
fin = st.floats(-50.0, 50.0, allow_nan=False)
any_f = st.one_of(fin, st.just(math.nan), st.just(math.inf), st.just(-math.inf))
vec = st.tuples(fin, fin, fin)


@settings(max_examples=200, deadline=None)
@given(vec, vec, vec, vec)
def test_thrust_vector_never_exceeds_tilt_limit(pos, vel, pos_sp, acc_ff):
    pc = PositionControl(PRM)
    thr, _, _ = pc.update(0.004, pos, vel, pos_sp, (math.nan,) * 3, acc_ff)
    n = math.sqrt(sum(t * t for t in thr))
    assert PRM.mpc_thr_min - 1e-9 <= n <= PRM.mpc_thr_max + 1e-9
    tilt = math.degrees(math.acos(-thr[2] / n))
    assert tilt <= PRM.mpc_tiltmax_air + 1e-6


@settings(max_examples=200, deadline=None)
@given(st.tuples(any_f, any_f, any_f), st.tuples(any_f, any_f, any_f), st.tuples(any_f, any_f, any_f), any_f,
       st.tuples(fin, fin, fin), st.tuples(st.floats(-1.5, 1.5), st.floats(-1.5, 1.5), st.floats(-3.2, 3.2)),
       st.tuples(fin, fin, fin))
def test_rotor_commands_always_inside_limits_and_never_raise(p, v, a, yaw, pos, eul, rates):
    ctl = Cascade(AF, PRM)
    state = VehicleState(pos, (0.1, 0.0, 0.0), quat_from_euler(*eul), rates)
    for sp in (Setpoint(p, v, a, yaw), AttitudeSetpoint(a[0], rate_frd_rad_s=p),
               TorqueSetpoint(v[0], a)):
        out = ctl.update(0.004, state, sp)
        for w in out.rotor_speed_cmd_rad_s:
            assert AF.rotor.speed_min_rad_s - 1e-9 <= w <= AF.rotor.speed_max_rad_s + 1e-9


@given(st.floats(-math.pi, math.pi), st.tuples(fin, fin, st.floats(-50.0, -0.1)))
def test_thrust_to_attitude_aligns_body_z_with_thrust(yaw, thr):
    q, t = thrust_to_attitude(thr, yaw)
    w, x, y, z = q
    bz = (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))
    n = math.sqrt(sum(c * c for c in thr))
    assert t == pytest.approx(n)
    for i in range(3):
        assert bz[i] == pytest.approx(-thr[i] / n, abs=1e-9)


def test_params_are_px4_style_and_checked():
    names = [s.name for s in CONTROL_PARAMS]
    assert len(names) == len(set(names))
    assert all(len(n) <= 16 and n.isupper() for n in names)
    assert ControlParams.from_values({}).mis_takeoff_alt == 2.5
    assert ControlParams.from_values({"MPC_XY_VEL_MAX": 4.0}).mpc_xy_vel_max == 4.0
    assert ControlParams.for_airframe(AF).mpc_thr_hover == pytest.approx(0.4017, abs=1e-4)
    with pytest.raises(ParamError, match="unknown"):
        ControlParams.from_values({"MPC_NOPE": 1.0})
    with pytest.raises(ParamError, match="outside"):
        ControlParams.from_values({"MPC_TILTMAX_AIR": 120.0})
    with pytest.raises(ParamError):
        ControlParams.from_values({"MPC_XY_P": math.nan})
    vals = ControlParams.from_values({}).as_values()
    assert set(vals) == set(names)
