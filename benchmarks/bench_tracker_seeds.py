"""Tracker robustness over simulation seeds: six configurations x seeds 0-4.

Configurations (576x584 frames at 0.352 mm, 220 frames, :mod:`navapp.tracking.simulator`):
thesis protocol straight and curved, every realism option on
(``SimulationConfig.realistic()``) straight and curved, and the thesis protocol with
the robot's kinematic errors (``SimulationConfig(kinematic_errors=True)``, "thesis
straight, kinematic errors" and "thesis curved, kinematic errors", held to the thesis
protocol's targets). For every seed the sequence is
simulated in memory, written to a temporary folder and read back (the tracker sees
what ``navapp track`` sees: DICOM frames, kinematics.json), tracked by
:class:`navapp.tracking.NeedleTracker` and scored by :func:`navapp.tracking.evaluation.evaluate`
(what ``navapp evaluate`` prints).

Per seed: tip RMSE / p95 / max over frames with a visible needle (mm), frames without a
visible needle reported ``tracked``, median ms per frame of ``step`` (wall clock, one
core: ``cv2.setNumThreads(1)``, one BLAS thread) and, as the peer measured in the same
run, the median ms of ``cv2.HoughLines`` over the whole thresholded frame
(:class:`peers.OpenCVWholeFrame`, straight sequences only; curved: n/a) on the same
frames in a second pass (``--interleave``: after navapp on every frame, so a load
change hits both alike, but each then starts with caches the other has evicted).

Calibrated protocol (configurations with a realism option: the realistic ones, whose void
ends 0.5 mm short of the real tip, and the thesis ones with kinematic errors): before the test seeds, one separate phantom sequence of the same configuration
(``--calibration-seeds``, seed 1000 by default; several seeds pool their frames as
``navapp calibrate SEQ SEQ ...`` does; a seed that is also a test seed is refused) is
simulated, written and read back, and
:func:`navapp.tracking.calibration.calibrate_void_tip_offset` measures the void-tip
offset on it (what ``navapp calibrate`` does), over ``--calibration-frames`` frames (220,
a whole insertion, whatever ``--frames`` is; a calibration that refuses, too few frames
placed by the void's end, is reported and the calibrated columns left out). Every test seed is
then tracked a second time with that offset (``TrackerConfig.void_tip_offset_mm``) and
scored the same way; the table gains the calibrated tip RMSE / p95 and the median
along-needle error of the tips the image placed (the frames a calibration measures and
corrects: ``tracked``, tip source ``image`` or ``fused``, needle visible) without / with
calibration. The JSON also has the mean along-needle error over every visible frame
(``tip_along_mean_mm``), which includes the frames placed by the robot's depth before
the void's end is confirmed, with the robot's own depth error. The uncalibrated columns are the first
run's, unchanged in meaning; the times are the uncalibrated run's.

Sensitivity (``--simulate NAME=VALUE ...``): every configuration's simulation, and its
calibration phantoms, with these :class:`~navapp.tracking.simulator.SimulationConfig`
fields changed, e.g. ``--simulate void_tip_offset_mm=0.5`` (the void ending past the
tip instead of 0.5 mm short) or ``--simulate depth_bias_mm=-1 depth_scale_error=-0.02``
(a robot that reports too little depth instead of too much): the realistic defaults
are one choice of signs, and a tracker tuned on them should say what the other
choices cost. A field a configuration does not use (the robot's errors without
``kinematic_errors``) changes nothing there.

Usage: ``python benchmarks/bench_tracker_seeds.py [--seeds 0 1 2 3 4] [--frames N]
[--calibration-seeds 1000] [--simulate NAME=VALUE ...]``; prints a markdown table per
configuration with the mean over seeds and the targets, writes
``benchmarks/results/tracker_seeds.json``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import math  # noqa: E402
import shutil  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from dataclasses import fields, replace  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from _common import write_results  # noqa: E402

# bench_tracking also puts the repository and benchmarks/ on sys.path.
from bench_tracking import (  # noqa: E402
    HERE,
    SEQUENCES,
    TARGETS,
    accuracy_scores,
    machine_info,
    run_interleaved,
)
from peers import OpenCVWholeFrame  # noqa: E402

from navapp.errors import InputError  # noqa: E402
from navapp.sequence import TrackingSequence  # noqa: E402
from navapp.tracking import NeedleTracker, TrackerConfig  # noqa: E402
from navapp.tracking.calibration import along_tip_errors, calibrate_void_tip_offset  # noqa: E402
from navapp.tracking.evaluation import evaluate  # noqa: E402
from navapp.tracking.simulator import SimulationConfig, simulate_sequence  # noqa: E402

#: (name, config, RMSE target mm, median time target ms) per configuration: the
#: sequences and targets of bench_tracking.py, then the thesis' with kinematic errors.
CONFIGURATIONS = (
    *((name, cfg, *TARGETS[name]) for name, cfg in SEQUENCES),
    # the thesis' images with the robot's kinematics wrong (entry, direction, radius,
    # depth bias and scale, ``SimulationConfig.kinematic_errors``): the tip must come
    # from the image; held to the thesis protocol's targets
    (
        "thesis straight, kinematic errors",
        SimulationConfig(kinematic_errors=True),
        *TARGETS["thesis straight"],
    ),
    (
        "thesis curved, kinematic errors",
        SimulationConfig(curved=True, kinematic_errors=True),
        *TARGETS["thesis curved"],
    ),
)


def run_seed(
    cfg: SimulationConfig,
    folder: Path,
    with_peer: bool,
    interleave: bool,
    calibrated: TrackerConfig | None = None,
    config: TrackerConfig | None = None,
) -> dict:
    """Simulate, write, read back, track (then the peer, or interleaved); the scores.

    ``config``: the tracker's tuning (the default when None). With ``calibrated`` the
    frames are tracked once more with that config and scored under ``"calibrated"``
    (accuracy only).
    """
    seq = TrackingSequence.open(simulate_sequence(cfg).write(folder))
    frames = list(seq.frames())
    tracker = (NeedleTracker(seq.kinematics, config), 1)
    peer = (OpenCVWholeFrame(seq.kinematics), 1) if with_peer else None
    if peer is not None and interleave:
        (results, times, _), (_, peer_times, _) = run_interleaved([tracker, peer], frames)
    else:
        [(results, times, _)] = run_interleaved([tracker], frames)
        peer_times = run_interleaved([peer], frames)[0][1] if peer is not None else []
    row = {
        "seed": cfg.seed,
        **_scores(seq, results),
        "median_ms": float(np.median(times)),
        "peer_median_ms": float(np.median(peer_times)) if peer_times else None,
    }
    if calibrated is not None:
        cal_tracker = NeedleTracker(seq.kinematics, calibrated)
        row["calibrated"] = {
            **_scores(seq, [cal_tracker.step(f) for f in frames]),
            "void_tip_offset_mm": calibrated.void_tip_offset_mm,
        }
    return row


def run_seed_once(cfg: SimulationConfig, folder: Path, config: TrackerConfig | None = None):
    """:func:`run_seed` without the peer in a worker process (OpenCV on one thread),
    the sequence folder deleted afterwards: 150 MB of DICOM per 220-frame sequence, so
    a sweep of hundreds would fill the disk."""
    cv2.setNumThreads(1)
    try:
        return run_seed(cfg, Path(folder), with_peer=False, interleave=False, config=config)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def _scores(seq: TrackingSequence, results) -> dict:
    """Accuracy of ``results`` on ``seq``: :func:`accuracy_scores`, the mean along-needle
    error over visible frames, and the median along-needle error (mm) of the tips the
    image placed (what calibration measures)."""
    report = evaluate(seq, results)
    errors, _ = along_tip_errors(seq, results)
    return {
        **accuracy_scores(report),
        "tip_along_mean_mm": report.tip_along_mean_mm,
        "image_along_median_mm": float(np.median(errors)) if len(errors) else None,
    }


def calibrate_on(
    base: SimulationConfig,
    seeds: list[int],
    frames: int,
    folder: Path,
    config: TrackerConfig | None = None,
):
    """The void-tip calibration measured on phantom sequences of ``base`` (one per seed,
    written under ``folder``, which is deleted afterwards: 150 MB of DICOM each), tracked
    with ``config`` (the default tuning when None)."""
    try:
        sequences = []
        for seed in seeds:
            cfg = replace(base, frames=frames, seed=seed)
            sequences.append(
                TrackingSequence.open(simulate_sequence(cfg).write(folder / f"seed_{seed}"))
            )
        return calibrate_void_tip_offset(sequences, config=config)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def _f(v, fmt=".3f"):
    return "n/a" if v is None else format(v, fmt)


def _time_cells(r: dict) -> str:
    """The median, peer median and peer / navapp cells that end a table row."""
    ratio = r["peer_median_ms"] / r["median_ms"] if r["peer_median_ms"] is not None else None
    return (
        f"| {_f(r['median_ms'], '.2f')} | {_f(r['peer_median_ms'], '.2f')} "
        f"| {_f(ratio, '.1f')}{'x' if ratio is not None else ''} |"
    )


def _parse_overrides(items: list[str], cls, option: str, skip: tuple = ()) -> dict:
    """``["NAME=VALUE", ...]`` to values of the dataclass ``cls``'s fields, of the field's
    type (bool, int or float); ValueError naming ``option`` and the item when the field
    is unknown or the value does not parse."""
    defaults = cls()
    types = {
        f.name: type(getattr(defaults, f.name))
        for f in fields(cls)
        if f.name not in skip and type(getattr(defaults, f.name)) in (bool, int, float)
    }
    out = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or name not in types:
            known = ", ".join(sorted(types))
            raise ValueError(f"{option} {item!r}: expected NAME=VALUE with NAME one of {known}")
        kind = types[name]
        try:
            if kind is bool:
                if text.lower() not in ("true", "false", "1", "0"):
                    raise ValueError(text)
                value = text.lower() in ("true", "1")
            else:
                value = kind(text)
                if kind is float and not math.isfinite(value):
                    raise ValueError(text)
        except ValueError:
            raise ValueError(
                f"{option} {item!r}: {text!r} is not a valid {kind.__name__} for {name}"
            ) from None
        out[name] = value
    return out


def parse_simulation_overrides(items: list[str]) -> dict:
    """``["NAME=VALUE", ...]`` to SimulationConfig field values of the field's type;
    ValueError naming the item when the field is unknown or the value does not parse."""
    # the seed, the length and the needle's kind have their own options or name the
    # configuration itself
    return _parse_overrides(items, SimulationConfig, "--simulate", ("seed", "frames", "curved"))


def parse_tracker_overrides(items: list[str]) -> dict:
    """``["NAME=VALUE", ...]`` to TrackerConfig field values (bool, int or float fields);
    ValueError naming the item when the field is unknown or the value does not parse."""
    return _parse_overrides(items, TrackerConfig, "--tracker")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--frames", type=int, default=220, help="frames per sequence (220)")
    ap.add_argument("--only", nargs="*", default=None, help="configuration names to run")
    ap.add_argument("--no-peer", action="store_true", help="skip the cv2.HoughLines peer")
    ap.add_argument(
        "--interleave",
        action="store_true",
        help="step the peer after navapp on every frame (caches cold for both) instead of "
        "a separate pass over the same frames",
    )
    ap.add_argument(
        "--calibration-seeds",
        type=int,
        nargs="+",
        default=[1000],
        help="seeds of the phantom sequences the realistic configurations calibrate on (1000)",
    )
    ap.add_argument(
        "--calibration-frames",
        type=int,
        default=220,
        help="frames of each calibration sequence (220)",
    )
    ap.add_argument(
        "--simulate",
        nargs="+",
        default=[],
        metavar="NAME=VALUE",
        help="SimulationConfig fields changed in every configuration and its calibration "
        "phantoms (a sensitivity run), e.g. void_tip_offset_mm=0.5",
    )
    ap.add_argument(
        "--tracker",
        nargs="+",
        default=[],
        metavar="NAME=VALUE",
        help="TrackerConfig fields changed for every run, calibration included (an A/B run "
        "of a tuning), e.g. sigma_depth_scale=0",
    )
    ap.add_argument("--out", default=str(HERE / "results" / "tracker_seeds.json"))
    args = ap.parse_args(argv)
    try:
        overrides = parse_simulation_overrides(args.simulate)
        tuning = parse_tracker_overrides(args.tracker)
    except ValueError as exc:
        ap.error(str(exc))
    tracker_config = replace(TrackerConfig(), **tuning) if tuning else None
    shared = sorted(set(args.calibration_seeds) & set(args.seeds))
    if shared:
        ap.error(f"calibration seeds {shared} are also test seeds")
    cal_seeds = " ".join(str(v) for v in args.calibration_seeds)
    cv2.setNumThreads(1)
    started = time.perf_counter()
    out: dict = {
        "benchmark": "tracker_seeds",
        "command": "python benchmarks/bench_tracker_seeds.py " + " ".join(argv or sys.argv[1:]),
        "machine": machine_info(),
        "frames_per_sequence": args.frames,
        "peer_interleaved": args.interleave,
        "seeds": args.seeds,
        "calibration_seeds": args.calibration_seeds,
        "calibration_frames": args.calibration_frames,
        "simulation_overrides": overrides,
        "tracker_overrides": tuning,
        "configurations": {},
    }
    tables = []
    with tempfile.TemporaryDirectory(prefix="navapp-seeds-") as tmp:
        for name, base, rmse_max, ms_max in CONFIGURATIONS:
            if args.only and name not in args.only:
                continue
            base = replace(base, **overrides)
            with_peer = not base.curved and not args.no_peer
            calibration = calibrated = refused = None
            if base.any_realism:
                try:
                    calibration = calibrate_on(
                        base,
                        args.calibration_seeds,
                        args.calibration_frames,
                        Path(tmp) / f"{name.replace(' ', '_')}_calibration",
                        tracker_config,
                    )
                except InputError as exc:
                    refused = str(exc)
                    print(f"{name:20s} calibration refused: {exc}", file=sys.stderr)
            if calibration is not None:
                calibrated = calibration.tracker_config(tracker_config)
                print(
                    f"{name:20s} calibration on seed {cal_seeds}: offset "
                    f"{calibration.void_tip_offset_mm:+.3f} mm ({calibration.frames_used} frames)",
                    file=sys.stderr,
                    flush=True,
                )
            rows = []
            for seed in args.seeds:
                cfg = replace(base, frames=args.frames, seed=seed)
                folder = Path(tmp) / f"{name.replace(' ', '_')}_{seed}"
                r = run_seed(cfg, folder, with_peer, args.interleave, calibrated, tracker_config)
                rows.append(r)
                cal_note = (
                    f", calibrated {_f(r['calibrated']['tip_rmse_mm'])} mm" if calibrated else ""
                )
                print(
                    f"{name:20s} seed {seed}: rmse {_f(r['tip_rmse_mm'])} mm{cal_note}, "
                    f"median {_f(r['median_ms'], '.2f')} ms",
                    file=sys.stderr,
                    flush=True,
                )
            rmses = [r["tip_rmse_mm"] for r in rows if r["tip_rmse_mm"] is not None]
            mean = {
                k: float(np.mean([r[k] for r in rows if r[k] is not None]))
                if any(r[k] is not None for r in rows)
                else None
                for k in ("tip_rmse_mm", "tip_p95_mm", "tip_max_mm", "median_ms", "peer_median_ms")
            }
            mean["invisible_tracked"] = int(sum(r["invisible_tracked"] for r in rows))
            if calibrated is not None:
                cal_rows = [r["calibrated"] for r in rows]
                along_keys = ("tip_along_mean_mm", "image_along_median_mm")
                for k in ("tip_rmse_mm", "tip_p95_mm", "tip_max_mm", *along_keys):
                    vals = [c[k] for c in cal_rows if c[k] is not None]
                    mean[f"calibrated_{k}"] = float(np.mean(vals)) if vals else None
                for k in along_keys:
                    vals = [r[k] for r in rows if r[k] is not None]
                    mean[k] = float(np.mean(vals)) if vals else None
                mean["calibrated_invisible_tracked"] = int(
                    sum(c["invisible_tracked"] for c in cal_rows)
                )
            entry = {
                "seeds": rows,
                "mean": mean,
                "targets": {
                    "tip_rmse_mm_max": rmse_max,
                    "median_ms_max": ms_max,
                    "rmse_met_every_seed": bool(rmses) and max(rmses) <= rmse_max,
                    "time_met_every_seed": all(r["median_ms"] <= ms_max for r in rows),
                    "invisible_never_tracked": mean["invisible_tracked"] == 0,
                },
            }
            if refused is not None:
                entry["calibration"] = {"seeds": args.calibration_seeds, "refused": refused}
            if calibration is not None:
                cal_rmses = [r["calibrated"]["tip_rmse_mm"] for r in rows]
                entry["calibration"] = {
                    "seeds": args.calibration_seeds,
                    "frames_per_sequence": args.calibration_frames,
                    **calibration.to_dict(),
                }
                entry["targets"]["calibrated_rmse_met_every_seed"] = all(
                    v is not None and v <= rmse_max for v in cal_rmses
                )
                entry["targets"]["calibrated_invisible_never_tracked"] = (
                    mean["calibrated_invisible_tracked"] == 0
                )
            out["configurations"][name] = entry
            cal_head = cal_rule = ""
            if calibration is not None:
                cal_head = (
                    " calibrated tip RMSE mm | calibrated p95 mm "
                    "| image-placed tips, along-needle median mm, uncalibrated / calibrated |"
                )
                cal_rule = "---|---|---|"
            lines = [
                f"\n**{name}** (targets: tip RMSE <= {rmse_max} mm, median <= {ms_max} ms)\n",
                "| seed | tip RMSE mm | p95 mm | max mm | tracked/predicted/lost "
                "| invisible reported tracked | median ms/frame | peer cv2.HoughLines ms "
                "| peer / navapp |" + cal_head,
                "|---|---|---|---|---|---|---|---|---|" + cal_rule,
            ]
            for r in rows:
                c = r["status_counts"]
                cal_cells = ""
                if calibration is not None:
                    k = r["calibrated"]
                    cal_cells = (
                        f" {_f(k['tip_rmse_mm'])} | {_f(k['tip_p95_mm'])} "
                        f"| {_f(r['image_along_median_mm'], '+.3f')} / "
                        f"{_f(k['image_along_median_mm'], '+.3f')} |"
                    )
                lines.append(
                    f"| {r['seed']} | {_f(r['tip_rmse_mm'])} | {_f(r['tip_p95_mm'])} "
                    f"| {_f(r['tip_max_mm'])} | {c.get('tracked', 0)}/{c.get('predicted', 0)}/"
                    f"{c.get('lost', 0)} | {r['invisible_tracked']}/{r['invisible_frames']} "
                    + _time_cells(r)
                    + cal_cells
                )
            cal_mean = ""
            if calibration is not None:
                cal_mean = (
                    f" {_f(mean['calibrated_tip_rmse_mm'])} | {_f(mean['calibrated_tip_p95_mm'])} "
                    f"| {_f(mean['image_along_median_mm'], '+.3f')} / "
                    f"{_f(mean['calibrated_image_along_median_mm'], '+.3f')} |"
                )
            lines.append(
                f"| mean | {_f(mean['tip_rmse_mm'])} | {_f(mean['tip_p95_mm'])} "
                f"| {_f(mean['tip_max_mm'])} | | {mean['invisible_tracked']} (sum) "
                + _time_cells(mean)
                + cal_mean
            )
            t = entry["targets"]
            lines.append(
                f"\nRMSE target on every seed: {'met' if t['rmse_met_every_seed'] else 'NOT met'}; "
                f"time target on every seed: {'met' if t['time_met_every_seed'] else 'NOT met'}; "
                f"invisible frames never tracked: "
                f"{'met' if t['invisible_never_tracked'] else 'NOT met'}"
            )
            if calibration is not None:
                lo, hi = calibration.ci95_mm
                lines.append(
                    f"\nCalibrated: void-tip offset {calibration.void_tip_offset_mm:+.3f} mm "
                    f"measured on seed(s) {cal_seeds} (never a test seed; "
                    f"{calibration.frames_used} frames, spread {calibration.spread_mm:.3f} mm, "
                    f"95% interval {lo:+.3f} .. {hi:+.3f} mm; simulated: "
                    f"{base.void_tip_offset_mm:+.3f} mm); calibrated "
                    f"RMSE target on every seed: "
                    f"{'met' if t['calibrated_rmse_met_every_seed'] else 'NOT met'}; invisible "
                    f"frames never tracked: "
                    f"{'met' if t['calibrated_invisible_never_tracked'] else 'NOT met'}"
                )
            if refused is not None:
                lines.append(f"\nCalibration refused (no calibrated columns): {refused}")
            tables.append("\n".join(lines))
    runtime = time.perf_counter() - started
    out["machine"]["load_average_at_end"] = list(os.getloadavg())
    out["runtime_s"] = runtime
    print(
        f"\nTracker over seeds {args.seeds}, {args.frames} frames per sequence, 576x584 at "
        f"0.352 mm, one core ({os.cpu_count()} CPUs, load average "
        f"{out['machine']['load_average_at_start'][0]:.1f} at start, "
        f"{out['machine']['load_average_at_end'][0]:.1f} at end; runtime {runtime:.0f} s)"
    )
    for t in tables:
        print(t)
    out_path = Path(args.out)
    write_results(out_path, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
