"""``navapp series``: what a DICOM folder holds, before loading it.

    navapp series FOLDER [--json]

Lists every image series under FOLDER (headers only, no pixels are read), the default
choice first (what ``load_volume``, ``navapp render`` and the app load when no series is
named; ``--series-uid`` picks another), and counts the files that were skipped: not DICOM, DICOM without an image (DICOMDIR,
reports), or unreadable (with the reason).
"""

from __future__ import annotations

import argparse
import json
import warnings
from dataclasses import asdict

from navapp.errors import InputError

#: Unreadable files listed by name (the rest are counted).
MAX_UNREADABLE_LISTED = 10


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "series",
        help="list the DICOM series in a folder (headers only)",
        description=(
            "List the image series in a DICOM folder, default choice first, and the files "
            "that were skipped. Reads headers only."
        ),
    )
    parser.add_argument("folder", metavar="FOLDER", help="folder searched recursively")
    parser.add_argument(
        "--json", action="store_true", help="print the scan as JSON (one object) instead"
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from navapp.imaging import scan_dicom_folder

    with warnings.catch_warnings():
        # pydicom warns about every odd file it meets; the scan reports unreadable ones
        warnings.simplefilter("ignore", UserWarning)
        scan = scan_dicom_folder(args.folder)
    if args.json:
        doc = asdict(scan)
        for series in doc["series"]:
            series["files"] = list(series["files"])
        print(json.dumps(doc, indent=2))
        return 0
    if not scan.series:
        skipped = _skipped_summary(scan)
        raise InputError(
            f"{scan.folder}: no DICOM image series found" + (f" ({skipped})" if skipped else "")
        )
    print(format_series_table(scan.series))
    skipped = _skipped_summary(scan)
    if skipped:
        print(f"skipped: {skipped}")
    for path, reason in scan.unreadable_files[:MAX_UNREADABLE_LISTED]:
        print(f"  unreadable: {path}: {reason}")
    more = len(scan.unreadable_files) - MAX_UNREADABLE_LISTED
    if more > 0:
        print(f"  ... and {more} more unreadable files")
    return 0


def format_series_table(series) -> str:
    """A plain-text table of :class:`navapp.imaging.SeriesInfo` rows, default first."""
    header = ("", "number", "modality", "description", "frames", "size", "files", "MB", "uid")
    rows = [header]
    for i, s in enumerate(series):
        rows.append(
            (
                "*" if i == 0 else "",
                "" if s.series_number is None else str(s.series_number),
                s.modality,
                s.description or "-",
                str(s.number_of_frames),
                f"{s.columns}x{s.rows}",
                str(s.number_of_files),
                f"{s.size_bytes / 1e6:.1f}",
                s.uid,
            )
        )
    widths = [max(len(r[c]) for r in rows) for c in range(len(header))]
    lines = [
        "  ".join(cell.ljust(w) for cell, w in zip(r, widths, strict=True)).rstrip() for r in rows
    ]
    return "\n".join(lines) + "\n(* = loaded by default; pick another with --series-uid UID)"


def _skipped_summary(scan) -> str:
    parts = []
    if scan.non_dicom_files:
        parts.append(f"{len(scan.non_dicom_files)} not DICOM")
    if scan.non_image_files:
        parts.append(f"{len(scan.non_image_files)} DICOM without an image")
    if scan.unreadable_files:
        parts.append(f"{len(scan.unreadable_files)} unreadable")
    return ", ".join(parts)
