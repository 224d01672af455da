"""The tracker against structures that stand still: realistic simulated insertions.

Seed 7 (every realism option on, straight): a dark elongated structure crosses the
first ~35 mm of the shaft about 13 degrees off the needle, and its direction error
has the sign of the robot's, so the line locks onto void + structure until the
needle is ~50 mm deep; the shaft has a 6 mm gap of the artifact at 76-82 mm. Seed 2:
a bright structure ~2 mm beyond the tip. Each option is compared with itself off.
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


@pytest.fixture(scope="module")
def seed2():
    return simulate_sequence(SimulationConfig.realistic(seed=2))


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
    _, on = _errors(seed7, TrackerConfig(), 1, 60)
    _, off = _errors(seed7, TrackerConfig(edge_width_tolerance=0.0), 1, 60)
    # measured 1.26 mm with, 1.55 mm without (the structure still biases the rows of
    # normal width beside it, and the robot's direction error agrees with the bias)
    assert _rms(off) > 1.45
    assert _rms(on) < 1.4


def test_an_end_that_stands_still_in_a_gap_is_not_fused(seed7):
    # the tip crosses the gap from frame ~138 to ~157: the void ends at the gap's start
    on, _ = _errors(seed7, TrackerConfig(), 140, 165)
    off, _ = _errors(seed7, TrackerConfig(end_min_advance=0.0), 140, 165)
    # measured along the needle: 0.80 mm with, 1.06 mm without
    assert _rms(off) > 0.95
    assert _rms(on) < 0.9


def test_a_doubtful_end_yields_to_the_moving_end(seed2):
    # after the confirmation (frame ~17) the static step nearest the expectation is
    # the bright structure's edge for ~10 frames; the motion shows the void's end
    on, _ = _errors(seed2, TrackerConfig(), 18, 70)
    off, _ = _errors(seed2, TrackerConfig(end_validate_mm=0.0), 18, 70)
    # measured along the needle: 0.56 mm with, 0.95 mm without
    assert _rms(off) > 0.8
    assert _rms(on) < 0.7
