"""Smoke test of benchmarks/bench_tracker_seeds.py's calibrated protocol (numbers not checked)."""

import json

import pytest


@pytest.mark.slow
def test_seed_benchmark_calibrates_on_a_separate_seed_and_reports_both(
    tmp_path, capsys, load_benchmark
):
    bench_tracker_seeds = load_benchmark("bench_tracker_seeds")
    out = tmp_path / "seeds.json"
    args = ["--seeds", "0", "--frames", "20", "--only", "realistic straight", "--no-peer"]
    args += ["--calibration-frames", "120", "--out", str(out)]
    assert bench_tracker_seeds.main(args) == 0
    table = capsys.readouterr().out
    assert "calibrated tip RMSE mm" in table and "measured on seed(s) 1000" in table
    entry = json.loads(out.read_text())["configurations"]["realistic straight"]
    assert entry["calibration"]["seeds"] == [1000]
    assert entry["calibration"]["frames_used"] >= 20
    row = entry["seeds"][0]
    assert row["tip_rmse_mm"] is not None and row["calibrated"]["tip_rmse_mm"] is not None
    assert row["calibrated"]["void_tip_offset_mm"] == entry["calibration"]["void_tip_offset_mm"]


def test_seed_benchmark_refuses_a_calibration_seed_that_is_a_test_seed(capsys, load_benchmark):
    bench_tracker_seeds = load_benchmark("bench_tracker_seeds")
    with pytest.raises(SystemExit) as exc:
        bench_tracker_seeds.main(["--seeds", "0", "1000", "--calibration-seeds", "1000"])
    assert exc.value.code == 2
    assert "also test seeds" in capsys.readouterr().err
