"""benchmarks/bench_tip_uncertainty.py: coverage of the reported tip intervals."""

import json

import pytest


def _row(seed, frames, along, lateral, confident, flagged):
    return {
        "seed": seed,
        "tip_rmse_mm": 0.5,
        "tip_frames": frames,
        "along_coverage_95": along,
        "lateral_coverage_95": lateral,
        "confident_error_frames": confident,
        "confident_error_flagged": flagged,
    }


def test_coverage_is_pooled_over_frames_not_averaged_over_seeds(load_benchmark):
    summarise = load_benchmark("bench_tip_uncertainty").summarise
    rows = [_row(0, 300, 1.0, 0.9, 4, 4), _row(1, 100, 0.6, 0.5, 6, 2)]
    s = summarise(rows)
    assert s["tip_frames"] == 400
    assert s["along_coverage_95"] == pytest.approx((300 + 60) / 400)
    assert s["lateral_coverage_95"] == pytest.approx((270 + 50) / 400)
    assert s["worst_seed_along_coverage_95"] == 0.6
    assert s["confident_error_frames"] == 10 and s["confident_error_flagged"] == 6
    # a seed scored from results.csv rows has no intervals: no coverage to pool
    assert summarise([*rows, _row(2, 50, None, None, 0, 0)])["along_coverage_95"] is None


@pytest.mark.slow
def test_a_short_run_scores_every_configuration(tmp_path, capsys, load_benchmark):
    bench = load_benchmark("bench_tip_uncertainty")
    out = tmp_path / "uncertainty.json"
    args = ["--seeds", "1", "--frames", "20", "--jobs", "1", "--out", str(out)]
    assert bench.main(args) == 0
    assert "| realistic curved | " in capsys.readouterr().out
    data = json.loads(out.read_text())
    assert list(data["configurations"]) == [name for name, _ in bench.CONFIGURATIONS]
    for entry in data["configurations"].values():
        s = entry["summary"]
        assert s["seeds"] == 1 and 0 < s["tip_frames"] <= 20
        assert 0.0 <= s["along_coverage_95"] <= 1.0 and 0.0 <= s["lateral_coverage_95"] <= 1.0
        assert s["confident_error_flagged"] <= s["confident_error_frames"]


def test_refuses_bad_options(load_benchmark):
    bench = load_benchmark("bench_tip_uncertainty")
    for args in (
        ["--jobs", "0"],
        ["--only", "nothing like it"],
        ["--offset-sigma", "-1"],
        ["--seeds", "3", "--calibration-seeds", "3"],
        ["--offset-sigma", "0.1", "--calibration-seeds", "1000"],
    ):
        with pytest.raises(SystemExit) as exc:
            bench.main(args)
        assert exc.value.code == 2


@pytest.mark.slow
def test_a_calibrated_run_gives_each_configuration_its_offset_and_error(tmp_path, load_benchmark):
    bench = load_benchmark("bench_tip_uncertainty")
    out = tmp_path / "calibrated.json"
    args = ["--seeds", "0", "--frames", "40", "--only", "realistic straight"]
    args += ["--calibration-seeds", "1000", "--out", str(out)]
    assert bench.main(args) == 0  # two worker processes after calibrating here
    data = json.loads(out.read_text())
    assert data["calibration_seeds"] == [1000]
    cal = data["configurations"]["realistic straight"]["calibration"]
    # the realistic void ends 0.5 mm short of the tip
    assert -0.8 < cal["void_tip_offset_mm"] < -0.2
    assert cal["void_tip_offset_sigma_mm"] >= 0.1
