"""Whether the tracker's reported tip uncertainty is honest: coverage of its 95 % intervals.

Every :class:`~navapp.tracking.TrackResult` carries one standard deviation of its tip
along the needle (``tip_sigma_along_mm``) and across it (``tip_sigma_lateral_mm``). A
user reads them as "the tip is within 1.96 sigma of here, 19 times in 20", so over
many frames the true tip should lie inside that interval in about 95 % of them: much
less and the interval lies (it vouches for a tip that is wrong), much more and it is
too wide to help. This simulates, writes, reads back, tracks and scores each seed as
``bench_tracker_seeds.py`` does (:func:`navapp.tracking.evaluation.evaluate`,
uncalibrated, accuracy only), on the realistic configurations (every realism option
on) and on the thesis images with the robot's kinematic errors.

Per configuration, pooled over the seeds' visible frames with a tip: the fraction
whose along-needle and across-needle errors lie within the 95 % intervals, the
confident errors (frames reported ``tracked`` more than
:data:`~navapp.tracking.evaluation.CONFIDENT_ERROR_MM` off) and how many of them came
with a 95 % interval along the needle of at least that much (the tracker warned).

Usage: ``python benchmarks/bench_tip_uncertainty.py [--seeds 0 ... 39] [--jobs 2]
[--only NAME ...] [--offset-sigma MM | --calibration-seeds 1000 ...]``
(``--offset-sigma 0``: the filter's variance alone, without the void-tip offset's
error; ``--calibration-seeds``: each configuration calibrated first on phantom runs of
those seeds, with the offset's standard error the calibration gives); prints a markdown table and writes
``benchmarks/results/tip_uncertainty.json``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

from _common import run_jobs, write_results  # noqa: E402
from bench_tracker_seeds import calibrate_on, run_seed_once  # noqa: E402

# bench_tracking also puts the repository and benchmarks/ on sys.path.
from bench_tracking import HERE, machine_info  # noqa: E402

from navapp.errors import InputError  # noqa: E402
from navapp.tracking.evaluation import CONFIDENT_ERROR_MM  # noqa: E402
from navapp.tracking.simulator import SimulationConfig  # noqa: E402
from navapp.tracking.tracker import TrackerConfig  # noqa: E402

#: (name, simulation) of the configurations scored.
CONFIGURATIONS = (
    ("thesis straight, kinematic errors", SimulationConfig(kinematic_errors=True)),
    ("thesis curved, kinematic errors", SimulationConfig(kinematic_errors=True, curved=True)),
    ("realistic straight", SimulationConfig.realistic()),
    ("realistic curved", SimulationConfig.realistic(curved=True)),
)


def _run(job: tuple) -> dict:
    """One (configuration name, simulation, folder, tracker config) job:
    :func:`run_seed_once`."""
    name, cfg, folder, tracker_config = job
    row = run_seed_once(cfg, Path(folder), tracker_config)
    return {"configuration": name, **{k: row[k] for k in SEED_KEYS}}


#: The per-seed scores kept in the JSON.
SEED_KEYS = (
    "seed",
    "tip_rmse_mm",
    "tip_frames",
    "along_coverage_95",
    "lateral_coverage_95",
    "confident_error_frames",
    "confident_error_flagged",
)


def summarise(rows: list[dict]) -> dict:
    """Coverage pooled over the frames of ``rows`` (per-seed scores of one configuration)."""
    frames = sum(r["tip_frames"] for r in rows)

    def pooled(key: str) -> float | None:
        if not frames or any(r[key] is None for r in rows):
            return None
        return sum(r[key] * r["tip_frames"] for r in rows) / frames

    return {
        "seeds": len(rows),
        "tip_frames": frames,
        "along_coverage_95": pooled("along_coverage_95"),
        "lateral_coverage_95": pooled("lateral_coverage_95"),
        "worst_seed_along_coverage_95": min(
            (r["along_coverage_95"] for r in rows if r["along_coverage_95"] is not None),
            default=None,
        ),
        "confident_error_frames": sum(r["confident_error_frames"] for r in rows),
        "confident_error_flagged": sum(r["confident_error_flagged"] for r in rows),
    }


def _pct(v) -> str:
    return "n/a" if v is None else f"{100.0 * v:.1f} %"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=list(range(40)))
    ap.add_argument("--frames", type=int, default=220, help="frames per sequence (220)")
    ap.add_argument("--only", nargs="*", default=None, help="configuration names to run")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (2)")
    ap.add_argument(
        "--offset-sigma",
        type=float,
        default=None,
        help="TrackerConfig.void_tip_offset_sigma_mm (default: the tracker's, 0.5 mm)",
    )
    ap.add_argument(
        "--calibration-seeds",
        type=int,
        nargs="+",
        default=None,
        help="calibrate each configuration first on phantom runs of these seeds (its "
        "offset and standard error, as navapp calibrate does); default: uncalibrated",
    )
    ap.add_argument("--out", default=str(HERE / "results" / "tip_uncertainty.json"))
    args = ap.parse_args(argv)
    if args.jobs < 1 or args.frames < 1:
        ap.error("--jobs and --frames must be at least 1")
    if args.offset_sigma is not None and not args.offset_sigma >= 0:
        ap.error("--offset-sigma must be a number of millimetres >= 0")
    if args.calibration_seeds and args.offset_sigma is not None:
        ap.error("--offset-sigma and --calibration-seeds both set the offset's error: use one")
    if args.calibration_seeds and set(args.calibration_seeds) & set(args.seeds):
        ap.error("--calibration-seeds must not be test seeds")
    tracker_config = TrackerConfig()
    if args.offset_sigma is not None:
        tracker_config = TrackerConfig(void_tip_offset_sigma_mm=args.offset_sigma)
    configurations = [c for c in CONFIGURATIONS if not args.only or c[0] in args.only]
    if not configurations:
        known = "; ".join(c[0] for c in CONFIGURATIONS)
        ap.error(f"--only matches no configuration (known: {known})")
    started = time.perf_counter()
    import cv2

    # calibrating here runs OpenCV before the pool forks: with its thread pool started,
    # a forked worker can wait forever on a lock another thread held
    cv2.setNumThreads(1)
    configs, calibrations = {}, {}
    with tempfile.TemporaryDirectory(prefix="navapp-uncertainty-") as tmp:
        for i, (name, base) in enumerate(configurations):
            configs[name] = tracker_config
            if not args.calibration_seeds:
                continue
            folder = Path(tmp) / f"calibration_{i}"
            try:
                cal = calibrate_on(base, args.calibration_seeds, args.frames, folder)
            except InputError as exc:
                calibrations[name] = {"refused": str(exc)}
                print(f"{name}: calibration refused: {exc}", file=sys.stderr)
                continue
            configs[name] = cal.tracker_config(tracker_config)
            calibrations[name] = {
                "void_tip_offset_mm": cal.void_tip_offset_mm,
                "void_tip_offset_sigma_mm": cal.offset_sigma_mm,
                "ci95_mm": list(cal.ci95_mm),
            }
            print(
                f"{name}: calibrated offset {cal.void_tip_offset_mm:+.3f} mm, standard error "
                f"{cal.offset_sigma_mm:.3f} mm",
                file=sys.stderr,
                flush=True,
            )
        jobs = [
            (
                name,
                replace(base, frames=args.frames, seed=seed),
                str(Path(tmp) / f"{i}_{seed}"),
                configs[name],
            )
            for i, (name, base) in enumerate(configurations)
            for seed in args.seeds
        ]
        rows = run_jobs(_run, jobs, args.jobs)
    out: dict = {
        "benchmark": "tip_uncertainty",
        "command": "python benchmarks/bench_tip_uncertainty.py " + " ".join(argv or sys.argv[1:]),
        "machine": machine_info(),
        "frames_per_sequence": args.frames,
        "seeds": args.seeds,
        "void_tip_offset_sigma_mm": tracker_config.void_tip_offset_sigma_mm,
        "calibration_seeds": args.calibration_seeds,
        "confident_error_mm": CONFIDENT_ERROR_MM,
        "configurations": {},
    }
    lines = [
        f"\n({len(args.seeds)} seeds of {args.frames} frames per configuration, "
        + (
            f"calibrated on seeds {args.calibration_seeds}; "
            if args.calibration_seeds
            else "uncalibrated; "
        )
        + "coverage over the visible frames with a tip, 95 % expected)\n",
        "| configuration | frames | along the needle | worst seed along | across the needle "
        f"| confident errors (> {CONFIDENT_ERROR_MM:g} mm) | of which warned "
        f"(95 % interval >= {CONFIDENT_ERROR_MM:g} mm) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, _ in configurations:
        mine = [r for r in rows if r["configuration"] == name]
        summary = summarise(mine)
        out["configurations"][name] = {"summary": summary, "per_seed": mine}
        if name in calibrations:
            out["configurations"][name]["calibration"] = calibrations[name]
        lines.append(
            f"| {name} | {summary['tip_frames']} | {_pct(summary['along_coverage_95'])} "
            f"| {_pct(summary['worst_seed_along_coverage_95'])} "
            f"| {_pct(summary['lateral_coverage_95'])} | {summary['confident_error_frames']} "
            f"| {summary['confident_error_flagged']} |"
        )
    out["runtime_s"] = time.perf_counter() - started
    print("\n".join(lines))
    write_results(Path(args.out), out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
