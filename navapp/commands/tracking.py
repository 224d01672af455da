"""``navapp simulate`` and ``navapp evaluate``: simulated insertions and their scoring."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from navapp.errors import InputError

__all__ = ["register"]


def register(subparsers) -> None:
    _register_simulate(subparsers)
    _register_evaluate(subparsers)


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
    if out.exists() and (out / "frames").exists() and any((out / "frames").iterdir()):
        raise InputError(f"{out}: already holds a sequence (frames/ is not empty)")
    cfg = simulation_config_from_args(args)
    seq = simulate_sequence(cfg)
    seq.write(out)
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
    p.set_defaults(func=run_evaluate)


def run_evaluate(args) -> int:
    from navapp.sequence import TrackingSequence, read_results
    from navapp.tracking import evaluation

    seq = TrackingSequence.open(args.sequence)
    if seq.truth is None:
        raise InputError(f"{seq.folder}: no truth.json, nothing to evaluate against")
    if args.results:
        results = read_results(args.results)
    else:
        results = evaluation.run_tracker(seq)
    report = evaluation.evaluate(seq, results)
    print(evaluation.format_report(report))
    if args.json:
        Path(args.json).write_text(json.dumps(report.to_dict(), indent=2) + "\n")
    if args.plots:
        written = evaluation.write_plots(report, args.plots)
        if not args.results:
            written += evaluation.write_overlays(seq, results, args.plots)
        print(f"wrote {len(written)} figures to {args.plots}", file=sys.stdout)
    return 0
