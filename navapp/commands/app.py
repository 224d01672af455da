"""``navapp gui [--demo]`` and the bare ``navapp`` / ``navapp --demo``: the desktop application."""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["register", "run_from_args"]


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "gui",
        help="open the navigation window (the default when no command is given)",
        description=(
            "Open the navigation window. With --demo: load the demo volume, start the virtual "
            "robot and the simulated scanner on loopback, connect, and place a sample plan. "
            "With no display, the demo is rendered to PNG files instead and the command exits."
        ),
    )
    parser.add_argument("volume", nargs="?", help="DICOM folder or NRRD/NIfTI file to open")
    parser.add_argument(
        "--demo", action="store_true", default=argparse.SUPPRESS, help="run the demo workflow"
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="folder for the demo's PNG files when there is no display (default: the cache folder)",
    )
    parser.add_argument(
        "--screenshot",
        type=Path,
        default=None,
        help="save the window as this PNG once the demo (or the load) is done, then exit",
    )
    parser.add_argument(
        "--size",
        type=int,
        nargs=2,
        metavar=("WIDTH", "HEIGHT"),
        default=None,
        help="window size in pixels",
    )
    parser.set_defaults(func=run_from_args)


def run_from_args(args: argparse.Namespace) -> int:
    """Run the app from parsed arguments (``navapp``, ``navapp --demo``, ``navapp gui ...``)."""
    from navapp.ui.app import run_gui

    return run_gui(
        demo=bool(getattr(args, "demo", False)),
        out_dir=getattr(args, "out", None),
        volume_path=getattr(args, "volume", None),
        screenshot=getattr(args, "screenshot", None),
        size=tuple(args.size) if getattr(args, "size", None) else None,
    )
