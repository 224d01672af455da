"""The moving end: the void's end from what darkened along the needle since an earlier frame.

Synthetic profiles along the needle (arc length mm, 0.352 mm steps like the tracker's
tip profile) with static anatomy (a textured tissue level, a bright structure beyond
the tip, a gap along the shaft) and a void that advances between two frames; then the
tracker on a simulated insertion (every realism option on).
"""

from __future__ import annotations

import numpy as np
import pytest

from navapp.tracking import NeedleTracker
from navapp.tracking.simulator import SimulationConfig, simulate_sequence
from navapp.tracking.tip import (
    darkened_start,
    find_moving_end,
    find_void_end,
    signal_loss,
)
from navapp.tracking.tracker import TrackerConfig

STEP = 0.352


def _tissue(s, rng):
    """Static anatomy along the needle: smooth texture around 1000, a bright structure 38-42 mm."""
    t = 1000.0 + 250.0 * np.sin(s / 2.3) + 150.0 * np.sin(s / 0.9 + 1.0)
    t = t + 2000.0 * (0.5 + 0.5 * np.tanh((s - 38.0) / 0.3)) * (
        0.5 - 0.5 * np.tanh((s - 42.0) / 0.3)
    )
    return t * (1.0 + 0.02 * rng.normal(size=len(s)))


def _frame(s, tissue, void_end, rng, gap=None, depth=0.85, noise=20.0):
    """``tissue`` darkened by a void of ``depth`` up to ``void_end`` (soft 0.3 mm edge)."""
    strength = depth * (0.5 - 0.5 * np.tanh((s - void_end) / 0.3))
    if gap is not None:
        g0, g1 = gap
        in_gap = (s > g0) & (s < g1)
        strength = np.where(in_gap, 0.15 * strength, strength)
    return tissue * (1.0 - strength) + rng.normal(0.0, noise, len(s))


def test_signal_loss_is_the_void_depth_whatever_the_tissue():
    rng = np.random.default_rng(1)
    s = np.arange(20.0, 36.0, STEP)  # the textured tissue only, 750-1400
    tissue = _tissue(s, rng)
    past = _frame(s, tissue, 26.0, rng)
    now = _frame(s, tissue, 29.0, rng)
    loss = signal_loss(now, past)
    grown = (s > 26.5) & (s < 28.5)
    beyond = s > 30.0
    assert np.median(loss[grown]) == pytest.approx(0.85, abs=0.05)
    assert abs(np.median(loss[beyond])) < 0.03
    # inside the void that was already there the ratio is floored, not noise
    assert np.abs(loss[s < 25.0]).max() < 0.15
    assert np.isnan(signal_loss(now, np.full_like(s, np.nan))).all()


def test_darkened_start_to_a_tenth_of_a_millimetre():
    s = np.arange(0.0, 20.0, STEP)
    loss = 0.8 * (0.5 + 0.5 * np.tanh((s - 7.0) / 0.2)) * (0.5 - 0.5 * np.tanh((s - 11.0) / 0.2))
    assert darkened_start(s, loss, 11.0, 0.4) == pytest.approx(7.0, abs=0.1)
    assert np.isnan(darkened_start(s, loss, 15.0, 0.4))  # nothing darkened just before 15 mm
    assert np.isnan(darkened_start(s, np.full_like(s, 0.8), 11.0, 0.4))  # no start in view


def test_moving_end_ignores_a_bright_structure_beyond_the_tip():
    # the robot's depth is 3 mm long: the static step nearest it is mostly the bright
    # structure's edge at 38 mm; what darkened since 3 mm ago ends at the void's end 33 mm
    static_err, moving_err = [], []
    for seed in range(10):
        rng = np.random.default_rng(seed)
        s = np.arange(20.0, 50.0, STEP)
        tissue = _tissue(s, rng)
        past = _frame(s, tissue, 30.0, rng)
        now = _frame(s, tissue, 33.0, rng)
        static = find_void_end(s, now, 36.0, 8.0, 20.0)
        static_err.append(static.arc_mm - 33.0)
        end = find_moving_end(s, signal_loss(now, past), 3.0, 36.0, 8.0)
        assert end is not None and end.moved
        moving_err.append(end.arc_mm - 33.0)
    assert np.sqrt(np.mean(np.square(static_err))) > 2.0
    assert np.sqrt(np.mean(np.square(moving_err))) < 0.15


def test_moving_end_rejects_the_start_of_a_gap_the_tip_has_entered():
    # the void fades from 31.5 mm (a gap): the tip at 33 mm, 3 mm further than in the
    # earlier frame, leaves only 30-31.5 mm darkened, its far edge standing still
    rng = np.random.default_rng(3)
    s = np.arange(20.0, 50.0, STEP)
    tissue = _tissue(s, rng)
    past = _frame(s, tissue, 30.0, rng, gap=(31.5, 40.0))
    now = _frame(s, tissue, 33.0, rng, gap=(31.5, 40.0))
    assert find_moving_end(s, signal_loss(now, past), 3.0, 35.0, 8.0) is None
    # the same void without the gap is found
    now = _frame(s, tissue, 33.0, rng)
    past = _frame(s, tissue, 30.0, rng)
    end = find_moving_end(s, signal_loss(now, past), 3.0, 35.0, 8.0)
    assert end is not None and end.arc_mm == pytest.approx(33.0, abs=0.3)


def test_no_motion_no_moving_end():
    rng = np.random.default_rng(5)
    s = np.arange(20.0, 50.0, STEP)
    tissue = _tissue(s, rng)
    a = _frame(s, tissue, 33.0, rng)
    b = _frame(s, tissue, 33.0, rng)
    assert find_moving_end(s, signal_loss(a, b), 3.0, 35.0, 8.0) is None
    # an advance no longer than the step windows cannot be measured
    assert find_moving_end(s, signal_loss(a, b), 1.5, 35.0, 8.0) is None


def test_tracker_finds_the_depth_bias_past_a_bright_structure_beyond_the_tip():
    # realistic simulation, seed 2: the robot reports the tip ~2 mm too deep and a bright
    # structure lies ~2 mm beyond the real tip, so the step nearest the robot's depth is
    # that structure's edge; the moving end confirms the real void's end within the
    # first 15 frames, the static end alone does not within 40 (without the entry
    # start, which would halve the robot's error: measured 0.49 mm with, 1.86 without)
    sim = simulate_sequence(SimulationConfig.realistic(seed=2))
    frames = list(zip(sim.frames, sim.truth.frames, strict=True))[:40]
    rms = {}
    for moving in (True, False):
        config = TrackerConfig(moving_end=moving, entry_start=False)
        tracker = NeedleTracker(sim.kinematics, config)
        errors = []
        for frame, truth in frames:
            r = tracker.step(frame)
            if truth.visible and r.tip_lps is not None and frame.instance >= 15:
                errors.append(float(np.linalg.norm(r.tip_lps - truth.tip)))
        rms[moving] = float(np.sqrt(np.mean(np.square(errors))))
    assert rms[True] < 1.0
    assert rms[False] > 1.5


def _early_along(sim, config: TrackerConfig, last: int):
    """(frame the image end was confirmed or None, along-needle tip RMSE mm of the
    visible frames 1..last)."""
    tracker = NeedleTracker(sim.kinematics, config)
    along, confirmed = [], None
    for frame, truth in zip(sim.frames, sim.truth.frames, strict=True):
        if frame.instance > last:
            break
        r = tracker.step(frame)
        if confirmed is None and tracker._end_confirmed:
            confirmed = frame.instance
        if truth.visible and r.tip_lps is not None:
            along.append(float((r.tip_lps - truth.tip) @ truth.direction))
    return confirmed, float(np.sqrt(np.mean(np.square(along))))


@pytest.mark.slow
def test_a_shorter_first_advance_confirms_the_end_sooner():
    # realistic straight seed 29 (a training seed): the robot is ~2.7 mm too deep; with
    # 1.4 mm of advance the moving end confirms the void's end at frame 14, with the
    # former 2.5 mm (windows 0.5-2 mm) not within 40 frames (the tentative ends off in
    # both, so that the RMSE shows the confirmation alone; static ends only before the
    # first frame to compare with, as when this was measured: with them also when the
    # moving end finds nothing, the 2.5 mm setting confirms at frame 28)
    sim = simulate_sequence(SimulationConfig.realistic(seed=29))
    short = _early_along(
        sim, TrackerConfig(tentative_sigma_mm=0.0, static_end_without_motion=False), 40
    )
    long = _early_along(
        sim,
        TrackerConfig(
            tentative_sigma_mm=0.0,
            moving_end_min_mm=2.5,
            moving_end_inner_mm=(0.5, 2.0),
            static_end_without_motion=False,
        ),
        40,
    )
    # measured: confirmed at 14, along RMSE 1.58 mm (frames 1-40); 2.5 mm: never, 2.69 mm
    assert short[0] is not None and short[0] <= 16
    assert long[0] is None
    assert short[1] < 1.75
    assert long[1] > 2.5
