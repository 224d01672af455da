"""Smoke tests of benchmarks/bench_tracking.py and ab_tracker.py (keep them from rotting;
numbers are not checked)."""

import json
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parent.parent / "benchmarks"


@pytest.mark.slow
def test_tracking_benchmark_runs_quickly_and_writes_its_json(tmp_path, capsys, load_benchmark):
    bench_tracking = load_benchmark("bench_tracking")
    out = tmp_path / "tracking.json"
    args = ["--quick", "--frames", "3", "--out", str(out)]
    try:
        import navapp.tracking.tracker  # noqa: F401
    except ImportError:
        args.append("--no-navapp")
    assert bench_tracking.main(args) == 0
    table = capsys.readouterr().out
    assert "| sequence | tracker |" in table
    report = json.loads(out.read_text())
    assert set(report["sequences"]) == {
        "thesis straight",
        "thesis curved",
        "realistic straight",
        "realistic curved",
    }
    for entry in report["sequences"].values():
        for peer in ("opencv-houghlines-wholeframe", "skimage-hough-bounded"):
            assert entry[peer]["frames"] == 3
            assert entry[peer]["median_ms"] > 0


def test_ab_tracker_times_two_trees_in_turn(capsys, load_benchmark):
    ab_tracker = load_benchmark("ab_tracker")
    repo = BENCH.parent
    argv = [str(repo), str(repo), "--frames", "30", "--rounds", "1", "--reps", "1"]
    assert ab_tracker.main(argv) == 0
    out = capsys.readouterr().out
    lines = [line for line in out.splitlines() if line.startswith(("old:", "new:"))]
    assert len(lines) == 2 and all(str(repo / "navapp") in line for line in lines)
    assert "thesis-straight seed 0: old" in out
    assert ab_tracker.main([str(repo / "assets"), "--rounds", "1"]) == 2
    assert "is not a navapp source tree" in capsys.readouterr().err
