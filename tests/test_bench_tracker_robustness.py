"""benchmarks/bench_tracker_robustness.py: the depth-error grid and its cell summaries."""

import json

import pytest


def _row(seed, rmse, robot, confident, longest):
    return {
        "seed": seed,
        "tip_rmse_mm": rmse,
        "robot_tip_rmse_mm": robot,
        "confident_error_frames": confident,
        "confident_error_longest": longest,
        "invisible_tracked": 0,
    }


def test_cell_summary_counts_seeds_over_target_and_sustained_confident_runs(load_benchmark):
    summarise = load_benchmark("bench_tracker_robustness").summarise_cell
    rows = [_row(0, 0.5, 3.0, 0, 0), _row(1, 0.9, 5.0, 14, 12), _row(2, 0.7, 4.0, 6, 3)]
    s = summarise(rows, target_mm=0.8, run_frames=10)
    assert s["tip_rmse_mean_mm"] == pytest.approx(0.7)
    assert s["seeds_over_target"] == 1
    assert (s["worst_seed"], s["worst_tip_rmse_mm"]) == (1, 0.9)
    assert s["robot_tip_rmse_mean_mm"] == pytest.approx(4.0)
    assert s["confident_error_frames"] == 20 and s["confident_error_longest"] == 12
    assert s["seeds_with_confident_run"] == 1
    assert summarise(rows, target_mm=0.8, run_frames=3)["seeds_with_confident_run"] == 2


@pytest.mark.slow
def test_grid_runs_every_cell_and_the_robot_alone_grows_with_its_bias(
    tmp_path, capsys, load_benchmark
):
    bench = load_benchmark("bench_tracker_robustness")
    out = tmp_path / "robustness.json"
    args = ["--seeds", "3", "--biases", "0", "4", "--scales", "0", "--frames", "15"]
    args += ["--only", "realistic straight", "--jobs", "1", "--out", str(out)]
    assert bench.main(args) == 0
    assert "| +4 | +0% |" in capsys.readouterr().out
    data = json.loads(out.read_text())
    cells = data["configurations"]["realistic straight"]["cells"]
    assert [(c["depth_bias_mm"], c["depth_scale_error"]) for c in cells] == [(0, 0), (4, 0)]
    unbiased, biased = (c["robot_tip_rmse_mean_mm"] for c in cells)
    # the same seed, so the same entry and direction errors: 4 mm more depth error
    assert biased > unbiased + 1.0
    assert all(c["per_seed"][0]["seed"] == 3 for c in cells)


@pytest.mark.slow
def test_a_calibrated_grid_measures_each_cells_robot_first(tmp_path, capsys, load_benchmark):
    bench = load_benchmark("bench_tracker_robustness")
    out = tmp_path / "calibrated.json"
    args = ["--seeds", "3", "--biases", "1", "--scales", "0.05", "--frames", "80"]
    args += ["--only", "realistic straight", "--jobs", "1", "--out", str(out)]
    args += ["--calibration-seeds", "1000"]
    assert bench.main(args) == 0
    assert "calibrated per cell on phantom seeds [1000]" in capsys.readouterr().out
    data = json.loads(out.read_text())
    assert data["calibration_seeds"] == [1000]
    [cell] = data["configurations"]["realistic straight"]["cells"]
    # the phantom's robot is the cell's: 5 % too much depth, measured from its kinematics
    assert cell["calibration"]["robot_depth_scale_error"] == pytest.approx(0.05, abs=0.01)
    assert cell["calibration"]["void_tip_offset_mm"] < 0.0  # the void ends short of the tip
    assert cell["per_seed"][0]["seed"] == 3


def test_grid_refuses_bad_options(capsys, load_benchmark):
    bench = load_benchmark("bench_tracker_robustness")
    for args, words in [
        (["--seeds", "3", "--calibration-seeds", "3"], "also test seeds"),
        (["--scales", "-1.5"], "--scales"),
        (["--jobs", "0"], "--jobs"),
        (["--only", "thesis straight"], "matches no configuration"),
    ]:
        with pytest.raises(SystemExit) as exc:
            bench.main(args)
        assert exc.value.code == 2
        assert words in capsys.readouterr().err
