"""Run every ``benchmarks/bench_*.py`` in turn (``./dev.sh bench``); extra arguments are passed on.

Each benchmark prints a markdown table (medians and ratios against a named peer
measured in the same run) and writes ``benchmarks/results/<name>.json``.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path


def main(argv: list[str]) -> int:
    here = Path(__file__).resolve().parent
    only = [a for a in argv if not a.startswith("-")]
    flags = [a for a in argv if a.startswith("-")]
    failures = 0
    for script in sorted(here.glob("bench_*.py")):
        if only and script.stem.removeprefix("bench_") not in only:
            continue
        print(f"\n## {script.stem}\n", flush=True)
        rc = subprocess.call([sys.executable, str(script), *flags], cwd=here.parent)
        if rc:
            print(f"{script.name} exited with {rc}", file=sys.stderr)
            failures += 1
    return 1 if failures else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
