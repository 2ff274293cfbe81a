"""Offboard issue, pymavlink part (lockstep): actuator-level hover, failsafe on setpoint loss, bad setpoints,
and repeatability of lockstep runs."""

from __future__ import annotations

import math

import pytest
from lockstep_peer import LockstepPeer

from sitl.airframe import load_airframe

pytestmark = pytest.mark.integration

HOLD, OFFBOARD = 0x03040000, 0x00060000
AF = load_airframe("paper")


def _start_and_take_off(peer: LockstepPeer, alt_m: float = 2.0) -> None:
    peer.connect()
    for name in ("SIM_THRUST_MAX", "SIM_TRQ_R_MAX", "SIM_TRQ_P_MAX", "SIM_TRQ_Y_MAX"):
        peer.m.mav.param_request_read_send(peer.target, 1, name.encode(), -1)
    peer.run(lambda p: len(p.params) == 4, wall_timeout=20)
    peer.command(400, 1)
    peer.run(lambda p: 400 in p.acks)
    assert peer.acks[400] == 0
    peer.command(22, 0, 0, 0, math.nan, math.nan, math.nan, alt_m)
    peer.run(lambda p: p.t_s > 1.0 and p.heartbeat_mode() == HOLD, wall_timeout=60)


class HoverController:
    """A simple PD position + attitude controller writing normalised SET_ACTUATOR_CONTROL_TARGET."""

    def __init__(self, peer: LockstepPeer, target_ned_m: tuple[float, float, float]) -> None:
        self.target = target_ned_m
        self.maxima = [peer.params[n] for n in ("SIM_TRQ_R_MAX", "SIM_TRQ_P_MAX", "SIM_TRQ_Y_MAX")]
        self.thrust_max = peer.params["SIM_THRUST_MAX"]

    def __call__(self, peer: LockstepPeer) -> None:
        lp, att = peer.latest.get("LOCAL_POSITION_NED"), peer.latest.get("ATTITUDE")
        if lp is None or att is None:
            return
        b, g, m = AF.body, AF.body.gravity_m_s2, AF.body.mass_kg
        e = [t - x for t, x in zip(self.target, (lp.x, lp.y, lp.z), strict=True)]
        v = (lp.vx, lp.vy, lp.vz)
        a = [4.0 * e[i] - 3.0 * v[i] for i in range(3)]
        thrust = m * (g - a[2]) / (math.cos(att.roll) * math.cos(att.pitch))
        c, s = math.cos(att.yaw), math.sin(att.yaw)
        theta_d = -(c * a[0] + s * a[1]) / g
        phi_d = (c * a[1] - s * a[0]) / g
        wn = 12.0
        tq = [b.ixx_kg_m2 * (wn * wn * (phi_d - att.roll) - 2 * wn * att.rollspeed),
              b.iyy_kg_m2 * (wn * wn * (theta_d - att.pitch) - 2 * wn * att.pitchspeed),
              b.izz_kg_m2 * (4.0 * (0.0 - att.yaw) - 4.0 * att.yawspeed)]
        ctl = [max(-1.0, min(1.0, t / mx)) for t, mx in zip(tq, self.maxima, strict=True)]
        ctl.append(max(0.0, min(1.0, thrust / self.thrust_max)))
        peer.m.mav.set_actuator_control_target_send(int(peer.t_s * 1e6), 0, peer.target, 1, ctl + [0.0] * 4)


def test_hover_10_s_on_actuator_controls_alone(vehicle_factory):
    vp = vehicle_factory("--lockstep")
    peer = LockstepPeer(vp.api_port)
    try:
        _start_and_take_off(peer, 2.0)
        assert peer.params["SIM_THRUST_MAX"] == pytest.approx(4 * 2.247e-6 * 1200**2, rel=1e-6)
        lp = peer.latest["LOCAL_POSITION_NED"]
        ctl = HoverController(peer, (lp.x, lp.y, lp.z))
        peer.run(lambda p: p.ticks % 50 == 0, on_tick=ctl)  # stream setpoints first
        peer.command(176, 1, 6, 0)
        peer.run(lambda p: 176 in p.acks, on_tick=ctl)
        assert peer.acks[176] == 0
        t0 = peer.t_s
        worst = [0.0]

        def track(p: LockstepPeer) -> None:
            ctl(p)
            od = p.latest.get("ODOMETRY")
            if od is not None and p.t_s > t0 + 0.5:
                worst[0] = max(worst[0], math.dist((od.x, od.y, od.z), ctl.target))

        peer.run(lambda p: p.t_s >= t0 + 10.0, on_tick=track, wall_timeout=120)
        assert peer.heartbeat_mode() == OFFBOARD
        assert worst[0] < 0.05, worst[0]
    finally:
        peer.close()


def _offboard_position_hold(peer: LockstepPeer, alt_m: float = 2.0):
    _start_and_take_off(peer, alt_m)

    def hold(p: LockstepPeer) -> None:
        p.m.mav.set_position_target_local_ned_send(int(p.t_s * 1000), p.target, 1, 1, 2552,
                                                   0, 0, -alt_m, 0, 0, 0, 0, 0, 0, 0, 0)

    peer.run(lambda p: p.ticks % 25 == 0, on_tick=hold)
    peer.command(176, 1, 6, 0)
    peer.run(lambda p: 176 in p.acks and p.heartbeat_mode() == OFFBOARD, on_tick=hold)
    return hold


def test_failsafe_on_setpoint_loss_holds_altitude(vehicle_factory):
    vp = vehicle_factory("--lockstep")
    peer = LockstepPeer(vp.api_port)
    try:
        hold = _offboard_position_hold(peer)
        t1 = peer.t_s + 1.0
        peer.run(lambda p: p.t_s >= t1, on_tick=hold)
        t_last = peer.t_s  # the last setpoint went out on this tick
        texts_before = len(peer.texts)  # only what the vehicle says after the stop counts
        z0 = peer.latest["ODOMETRY"].z
        fs_t = [None]

        def watch(p: LockstepPeer) -> None:
            if fs_t[0] is None and any("Failsafe" in t for t in p.texts[texts_before:]):
                fs_t[0] = p.t_s

        peer.run(lambda p: fs_t[0] is not None, on_tick=watch, wall_timeout=30)
        loss_t = 1.0  # COM_OF_LOSS_T: neither before it (the setpoints were fresh) nor much after
        assert loss_t - 0.005 <= fs_t[0] - t_last <= loss_t + 0.2, fs_t[0] - t_last
        after = peer.texts[texts_before:]
        assert any("offboard" in t.lower() and "Hold" in t for t in after), after
        peer.run(lambda p: p.heartbeat_mode() == HOLD, wall_timeout=30)
        lowest = [z0]

        def sink(p: LockstepPeer) -> None:
            od = p.latest.get("ODOMETRY")
            if od is not None:
                lowest[0] = max(lowest[0], od.z)

        t_end = peer.t_s + 5.0
        peer.run(lambda p: p.t_s >= t_end, on_tick=sink, wall_timeout=60)
        assert lowest[0] - z0 < 0.3
        assert peer.heartbeat_mode() == HOLD
    finally:
        peer.close()


def test_bad_setpoints_are_rejected_and_the_vehicle_keeps_flying(vehicle_factory):
    vp = vehicle_factory("--lockstep")
    peer = LockstepPeer(vp.api_port)
    try:
        hold = _offboard_position_hold(peer)
        bad = [
            (1, 2552, (math.nan, 0, -2.0)), (1, 2552, (math.inf, 0, -2.0)), (1, 2552, (1e9, 0, -2.0)),
            (6, 2552, (5.0, 5.0, -2.0)),  # unsupported frame (GLOBAL_RELATIVE_ALT_INT)
        ]
        t0 = peer.t_s

        def mixed(p: LockstepPeer) -> None:
            hold(p)
            frame, mask, (x, y, z) = bad[p.ticks % len(bad)]
            p.m.mav.set_position_target_local_ned_send(0, p.target, 1, frame, mask, x, y, z,
                                                       0, 0, 0, 0, 0, 0, 0, 0)
            p.m.mav.set_position_target_local_ned_send(0, p.target + 7, 1, 1, 2552, 9, 9, -9,
                                                       0, 0, 0, 0, 0, 0, 0, 0)  # wrong target

        peer.run(lambda p: p.t_s > t0 + 3.0, on_tick=mixed)
        od = peer.latest["ODOMETRY"]
        assert math.dist((od.x, od.y, od.z), (0.0, 0.0, -2.0)) < 0.05
        assert peer.heartbeat_mode() == OFFBOARD
        assert any("rejected" in t for t in peer.texts)
    finally:
        peer.close()


def _scripted_run(vehicle_factory, seed: int = 7) -> tuple[list[tuple[float, bytes]], float]:
    """One flight whose every decision is taken at a fixed simulated time, never on a message's arrival
    (heartbeats also go out on wall time, so "wait for the mode in the heartbeat" would not repeat)."""
    vp = vehicle_factory("--lockstep", "--seed", str(seed), "--noise-var", "0.009")
    peer = LockstepPeer(vp.api_port)

    def at(t_s: float, on_tick=None) -> None:
        peer.run(lambda p: p.t_s >= t_s - 1e-9, on_tick=on_tick, wall_timeout=60)

    def hold(p: LockstepPeer) -> None:
        p.m.mav.set_position_target_local_ned_send(int(p.t_s * 1000), p.target, 1, 1, 2552,
                                                   0, 0, -2.0, 0, 0, 0, 0, 0, 0, 0, 0)

    try:
        peer.connect()
        at(0.2)
        peer.command(400, 1)
        at(0.3)
        peer.command(22, 0, 0, 0, math.nan, math.nan, math.nan, 2.0)
        at(6.0)
        assert peer.heartbeat_mode() == HOLD
        at(6.5, hold)
        peer.command(176, 1, 6, 0)
        at(9.0, hold)
        assert peer.heartbeat_mode() == OFFBOARD
        return peer.sim_state, peer.latest["LOCAL_POSITION_NED"].z
    finally:
        peer.close()


def test_lockstep_runs_with_one_seed_are_identical(vehicle_factory):
    a, za = _scripted_run(vehicle_factory)
    b, zb = _scripted_run(vehicle_factory)
    assert len(a) > 200
    diverged = next(((x[0], y[0]) for x, y in zip(a, b, strict=False) if x != y), None)
    assert a == b, f"{len(a)} and {len(b)} SIM_STATE; the first that differ at t = {diverged} s"
    assert za == zb  # the noisy telemetry too (same seed, same inputs)
    c, zc = _scripted_run(vehicle_factory, seed=8)
    assert zc != za  # another seed: other noise (the comparison above can fail)
