"""Static ends that do not confirm the image end: a moving end disagrees, or most ends
seen over the group's frames do (``static_confirm_majority``).

Before the image end is confirmed, six static ends that agree and advance with the
robot's depth confirm it. A dark structure just beyond the tip passes that test: the
void reaches into it as the needle advances, so its far edge creeps forward. On
realistic straight seed 14 of a 60-frame simulation such a structure, 3.4 mm beyond
the tip, was confirmed at frame 17 against a moving end 1.3 mm short of the robot's
depth, and the tip stayed 3.5-4.6 mm too deep for the remaining 43 frames, four
times the robot's own error. A moving end (the far edge of what darkened since an
earlier frame) is what such a structure does not make.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest
from tracking_runs import along_errors

from navapp.tracking import NeedleTracker
from navapp.tracking.result import TipSource
from navapp.tracking.simulator import SimulationConfig, simulate_sequence
from navapp.tracking.tip import ArtifactEnd
from navapp.tracking.tracker import EndObservation, TrackerConfig

#: (frame, z, end arc, robot arc, moved, contrast, end variance): a structure's edge
#: ~3.5 mm beyond the robot's depth, creeping 0.7 mm per mm of insertion (the advance
#: test wants 0.6)
CREEPING = [
    (4 + k, 3.5 - 0.3 * k, 37.0 + 0.7 * 0.4 * k, 33.5 + 0.4 * k, False, 12.0, 0.16)
    for k in range(5)
]


@lru_cache(maxsize=1)
def _thesis():
    return simulate_sequence(SimulationConfig(frames=1))


def _tracker(config: TrackerConfig, pending) -> NeedleTracker:
    """A tracker past one frame (its filter started), at frame 9 with ``pending`` ends."""
    sim = _thesis()
    tracker = NeedleTracker(sim.kinematics, config)
    tracker.step(sim.frames[0])
    assert not tracker._end_confirmed
    tracker._frames = 9
    tracker._end_pending = [EndObservation(*e) for e in pending]
    return tracker


def _sixth_end(tracker: NeedleTracker):
    """Fuse the sixth creeping static end (frame 10) and return (tip arc, source)."""
    tracker._frames = 10
    s_kin = 35.5
    return tracker._fuse_end(ArtifactEnd(37.0 + 0.7 * 2.0, 0.4, 12.0), s_kin)


def test_a_disagreeing_moving_end_vetoes_the_static_confirmation():
    moving = (6, -1.3, 32.9, 34.2, True, 6.0, 0.16)
    vetoed = _tracker(TrackerConfig(), [*CREEPING, moving])
    arc, _source, _variance = _sixth_end(vetoed)
    assert not vetoed._end_confirmed
    assert arc < 36.0  # the robot's depth (or the moving end), not the structure
    # without the moving end, or with the veto off, the six static ends confirm
    for tracker in (
        _tracker(TrackerConfig(), CREEPING),
        _tracker(TrackerConfig(moving_end_veto=False), [*CREEPING, moving]),
    ):
        arc, source, _variance = _sixth_end(tracker)
        assert tracker._end_confirmed
        assert source is not TipSource.KINEMATICS and arc > 37.0


def test_an_agreeing_moving_end_does_not_veto():
    agreeing = (6, 2.9, 37.1, 34.2, True, 6.0, 0.16)
    tracker = _tracker(TrackerConfig(), [*CREEPING, agreeing])
    _sixth_end(tracker)
    assert tracker._end_confirmed


@lru_cache(maxsize=1)
def _seed14():
    return simulate_sequence(SimulationConfig.realistic(frames=60, seed=14))


def _along_errors(config: TrackerConfig) -> np.ndarray:
    sim = _seed14()
    tracker = NeedleTracker(sim.kinematics, config)
    along = []
    for frame, truth in zip(sim.frames, sim.truth.frames, strict=True):
        r = tracker.step(frame)
        if truth.visible and r.tip_lps is not None:
            along.append(float((r.tip_lps - truth.tip) @ truth.direction))
    return np.array(along)


def test_a_creeping_structure_beyond_the_tip_is_not_confirmed():
    on = _along_errors(TrackerConfig())
    off = _along_errors(TrackerConfig(moving_end_veto=False))
    # measured: without the veto 3.3-4.6 mm too deep from frame 17 on, until three
    # moving ends restart the offset at frame 43 (reinit_moved_end_after; without
    # them to the last frame); with it, the along-needle error stays within the
    # robot's own (about 1.3 mm at the start)
    assert np.abs(off[16:42]).min() > 3.0
    assert np.abs(off[42:]).max() < 1.0
    assert np.abs(on).max() < 1.5
    assert float(np.sqrt(np.mean(on**2))) < 0.6


def _static(frame: int, z: float, robot_arc: float) -> tuple:
    """A pending static end ``z`` mm from the robot's arc length ``robot_arc``."""
    return (frame, z, robot_arc + z, robot_arc, False, 9.0, 0.16)


#: realistic curved seed 10 with a robot that reports too little depth, calibrated:
#: static ends about 4 mm short of the robot in frames 11-12 and 20-23 (two
#: structures), and between them ends that fall back 0.35 mm per frame, a structure
#: the robot passes. The six agree and 'advance' only because they were picked by
#: their offset; the tip was confirmed 5.5 mm short and held there for 18 frames.
_PICKED = [
    _static(f, z, 0.35 * f)
    for f, z in zip(
        (11, 12, 20, 21, 22, 23), (-4.71, -4.14, -3.90, -4.13, -4.16, -3.94), strict=True
    )
]
_BETWEEN = [_static(f, -1.22 - 0.3 * (f - 13), 0.35 * f) for f in range(13, 19)]


def test_a_static_group_that_most_ends_of_its_span_disagree_with_does_not_confirm():
    # the robot's chi-square test off, so that only the majority decides
    tracker = _tracker(TrackerConfig(static_confirm_chi2=0.0), [*_PICKED, *_BETWEEN])
    tracker._frames = 23
    # six of the twelve ends seen over frames 11-23: not a majority
    assert tracker._static_confirmation_refused([EndObservation(*e) for e in _PICKED], 0.16)
    # with one fewer disagreeing end, six of eleven confirm
    tracker._end_pending = [EndObservation(*e) for e in [*_PICKED, *_BETWEEN[1:]]]
    assert not tracker._static_confirmation_refused([EndObservation(*e) for e in _PICKED], 0.16)
    # with the rule off, the picked six confirm
    off = _tracker(
        TrackerConfig(static_confirm_chi2=0.0, static_confirm_majority=False),
        [*_PICKED, *_BETWEEN],
    )
    assert not off._static_confirmation_refused([EndObservation(*e) for e in _PICKED], 0.16)


@lru_cache(maxsize=1)
def _curved_robot_short_seed10():
    """Realistic curved seed 10 (220 frames: the draws depend on the length) with a
    robot 1 mm and 2 % short, to be tracked with the calibration measured on phantom
    seed 1000 (void-tip offset -0.478 mm, robot depth scale -2.06 %)."""
    return simulate_sequence(
        SimulationConfig.realistic(
            curved=True, seed=10, depth_bias_mm=-1.0, depth_scale_error=-0.02
        )
    )


@pytest.mark.slow
def test_realistic_curved_seed_10_is_not_confirmed_on_a_picked_group():
    sim = _curved_robot_short_seed10()
    base = {"void_tip_offset_mm": -0.478, "robot_depth_scale_error": -0.0206}
    on, _ = along_errors(sim, TrackerConfig(**base), 60)
    off, _ = along_errors(sim, TrackerConfig(**base, static_confirm_majority=False), 60)
    # measured: without the rule the tip is 4.6-5.7 mm short in frames 23-40 (indices
    # 22-39); with it, the moving ends confirm the end at frame 35 and the error stays
    # within the robot's own of the first frames (2.1 mm; 0.55 mm RMSE from frame 23)
    assert np.abs(off[22:40]).min() > 4.0
    assert np.abs(on).max() < 3.0
    assert np.sqrt(np.mean(on[22:] ** 2)) < 0.8
