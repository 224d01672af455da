"""A/B timing of the tracker between two source trees (for one change at a time).

    python benchmarks/ab_tracker.py OLD_TREE [NEW_TREE] [--config thesis-straight]
                                    [--rounds 3] [--reps 3]

Each tree is a checkout of navapp (``git worktree add /tmp/old HEAD~1``); NEW_TREE
defaults to this repository. The trees take turns, ``--rounds`` times each, in fresh
interpreters on the same simulated sequence (written once to a temporary folder): a
load change on this shared machine then hits both alike. Every turn tracks the whole
sequence ``--reps`` times and keeps the smallest median ms per frame; the tip RMSE is
printed too, so a speed change that moves the accuracy shows. Configurations:
thesis-straight, thesis-curved, realistic-straight, realistic-curved (seed 0, or
``--seed``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

#: Runs in the tree under test: track the sequence, print one JSON line.
_CHILD = r"""
import json, sys
import cv2, numpy as np
cv2.setNumThreads(1)
from navapp.sequence import TrackingSequence
from navapp.tracking import NeedleTracker
from navapp.tracking.evaluation import evaluate
seq = TrackingSequence.open(sys.argv[1])
frames = list(seq.frames())
best, results = None, None
for _ in range(int(sys.argv[2])):
    tracker = NeedleTracker(seq.kinematics)
    results = [tracker.step(f) for f in frames]
    median = float(np.median([r.time_ms for r in results]))
    best = median if best is None else min(best, median)
import navapp
print(json.dumps({"median_ms": best, "rmse_mm": evaluate(seq, results).tip_rmse_mm,
                  "navapp": navapp.__file__}))
"""


def _simulate(config: str, seed: int, folder: Path, frames: int) -> None:
    sys.path.insert(0, str(ROOT))
    from dataclasses import replace

    from navapp.tracking.simulator import SimulationConfig, simulate_sequence

    kind, shape = config.split("-")
    cfg = SimulationConfig.realistic() if kind == "realistic" else SimulationConfig()
    cfg = replace(cfg, curved=shape == "curved", seed=seed, frames=frames)
    simulate_sequence(cfg).write(folder)


def _run(tree: Path, folder: Path, reps: int) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    # ``python -c`` puts the working directory first on sys.path: run in the tree
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, str(folder), str(reps)],
        cwd=tree,
        env=env,
        check=True,
        capture_output=True,
        text=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old", type=Path, help="the source tree to compare against")
    ap.add_argument("new", type=Path, nargs="?", default=ROOT, help="default: this tree")
    ap.add_argument(
        "--config",
        default="thesis-straight",
        choices=["thesis-straight", "thesis-curved", "realistic-straight", "realistic-curved"],
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frames", type=int, default=220, help="frames in the sequence (220)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--reps", type=int, default=3)
    args = ap.parse_args(argv)
    for tree in (args.old, args.new):
        if not (tree / "navapp" / "tracking" / "tracker.py").is_file():
            print(f"ab_tracker: {tree} is not a navapp source tree", file=sys.stderr)
            return 2
    with tempfile.TemporaryDirectory(prefix="navapp-ab-") as tmp:
        folder = Path(tmp) / "seq"
        _simulate(args.config, args.seed, folder, args.frames)
        rows = {"old": [], "new": []}
        for _ in range(args.rounds):
            for name, tree in (("old", args.old), ("new", args.new)):
                r = _run(tree.resolve(), folder, args.reps)
                rows[name].append(r)
                print(
                    f"{name}: {r['median_ms']:.3f} ms, RMSE {r['rmse_mm']:.3f} mm ({r['navapp']})",
                    flush=True,
                )
    old = min(r["median_ms"] for r in rows["old"])
    new = min(r["median_ms"] for r in rows["new"])
    print(
        f"{args.config} seed {args.seed}: old {old:.3f} ms, new {new:.3f} ms "
        f"({100.0 * (new - old) / old:+.1f} %); RMSE old {rows['old'][-1]['rmse_mm']:.3f}, "
        f"new {rows['new'][-1]['rmse_mm']:.3f} mm"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
