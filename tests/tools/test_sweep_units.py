"""quad-sweep's pure parts: sweep files, task keys, the results store, the summary statistics."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from tools.sweep.spec import SweepError, build_sweep, load_sweep, parse_assignment
from tools.sweep.store import COLUMNS, ResultStore, metrics_from_report
from tools.sweep.summary import Stat, summarise


def test_a_sweep_file_expands_into_cells_times_seeds(tmp_path: Path) -> None:
    f = tmp_path / "s.toml"
    f.write_text('[sweep]\nseeds = 3\nlink = "udp"\n[fixed]\nduration_s = 2\n'
                 '[axes]\nnoise_var = [0, 0.009]\nestimator = ["ekf", "none"]\n')
    sweep = load_sweep(f)
    tasks = sweep.tasks()
    assert len(tasks) == 2 * 2 * 3 and sweep.name == "s" and sweep.link == "udp"
    assert len({t.key for t in tasks}) == len(tasks)
    assert {(t.value("noise_var"), t.value("estimator"), t.seed) for t in tasks} == {
        (v, e, s) for v in (0.0, 0.009) for e in ("ekf", "none") for s in range(3)}
    assert all(t.value("duration_s") == 2.0 and t.value("airframe") == "paper" for t in tasks)


def test_task_keys_depend_on_the_flight_only() -> None:
    a = build_sweep({"noise_var": [0.001]}, {"estimator": "ekf"}, [4], name="a").tasks()[0]
    b = build_sweep({"estimator": ["ekf"]}, {"noise_var": 0.001}, [4], name="other").tasks()[0]
    c = build_sweep({"noise_var": [0.001]}, {"estimator": "ekf"}, [5]).tasks()[0]
    d = build_sweep({"noise_var": [0.001]}, {"estimator": "ekf"}, [4], link="udp").tasks()[0]
    assert a.key == b.key  # same options, seed and link: the same flight, whichever sweep asks for it
    assert len({a.key, c.key, d.key}) == 3


@pytest.mark.parametrize("text, needle", [
    ('[axes]\nnoise = [0]\n', "unknown option 'noise'"),
    ('[axes]\nnoise_var = [-1]\n', "noise_var = -1"),
    ('[axes]\nestimator = ["kalman"]\n', "choose one of ekf, ukf, none"),
    ('[axes]\nnoise_var = []\n', "non-empty list"),
    ('[axes]\nnoise_var = [0, 0]\n', "repeats a value"),
    ('[fixed]\nnoise_var = 0\n[axes]\nnoise_var = [0.1]\n', "both an axis and fixed"),
    ('[sweep]\nseeds = 0\n', "seeds = 0"),
    ('[sweep]\nlink = "tcp"\n', "choose one of memory, udp"),
    ('[sweep]\nsteps = 3\n', "unknown key(s) steps"),
    ('[extra]\n', "unknown table(s) extra"),
    ('[axes\n', "not valid TOML"),
])
def test_a_bad_sweep_file_names_the_file_and_the_key(tmp_path: Path, text: str, needle: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(SweepError) as err:
        load_sweep(f)
    assert str(f) in str(err.value) and needle in str(err.value)


def test_command_line_assignments_read_numbers_and_words() -> None:
    assert parse_assignment("noise_var=0,0.001,5e-3", many=True) == ("noise_var", [0, 0.001, 0.005])
    assert parse_assignment("estimator=ekf", many=False) == ("estimator", "ekf")
    with pytest.raises(SweepError):
        parse_assignment("noise_var", many=True)


def test_the_store_keeps_rows_across_runs_and_the_last_row_of_a_task_counts(tmp_path: Path) -> None:
    path = tmp_path / "results.csv"
    store = ResultStore(path)
    store.append({"key": "a", "status": "failed", "attempts": 2, "seed": 0, "error": "boom", "log_tail": "x\ny"})
    store.append({"key": "b", "status": "ok", "attempts": 1, "seed": 1, "x": 0.25, "noise_var": 0.009,
                  "estimator": "ekf"})
    again = ResultStore(path)  # a new run reads what the last one wrote
    assert again.done_keys() == {"b"}
    assert again.latest()["a"]["log_tail"] == "x\ny" and again.latest()["b"]["x"] == 0.25
    assert again.latest()["b"]["estimator"] == "ekf" and again.latest()["b"]["seed"] == 1
    again.append({"key": "a", "status": "ok", "attempts": 1, "seed": 0, "x": 0.5})
    assert ResultStore(path).done_keys() == {"a", "b"}
    with pytest.raises(KeyError):
        again.append({"key": "c", "colour": "red"})


def test_a_store_of_other_columns_is_left_untouched(tmp_path: Path) -> None:
    path = tmp_path / "results.csv"
    path.write_text("key,status\nz,ok\n")
    with pytest.raises(ValueError, match="another --out folder"):
        ResultStore(path)
    assert path.read_text() == "key,status\nz,ok\n"


def test_metrics_come_from_the_report_and_missing_ones_stay_empty() -> None:
    report = {"tracking_rmse": {"x": 0.1, "y": 0.2}, "estimator": {"nis_mean": {"position": 3.1}, "gated": 4},
              "control": {"saturated": 7}, "loop_timing": {"missed_deadlines": 0, "cycles": 10}}
    m = metrics_from_report(report)
    assert m["x"] == 0.1 and m["y"] == 0.2 and m["z"] is None and m["nis_position"] == 3.1
    assert m["saturated"] == 7 and m["ekf_gated"] == 4 and m["cycles"] == 10
    assert set(m) <= set(COLUMNS)


def test_the_confidence_interval_is_students_t() -> None:
    s = Stat.of([1.0, 2.0, 3.0])
    # t(0.975, 2 dof) = 4.3027 (any t table); s = 1
    assert s.n == 3 and s.mean == 2.0 and s.std == pytest.approx(1.0)
    assert s.ci95 == pytest.approx(4.302652729911275 / math.sqrt(3), rel=1e-9)
    assert math.isnan(Stat.of([5.0]).ci95) and Stat.of([5.0, float("nan")]).n == 1


def test_the_summary_groups_by_cell_and_counts_failures() -> None:
    sweep = build_sweep({"noise_var": [0, 0.009]}, {}, 2)
    tasks = sweep.tasks()
    latest = {t.key: {"key": t.key, "status": "ok", "x": 1.0 + t.seed + 10 * t.value("noise_var"), "y": 0.0,
                      "z": 0.0} for t in tasks}
    latest[tasks[-1].key]["status"] = "failed"
    cells = summarise(sweep, latest)
    assert [c.cell for c in cells] == [{"noise_var": 0.0}, {"noise_var": 0.009}]
    assert cells[0].flights == 2 and cells[0].stats["x"].mean == pytest.approx(1.5)
    assert cells[1].flights == 1 and cells[1].failed == 1 and cells[1].stats["x"].mean == pytest.approx(1.09)


def test_a_crashed_flight_is_an_outcome_counted_apart_and_not_flown_again(tmp_path: Path) -> None:
    """'crashed' (the vehicle disarmed itself in flight): counted in the cell apart from failures, left out of the
    means (its figures stop at the crash), and done for a resumed sweep (the same seed crashes again)."""
    from tools.table2 import markdown

    sweep = build_sweep({"noise_var": [0, 0.009]}, {}, 2)
    tasks = sweep.tasks()
    store = ResultStore(tmp_path / "results.csv")
    for t in tasks:
        store.append({"key": t.key, "status": "ok", "x": 1.0 + t.seed, "y": 0.0, "z": 0.0, "seed": t.seed})
    store.append({"key": tasks[-1].key, "status": "crashed", "x": 0.2, "y": 0.0, "z": 0.0, "seed": tasks[-1].seed})
    assert store.done_keys() == {t.key for t in tasks}
    cells = summarise(sweep, store.latest())
    assert (cells[1].flights, cells[1].crashed, cells[1].failed) == (1, 1, 0)
    assert cells[1].stats["x"].mean == pytest.approx(1.0 + tasks[-2].seed)  # the crashed 0.2 left out
    assert cells[1].counts() == "1 (1 crashed)" and cells[0].counts() == "2"
    rows = [{"variance": 0.009, "estimator": "none", **{a: math.nan for a in ("x", "y", "z", "roll", "pitch", "yaw")},
             "seeds": 0, "crashed": 2}]
    assert "crashed (2) / " in markdown(rows, "setup")
