"""Needle tracking benchmark: navapp's tracker against peer trackers, in the same run.

Sequences (576x584 frames at 0.352 mm, simulated by :mod:`navapp.tracking.simulator`):
the thesis protocol (Figure 3.6, 220 frames) straight and curved, and the same with
every realism option on (``SimulationConfig.realistic()``) straight and curved.

Trackers, each scored for accuracy (tip RMSE / p95 / max over visible frames, statuses,
invisible frames reported ``tracked``) and speed (median wall-clock ms per frame of the
tracker's ``step``, frames already in memory, one core: ``cv2.setNumThreads(1)`` and
one BLAS/OpenMP thread):

- navapp: ``navapp.tracking.tracker.NeedleTracker``;
- peer 1: ``cv2.HoughLines`` over the whole thresholded frame (benchmarks/peers.py);
- peer 2: scikit-image ``hough_line`` / ``hough_circle`` over the thesis' parameter
  ranges (run on every ``--circle-every``-th frame for curved sequences: about 0.4 s
  per frame).

Ratios are peer median time / navapp median time on the same sequence.

Usage: ``python benchmarks/bench_tracking.py [--quick] [--frames N]``; prints a markdown
table and writes ``benchmarks/results/tracking.json``. ``--quick`` runs 5 frames per
sequence (a smoke test, numbers meaningless).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(HERE))

from _common import write_results  # noqa: E402
from peers import OpenCVWholeFrame, SkimageBounded  # noqa: E402

from navapp.sequence import TrackingSequence  # noqa: E402
from navapp.tracking.evaluation import evaluate  # noqa: E402
from navapp.tracking.simulator import SimulationConfig, simulate_sequence  # noqa: E402

#: (name, config) of the benchmark sequences.
SEQUENCES = (
    ("thesis straight", SimulationConfig()),
    ("thesis curved", SimulationConfig(curved=True)),
    ("realistic straight", SimulationConfig.realistic()),
    ("realistic curved", SimulationConfig.realistic(curved=True)),
)

#: The issue's targets: (sequence, max tip RMSE mm, max median ms).
TARGETS = {
    "thesis straight": (0.3, 2.0),
    "thesis curved": (0.5, 10.0),
    "realistic straight": (0.8, 2.0),
    "realistic curved": (1.2, 10.0),
}


class NavappTracker:
    name = "navapp"

    def __init__(self, kinematics):
        from navapp.tracking.tracker import NeedleTracker

        self._tracker = NeedleTracker(kinematics)

    def step(self, frame):
        return self._tracker.step(frame)


def run_interleaved(trackers, frames):
    """Step every ``(tracker, every)`` over ``frames[::every]``, frame by frame in turn.

    Interleaving makes a load change on the shared machine hit every tracker alike.
    Returns per tracker: results, wall-clock ms and process CPU ms per frame.
    """
    out = [([], [], []) for _ in trackers]
    for i, frame in enumerate(frames):
        for (tracker, every), (results, wall, cpu) in zip(trackers, out, strict=True):
            if i % every:
                continue
            c0 = time.process_time()
            t0 = time.perf_counter()
            results.append(tracker.step(frame))
            wall.append((time.perf_counter() - t0) * 1e3)
            cpu.append((time.process_time() - c0) * 1e3)
    return out


def accuracy_scores(report) -> dict:
    """Tip error (mm, visible frames), status counts, the robot alone's tip RMSE, the
    confident errors (frames reported tracked more than 2 mm off, longest run, how many
    came with a 95 % interval of at least 2 mm) and the coverage of the reported 95 %
    intervals along and across the needle of an ``EvaluationReport``."""
    return {
        "tip_rmse_mm": report.tip_rmse_mm,
        "tip_p95_mm": report.tip_p95_mm,
        "tip_max_mm": report.tip_max_mm,
        "status_counts": report.status_counts,
        "invisible_frames": report.invisible_frames,
        "invisible_tracked": report.invisible_tracked,
        "visible_lost": report.visible_lost,
        "robot_tip_rmse_mm": report.robot_tip_rmse_mm,
        "confident_error_frames": report.confident_error_frames,
        "confident_error_longest": report.confident_error_longest,
        "confident_error_flagged": report.confident_error_flagged,
        "tip_frames": report.tip_frames,
        "along_coverage_95": report.along_coverage_95,
        "lateral_coverage_95": report.lateral_coverage_95,
    }


def score(seq, results, times, cpu_times, skip_missing: bool) -> dict:
    report = evaluate(seq, results, skip_missing=skip_missing)
    return {
        "frames": len(results),
        **accuracy_scores(report),
        "tip_frames": report.tip_frames,
        "tip_along_mean_mm": report.tip_along_mean_mm,
        "tip_lateral_rmse_mm": report.tip_lateral_rmse_mm,
        "median_ms": float(np.median(times)) if times else None,
        "p95_ms": float(np.percentile(times, 95)) if times else None,
        "median_cpu_ms": float(np.median(cpu_times)) if cpu_times else None,
        "parameters": [p.to_dict() for p in report.parameters],
    }


def machine_info() -> dict:
    """Python, platform, library versions, thread settings, CPUs and the load now."""
    return {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cv2": cv2.__version__,
        "numpy": np.__version__,
        "threads": "cv2.setNumThreads(1), OMP/OPENBLAS/MKL_NUM_THREADS=1",
        "cpus": os.cpu_count(),
        "load_average_at_start": list(os.getloadavg()),
    }


def _f(v, fmt=".2f"):
    return "n/a" if v is None else format(v, fmt)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="5 frames per sequence (smoke test)")
    ap.add_argument("--frames", type=int, default=None, help="frames per sequence (220)")
    ap.add_argument("--seed", type=int, default=0, help="simulation seed of every sequence (0)")
    ap.add_argument("--circle-every", type=int, default=10, help="skimage circle peer stride")
    ap.add_argument("--only", nargs="*", default=None, help="sequence names to run")
    ap.add_argument(
        "--out",
        default=None,
        help="JSON to write (benchmarks/results/tracking.json; tracking-quick.json with --quick)",
    )
    ap.add_argument("--no-navapp", action="store_true", help="peers only (tracker absent)")
    args = ap.parse_args(argv)
    frames_n = args.frames or (5 if args.quick else 220)
    circle_every = 1 if args.quick else max(1, args.circle_every)
    cv2.setNumThreads(1)

    rows_md = []
    out: dict = {
        "benchmark": "tracking",
        "command": "python benchmarks/bench_tracking.py " + " ".join(argv or sys.argv[1:]),
        "machine": machine_info(),
        "frames_per_sequence": frames_n,
        "seed": args.seed,
        "sequences": {},
    }
    with tempfile.TemporaryDirectory(prefix="navapp-bench-") as tmp:
        for name, cfg in SEQUENCES:
            if args.only and name not in args.only:
                continue
            cfg = replace(cfg, frames=frames_n, seed=args.seed)
            folder = simulate_sequence(cfg).write(Path(tmp) / name.replace(" ", "_"))
            seq = TrackingSequence.open(folder)
            frames = list(seq.frames())
            entry: dict = {"config": {"curved": cfg.curved, "realism": cfg.any_realism}}
            trackers = []
            if not args.no_navapp:
                trackers.append((NavappTracker(seq.kinematics), 1))
            trackers.append((OpenCVWholeFrame(seq.kinematics), 1))
            trackers.append((SkimageBounded(seq.kinematics), circle_every if cfg.curved else 1))
            runs = run_interleaved(trackers, frames)
            for (tracker, every), (results, times, cpu_times) in zip(trackers, runs, strict=True):
                s = score(seq, results, times, cpu_times, skip_missing=every > 1)
                s["every"] = every
                entry[tracker.name] = s
                print(
                    f"{name:20s} {tracker.name:30s} rmse {_f(s['tip_rmse_mm'], '.3f')} mm, "
                    f"median {_f(s['median_ms'])} ms (CPU {_f(s['median_cpu_ms'])} ms)",
                    file=sys.stderr,
                    flush=True,
                )
            nav = entry.get("navapp")
            for key in list(entry):
                if key in ("config", "navapp"):
                    continue
                if nav and nav["median_ms"]:
                    entry[key]["time_ratio_vs_navapp"] = entry[key]["median_ms"] / nav["median_ms"]
                if nav and nav["median_cpu_ms"]:
                    entry[key]["cpu_time_ratio_vs_navapp"] = (
                        entry[key]["median_cpu_ms"] / nav["median_cpu_ms"]
                    )
            if nav:
                rmse_max, ms_max = TARGETS[name]
                entry["targets"] = {
                    "tip_rmse_mm_max": rmse_max,
                    "median_ms_max": ms_max,
                    "rmse_met": nav["tip_rmse_mm"] is not None and nav["tip_rmse_mm"] <= rmse_max,
                    "time_met": nav["median_ms"] is not None and nav["median_ms"] <= ms_max,
                    "cpu_time_met": nav["median_cpu_ms"] is not None
                    and nav["median_cpu_ms"] <= ms_max,
                    "invisible_tracked_met": nav["invisible_tracked"] == 0,
                }
                peer1 = entry.get(OpenCVWholeFrame.name, {}).get("time_ratio_vs_navapp")
                peer2 = entry.get(SkimageBounded.name, {}).get("time_ratio_vs_navapp")
                cpu1 = entry.get(OpenCVWholeFrame.name, {}).get("cpu_time_ratio_vs_navapp")
                entry["targets"]["opencv_20x_met"] = (
                    peer1 is not None and peer1 >= 20.0 if not cfg.curved else None
                )
                entry["targets"]["opencv_20x_cpu_met"] = (
                    cpu1 is not None and cpu1 >= 20.0 if not cfg.curved else None
                )
                entry["targets"]["skimage_faster_met"] = peer2 is not None and peer2 > 1.0
            out["sequences"][name] = entry
            for key, s in entry.items():
                if key in ("config", "targets"):
                    continue
                c = s["status_counts"]
                ratio = s.get("time_ratio_vs_navapp")
                cpu_ratio = s.get("cpu_time_ratio_vs_navapp")
                label = key if s["every"] == 1 else f"{key} (every {s['every']}th frame)"
                rows_md.append(
                    f"| {name} | {label} "
                    f"| {s['frames']} | {_f(s['tip_rmse_mm'], '.3f')} | {_f(s['tip_p95_mm'], '.3f')} "
                    f"| {_f(s['tip_max_mm'], '.3f')} | {c['tracked']}/{c['predicted']}/{c['lost']} "
                    f"| {s['invisible_tracked']}/{s['invisible_frames']} | {_f(s['median_ms'])} "
                    f"| {_f(s['median_cpu_ms'])} "
                    f"| {'1' if key == 'navapp' else _f(ratio, '.1f') + 'x'} "
                    f"| {'1' if key == 'navapp' else _f(cpu_ratio, '.1f') + 'x'} |"
                )

    out["machine"]["load_average_at_end"] = list(os.getloadavg())
    print(
        f"\nTracking, {frames_n} frames per sequence (seed {args.seed}), 576x584 at 0.352 mm, "
        "one core "
        f"({out['machine']['processor']}, {os.cpu_count()} CPUs, load average "
        f"{out['machine']['load_average_at_start'][0]:.1f} at start and "
        f"{out['machine']['load_average_at_end'][0]:.1f} at end, Python "
        f"{out['machine']['python']}, OpenCV {cv2.__version__})\n"
    )
    print(
        "| sequence | tracker | frames | tip RMSE mm | p95 mm | max mm | tracked/predicted/lost "
        "| invisible reported tracked | median ms/frame (wall) | median CPU ms/frame "
        "| peer / navapp (wall) | peer / navapp (CPU) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows_md:
        print(r)
    if any("targets" in e for e in out["sequences"].values()):
        print(
            "\n| sequence | RMSE target | time target | invisible never tracked | 20x OpenCV | faster than skimage |"
        )
        print("|---|---|---|---|---|---|")
        for name, e in out["sequences"].items():
            t = e.get("targets")
            if not t:
                continue

            def ok(v):
                return "n/a" if v is None else ("met" if v else "NOT met")

            print(
                f"| {name} | <= {t['tip_rmse_mm_max']} mm: {ok(t['rmse_met'])} "
                f"| <= {t['median_ms_max']} ms: wall {ok(t['time_met'])}, "
                f"CPU {ok(t['cpu_time_met'])} "
                f"| {ok(t['invisible_tracked_met'])} | wall {ok(t['opencv_20x_met'])}, "
                f"CPU {ok(t['opencv_20x_cpu_met'])} "
                f"| {ok(t['skimage_faster_met'])} |"
            )
    out_path = Path(
        args.out or HERE / "results" / ("tracking-quick.json" if args.quick else "tracking.json")
    )
    write_results(out_path, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
