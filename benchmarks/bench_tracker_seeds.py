"""Tracker robustness over simulation seeds: four configurations x seeds 0-4.

Configurations (576x584 frames at 0.352 mm, 220 frames, :mod:`navapp.tracking.simulator`):
thesis protocol straight and curved, and every realism option on
(``SimulationConfig.realistic()``) straight and curved. For every seed the sequence is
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

Usage: ``python benchmarks/bench_tracker_seeds.py [--seeds 0 1 2 3 4] [--frames N]``;
prints a markdown table per configuration with the mean over seeds and the targets,
writes ``benchmarks/results/tracker_seeds.json``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402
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

from navapp.sequence import TrackingSequence  # noqa: E402
from navapp.tracking import NeedleTracker  # noqa: E402
from navapp.tracking.evaluation import evaluate  # noqa: E402
from navapp.tracking.simulator import SimulationConfig, simulate_sequence  # noqa: E402

#: (name, config, RMSE target mm, median time target ms) per configuration: the
#: sequences and targets of bench_tracking.py.
CONFIGURATIONS = tuple((name, cfg, *TARGETS[name]) for name, cfg in SEQUENCES)


def run_seed(cfg: SimulationConfig, folder: Path, with_peer: bool, interleave: bool) -> dict:
    """Simulate, write, read back, track (then the peer, or interleaved); the scores."""
    seq = TrackingSequence.open(simulate_sequence(cfg).write(folder))
    frames = list(seq.frames())
    tracker = (NeedleTracker(seq.kinematics), 1)
    peer = (OpenCVWholeFrame(seq.kinematics), 1) if with_peer else None
    if peer is not None and interleave:
        (results, times, _), (_, peer_times, _) = run_interleaved([tracker, peer], frames)
    else:
        [(results, times, _)] = run_interleaved([tracker], frames)
        peer_times = run_interleaved([peer], frames)[0][1] if peer is not None else []
    return {
        "seed": cfg.seed,
        **accuracy_scores(evaluate(seq, results)),
        "median_ms": float(np.median(times)),
        "peer_median_ms": float(np.median(peer_times)) if peer_times else None,
    }


def _f(v, fmt=".3f"):
    return "n/a" if v is None else format(v, fmt)


def _time_cells(r: dict) -> str:
    """The median, peer median and peer / navapp cells that end a table row."""
    ratio = r["peer_median_ms"] / r["median_ms"] if r["peer_median_ms"] is not None else None
    return (
        f"| {_f(r['median_ms'], '.2f')} | {_f(r['peer_median_ms'], '.2f')} "
        f"| {_f(ratio, '.1f')}{'x' if ratio is not None else ''} |"
    )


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
    ap.add_argument("--out", default=str(HERE / "results" / "tracker_seeds.json"))
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    started = time.perf_counter()
    out: dict = {
        "benchmark": "tracker_seeds",
        "command": "python benchmarks/bench_tracker_seeds.py " + " ".join(argv or sys.argv[1:]),
        "machine": machine_info(),
        "frames_per_sequence": args.frames,
        "peer_interleaved": args.interleave,
        "seeds": args.seeds,
        "configurations": {},
    }
    tables = []
    with tempfile.TemporaryDirectory(prefix="navapp-seeds-") as tmp:
        for name, base, rmse_max, ms_max in CONFIGURATIONS:
            if args.only and name not in args.only:
                continue
            with_peer = not base.curved and not args.no_peer
            rows = []
            for seed in args.seeds:
                cfg = replace(base, frames=args.frames, seed=seed)
                folder = Path(tmp) / f"{name.replace(' ', '_')}_{seed}"
                r = run_seed(cfg, folder, with_peer, args.interleave)
                rows.append(r)
                print(
                    f"{name:20s} seed {seed}: rmse {_f(r['tip_rmse_mm'])} mm, "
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
            out["configurations"][name] = entry
            lines = [
                f"\n**{name}** (targets: tip RMSE <= {rmse_max} mm, median <= {ms_max} ms)\n",
                "| seed | tip RMSE mm | p95 mm | max mm | tracked/predicted/lost "
                "| invisible reported tracked | median ms/frame | peer cv2.HoughLines ms "
                "| peer / navapp |",
                "|---|---|---|---|---|---|---|---|---|",
            ]
            for r in rows:
                c = r["status_counts"]
                lines.append(
                    f"| {r['seed']} | {_f(r['tip_rmse_mm'])} | {_f(r['tip_p95_mm'])} "
                    f"| {_f(r['tip_max_mm'])} | {c.get('tracked', 0)}/{c.get('predicted', 0)}/"
                    f"{c.get('lost', 0)} | {r['invisible_tracked']}/{r['invisible_frames']} "
                    + _time_cells(r)
                )
            lines.append(
                f"| mean | {_f(mean['tip_rmse_mm'])} | {_f(mean['tip_p95_mm'])} "
                f"| {_f(mean['tip_max_mm'])} | | {mean['invisible_tracked']} (sum) "
                + _time_cells(mean)
            )
            t = entry["targets"]
            lines.append(
                f"\nRMSE target on every seed: {'met' if t['rmse_met_every_seed'] else 'NOT met'}; "
                f"time target on every seed: {'met' if t['time_met_every_seed'] else 'NOT met'}; "
                f"invisible frames never tracked: "
                f"{'met' if t['invisible_never_tracked'] else 'NOT met'}"
            )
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
