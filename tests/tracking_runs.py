"""Running a tracker over a simulated sequence in the tracking tests."""

from __future__ import annotations

import numpy as np

from navapp.tracking import NeedleTracker, TrackerConfig
from navapp.tracking.simulator import SimulatedSequence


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
