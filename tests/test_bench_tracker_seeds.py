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


def test_simulation_overrides_parse_to_the_fields_types(load_benchmark):
    parse = load_benchmark("bench_tracker_seeds").parse_simulation_overrides
    got = parse(["void_tip_offset_mm=0.5", "gap_count=2", "distractors=false"])
    assert got == {"void_tip_offset_mm": 0.5, "gap_count": 2, "distractors": False}
    assert isinstance(got["gap_count"], int)
    for bad, words in [
        ("void_tip_offset_mm", "NAME=VALUE"),
        ("no_such_field=1", "NAME=VALUE"),
        ("seed=3", "NAME=VALUE"),  # --seeds says which
        ("void_tip_offset_mm=short", "'short' is not a valid float"),
        ("void_tip_offset_mm=nan", "is not a valid float"),
        ("gap_count=2.5", "is not a valid int"),
        ("gaps=maybe", "is not a valid bool"),
    ]:
        with pytest.raises(ValueError, match=words):
            parse([bad])


def test_tracker_overrides_parse_to_the_fields_types(load_benchmark):
    parse = load_benchmark("bench_tracker_seeds").parse_tracker_overrides
    got = parse(["robot_depth_scale_error=0.02", "moving_end=false", "confirm_end_after=4"])
    assert got == {"robot_depth_scale_error": 0.02, "moving_end": False, "confirm_end_after": 4}
    for bad, words in [
        ("no_such_field=1", "--tracker 'no_such_field=1': expected NAME=VALUE"),
        ("null_offsets_mm=1", "expected NAME=VALUE"),  # a tuple: not settable here
        ("q_depth_mm=fast", "'fast' is not a valid float"),
    ]:
        with pytest.raises(ValueError, match=words):
            parse([bad])


def test_seed_benchmark_refuses_an_unknown_simulation_field(capsys, load_benchmark):
    bench_tracker_seeds = load_benchmark("bench_tracker_seeds")
    with pytest.raises(SystemExit) as exc:
        bench_tracker_seeds.main(["--seeds", "0", "--simulate", "void_offset=1"])
    assert exc.value.code == 2
    assert "void_offset" in capsys.readouterr().err


@pytest.mark.slow
def test_simulation_overrides_reach_the_test_seeds_and_the_calibration_phantom(
    tmp_path, load_benchmark
):
    # a void that ends 1.5 mm past the tip (the default realistic one ends 0.5 mm
    # short): the phantom's calibration must see it, so the overrides reached it
    bench_tracker_seeds = load_benchmark("bench_tracker_seeds")
    out = tmp_path / "seeds.json"
    args = ["--seeds", "0", "--frames", "20", "--only", "realistic straight", "--no-peer"]
    args += ["--calibration-frames", "120", "--out", str(out)]
    args += ["--simulate", "void_tip_offset_mm=1.5"]
    assert bench_tracker_seeds.main(args) == 0
    data = json.loads(out.read_text())
    assert data["simulation_overrides"] == {"void_tip_offset_mm": 1.5}
    entry = data["configurations"]["realistic straight"]
    assert entry["calibration"]["void_tip_offset_mm"] > 0.8
