"""The tracker against structures that stand still: realistic simulated insertions.

Seed 7 (every realism option on, straight): a dark elongated structure crosses the
first ~35 mm of the shaft about 13 degrees off the needle, and its direction error
has the sign of the robot's, so the line locks onto void + structure until the
needle is ~50 mm deep; the shaft has gaps of the artifact at 30.8-37.7 mm and
76.2-82.5 mm. Curved seed 9 for the moving end's check of doubtful static ends.
Each option is compared with itself off.
"""

from __future__ import annotations

import numpy as np
import pytest

from navapp.tracking import NeedleTracker
from navapp.tracking.simulator import SimulationConfig, simulate_sequence
from navapp.tracking.tracker import TrackerConfig


@pytest.fixture(scope="module")
def seed7():
    return simulate_sequence(SimulationConfig.realistic(seed=7))


def _errors(sim, config: TrackerConfig, first: int, last: int):
    """(along, lateral) tip errors (mm) of the visible frames ``first..last`` (instances)."""
    tracker = NeedleTracker(sim.kinematics, config)
    along, lateral = [], []
    for frame, truth in zip(sim.frames, sim.truth.frames, strict=True):
        if frame.instance > last:
            break
        r = tracker.step(frame)
        if frame.instance < first or not truth.visible or r.tip_lps is None:
            continue
        d = r.tip_lps - truth.tip
        a = float(d @ truth.direction)
        along.append(a)
        lateral.append(float(np.linalg.norm(d - a * truth.direction)))
    return np.asarray(along), np.asarray(lateral)


def _rms(v) -> float:
    return float(np.sqrt(np.mean(np.square(v))))


def test_void_width_keeps_the_line_off_a_merged_dark_structure(seed7):
    _, on = _errors(seed7, TrackerConfig(edge_outlier_sigmas=0.0), 1, 60)
    _, off = _errors(seed7, TrackerConfig(edge_outlier_sigmas=0.0, edge_width_tolerance=0.0), 1, 60)
    # lateral tip error: measured 1.27 mm with, 1.47 mm without (the rows of normal
    # width beside the structure still pull the line)
    assert _rms(off) > 1.45
    assert _rms(on) < 1.35


def test_rows_far_from_the_refit_are_dropped(seed7):
    # in the gap (30.8-37.7 mm) the structure alone mimics a void of the right width
    _, on = _errors(seed7, TrackerConfig(), 1, 60)
    _, off = _errors(seed7, TrackerConfig(edge_outlier_sigmas=0.0), 1, 60)
    # lateral tip error: measured 0.71 mm with, 1.14 mm without (0.81 / 1.26 with the
    # former first advance of the moving end, 2.5 mm: the tip's place along the line
    # moves its lateral error)
    assert _rms(off) > 1.05
    assert _rms(on) < 0.8


def test_an_end_that_stands_still_in_a_gap_is_not_fused(seed7):
    # the tip crosses the gap from frame ~138 to ~157: the void ends at the gap's start.
    # Two rules drop that end: it does not advance (end_min_advance), and it is far
    # from the expectation without a moving end to confirm it (doubtful_end_needs_motion)
    on, _ = _errors(seed7, TrackerConfig(), 140, 165)
    advance_only, _ = _errors(seed7, TrackerConfig(doubtful_end_needs_motion=False), 140, 165)
    motion_only, _ = _errors(seed7, TrackerConfig(end_min_advance=0.0), 140, 165)
    off, _ = _errors(
        seed7, TrackerConfig(end_min_advance=0.0, doubtful_end_needs_motion=False), 140, 165
    )
    # measured along the needle: 0.76 mm with both, with either alone 0.76, 1.01 without
    assert _rms(off) > 0.95
    assert _rms(on) < 0.8
    assert _rms(advance_only) < 0.8
    assert _rms(motion_only) < 0.8


def test_a_doubtful_end_yields_to_the_moving_end():
    # realistic curved seed 9: after the confirmation, static steps far from the
    # expected tip that the needle's motion contradicts are replaced by the moving end
    sim = simulate_sequence(SimulationConfig.realistic(seed=9, curved=True))
    on, _ = _errors(sim, TrackerConfig(), 1, 220)
    off, _ = _errors(sim, TrackerConfig(end_validate_mm=0.0), 1, 220)
    # measured along the needle: 0.44 mm with, 0.64 mm without
    assert _rms(off) > 0.58
    assert _rms(on) < 0.52
