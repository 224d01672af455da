"""The ``navapp`` command line: the composition root.

Each sub-command lives in a module of :mod:`navapp.commands` that defines
``register(subparsers)``; the parser it adds sets ``func`` to a callable taking
the parsed arguments and returning an exit code. Bad input raised as
:class:`navapp.errors.InputError` becomes one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

from navapp import __version__
from navapp.errors import InputError

#: Modules that contribute sub-commands, in the order ``--help`` lists them.
COMMAND_MODULES = (
    "navapp.commands.tracking",
    "navapp.commands.track",
    "navapp.commands.render",
    "navapp.commands.series",
    "navapp.commands.links",
    "navapp.commands.app",
)

EXIT_BAD_INPUT = 2


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="navapp",
        description="Navigation for MRI-guided robotic needle insertion.",
    )
    parser.add_argument("--version", action="version", version=f"navapp {__version__}")
    parser.add_argument(
        "--demo",
        action="store_true",
        help="run the demo: built-in demo data with the simulated robot and scanner",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
            continue
        module.register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    func = getattr(args, "func", None)
    if func is None:
        from navapp.commands import app

        func = app.run_from_args
    try:
        return int(func(args) or 0)
    except InputError as exc:
        print(f"navapp: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("navapp: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader of our output went away (``navapp evaluate SEQ | head``): stop
        # quietly, and keep Python from failing again when it flushes stdout at exit
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    raise SystemExit(main())
