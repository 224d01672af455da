"""A straight needle whose shaft is half hidden by gaps is still detected; a static end
far beyond the robot's depth does not confirm the image end by itself.

On a realistic 60-frame simulation the three gaps of 3-8 mm fall on a 28-49 mm shaft,
so at times more than half of it shows no void. A line scored at the median of its
rows then stood no higher than the null lines beside it, and seed 16 was tracked in 2
of its 60 frames (tip RMSE 3.21 mm, the robot's own error). Scored at the 65th
percentile (``TrackerConfig.line_score_quantile``) it is tracked in 51 (0.96 mm).
Detecting more also let more static ends reach the confirmation: on seed 3 a structure
5.7 mm beyond the robot's depth was confirmed (6.48 mm), which the 95 % gate on static
confirmations (``static_confirm_chi2``) refuses (1.43 mm).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from navapp.tracking import NeedleTracker, TrackStatus
from navapp.tracking.simulator import SimulationConfig, simulate_sequence
from navapp.tracking.tip import ArtifactEnd
from navapp.tracking.tracker import EndObservation, TrackerConfig


@lru_cache(maxsize=4)
def _sixty(seed: int):
    return simulate_sequence(SimulationConfig.realistic(frames=60, seed=seed))


def _run(seed: int, config: TrackerConfig):
    sim = _sixty(seed)
    tracker = NeedleTracker(sim.kinematics, config)
    results = [tracker.step(f) for f in sim.frames]
    truth = sim.truth.frames
    errors = [
        float(np.linalg.norm(r.tip_lps - t.tip))
        for r, t in zip(results, truth, strict=True)
        if t.visible and r.tip_lps is not None
    ]
    tracked = sum(r.status is TrackStatus.TRACKED for r in results)
    invisible_tracked = sum(
        r.status is TrackStatus.TRACKED and not t.visible
        for r, t in zip(results, truth, strict=True)
    )
    return tracked, float(np.sqrt(np.mean(np.square(errors)))), invisible_tracked


def test_a_half_hidden_shaft_is_detected_and_invisible_frames_are_not():
    tracked, rmse, invisible = _run(16, TrackerConfig())
    median_tracked, median_rmse, _ = _run(16, TrackerConfig(line_score_quantile=50.0))
    assert median_tracked <= 5 and median_rmse > 2.5  # measured: 2 frames, 3.21 mm
    assert tracked >= 45 and rmse < 1.2  # measured: 51 frames, 0.96 mm
    assert invisible == 0


def test_a_far_static_confirmation_needs_the_motion():
    _tracked, rmse, invisible = _run(3, TrackerConfig())
    _, ungated, _ = _run(3, TrackerConfig(static_confirm_chi2=0.0))
    assert ungated > 4.0  # measured: 6.48 mm, the tip 7-8 mm too deep
    assert rmse < 2.0  # measured: 1.43 mm (the robot alone: 3.48)
    assert invisible == 0


def _tracker(config: TrackerConfig, z: float) -> NeedleTracker:
    """A tracker past one thesis frame, at frame 9 with five pending static ends at
    offset ``z`` (mm) that advance with the robot's depth."""
    sim = simulate_sequence(SimulationConfig(frames=1))
    tracker = NeedleTracker(sim.kinematics, config)
    tracker.step(sim.frames[0])
    tracker._frames = 9
    tracker._end_pending = [
        EndObservation(4 + k, z, 33.5 + 0.4 * k + z, 33.5 + 0.4 * k, False, 12.0, 0.16)
        for k in range(5)
    ]
    return tracker


def _sixth(tracker: NeedleTracker, z: float) -> None:
    tracker._frames = 10
    tracker._fuse_end(ArtifactEnd(35.5 + z, 0.4, 12.0), 35.5)


def test_the_static_gate_on_hand_made_ends():
    # sigma_depth_mm 2.0: z^2 <= 3.841 * (4 + 0.16 + 0.09), |z| <= 4.04 mm
    for z, confirmed in ((3.5, True), (-3.5, True), (4.5, False), (-5.7, False)):
        tracker = _tracker(TrackerConfig(), z)
        _sixth(tracker, z)
        assert tracker._end_confirmed is confirmed, z
    ungated = _tracker(TrackerConfig(static_confirm_chi2=0.0), 5.7)
    _sixth(ungated, 5.7)
    assert ungated._end_confirmed
