"""Unit tests of the offboard process's pure parts: link codec, message builders, normalisation, plan, scoring,
report CSV, raw estimator, the command and parameter retry rule. No sockets."""

from __future__ import annotations

import io
import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from offboard import messages as msgs
from offboard.estimation import RawEstimator
from offboard.link import COMPANION_COMPID, Endpoint, LinkError, MavCodec, parse_connect
from offboard.loop_stats import OVERLOAD_WINDOW_S, LoopTiming
from offboard.plan import FlightPlan, septic_coefficients, with_duration
from offboard.report import CSV_FIELDS, read_csv, write_csv
from offboard.scoring import pair_by_stamp, rmse_by_axis
from offboard.trajectories import make_trajectory


# ---------------------------------------------------------------------------------------------- link
@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("udpin://0.0.0.0:14540", Endpoint("udpin", "0.0.0.0", 14540)),
        ("udpin:127.0.0.1:14541", Endpoint("udpin", "127.0.0.1", 14541)),
        ("udpout:127.0.0.1:14580", Endpoint("udpout", "127.0.0.1", 14580)),
        ("udpout://10.0.0.2:14581", Endpoint("udpout", "10.0.0.2", 14581)),
        ("udp://:14540", Endpoint("udpin", "0.0.0.0", 14540)),
    ],
)
def test_parse_connect_accepts_mavsdk_and_mavproxy_forms(text, expected):
    assert parse_connect(text) == expected


@pytest.mark.parametrize("text", ["tcp://1.2.3.4:5760", "udpin://host", "udpout:h:0", "udpin://h:70000", ""])
def test_parse_connect_rejects_with_a_helpful_message(text):
    with pytest.raises(LinkError, match="udpin|port"):
        parse_connect(text)


def _vehicle_codec(sysid: int = 1) -> mavlink.MAVLink:
    return mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)


def test_codec_survives_garbage_and_truncation_and_counts_them():
    veh = _vehicle_codec()
    codec = MavCodec()
    good = veh.heartbeat_encode(2, 12, 1, 0x03040000, 3).pack(veh)
    garbage = codec.decode(b"\xfd\x09garbage-not-mavlink" * 3)
    assert garbage.messages == [] and garbage.bad_frames > 0
    assert codec.decode(good[:-4]).messages == []  # truncated frame: dropped with its datagram
    out = codec.decode(good).messages  # ... and does not swallow the next datagram
    assert [m.get_type() for m in out] == ["HEARTBEAT"]
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    assert codec.decode(bytes(bad_crc)).messages == []
    st = codec.stats
    assert st.parse_errors >= 2 and st.truncated >= 1
    assert st.in_by_type["HEARTBEAT"] == 1


def test_codec_counts_sequence_gaps():
    veh = _vehicle_codec()
    codec = MavCodec()
    for seq in (0, 1, 5, 6):
        veh.seq = seq
        codec.decode(veh.heartbeat_encode(2, 12, 1, 0, 3).pack(veh))
    assert codec.stats.gaps == 3


def test_our_identity_is_the_vehicles_sysid_with_the_companion_compid():
    codec = MavCodec()
    codec.set_identity(7)
    data = codec.encode([msgs.heartbeat(codec.mav)])
    msg = MavCodec().decode(data).messages[0]
    assert (msg.get_srcSystem(), msg.get_srcComponent()) == (7, COMPANION_COMPID)
    assert (msg.type, msg.autopilot) == (msgs.MAV_TYPE_ONBOARD_CONTROLLER, msgs.MAV_AUTOPILOT_INVALID)


# ------------------------------------------------------------------------------------------ messages
def _roundtrip(msg: mavlink.MAVLink_message) -> mavlink.MAVLink_message:
    codec = MavCodec()
    return MavCodec().decode(codec.encode([msg])).messages[0]


SCALE = msgs.ActuatorScale(12.9, (0.75, 0.75, 0.44))


def test_actuator_normalisation_divides_by_the_vehicle_maxima_and_clamps():
    controls, clamped = SCALE.normalise(5.2, np.array([0.075, -0.15, 0.044]))
    assert controls == pytest.approx([0.1, -0.2, 0.1, 5.2 / 12.9])
    assert not clamped
    controls, clamped = SCALE.normalise(20.0, np.array([1.0, -1.0, math.nan]))
    assert controls == [1.0, -1.0, 0.0, 1.0] and clamped
    controls, clamped = SCALE.normalise(-1.0, np.zeros(3))
    assert controls[3] == 0.0 and clamped
    with pytest.raises(ValueError):
        msgs.ActuatorScale(0.0, (1.0, 1.0, 1.0))


def test_actuator_target_on_the_wire():
    m = _roundtrip(msgs.actuator_target(MavCodec().mav, 3, 1.2345678, [0.1, -0.2, 0.3, 0.4]))
    assert m.get_type() == "SET_ACTUATOR_CONTROL_TARGET"
    assert (m.group_mlx, m.target_system, m.target_component, m.time_usec) == (0, 3, 1, 1234568)
    assert list(m.controls[:4]) == pytest.approx([0.1, -0.2, 0.3, 0.4], abs=1e-7)


def test_attitude_target_masks_and_thrust():
    q = np.array([0.9, 0.1, -0.1, 0.0])
    q /= np.linalg.norm(q)
    m = _roundtrip(msgs.attitude_target(MavCodec().mav, 1, 2.0, q, 0.4))
    assert m.type_mask == 0x07 and m.thrust == pytest.approx(0.4)
    assert list(m.q) == pytest.approx(list(q), abs=1e-7)
    m = _roundtrip(msgs.attitude_target(MavCodec().mav, 1, 2.0, q, 0.4, np.array([0.1, 0.2, 0.3])))
    assert m.type_mask == 0 and m.body_yaw_rate == pytest.approx(0.3)
    assert SCALE.thrust_norm(12.9 * 2) == 1.0 and SCALE.thrust_norm(math.nan) == 0.0


def test_position_target_uses_position_velocity_acceleration_and_yaw():
    m = _roundtrip(msgs.position_target(MavCodec().mav, 1, 3.0, np.array([1, 2, -3]), np.array([0.1, 0, 0]),
                                        np.array([0, 0.2, 0]), 0.5))  # fmt: skip
    assert m.coordinate_frame == 1 and m.type_mask == 1 << 11
    assert (m.x, m.y, m.z, m.vx, m.afy, m.yaw) == pytest.approx((1, 2, -3, 0.1, 0.2, 0.5))


def test_takeoff_is_relative_by_frame_and_timesync_reply_is_never_zero():
    m = _roundtrip(msgs.takeoff_relative(MavCodec().mav, 1, 1.5))
    assert (m.get_type(), m.command, m.frame, m.z) == ("COMMAND_INT", 22, 6, pytest.approx(1.5))
    t = _roundtrip(msgs.timesync_reply(MavCodec().mav, 0, 0))
    assert t.tc1 != 0 and t.ts1 == 0
    t = _roundtrip(msgs.timesync_reply(MavCodec().mav, 4_000_000, 4_000_000))
    assert (t.tc1, t.ts1) == (4_000_000, 4_000_000)


def test_param_value_int32_is_decoded_bytewise():
    veh = _vehicle_codec()
    as_float = struct.unpack("<f", struct.pack("<i", 1))[0]
    m = MavCodec().decode(veh.param_value_encode(b"SIM_LOCKSTEP", as_float, 6, 40, 3).pack(veh)).messages[0]
    assert msgs.decode_param_value(m) == ("SIM_LOCKSTEP", 1.0)
    m = MavCodec().decode(veh.param_value_encode(b"SIM_THRUST_MAX", 12.5, 9, 40, 4).pack(veh)).messages[0]
    assert msgs.decode_param_value(m) == ("SIM_THRUST_MAX", 12.5)
    assert msgs.px4_mode_name(0x03040000) == "AUTO.LOITER" and msgs.px4_mode_name(0x00060000) == "OFFBOARD"


# ---------------------------------------------------------------------------------------------- plan
def test_septic_matches_both_ends():
    start = np.array([[0.0, 1.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    end = np.array([[1.0, 2.0], [0.5, 0.0], [-0.2, 0.0], [0.1, 0.0]])
    c = septic_coefficients(start, end, 3.0)
    from offboard.plan import eval_poly

    d = eval_poly(c, np.array([0.0, 3.0]))
    np.testing.assert_allclose(d[:, 0, :], start, atol=1e-12)
    np.testing.assert_allclose(d[:, 1, :], end, atol=1e-9)


def test_flight_plan_is_continuous_and_tracks_the_shifted_trajectory():
    traj = make_trajectory("circle")
    plan = FlightPlan(traj, 10.0, [0.0, 0.0, -1.1], 0.05, 15.0)
    assert plan.phase_at(10.1) == "hold" and plan.phase_at(plan.t_track_start_s + 1) == "track"
    for tb in (plan.transfer.t_start_s, plan.t_track_start_s, plan.t_track_end_s):
        d = plan.sample_flat_outputs(np.array([tb - 1e-7, tb + 1e-7]))
        np.testing.assert_allclose(d[:3, 0, :], d[:3, 1, :], atol=1e-4)  # pos, vel, acc continuous
    t = plan.t_track_start_s + np.array([0.0, 1.3, 7.7])
    np.testing.assert_allclose(plan.sample_flat_outputs(t)[0, :, :3], traj.sample_flat_outputs(t - plan.t_track_start_s)[0, :, :3])  # fmt: skip  # noqa: E501
    v, a = plan.transfer.max_norms()
    assert v <= 1.6 and a <= max(2.0, 1.2 * 1.58) + 1e-6
    end = plan.sample(plan.t_end_s + 5.0)
    assert np.allclose(end.vel_ned_m_s, 0.0) and np.allclose(end.pos_ned_m, plan.stop_point_ned_m)


def test_with_duration_lengthens_parametric_references():
    assert with_duration(make_trajectory("circle"), 4.0).duration_s == 4.0


# ------------------------------------------------------------------------------------------- scoring
def test_rmse_wraps_yaw_and_handles_empty():
    err = np.zeros((4, 6))
    err[:, 0] = [1.0, -1.0, 1.0, -1.0]
    err[:, 5] = 2 * math.pi + 0.1  # a wrap, not a 6.4 rad error
    r = rmse_by_axis(err)
    assert r["x"] == pytest.approx(1.0) and r["yaw"] == pytest.approx(0.1) and r["y"] == 0.0
    assert rmse_by_axis(np.zeros((0, 6)))["x"] is None


def test_pair_by_stamp_keeps_only_close_pairs():
    ia, ib = pair_by_stamp([0.0, 0.004, 0.0081, 0.5], [0.0, 0.004, 0.008, 0.012], 0.0005)
    assert ia.tolist() == [0, 1, 2] and ib.tolist() == [0, 1, 2]


def test_loop_timing_counts_overruns_and_late_starts():
    lt = LoopTiming(0.004)
    for c, late in ((0.001, 0.0), (0.005, 0.0), (0.001, 0.009), (0.002, 0.001)):
        lt.add(c, late)
    s = lt.summary()
    assert s["missed_deadlines"] == 2 and s["cycles"] == 4
    assert 1000.0 * 0.98 <= s["cycle_p50_us"] <= 2000.0 * 1.02  # (a histogram's percentile: within a 2 % bin)
    assert s["cycle_max_us"] == pytest.approx(5000.0)


def test_loop_timing_counts_each_missed_deadline_once_and_the_skipped_ones():
    lt = LoopTiming(0.004)
    lt.add(0.005, 0.009)  # overran and started late: one deadline missed, not two
    lt.skip(3)  # three deadlines passed without a cycle
    lt.add(0.001, 0.0)
    s = lt.summary()
    assert (s["cycles"], s["deadlines"], s["missed_deadlines"], s["skipped_deadlines"]) == (2, 5, 4, 3)
    assert s["missed_fraction"] == pytest.approx(4 / 5)
    assert lt.recent_missed_fraction == 0.0  # (under OVERLOAD_WINDOW_S of deadlines: no verdict yet)
    for _ in range(round(OVERLOAD_WINDOW_S / 0.004)):
        lt.add(0.001, 0.0)
    assert lt.recent_missed_fraction == 0.0  # the window has moved past the missed ones
    lt.skip(10_000)  # a long stall: the window is all missed, its memory bounded
    assert lt.recent_missed_fraction == 1.0 and len(lt._recent_missed) == round(OVERLOAD_WINDOW_S / 0.004)


def test_csv_round_trip():
    rows = [[0.004 * i, *np.arange(18) * 0.001 * i] for i in range(5)]
    rows[2][-1] = math.nan
    buf = io.StringIO()
    write_csv(rows, buf)
    header, arr = read_csv(io.StringIO(buf.getvalue()))
    assert tuple(header) == CSV_FIELDS and arr.shape == (5, 19)
    assert math.isnan(arr[2, -1])
    np.testing.assert_allclose(arr[3, :18], rows[3][:18], rtol=1e-8)


# ----------------------------------------------------------------------------------------- estimator
def test_raw_estimator_holds_last_good_and_drops_bad_stamps():
    e = RawEstimator()
    assert not e.ready()
    assert e.on_position(1.0, [1, 2, 3], [0, 0, 0]) and e.on_attitude(1.0, [0, 0, 0.1], [0, 0, 0])
    assert not e.on_position(1.004, [math.nan, 2, 3], [0, 0, 0])
    assert not e.on_position(1.0, [9, 9, 9], [0, 0, 0])  # duplicate stamp
    assert not e.on_position(0.9, [9, 9, 9], [0, 0, 0])  # out of order
    est = e.estimate(1.01)
    np.testing.assert_array_equal(est.pos_ned_m, [1, 2, 3])
    assert e.stats.non_finite == 1 and e.stats.duplicate == 1 and e.stats.out_of_order == 1


@pytest.mark.parametrize("spin_us", ["-1", "4001", "nan"])
def test_spin_us_outside_one_period_is_a_usage_error(spin_us, caplog):
    from offboard.cli import main

    with caplog.at_level("ERROR"):
        assert main(["--spin-us", spin_us, "--rate", "250", "--timeout", "0.1"]) == 2
    assert "--spin-us must be in [0, 4000]" in caplog.text


# ------------------------------------------------------------------------------- commands and params
def test_command_sender_resends_by_the_one_rule_and_reports_each_end():
    from offboard.commands import COMMAND_RETRY, CommandSender

    mav = MavCodec().mav
    sent = CommandSender()
    sent.send(400, lambda c: msgs.command_long(mav, 1, 400, 1.0, confirmation=c))
    sent.send(511, lambda c: msgs.command_long(mav, 1, 511, 30.0, 4000.0, confirmation=c))
    t = 0.0
    first = sent.poll(t)
    assert [(m.command, m.confirmation) for m in first] == [(400, 0)]  # one in flight, in order
    confirmations, results, started_511 = [], [], None
    while not results and t < 10.0:
        t += 0.01
        out = sent.poll(t)
        confirmations += [m.confirmation for m in out if m.command == 400]
        started_511 = started_511 or next((t for m in out if m.command == 511), None)
        results = sent.results()
    assert confirmations == list(range(1, COMMAND_RETRY.attempts))  # resent with the attempt count
    (res400,) = results
    assert res400.command == 400 and res400.result is None and res400.attempts == COMMAND_RETRY.attempts
    assert t == pytest.approx(COMMAND_RETRY.timeout_s * COMMAND_RETRY.attempts, abs=0.02)  # then given up
    assert started_511 == t  # ... and only then the next command went out
    # the next command goes out when the first ended; an ACK of its id resolves it, another id does not
    sent = CommandSender()
    sent.send(511, lambda c: msgs.command_long(mav, 1, 511, confirmation=c))
    assert [m.command for m in sent.poll(0.0)] == [511]
    sent.on_ack(400, 0)
    assert sent.busy
    sent.on_ack(511, msgs.RESULT_IN_PROGRESS)
    assert sent.poll(COMMAND_RETRY.timeout_s * 2) == []  # in progress: no resend
    sent.on_ack(511, msgs.RESULT_DENIED)
    assert not sent.busy and [(r.command, r.result) for r in sent.results()] == [(511, msgs.RESULT_DENIED)]


def test_param_reader_asks_again_for_what_is_missing_until_its_deadline():
    from offboard.commands import PARAM_RETRY_S, ParamReader

    mav = MavCodec().mav
    reader = ParamReader(lambda name: msgs.param_request_read(mav, 1, name))
    reader.start(("A", "B"), 0.0, 1.0)
    assert [m.param_id for m in reader.poll(0.0)] == ["A", "B"]
    assert reader.poll(0.1) == []
    reader.on_value("A", 1.0)
    assert [m.param_id for m in reader.poll(PARAM_RETRY_S)] == ["B"]
    assert not reader.done(0.5) and reader.done(1.0) and reader.missing == ["B"]
    reader.on_value("B", 2.0)
    assert reader.done(0.6) and reader.values == {"A": 1.0, "B": 2.0}
