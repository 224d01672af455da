"""Tracker robustness to the robot's depth errors: a grid of depth bias x depth scale error.

The realistic simulation's robot reports its insertion depth as
``real x (1 + depth_scale_error) + depth_bias_mm + noise``, with one choice of values
(+2 %, +1 mm). Every tip rule was developed on that choice, so this sweeps both over a
grid (``--biases`` mm x ``--scales``) on the realistic configurations (every realism
option on, 220 frames, uncalibrated), each cell over ``--seeds``. Each sequence is
simulated, written, read back, tracked and scored as in ``bench_tracker_seeds.py``
(accuracy only, no peer; the times are not reported).

Per cell: the mean tip RMSE over seeds, the seeds over the configuration's target
(0.8 mm straight, 1.2 mm curved), the worst seed, the mean RMSE of the robot alone
(its kinematics at its reported depth, same frames: what the images improve on), and
the confident errors (:data:`navapp.tracking.evaluation.CONFIDENT_ERROR_MM`): frames
reported ``tracked`` more than 2 mm from the truth, summed over seeds, the longest run
of consecutive ones, and the seeds with a run of at least ``--run-frames`` frames (a
sustained wrong tip the tracker vouches for, the failure a user cannot see).

Calibrated (``--calibration-seeds 1000``): each cell first runs ``navapp calibrate``'s
measurement on phantom runs of its own simulation (the same robot, other seeds): the
robot's depth scale error and the void-tip offset, which a site measures once per robot,
needle and sequence; its test seeds are then tracked with them.

Usage: ``python benchmarks/bench_tracker_robustness.py [--seeds 0 ... 9]
[--biases -2 -1 0 1 2] [--scales -0.03 0 0.03] [--jobs 2] [--calibration-seeds 1000]``;
prints a markdown table per configuration and writes
``benchmarks/results/tracker_robustness.json``.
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

import numpy as np  # noqa: E402
from _common import run_jobs, write_results  # noqa: E402
from bench_tracker_seeds import calibrate_on, run_seed_once  # noqa: E402

# bench_tracking also puts the repository and benchmarks/ on sys.path.
from bench_tracking import HERE, SEQUENCES, TARGETS, machine_info  # noqa: E402

from navapp.tracking.evaluation import CONFIDENT_ERROR_MM  # noqa: E402

#: The configurations swept: the realistic ones of bench_tracking.py.
CONFIGURATIONS = tuple(
    (name, cfg, TARGETS[name][0]) for name, cfg in SEQUENCES if name.startswith("realistic")
)


def _calibrate(job: tuple) -> dict:
    """One cell's calibration, a (configuration name, simulation config, phantom seeds,
    folder) job: :func:`calibrate_on` (the robot's depth scale, then the void-tip
    offset), its values and the tracker config they give."""
    import cv2

    name, cfg, seeds, folder = job
    cv2.setNumThreads(1)
    calibration = calibrate_on(cfg, seeds, cfg.frames, Path(folder))
    scale = calibration.depth_scale
    return {
        "configuration": name,
        "depth_bias_mm": cfg.depth_bias_mm,
        "depth_scale_error": cfg.depth_scale_error,
        "void_tip_offset_mm": calibration.void_tip_offset_mm,
        "robot_depth_scale_error": None if scale is None else scale.scale_error,
        "tracker_config": calibration.tracker_config(),
    }


def _run(job: tuple) -> dict:
    """One (configuration name, config, folder, tracker config or None) job:
    :func:`run_seed_once`."""
    name, cfg, folder, config = job
    row = run_seed_once(cfg, Path(folder), config)
    return {
        "configuration": name,
        "depth_bias_mm": cfg.depth_bias_mm,
        "depth_scale_error": cfg.depth_scale_error,
        **{k: row[k] for k in SEED_KEYS},
    }


#: The per-seed scores kept in the JSON.
SEED_KEYS = (
    "seed",
    "tip_rmse_mm",
    "tip_p95_mm",
    "tip_max_mm",
    "tip_along_mean_mm",
    "robot_tip_rmse_mm",
    "confident_error_frames",
    "confident_error_longest",
    "invisible_tracked",
    "status_counts",
)


def summarise_cell(rows: list[dict], target_mm: float, run_frames: int) -> dict:
    """Mean / over-target / worst RMSE, robot-alone mean and confident errors of one cell."""
    rmses = [r["tip_rmse_mm"] for r in rows if r["tip_rmse_mm"] is not None]
    robot = [r["robot_tip_rmse_mm"] for r in rows if r["robot_tip_rmse_mm"] is not None]
    worst = max(rows, key=lambda r: -1.0 if r["tip_rmse_mm"] is None else r["tip_rmse_mm"])
    return {
        "seeds": len(rows),
        "tip_rmse_mean_mm": float(np.mean(rmses)) if rmses else None,
        "seeds_over_target": sum(v > target_mm for v in rmses),
        "worst_seed": worst["seed"],
        "worst_tip_rmse_mm": worst["tip_rmse_mm"],
        "robot_tip_rmse_mean_mm": float(np.mean(robot)) if robot else None,
        "confident_error_frames": int(sum(r["confident_error_frames"] for r in rows)),
        "confident_error_longest": int(max(r["confident_error_longest"] for r in rows)),
        "seeds_with_confident_run": sum(r["confident_error_longest"] >= run_frames for r in rows),
        "invisible_tracked": int(sum(r["invisible_tracked"] for r in rows)),
    }


def _f(v, fmt=".3f"):
    return "n/a" if v is None else format(v, fmt)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=list(range(10)))
    ap.add_argument("--biases", type=float, nargs="+", default=[-2.0, -1.0, 0.0, 1.0, 2.0])
    ap.add_argument("--scales", type=float, nargs="+", default=[-0.03, 0.0, 0.03])
    ap.add_argument("--frames", type=int, default=220, help="frames per sequence (220)")
    ap.add_argument("--only", nargs="*", default=None, help="configuration names to run")
    ap.add_argument(
        "--run-frames",
        type=int,
        default=10,
        help="a confident-error run at least this long counts its seed (10)",
    )
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (2)")
    ap.add_argument(
        "--calibration-seeds",
        type=int,
        nargs="+",
        default=None,
        help="calibrate each cell on phantom runs of these seeds first (default: uncalibrated)",
    )
    ap.add_argument("--out", default=str(HERE / "results" / "tracker_robustness.json"))
    args = ap.parse_args(argv)
    shared = sorted(set(args.calibration_seeds or ()) & set(args.seeds))
    if shared:
        ap.error(f"calibration seeds {shared} are also test seeds")
    if args.jobs < 1 or args.frames < 1 or args.run_frames < 1:
        ap.error("--jobs, --frames and --run-frames must be at least 1")
    if any(s <= -1.0 for s in args.scales):
        ap.error("--scales must be greater than -1 (a depth scale of 1 + e)")
    configurations = [c for c in CONFIGURATIONS if not args.only or c[0] in args.only]
    if not configurations:
        known = ", ".join(c[0] for c in CONFIGURATIONS)
        ap.error(f"--only matches no configuration (known: {known})")
    started = time.perf_counter()
    out: dict = {
        "benchmark": "tracker_robustness",
        "command": "python benchmarks/bench_tracker_robustness.py "
        + " ".join(argv or sys.argv[1:]),
        "machine": machine_info(),
        "frames_per_sequence": args.frames,
        "seeds": args.seeds,
        "depth_biases_mm": args.biases,
        "depth_scale_errors": args.scales,
        "confident_error_mm": CONFIDENT_ERROR_MM,
        "run_frames": args.run_frames,
        "calibration_seeds": args.calibration_seeds,
        "configurations": {},
    }
    with tempfile.TemporaryDirectory(prefix="navapp-robustness-") as tmp:
        grid = [
            (name, replace(base, frames=args.frames, depth_bias_mm=bias, depth_scale_error=scale))
            for name, base, _ in configurations
            for bias in args.biases
            for scale in args.scales
        ]

        calibrations: dict = {}
        if args.calibration_seeds:
            cal_jobs = [
                (name, cfg, args.calibration_seeds, str(Path(tmp) / f"cal_{i}"))
                for i, (name, cfg) in enumerate(grid)
            ]
            for c in run_jobs(_calibrate, cal_jobs, args.jobs):
                calibrations[(c["configuration"], c["depth_bias_mm"], c["depth_scale_error"])] = c
        jobs = []
        for i, (name, cfg) in enumerate(grid):
            cal = calibrations.get((name, cfg.depth_bias_mm, cfg.depth_scale_error))
            config = None if cal is None else cal["tracker_config"]
            for seed in args.seeds:
                folder = Path(tmp) / f"cell_{i}_{seed}"
                jobs.append((name, replace(cfg, seed=seed), str(folder), config))
        rows = run_jobs(_run, jobs, args.jobs)
    tables = []
    for name, _, target in configurations:
        cells = []
        calibrated = (
            f"; calibrated per cell on phantom seeds {args.calibration_seeds}"
            if args.calibration_seeds
            else "; uncalibrated"
        )
        lines = [
            f"\n**{name}** (target: tip RMSE <= {target} mm; {len(args.seeds)} seeds per cell; "
            f"confident errors: frames reported tracked > {CONFIDENT_ERROR_MM:g} mm off"
            f"{calibrated})\n",
            "| depth bias mm | depth scale error | tip RMSE mean mm | seeds over target "
            "| worst seed (mm) | robot alone mean mm | confident frames (sum) "
            f"| longest confident run | seeds with a run >= {args.run_frames} |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for bias in args.biases:
            for scale in args.scales:
                mine = [
                    r
                    for r in rows
                    if r["configuration"] == name
                    and r["depth_bias_mm"] == bias
                    and r["depth_scale_error"] == scale
                ]
                s = summarise_cell(mine, target, args.run_frames)
                cell = {"depth_bias_mm": bias, "depth_scale_error": scale, **s}
                cal = calibrations.get((name, bias, scale))
                if cal is not None:
                    cell["calibration"] = {
                        "void_tip_offset_mm": cal["void_tip_offset_mm"],
                        "robot_depth_scale_error": cal["robot_depth_scale_error"],
                    }
                cells.append({**cell, "per_seed": mine})
                lines.append(
                    f"| {bias:+g} | {scale:+.0%} | {_f(s['tip_rmse_mean_mm'])} "
                    f"| {s['seeds_over_target']} | {s['worst_seed']} "
                    f"({_f(s['worst_tip_rmse_mm'])}) | {_f(s['robot_tip_rmse_mean_mm'])} "
                    f"| {s['confident_error_frames']} | {s['confident_error_longest']} "
                    f"| {s['seeds_with_confident_run']} |"
                )
        out["configurations"][name] = {"target_tip_rmse_mm": target, "cells": cells}
        tables.append("\n".join(lines))
    out["elapsed_s"] = time.perf_counter() - started
    print("\n".join(tables))
    write_results(Path(args.out), out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
