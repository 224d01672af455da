"""The void's proximal start: the robot's entry error along the needle from the first frames.

Realistic straight seed 18 (a training seed): the robot's tip is ~3 mm too deep (entry
~1.5 mm too far back along the needle, depth bias 1 mm, scale +2 %) and the tip runs
through dark tissue, so the image end is confirmed late. Where the void starts shows the
entry error; the robot's own depth error remains. Then: an entry outside the frame and a
needle that comes from air (no signal before the entry) leave the tracker as it was.
The option is off by default (opt-in): the start reads ~0.5 mm before the real entry.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from navapp.tracking import NeedleTracker
from navapp.tracking.simulator import SimulationConfig, simulate_sequence
from navapp.tracking.tracker import TrackerConfig


@pytest.fixture(scope="module")
def seed18():
    return simulate_sequence(SimulationConfig.realistic(seed=18))


def _track(kinematics, frames, config: TrackerConfig):
    tracker = NeedleTracker(kinematics, config)
    return tracker, [tracker.step(f) for f in frames]


def _along_rms(results, truths) -> float:
    along = [
        float((r.tip_lps - t.tip) @ t.direction)
        for r, t in zip(results, truths, strict=True)
        if t.visible and r.tip_lps is not None
    ]
    return float(np.sqrt(np.mean(np.square(along))))


@pytest.mark.slow
def test_the_start_measures_the_entry_error_along_the_needle(seed18):
    frames, truths = seed18.frames[:12], seed18.truth.frames[:12]
    geometry = frames[0].geometry
    true_entry = geometry.pixel_to_patient(np.array([seed18.config.entry_pixel]))[0]
    direction = truths[0].direction
    # where the real entry lies along the needle from the robot's (mm): measured -2.04
    entry_error = float((true_entry - seed18.kinematics.entry_point) @ direction)
    # the tentative moving ends off in both: the start alone
    on_config = TrackerConfig(entry_start=True, tentative_sigma_mm=0.0)
    tracker, on = _track(seed18.kinematics, frames, on_config)
    _, off = _track(seed18.kinematics, frames, TrackerConfig(tentative_sigma_mm=0.0))
    starts = np.asarray(tracker._entry_starts)
    # measured starts -2.00, -2.12, -2.37 (errors 0.56-0.93 mm: the void's start reads
    # a little before the entry in these frames, see the README's known limits)
    assert len(starts) >= 3
    assert np.abs(starts[:3] - entry_error).max() < 1.0
    assert np.all(starts[:3] < 0.0)
    # along-needle tip RMSE of frames 1-12 (no image end confirmed yet in either):
    # measured 1.73 mm with the start, 2.98 mm without (the robot's own +1.6 mm remain)
    assert _along_rms(on, truths) < 1.9
    assert _along_rms(off, truths) > 2.8


def test_an_entry_outside_the_frame_changes_nothing():
    # the needle enters at the frame's left edge: nothing before the entry is in the frame
    cfg = SimulationConfig.realistic(seed=18, frames=25, entry_pixel=(2.0, 40.0))
    sim = simulate_sequence(cfg)
    tracker, on = _track(sim.kinematics, sim.frames, TrackerConfig(entry_start=True))
    _, off = _track(sim.kinematics, sim.frames, TrackerConfig())
    assert tracker._entry_starts == []
    assert [r.status for r in on] == [r.status for r in off]
    for a, b in zip(on, off, strict=True):
        if a.tip_pixel is not None:
            np.testing.assert_allclose(a.tip_pixel, b.tip_pixel, atol=1e-9)


def test_a_needle_that_comes_from_air_changes_nothing():
    # no signal before the entry (air outside the skin): the void starts without a step
    cfg = SimulationConfig.realistic(seed=18, frames=25)
    sim = simulate_sequence(cfg)
    rows, cols = sim.frames[0].pixels.shape
    c, r = np.meshgrid(np.arange(cols), np.arange(rows))
    angle = np.radians(cfg.insertion_angle_deg)
    ahead = (c - cfg.entry_pixel[0]) * np.cos(angle) + (r - cfg.entry_pixel[1]) * np.sin(angle)
    air = ahead < 0.0
    frames = []
    for f in sim.frames:
        pixels = f.pixels.copy()
        pixels[air] = float(np.percentile(pixels, 1.0))
        frames.append(dataclasses.replace(f, pixels=pixels))
    tracker, on = _track(sim.kinematics, frames, TrackerConfig(entry_start=True))
    _, off = _track(sim.kinematics, frames, TrackerConfig())
    assert not tracker._entry_done
    assert [r.status for r in on] == [r.status for r in off]
    for a, b in zip(on, off, strict=True):
        if a.tip_pixel is not None:
            np.testing.assert_allclose(a.tip_pixel, b.tip_pixel, atol=1e-9)
