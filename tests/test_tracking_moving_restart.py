"""Moving ends restart a wrongly confirmed depth offset (``reinit_moved_end_after``).

After the image end is confirmed, an end the gate rejects counts toward a restart of
the depth offset. Static ends need ``reinit_end_after`` (8) agreeing, advancing ones
in ``reinit_end_window`` frames; moving ends, the needle's own evidence, need
``reinit_moved_end_after`` (3), as many as confirm an end before the confirmation.
On realistic straight seed 18, calibrated, a structure beyond the tip was confirmed
at frame 20 and held until frame 103; three moving ends restart it at frame 39.
"""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache

import numpy as np
import pytest
from tracking_runs import along_errors

from navapp.tracking import NeedleTracker
from navapp.tracking.result import TipSource
from navapp.tracking.simulator import SimulationConfig, simulate_sequence
from navapp.tracking.tip import ArtifactEnd
from navapp.tracking.tracker import _B, TrackerConfig

#: the wrongly confirmed offset (mm past the robot's depth) and the real one
WRONG_Z, TRUE_Z = 1.7, -2.8


@lru_cache(maxsize=1)
def _thesis():
    return simulate_sequence(SimulationConfig(frames=1))


def _confirmed_tracker(config: TrackerConfig) -> NeedleTracker:
    """A tracker past one frame whose depth offset is confirmed at ``WRONG_Z``, tight."""
    sim = _thesis()
    tracker = NeedleTracker(sim.kinematics, config)
    tracker.step(sim.frames[0])
    f = tracker._filter
    x, P = f.x, f.P
    x[_B] = WRONG_Z
    P[_B, :] = 0.0
    P[:, _B] = 0.0
    P[_B, _B] = 0.05**2
    f.reset(x, P)
    tracker._end_confirmed = True
    return tracker


def _offer(tracker: NeedleTracker, ends) -> list:
    """Fuse (frame, robot arc, end arc, moved) ends in turn; the tip estimates."""
    out = []
    for frame, s_kin, end_arc, moved in ends:
        tracker._frames = frame
        out.append(tracker._fuse_end(ArtifactEnd(end_arc, 0.4, 5.0, moved), s_kin))
    return out


def _advancing(moved: bool, frames=(30, 38, 39)):
    """Ends at ``TRUE_Z`` from the robot's depth, which advances 0.35 mm per frame."""
    return [(k, 20.0 + 0.35 * k, 20.0 + 0.35 * k + TRUE_Z, moved) for k in frames]


def test_three_advancing_moving_ends_restart_a_wrong_offset():
    tracker = _confirmed_tracker(TrackerConfig())
    first, second, third = _offer(tracker, _advancing(moved=True))
    # the first two are rejected by the gate and leave the tip at the filtered offset
    for tip in (first, second):
        assert tip.source is TipSource.KINEMATICS
    assert third.source is TipSource.IMAGE
    assert float(tracker._filter.x[_B]) == pytest.approx(TRUE_Z, abs=1e-9)
    s_kin = 20.0 + 0.35 * 39
    assert third.arc_mm == pytest.approx(s_kin + TRUE_Z, abs=1e-9)


@pytest.mark.parametrize(
    "config, ends",
    [
        # the rule off: three are not the static rule's eight
        (TrackerConfig(reinit_moved_end_after=0), _advancing(moved=True)),
        # static ends need eight
        (TrackerConfig(), _advancing(moved=False)),
        # two moving ends are not enough
        (TrackerConfig(), _advancing(moved=True, frames=(30, 39))),
        # outside reinit_end_window (12 frames) of each other
        (TrackerConfig(), _advancing(moved=True, frames=(20, 30, 39))),
    ],
)
def test_fewer_or_weaker_ends_do_not_restart(config, ends):
    tracker = _confirmed_tracker(config)
    tips = _offer(tracker, ends)
    assert all(t.source is TipSource.KINEMATICS for t in tips)
    assert float(tracker._filter.x[_B]) == pytest.approx(WRONG_Z, abs=0.05)


def test_an_end_that_stands_still_does_not_restart():
    # the start of a gap the tip is in: the void ends there while the robot advances
    tracker = _confirmed_tracker(TrackerConfig())
    ends = [(k, 20.0 + 0.35 * k, 20.0 + 0.35 * 30 + TRUE_Z, True) for k in (30, 34, 38, 39)]
    tips = _offer(tracker, ends)
    assert all(t.source is TipSource.KINEMATICS for t in tips)
    assert float(tracker._filter.x[_B]) == pytest.approx(WRONG_Z, abs=0.05)


@lru_cache(maxsize=1)
def _seed18_calibrated():
    """Realistic straight seed 18 (220 frames: the draws depend on the length), to be
    tracked with the calibration measured on phantom seed 1000 (void-tip offset
    -0.430 mm, robot depth scale +1.94 %)."""
    return simulate_sequence(SimulationConfig.realistic(seed=18))


@pytest.mark.slow
def test_realistic_seed_18_calibrated_recovers_from_the_wrong_confirmation():
    sim = _seed18_calibrated()
    base = TrackerConfig(void_tip_offset_mm=-0.430, robot_depth_scale_error=0.0194)
    on, _ = along_errors(sim, base, 110)
    off, _ = along_errors(sim, replace(base, reinit_moved_end_after=0), 110)
    # measured: the structure confirmed at frame 20 holds the tip 3.6-5.3 mm deep in
    # both until frame 38 (index 37); the restart at frame 39 brings it back
    assert np.abs(on[22:37]).min() > 3.0
    assert np.abs(off[40:100]).min() > 3.0
    assert np.abs(on[40:]).max() < 1.5
    assert np.sqrt(np.mean(on[40:] ** 2)) < 0.8
