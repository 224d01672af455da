"""A moving end that disagrees vetoes the static confirmation of the image end.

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
    # measured: without the veto 3.4-4.6 mm too deep from frame 17 on; with it, the
    # along-needle error stays within the robot's own (about 1.3 mm at the start)
    assert np.abs(off[20:]).min() > 3.0
    assert np.abs(on).max() < 1.5
    assert float(np.sqrt(np.mean(on**2))) < 0.6
