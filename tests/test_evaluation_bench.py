"""Smoke test of benchmarks/bench_tracking.py (keeps it from rotting; numbers are not checked)."""

import json
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parent.parent / "benchmarks"


@pytest.mark.slow
def test_tracking_benchmark_runs_quickly_and_writes_its_json(tmp_path, capsys):
    sys.path.insert(0, str(BENCH))
    try:
        import bench_tracking
    finally:
        sys.path.remove(str(BENCH))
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
