"""Image evidence for the tip before the image end is confirmed (seeded, accuracy bounds).

- ``tip_band_follows_detection``: in the first frame the tip band's curve is the robot's
  prior and the detection lies the robot's entry error beside it; the band must reach
  the sides beside the detection, or every sample is masked and no end is seen.
- ``strong_end_contrast``: a static step far above the profile's noise (the thesis'
  clean images) pulls the tip tentatively, as a moving end does.
- ``tentative_when_predicted``: a frame without a trustworthy detection before the
  confirmation reports the tentative tip too, not the robot's depth alone.
"""

from __future__ import annotations

from tracking_runs import along_errors

from navapp.tracking import NeedleTracker
from navapp.tracking.result import TipSource
from navapp.tracking.simulator import SimulationConfig, simulate_sequence
from navapp.tracking.tracker import TrackerConfig


def test_first_frame_end_is_seen_and_strong_static_ends_pull_the_tip():
    # thesis images, robot wrong (entry 1.5 mm, depth bias and scale): the robot's tip is
    # 2.9 mm too deep in the first frames; the image end is confirmed only at frame 7
    sim = simulate_sequence(SimulationConfig(kinematic_errors=True, seed=3, frames=4))
    on, tracker = along_errors(sim, TrackerConfig(), 4)
    # measured 0.43 / 0.44 / 0.49 / -0.02 mm; every frame gave a static end, each
    # 88-116 noise units high
    assert max(abs(a) for a in on) < 0.7
    assert len(tracker._end_pending) == 4
    assert min(e.contrast for e in tracker._end_pending) > 50.0
    narrow, tracker = along_errors(sim, TrackerConfig(tip_band_follows_detection=False), 4)
    # measured: frame 1 2.89 mm (its profile all masked: no end), then as above
    assert narrow[0] > 2.5
    assert max(abs(a) for a in narrow[1:]) < 0.7
    assert len(tracker._end_pending) == 3
    weak, _ = along_errors(sim, TrackerConfig(strong_end_contrast=0.0), 4)
    # measured 2.89 / 2.93 / 3.00 / 2.47 mm: the robot's depth until the confirmation
    assert min(weak) > 2.3


def _predicted_before_confirmation(sim, config: TrackerConfig, frames: int) -> dict:
    """{instance: (along-needle error mm, tip source)} of the visible ``predicted`` frames
    before the image end's confirmation, among the first ``frames``."""
    tracker = NeedleTracker(sim.kinematics, config)
    rows = {}
    for frame, truth in zip(sim.frames[:frames], sim.truth.frames, strict=False):
        r = tracker.step(frame)
        if truth.visible and r.status.value == "predicted" and not tracker._end_confirmed:
            rows[frame.instance] = (float((r.tip_lps - truth.tip) @ truth.direction), r.tip_source)
    return rows


def test_predicted_frames_before_the_confirmation_report_the_tentative_tip():
    # realistic straight seed 20 (a development seed): frames 8 and 9 have no trustworthy
    # detection, after moving ends showed the robot's depth ~3 mm too deep
    sim = simulate_sequence(SimulationConfig.realistic(seed=20))
    on = _predicted_before_confirmation(sim, TrackerConfig(), 12)
    off = _predicted_before_confirmation(sim, TrackerConfig(tentative_when_predicted=False), 12)
    assert {8, 9} <= set(on) and {8, 9} <= set(off)
    # measured 0.17 / 0.48 mm, tip source image
    assert max(abs(on[8][0]), abs(on[9][0])) < 0.8
    assert on[8][1] is TipSource.IMAGE
    # measured 2.92 / 3.23 mm: the robot's depth
    assert min(off[8][0], off[9][0]) > 2.5
    assert off[8][1] is TipSource.KINEMATICS
