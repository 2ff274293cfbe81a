"""The streaming scorer and loop timing against the batch computation over every sample (numpy over the whole
arrays, the scorer's former shape): same RMSEs, same rows, in bounded memory."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest

from offboard.loop_stats import LoopTiming
from offboard.report import CsvSampleWriter, read_csv
from offboard.scoring import CHUNK, MAX_PENDING, Scorer, ScoreWindow, pair_by_stamp, rmse_by_axis

TOL = 0.0025


def _ref(t: np.ndarray) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    return np.column_stack([np.cos(t), np.sin(t), -1.0 + 0 * t, 0.01 * t, -0.02 * t, np.pi * np.sin(0.3 * t)])


def _euler_to_quat(e: np.ndarray) -> np.ndarray:
    r, p, y = e[:, 0] / 2, e[:, 1] / 2, e[:, 2] / 2
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.column_stack([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])  # fmt: skip


def test_streaming_scores_and_rows_equal_the_batch_over_every_sample():
    """Truth at 250 Hz, estimates at the ticks with a jittered offset (sometimes ahead of the truth, sometimes
    behind, some ticks repeated), fed interleaved as a real-time link delivers them; the window starts and ends
    mid-chunk. RMSEs, max error and the CSV rows equal the batch computation."""
    rng = np.random.default_rng(4)
    n = 7 * CHUNK + 37
    t_truth = 10.0 + 0.004 * np.arange(n)
    truth = _ref(t_truth) + rng.normal(0, 0.01, (n, 6))
    truth[:, 5] = (truth[:, 5] + np.pi) % (2 * np.pi) - np.pi
    quat = _euler_to_quat(truth[:, 3:6])
    t_est = np.sort(t_truth + rng.choice([0.0, 0.001, -0.002, 0.004, 0.02], n))
    est = _ref(t_est) + rng.normal(0, 0.02, (n, 6))
    window = ScoreWindow(_ref, 10.1, 10.5, 10.0 + 0.004 * (n - 80))
    rows: list[list[float]] = []
    sc = Scorer(TOL, rows_sink=rows.extend)
    sc.add_odometry(9.9, truth[0, :3], quat[0])  # before the window is set: not scored, still the latest truth
    sc.set_window(window)
    events = sorted([(t, 0, i) for i, t in enumerate(t_truth)] + [(t + 0.003, 1, i) for i, t in enumerate(t_est)])
    for _, kind, i in events:
        if kind == 0:
            sc.add_odometry(t_truth[i], truth[i, :3], quat[i])
        else:
            sc.add_tick(t_est[i], None, est[i])
        assert len(sc._truth_t) <= MAX_PENDING + CHUNK and len(sc._est_t) <= MAX_PENDING + CHUNK
    s = sc.summary()

    keep = t_truth >= window.rows_from_s
    tt, tr = t_truth[keep], truth[keep]
    win = (tt >= window.start_s) & (tt <= window.end_s)
    ref = _ref(tt)
    batch_track = rmse_by_axis(tr[win] - ref[win])
    ew = (t_est >= window.start_s) & (t_est <= window.end_s)
    ia, ib = pair_by_stamp(t_est[ew], tt[win], TOL)
    batch_est = rmse_by_axis(est[ew][ia] - tr[win][ib])
    for k in batch_track:
        assert s["tracking_rmse"][k] == pytest.approx(batch_track[k], rel=1e-9, abs=1e-12)
        assert s["estimate_rmse"][k] == pytest.approx(batch_est[k], rel=1e-9, abs=1e-12)
    assert s["truth_samples"] == int(win.sum()) and s["paired_estimate_samples"] == ia.size
    assert s["max_abs_error_m"] == pytest.approx(np.max(np.abs(tr[win, :3] - ref[win, :3]), axis=0).tolist())
    got = np.asarray(rows)
    assert got.shape == (tt.size, 19)
    np.testing.assert_allclose(got[:, 0], tt)
    np.testing.assert_allclose(got[:, 7:13], tr, atol=1e-9)
    jb, ja = pair_by_stamp(tt, t_est, TOL)
    want = np.full((tt.size, 6), math.nan)
    want[jb] = est[ja]
    np.testing.assert_array_equal(np.isnan(got[:, 13:]), np.isnan(want))
    np.testing.assert_allclose(got[:, 13:][~np.isnan(want)], want[~np.isnan(want)])
    assert sc.latest_truth()[0] == t_truth[-1]


def test_without_odometry_sim_state_attitude_is_the_truth():
    sc = Scorer(TOL)
    sc.set_window(ScoreWindow(_ref, 0.0, 0.0, 10.0))
    for i in range(600):
        t = 0.004 * i
        sc.add_sim_state(t, _ref([t])[0, 3:6] + 0.01)
        sc.add_tick(t, None, _ref([t])[0])
    s = sc.summary()
    assert s["truth_source"].startswith("SIM_STATE") and s["tracking_rmse"]["x"] is None
    assert s["tracking_rmse"]["roll"] == pytest.approx(0.01) and s["estimate_rmse"]["yaw"] == pytest.approx(0.01)


def test_the_csv_writer_writes_as_it_goes():
    buf = io.StringIO()
    w = CsvSampleWriter(buf)
    w.write_rows([[0.004 * i, *np.arange(18) * 0.001 * i] for i in range(3)])
    first = buf.getvalue()
    w.write_rows([[0.02, *[math.nan] * 18]])
    header, arr = read_csv(io.StringIO(buf.getvalue()))
    assert first.count("\n") == 4 and arr.shape == (4, 19) and np.isnan(arr[3, 1:]).all()


def test_loop_timing_percentiles_follow_the_samples_within_a_bin():
    rng = np.random.default_rng(2)
    cycles = rng.lognormal(math.log(300e-6), 0.5, 40000)
    lt = LoopTiming(0.004)
    for c in cycles:
        lt.add(float(c), 0.0)
    s = lt.summary()
    for q, key in ((50, "cycle_p50_us"), (99, "cycle_p99_us")):
        assert s[key] == pytest.approx(np.percentile(cycles, q) * 1e6, rel=0.02)
    assert s["cycle_max_us"] == pytest.approx(cycles.max() * 1e6)
    assert len(s["windows"]) == 2 and s["windows"][0]["cycles"] == 15000
    assert len(lt.recent_us) == LoopTiming.RECENT and lt.cycles == 40000
