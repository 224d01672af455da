"""Tentative moving ends: image evidence for the tip before the image end is confirmed.

The rule on hand-made pending ends (agreeing ends pull the tip, disagreeing ones do
not, static ends never), then realistic straight seed 22 (a training seed), whose
image end is not confirmed within its first 25 frames: the robot reports the tip
~2 mm too deep and the moving ends seen meanwhile already show the real end. The
newest tentative offset outlives its window (``tentative_memory``).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from navapp.tracking import NeedleTracker
from navapp.tracking.result import TipSource
from navapp.tracking.simulator import SimulationConfig, simulate_sequence
from navapp.tracking.tracker import EndObservation, TrackerConfig


def _tracker(config: TrackerConfig, pending) -> NeedleTracker:
    """A tracker at frame 10 with ``pending`` ends, each the fields of an
    :class:`EndObservation` (frame, z, end arc, robot arc, moved, contrast, variance)."""
    tracker = NeedleTracker(simulate_sequence(SimulationConfig(frames=2)).kinematics, config)
    tracker._frames = 10
    tracker._end_pending = [EndObservation(*e) for e in pending]
    return tracker


def test_agreeing_moving_ends_pull_the_tip_disagreeing_or_weak_static_do_not():
    agree = [(8, -2.0, 38.0, 40.0, True, 6.0, 0.16), (9, -2.4, 37.9, 40.3, True, 6.0, 0.16)]
    tip = _tracker(TrackerConfig(), agree)._tentative_tip(40.6, 4.09, 40.6)
    # z = -2.2 (median) at sd 1.0 against the kinematic tip at variance 4.09
    w = 4.09 / (4.09 + 1.0)
    assert tip[0] == pytest.approx(40.6 - w * 2.2)
    assert tip[1] is TipSource.IMAGE
    disagree = [(8, -2.0, 38.0, 40.0, True, 6.0, 0.16), (9, 0.0, 40.3, 40.3, True, 6.0, 0.16)]
    assert _tracker(TrackerConfig(), disagree)._tentative_tip(40.6, 4.09, 40.6) is None
    static = [(8, -2.0, 38.0, 40.0, False, 20.0, 0.16), (9, -2.2, 38.1, 40.3, False, 20.0, 0.16)]
    assert _tracker(TrackerConfig(), static)._tentative_tip(40.6, 4.09, 40.6) is None
    # a static step of at least strong_end_contrast (50) noise units counts like a moving end
    strong = [(8, -2.0, 38.0, 40.0, False, 80.0, 0.16), (9, -2.4, 37.9, 40.3, False, 80.0, 0.16)]
    assert _tracker(TrackerConfig(), strong)._tentative_tip(40.6, 4.09, 40.6)[0] == tip[0]
    no_strong = _tracker(TrackerConfig(strong_end_contrast=0.0), strong)
    assert no_strong._tentative_tip(40.6, 4.09, 40.6) is None
    # ... but only when every end seen lately agrees: a weaker end 3 mm away (a structure
    # that stands still drifts by the robot's advance) vetoes the strong static one
    drifting = [(6, 1.0, 41.0, 40.0, False, 20.0, 0.16), *strong]
    assert _tracker(TrackerConfig(), drifting)._tentative_tip(40.6, 4.09, 40.6) is None
    # a moving end needs no such unanimity
    moving = [(6, 1.0, 41.0, 40.0, False, 20.0, 0.16), *agree]
    assert _tracker(TrackerConfig(), moving)._tentative_tip(40.6, 4.09, 40.6)[0] == tip[0]
    old = [(-5, -2.0, 38.0, 40.0, True, 6.0, 0.16)]  # older than reinit_end_window frames
    assert _tracker(TrackerConfig(), old)._tentative_tip(40.6, 4.09, 40.6) is None
    off = _tracker(TrackerConfig(tentative_sigma_mm=0.0), agree)
    assert off._tentative_tip(40.6, 4.09, 40.6) is None


def test_the_newest_tentative_offset_outlives_its_window():
    agree = [(8, -2.0, 38.0, 40.0, True, 6.0, 0.16), (9, -2.4, 37.9, 40.3, True, 6.0, 0.16)]
    tracker = _tracker(TrackerConfig(), agree)
    tracker._tentative_tip(40.6, 4.09, 40.6)
    # 20 frames on, the ends have left the reinit_end_window (12 frames)
    tracker._frames = 30
    tracker._end_pending = [e for e in tracker._end_pending if e.frame >= 30 - 12]
    tip = tracker._tentative_tip(48.0, 4.09, 48.0)
    # the offset -2.2 at sd 1.0, grown by q_depth_mm (0.05) per frame for 20 frames
    var = 1.0 + 20 * 0.05**2
    w = 4.09 / (4.09 + var)
    assert tip[0] == pytest.approx(48.0 - w * 2.2)
    assert tip[1] is TipSource.IMAGE
    forgetful = _tracker(TrackerConfig(tentative_memory=False), agree)
    forgetful._tentative_tip(40.6, 4.09, 40.6)
    forgetful._frames = 30
    forgetful._end_pending = []
    assert forgetful._tentative_tip(48.0, 4.09, 48.0) is None
    # ends that disagree now still leave the robot's depth alone
    tracker._end_pending = [
        EndObservation(29, -2.0, 46.0, 48.0, True, 6.0, 0.16),
        EndObservation(30, 0.5, 48.5, 48.0, True, 6.0, 0.16),
    ]
    assert tracker._tentative_tip(48.0, 4.09, 48.0) is None


def test_a_moving_end_seen_once_keeps_the_tip_off_the_robot_depth():
    # realistic curved seed 12 (220 frames): the moving ends seen before frame 18 leave
    # the window while the image end is not yet confirmed; without the memory, frames
    # 18-27 (but 21, which has an end of its own) went back to the robot's depth
    # (0.6-1.5 mm too deep); frames 22-27 are checked
    sim = simulate_sequence(SimulationConfig.realistic(seed=12, curved=True))

    def along(config):
        tracker = NeedleTracker(sim.kinematics, config)
        out = {}
        for frame, truth in zip(sim.frames[:27], sim.truth.frames[:27], strict=True):
            r = tracker.step(frame)
            if truth.visible and r.tip_lps is not None and frame.instance >= 22:
                out[frame.instance] = (
                    float((r.tip_lps - truth.tip) @ truth.direction),
                    r.tip_source,
                )
        return out

    with_memory = along(TrackerConfig())
    without = along(TrackerConfig(tentative_memory=False))
    assert len(with_memory) == 6
    assert max(abs(a) for a, _ in with_memory.values()) < 0.6
    assert all(src is TipSource.IMAGE for _, src in with_memory.values())
    assert all(src is TipSource.KINEMATICS for _, src in without.values())
    assert float(np.mean([a for a, _ in without.values()])) > 0.5


def _along_rms(sim, config: TrackerConfig, last: int) -> tuple[bool, float]:
    tracker = NeedleTracker(sim.kinematics, config)
    along = []
    for frame, truth in zip(sim.frames, sim.truth.frames, strict=True):
        if frame.instance > last:
            break
        r = tracker.step(frame)
        if truth.visible and r.tip_lps is not None:
            along.append(float((r.tip_lps - truth.tip) @ truth.direction))
    return tracker._end_confirmed, float(np.sqrt(np.mean(np.square(along))))


@pytest.mark.slow
def test_moving_ends_pull_the_tip_before_the_confirmation():
    sim = simulate_sequence(SimulationConfig.realistic(seed=22))
    # the tip band as wide as before tip_band_follows_detection: with it, the first
    # frame's static end is seen and the image end is confirmed at frame 24
    narrow = TrackerConfig(tip_band_follows_detection=False)
    confirmed_on, on = _along_rms(sim, narrow, 25)
    confirmed_off, off = _along_rms(sim, replace(narrow, tentative_sigma_mm=0.0), 25)
    # frames 1-25, no image end confirmed in either: along-needle tip RMSE measured
    # 1.09 mm with the tentative ends, 2.02 mm without (the robot's depth alone)
    assert not confirmed_on and not confirmed_off
    assert on < 1.25
    assert off > 1.9


def test_an_offset_the_robot_rules_out_waits_for_the_confirmation():
    # tentative_chi2 3.841 (95 %): z^2 <= 3.841 * (sigma_depth 2.0^2 + 0.16 + 0.09),
    # |z| <= 4.04 mm; the single moving end of a robot that reports 3 mm too little
    # depth (below) lay 4.3 mm short of it
    def tip(config, z):
        end = (9, z, 40.6 + z, 40.6, True, 6.0, 0.16)
        return _tracker(config, [end])._tentative_tip(40.6, 4.09, 40.6)

    w = 4.09 / (4.09 + 1.0)
    assert tip(TrackerConfig(), -3.9)[0] == pytest.approx(40.6 - w * 3.9)
    assert tip(TrackerConfig(), 3.9)[0] == pytest.approx(40.6 + w * 3.9)
    assert tip(TrackerConfig(), -4.3) is None
    assert tip(TrackerConfig(), 4.3) is None
    assert tip(TrackerConfig(tentative_chi2=0.0), -4.3)[0] == pytest.approx(40.6 - w * 4.3)
    # the newest tentative offset the gate let through still stands (tentative_memory)
    tracker = _tracker(TrackerConfig(), [(8, -2.0, 38.6, 40.6, True, 6.0, 0.16)])
    tracker._tentative_tip(40.6, 4.09, 40.6)
    tracker._end_pending.append(EndObservation(10, -4.3, 36.3, 40.6, True, 6.0, 0.16))
    tracker._end_pending.pop(0)
    assert tracker._tentative_tip(40.6, 4.09, 40.6)[0] == pytest.approx(
        40.6 - 4.09 / (4.09 + 1.0) * 2.0
    )


@pytest.mark.slow
def test_a_wrong_moving_end_seen_once_does_not_hold_the_tip():
    # realistic curved seed 12 with a robot that reports too little depth (bias -1 mm,
    # scale -2 %, the simulator's default signs reversed): at frame 13 one moving end
    # 4.3 mm short of the robot's depth (6.5 mm short of the tip) is seen and never
    # again; it held the tentative tip ~6 mm short until the confirmation at frame 44
    sim = simulate_sequence(
        SimulationConfig.realistic(
            seed=12, curved=True, depth_bias_mm=-1.0, depth_scale_error=-0.02
        )
    )

    def along_rms(config):
        tracker = NeedleTracker(sim.kinematics, config)
        along = []
        for frame, truth in zip(sim.frames[:45], sim.truth.frames[:45], strict=True):
            r = tracker.step(frame)
            if truth.visible and r.tip_lps is not None and frame.instance >= 13:
                along.append(float((r.tip_lps - truth.tip) @ truth.direction))
        return float(np.sqrt(np.mean(np.square(along))))

    # frames 13-44, along-needle RMSE measured 1.32 mm with the gate, 5.37 without
    assert along_rms(TrackerConfig()) < 2.0
    assert along_rms(TrackerConfig(tentative_chi2=0.0)) > 4.0
