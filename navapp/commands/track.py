"""``navapp track SEQ --out results.csv``: run the needle tracker over a sequence folder."""

from __future__ import annotations

import sys
from pathlib import Path

from navapp.commands.tracking import (
    add_tip_offset_arguments,
    check_output_path,
    robot_depth_scale_percent,
    tracker_config_from_args,
)
from navapp.errors import InputError

__all__ = ["DETAILS_HEADER", "details_csv_text", "register", "run_track"]


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "track",
        help="track the needle in a sequence folder and write results.csv",
        description=(
            "Run navapp's needle tracker (kinematic prior, ROI, adaptive segmentation, "
            "bounded Hough, tip by insertion depth fused with the image, gated Kalman "
            "filter) over every frame of a navapp-sequence/1 folder, in InstanceNumber "
            "order, and write one results.csv row per frame."
        ),
    )
    p.add_argument("sequence", metavar="SEQ", help="sequence folder (frames/, kinematics.json)")
    p.add_argument(
        "--out", required=True, metavar="CSV", help="results file to write (results.csv)"
    )
    p.add_argument(
        "--details",
        metavar="CSV",
        help=(
            "also write, per frame, what results.csv has no column for: which evidence "
            "placed the tip (kinematics, image, fused), the robot's depth and the tip's "
            "1-sigma uncertainty along and across the needle (mm)"
        ),
    )
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")
    add_tip_offset_arguments(p)
    p.set_defaults(func=run_track)


#: The header of ``navapp track --details``.
DETAILS_HEADER = (
    "instance,status,tip_source,insertion_depth_mm,tip_sigma_along_mm,tip_sigma_lateral_mm"
)


def details_csv_text(results) -> str:
    """``--details`` rows of TrackResults: one per frame, sigmas empty when lost."""

    def num(v) -> str:
        return "" if v is None else repr(float(v))

    lines = [DETAILS_HEADER]
    for r in results:
        lines.append(
            f"{r.instance},{r.status.value},{r.tip_source.value},{num(r.insertion_depth_mm)},"
            f"{num(r.tip_sigma_along_mm)},{num(r.tip_sigma_lateral_mm)}"
        )
    return "\n".join(lines) + "\n"


def run_track(args) -> int:
    from navapp.sequence import TrackingSequence, write_results, write_text_atomically
    from navapp.tracking.tracker import track_sequence

    out = Path(args.out)
    check_output_path(out, "results.csv", args.sequence)
    details = Path(args.details) if args.details else None
    if details is not None:
        check_output_path(details, "details CSV", args.sequence)
        if details.resolve() == out.resolve():
            raise InputError(f"{details}: --details and --out name the same file")
    config = tracker_config_from_args(args)
    sequence = TrackingSequence.open(args.sequence)
    results = track_sequence(sequence, config)
    # replaced only once complete: a failure above or here leaves an old results.csv as it was
    write_results(out, [r.to_row() for r in results])
    if details is not None:
        write_text_atomically(details, details_csv_text(results), "details CSV")
    if not args.quiet:
        counts: dict[str, int] = {}
        for r in results:
            counts[r.status.value] = counts.get(r.status.value, 0) + 1
        times = sorted(r.time_ms for r in results)
        median = times[len(times) // 2] if times else 0.0
        summary = ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
        offset = "" if config is None else f"; void-tip offset {config.void_tip_offset_mm:+.3f} mm"
        scale = robot_depth_scale_percent(config)
        if scale is not None:
            offset += f", robot depth scale {scale}"
        print(
            f"tracked {len(results)} frames of {sequence.folder} ({summary}); "
            f"median {median:.2f} ms per frame{offset}; wrote {out}"
            + (f" and {details}" if details is not None else ""),
            file=sys.stdout,
        )
    return 0
