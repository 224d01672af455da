"""Running a tracker over a simulated sequence in the tracking tests."""

from __future__ import annotations

import numpy as np

from navapp.tracking import NeedleTracker, TrackerConfig
from navapp.tracking.simulator import SimulatedSequence


def track(sim: SimulatedSequence, config: TrackerConfig) -> list:
    """Every frame of ``sim`` tracked with ``config``: the results, in order."""
    tracker = NeedleTracker(sim.kinematics, config)
    return [tracker.step(f) for f in sim.frames]


def along_errors(
    sim: SimulatedSequence, config: TrackerConfig, frames: int
) -> tuple[np.ndarray, NeedleTracker]:
    """Signed along-needle tip errors (frames,) mm of the first ``frames`` frames of
    ``sim`` tracked with ``config`` (> 0: past the real tip), and the tracker."""
    tracker = NeedleTracker(sim.kinematics, config)
    along = []
    for frame, truth in zip(sim.frames[:frames], sim.truth.frames, strict=False):
        r = tracker.step(frame)
        along.append(float((r.tip_lps - truth.tip) @ truth.direction))
    return np.array(along), tracker


def assert_same_tips_wider_intervals(wide: list, narrow: list) -> None:
    """Two runs over the same frames whose configurations differ only in the reported
    uncertainty: every status, tip source and tip is the same, and every interval of
    ``wide`` is at least that of ``narrow``, along and across the needle."""
    for a, b in zip(wide, narrow, strict=True):
        assert a.status is b.status and a.tip_source is b.tip_source
        if a.tip_lps is None:
            assert b.tip_lps is None
            continue
        np.testing.assert_array_equal(a.tip_lps, b.tip_lps)
        assert a.tip_sigma_along_mm >= b.tip_sigma_along_mm
        assert a.tip_sigma_lateral_mm >= b.tip_sigma_lateral_mm
