"""``navapp render``: the four views of a volume in one PNG, rendered offscreen.

    navapp render VOLUME --out shot.png [--point R A S] [--target R A S --entry R A S]
                  [--size W H] [--window W --level L]

VOLUME is a DICOM folder, a NRRD or NIfTI file (anything ``load_volume`` reads), or
``demo`` for the built-in demo phantom. Points are RAS mm, as 3D Slicer shows them.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from navapp.errors import InputError

DEFAULT_SIZE = (1024, 1024)
#: Exit code when this machine cannot render offscreen (libOSMesa missing).
EXIT_RENDERING_UNAVAILABLE = 3


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "render",
        help="render axial, coronal, sagittal and 3D views of a volume to a PNG (offscreen)",
        description=(
            "Render the four views (axial, 3D, sagittal, coronal, as 3D Slicer's Four-Up "
            "layout) of a volume to one PNG, without a display. Points are RAS mm."
        ),
    )
    parser.add_argument(
        "volume", metavar="VOLUME", help="DICOM folder, .nrrd/.nhdr or .nii/.nii.gz, or 'demo'"
    )
    parser.add_argument("--out", required=True, type=Path, help="PNG file to write")
    parser.add_argument(
        "--point",
        nargs=3,
        type=float,
        metavar=("R", "A", "S"),
        help="RAS point the slices pass through (default: the target, else the volume centre)",
    )
    parser.add_argument("--target", nargs=3, type=float, metavar=("R", "A", "S"), help="target")
    parser.add_argument("--entry", nargs=3, type=float, metavar=("R", "A", "S"), help="entry")
    parser.add_argument(
        "--size",
        nargs=2,
        type=int,
        metavar=("W", "H"),
        default=DEFAULT_SIZE,
        help=f"size of the whole image in pixels (default {DEFAULT_SIZE[0]} {DEFAULT_SIZE[1]})",
    )
    parser.add_argument("--window", type=float, help="display window (default from the data)")
    parser.add_argument("--level", type=float, help="display level (default from the data)")
    parser.add_argument("--series-uid", help="DICOM SeriesInstanceUID to load from a folder")
    parser.set_defaults(func=run)


def _load(volume_arg: str, series_uid: str | None):
    if volume_arg == "demo":
        from navapp.imaging.phantom import load_demo_volume

        return load_demo_volume()
    path = Path(volume_arg)
    if not path.exists():
        raise InputError(
            f"{path}: no such file or folder (give a DICOM folder, NRRD, NIfTI or 'demo')"
        )
    from navapp.imaging import load_volume

    return load_volume(path, series_uid=series_uid)


def run(args: argparse.Namespace) -> int:
    width, height = args.size
    if width < 16 or height < 16 or width > 8192 or height > 8192:
        raise InputError(f"--size {width} {height}: each side must be 16 to 8192 pixels")
    if (args.window is None) != (args.level is None):
        raise InputError("--window and --level go together")
    if args.window is not None and not args.window > 0:
        raise InputError(f"--window {args.window}: must be > 0")
    out = Path(args.out)
    if out.suffix.lower() != ".png":
        raise InputError(f"--out {out}: the output must be a .png file")

    volume = _load(args.volume, args.series_uid)

    from navapp.scene import RenderingUnavailable, Scene

    try:
        with Scene(view_size=(width // 2, height // 2)) as scene:
            scene.set_volume(volume)
            if args.window is not None:
                scene.set_window_level(args.window, args.level)
            scene.set_plan(target_ras=args.target, entry_ras=args.entry)
            point = args.point if args.point is not None else args.target
            if point is not None:
                scene.set_slice_point(point)
            written = scene.save_png(out, size=(width, height))
    except RenderingUnavailable as exc:
        print(f"navapp: error: {exc}", file=sys.stderr)
        return EXIT_RENDERING_UNAVAILABLE
    except OSError as exc:
        raise InputError(f"--out {out}: cannot write the image ({exc})") from exc
    print(f"wrote {written} ({width}x{height})")
    return 0
