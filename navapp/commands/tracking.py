"""``navapp simulate``, ``navapp evaluate`` and ``navapp calibrate``: simulated insertions,
their scoring, and the void-tip calibration on phantom runs.

:func:`add_tip_offset_arguments` and :func:`tracker_config_from_args` give every command
that runs the tracker (``track``, ``evaluate``) the same ``--tip-offset MM`` and
``--calibration FILE`` options.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from navapp.errors import InputError

__all__ = [
    "add_tip_offset_arguments",
    "check_output_path",
    "register",
    "tracker_config_from_args",
]


def register(subparsers) -> None:
    _register_simulate(subparsers)
    _register_evaluate(subparsers)
    _register_calibrate(subparsers)


# ------------------------------------------------------------------- tip offset
def add_tip_offset_arguments(parser) -> None:
    """``--tip-offset MM`` and ``--calibration FILE`` (one of them) on ``parser``."""
    g = parser.add_argument_group("void-tip calibration (see navapp calibrate)")
    g.add_argument(
        "--tip-offset",
        metavar="MM",
        default=None,
        help="the void ends MM past (>0) or short of (<0) the real tip; the tracker "
        "corrects its image end by it (default 0: uncalibrated)",
    )
    g.add_argument(
        "--calibration",
        metavar="FILE",
        default=None,
        help="read the offset (and the robot's depth scale, when measured) from a JSON "
        "file written by navapp calibrate --json",
    )


def tracker_config_from_args(args):
    """The ``TrackerConfig`` of ``--tip-offset`` / ``--calibration``, or None for the
    default tuning. Raises InputError for a bad value, file, or both options at once."""
    from navapp.tracking.calibration import parse_tip_offset, read_calibration_file
    from navapp.tracking.tracker import TrackerConfig

    text, path = getattr(args, "tip_offset", None), getattr(args, "calibration", None)
    if text is not None and path is not None:
        raise InputError("--tip-offset and --calibration both give the offset: use one")
    if text is None and path is None:
        return None
    if text is not None:
        # a typed offset comes without its error: the intervals keep the default's
        return TrackerConfig(void_tip_offset_mm=parse_tip_offset(text))
    return read_calibration_file(path).tracker_config()


def robot_depth_scale_percent(config) -> str | None:
    """The config's robot depth scale error as ``"+1.94 %"``, or None when there is none
    to show (0, or less than rounds to +-0.00 %)."""
    if config is None or abs(config.robot_depth_scale_error) < 5e-5:
        return None
    return f"{100.0 * config.robot_depth_scale_error:+.2f} %"


# ------------------------------------------------------------------- outputs
def check_output_path(out: Path, what: str, sequence_folder: str | Path | None = None) -> None:
    """Refuse, before any work, an output path that cannot be written or that is an
    input of the sequence (its kinematics.json, truth.json or a file in frames/)."""
    if out.exists() and out.is_dir():
        raise InputError(f"{out}: is a folder; give the {what} file to write")
    _check_can_create(out, what, out.absolute().parent)
    if out.exists() and not os.access(out, os.W_OK):
        raise InputError(f"{out}: cannot write the {what}: the file is read-only")
    if sequence_folder is not None:
        folder = Path(sequence_folder).resolve()
        target = out.resolve()
        inputs = {folder / "kinematics.json", folder / "truth.json", folder / "frames"}
        if target in inputs or (folder / "frames") in target.parents:
            raise InputError(
                f"{out}: is an input of the sequence {sequence_folder}; "
                f"choose another file for the {what}"
            )


def _check_can_create(out: Path, what: str, folder: Path) -> None:
    """Refuse ``out`` when the nearest existing one of ``folder`` and its parents, where
    ``out`` would be created, is not a writable folder."""
    existing = next((p for p in (folder, *folder.parents) if p.exists()), None)
    if existing is not None and not existing.is_dir():
        raise InputError(f"{out}: cannot write the {what}: {existing} is not a folder")
    if existing is not None and not os.access(existing, os.W_OK | os.X_OK):
        raise InputError(f"{out}: cannot write the {what}: {existing} is not writable")


# ------------------------------------------------------------------- simulate
def _register_simulate(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="write a simulated needle insertion (thesis protocol, optional MR realism)",
        description=(
            "Write a navapp-sequence/1 folder: the thesis' Figure 3.6 protocol by default "
            "(black needle, Gaussian blur sigma 4/3 px, composited over a real MR slice; "
            "220 frames, +1 px per frame, 1.41 mm needle). Realism options are off unless "
            "given; --realistic turns them all on."
        ),
    )
    p.add_argument("out_dir", metavar="OUT_DIR", help="sequence folder to write")
    p.add_argument("--curved", action="store_true", help="constant-radius arc needle")
    p.add_argument("--frames", type=int, default=220, help="number of frames (220)")
    p.add_argument("--seed", type=int, default=0, help="random seed (0)")
    p.add_argument("--spacing", type=float, default=0.352, help="pixel spacing mm (0.352)")
    p.add_argument(
        "--size",
        type=int,
        nargs=2,
        default=(576, 584),
        metavar=("COLUMNS", "ROWS"),
        help="frame size, columns then rows (576 584)",
    )
    p.add_argument("--radius", type=float, default=200.0, help="curved needle radius mm (200)")
    p.add_argument(
        "--entry",
        type=float,
        nargs=2,
        default=(120.0, 110.0),
        metavar=("COLUMN", "ROW"),
        help="real insertion point in pixels (120 110)",
    )
    p.add_argument(
        "--angle",
        type=float,
        default=40.0,
        metavar="DEG",
        help="insertion angle from the +column axis toward +row (40)",
    )
    p.add_argument(
        "--compositing",
        choices=("replace", "min"),
        default="replace",
        help="how the blurred needle joins the base (replace: ImageJ transparent-white copy)",
    )
    g = p.add_argument_group("realism (each off by default)")
    g.add_argument("--realistic", action="store_true", help="turn every realism option on")
    g.add_argument("--artifact", action="store_true", help="wide signal void with a bright rim")
    g.add_argument("--gaps", action="store_true", help="gaps along the shaft")
    g.add_argument(
        "--tip-offset",
        type=float,
        default=None,
        metavar="MM",
        help="the void ends MM past (>0) or short of (<0) the real tip",
    )
    g.add_argument(
        "--noise",
        type=float,
        default=None,
        metavar="FRACTION",
        help="Rician noise sigma as a fraction of the median tissue signal (e.g. 0.08)",
    )
    g.add_argument("--twelve-bit", action="store_true", help="12-bit values, arbitrary rescale")
    g.add_argument(
        "--oblique", type=float, default=None, metavar="DEG", help="tilt the plane by DEG"
    )
    g.add_argument(
        "--kinematic-errors",
        action="store_true",
        help="robot entry, direction, radius and depth are wrong",
    )
    g.add_argument("--distractors", action="store_true", help="dark structures near the path")
    g.add_argument(
        "--invisible",
        type=float,
        default=None,
        metavar="FRACTION",
        help="fraction of frames without a visible needle (e.g. 0.06)",
    )
    p.set_defaults(func=run_simulate)


def simulation_config_from_args(args) -> object:
    from navapp.tracking.simulator import SimulationConfig

    base = dict(
        curved=args.curved,
        frames=args.frames,
        seed=args.seed,
        pixel_spacing_mm=args.spacing,
        columns=args.size[0],
        rows=args.size[1],
        radius_mm=args.radius,
        entry_pixel=tuple(args.entry),
        insertion_angle_deg=args.angle,
        compositing=args.compositing,
    )
    if args.realistic:
        cfg = SimulationConfig.realistic(**base)
        values = {}
    else:
        cfg = SimulationConfig(**base)
        values = dict(
            artifact=args.artifact,
            gaps=args.gaps,
            twelve_bit=args.twelve_bit,
            kinematic_errors=args.kinematic_errors,
            distractors=args.distractors,
        )
    if args.tip_offset is not None:
        values["void_tip_offset_mm"] = args.tip_offset
    if args.noise is not None:
        values["noise_fraction"] = args.noise
    if args.oblique is not None:
        values["oblique_deg"] = args.oblique
    if args.invisible is not None:
        values["invisible_fraction"] = args.invisible
    from dataclasses import replace

    return replace(cfg, **values) if values else cfg


def run_simulate(args) -> int:
    from navapp.tracking.simulator import simulate_sequence

    out = Path(args.out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: is a file; OUT_DIR names the sequence folder to write")
    if out.exists() and (out / "frames").exists() and any((out / "frames").iterdir()):
        raise InputError(f"{out}: already holds a sequence (frames/ is not empty)")
    _check_can_create(out, "sequence", out.absolute())
    cfg = simulation_config_from_args(args)
    seq = simulate_sequence(cfg)
    try:
        seq.write(out)
    except OSError as exc:
        raise InputError(
            f"{exc.filename or out}: cannot write the sequence ({exc.strerror or exc})"
        ) from None
    kind = "curved" if cfg.curved else "straight"
    extra = " with realism" if cfg.any_realism else " (thesis protocol)"
    print(
        f"wrote {len(seq.frames)} {kind} frames{extra} to {out} "
        f"({cfg.columns}x{cfg.rows}, {cfg.pixel_spacing_mm} mm, "
        f"{len(seq.invisible)} without a visible needle)"
    )
    return 0


# ------------------------------------------------------------------- evaluate
def _register_evaluate(subparsers) -> None:
    p = subparsers.add_parser(
        "evaluate",
        help="score the tracker on a sequence with truth.json",
        description=(
            "Run the tracker on SEQ (or read --results) and report tip RMSE, 95th "
            "percentile and maximum error over visible frames, model-parameter errors for "
            "detection and filter, counts per status, invisible frames reported tracked, "
            "and the median time per frame."
        ),
    )
    p.add_argument("sequence", metavar="SEQ", help="sequence folder with truth.json")
    p.add_argument("--results", help="score this results.csv instead of running the tracker")
    p.add_argument("--plots", metavar="DIR", help="write PNG figures (thesis Figs 3.9-3.19)")
    p.add_argument("--json", metavar="OUT", help="write the report as JSON")
    add_tip_offset_arguments(p)
    p.set_defaults(func=run_evaluate)


def _check_plots_folder(folder: Path, sequence_folder: str) -> None:
    if folder.exists() and not folder.is_dir():
        raise InputError(f"{folder}: is a file; --plots names the folder to write figures to")
    check_output_path(folder / "figure.png", "figures", sequence_folder)


def _check_truth_covers(seq) -> None:
    """Every frame has a truth.json entry: a score over a silent subset would mislead."""
    truth = seq.truth.by_instance()
    missing = [(inst, path) for inst, path in seq.frame_files if inst not in truth]
    if missing:
        shown = ", ".join(f"{inst} ({path.name})" for inst, path in missing[:5])
        more = f" and {len(missing) - 5} more" if len(missing) > 5 else ""
        raise InputError(
            f"{seq.folder / 'truth.json'}: field 'frames' has no entry for frame instance "
            f"{shown}{more}"
        )


def run_evaluate(args) -> int:
    from navapp.sequence import TrackingSequence, read_results, write_text_atomically
    from navapp.tracking import evaluation

    config = tracker_config_from_args(args)
    if config is not None and args.results:
        raise InputError(
            "--tip-offset/--calibration set the tracker's offset; with --results nothing "
            "is tracked (pass the offset to navapp track instead)"
        )
    if args.json:
        check_output_path(Path(args.json), "report JSON", args.sequence)
    if args.plots:
        _check_plots_folder(Path(args.plots), args.sequence)
    seq = TrackingSequence.open(args.sequence)
    if seq.truth is None:
        raise InputError(f"{seq.folder}: no truth.json, nothing to evaluate against")
    _check_truth_covers(seq)
    if args.results:
        results = read_results(args.results)
        instances = set(seq.instances)
        for row in results:
            if row.instance not in instances:
                raise InputError(
                    f"{args.results}: instance {row.instance} is not a frame of {seq.folder}"
                )
    else:
        results = evaluation.run_tracker(seq, config)
    report = evaluation.evaluate(seq, results)
    if config is not None:
        print(f"tracker void-tip offset: {config.void_tip_offset_mm:+.3f} mm")
        scale = robot_depth_scale_percent(config)
        if scale is not None:
            print(f"tracker robot depth scale error: {scale} (divided out)")
    print(evaluation.format_report(report))
    if args.json:
        data = report.to_dict()
        if not args.results:
            data["void_tip_offset_mm"] = 0.0 if config is None else config.void_tip_offset_mm
            data["robot_depth_scale_error"] = (
                0.0 if config is None else config.robot_depth_scale_error
            )
        write_text_atomically(args.json, json.dumps(data, indent=2) + "\n", "report JSON")
    if args.plots:
        try:
            written = evaluation.write_plots(report, args.plots)
            if not args.results:
                written += evaluation.write_overlays(seq, results, args.plots)
        except OSError as exc:
            raise InputError(
                f"{exc.filename or args.plots}: cannot write the figures ({exc.strerror or exc})"
            ) from None
        print(f"wrote {len(written)} figures to {args.plots}", file=sys.stdout)
    return 0


# ------------------------------------------------------------------- calibrate
def _register_calibrate(subparsers) -> None:
    p = subparsers.add_parser(
        "calibrate",
        help="measure where the needle's signal void ends relative to its tip (phantom runs)",
        description=(
            "Track phantom sequences with truth.json uncalibrated and measure the "
            "void-tip offset: the median signed error along the needle of the tips the "
            "image placed (tracked frames whose tip source is image or fused, needle "
            "visible; > 0: the void ends past the real tip). Prints the offset, its "
            "spread and the frames used, then tracks once more with it and prints the "
            "remaining bias. First it measures the robot's depth scale error from the "
            "kinematics against the truth (no tracking needed) and takes it out of the "
            "runs the offset is measured on. Give both to navapp track / evaluate with "
            "--calibration FILE (--tip-offset MM carries the offset alone)."
        ),
    )
    p.add_argument(
        "sequences", metavar="SEQ", nargs="+", help="phantom sequence folders with truth.json"
    )
    p.add_argument("--json", metavar="OUT", help="write the calibration as JSON")
    p.add_argument(
        "--min-frames",
        type=int,
        default=20,
        metavar="N",
        help="refuse when fewer frames qualify over all sequences (20)",
    )
    p.add_argument(
        "--no-verify",
        action="store_true",
        help="skip the second tracking run with the offset (no remaining bias printed)",
    )
    p.add_argument(
        "--no-depth-scale",
        action="store_true",
        help="do not measure the robot's depth scale error: keep its depth as reported",
    )
    p.set_defaults(func=run_calibrate)


def run_calibrate(args) -> int:
    from navapp.sequence import TrackingSequence
    from navapp.tracking.calibration import (
        calibrate_void_tip_offset,
        format_calibration,
        write_calibration,
    )

    if args.json:
        check_output_path(Path(args.json), "calibration JSON")
    sequences = [TrackingSequence.open(folder) for folder in args.sequences]
    calibration = calibrate_void_tip_offset(
        sequences,
        min_frames=args.min_frames,
        verify=not args.no_verify,
        depth_scale=not args.no_depth_scale,
    )
    print(format_calibration(calibration))
    if args.json:
        write_calibration(args.json, calibration)
        print(f"wrote {args.json}; use it with --calibration {args.json}")
    elif calibration.depth_scale is not None:
        print(
            f"use it with --tip-offset {calibration.void_tip_offset_mm:.3f} for the offset "
            "alone; write it with --json and use --calibration FILE to keep the robot's "
            "depth scale too"
        )
    else:
        print(f"use it with --tip-offset {calibration.void_tip_offset_mm:.3f}")
    return 0
