"""Whole tracking runs do not change when the pixel values are mapped to ``a * I + b``.

Real MR DICOM carries an arbitrary scale (12-16 bit, any RescaleSlope) and sometimes
an intercept, so the value 0 need not mean "no signal". Every stage measures
intensities relative to the frame's own levels: the segmentation against both sides
of each point, the moving end's signal loss from the frame's no-signal level
(:func:`navapp.tracking.tip.no_signal_level`). Before the loss counted from that
level, mapping realistic straight seed 2 to ``16 I - 3000`` moved its tip RMSE from
0.57 to 2.70 mm.
"""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache

import numpy as np
import pytest

from navapp.tracking import NeedleTracker, TrackStatus
from navapp.tracking.simulator import SimulationConfig, simulate_sequence
from navapp.tracking.tip import no_signal_level, signal_loss


@lru_cache(maxsize=1)
def _sequence():
    # seed 2 of the benchmark (220 frames: the simulation draws depend on the count) is
    # the run the intercept changed most; its first 70 frames reach past the first
    # moving ends (the moving end is used until an image end is confirmed)
    return simulate_sequence(SimulationConfig.realistic(seed=2))


def _track(scale: float, offset: float):
    seq = _sequence()
    tracker = NeedleTracker(seq.kinematics)
    results = []
    for f in seq.frames[:70]:
        mapped = (f.pixels.astype(np.float64) * scale + offset).astype(np.float32)
        results.append(tracker.step(replace(f, pixels=mapped)))
    return results


@lru_cache(maxsize=1)
def _unmapped():
    return _track(1.0, 0.0)


@pytest.mark.parametrize(
    ("scale", "offset"),
    [(16.0, -3000.0), (16.0, 3000.0), (0.01, 7.0), (1.0, 10000.0)],
    ids=["16I-3000", "16I+3000", "0.01I+7", "I+10000"],
)
def test_a_whole_run_is_unchanged_by_scale_and_offset(scale, offset):
    base, mapped = _unmapped(), _track(scale, offset)
    assert [r.status for r in mapped] == [r.status for r in base]
    assert [r.tip_source for r in mapped] == [r.tip_source for r in base]
    tracked = [i for i, r in enumerate(base) if r.status is TrackStatus.TRACKED]
    assert len(tracked) > 50
    diff = max(float(np.linalg.norm(mapped[i].tip_lps - base[i].tip_lps)) for i in tracked)
    assert diff < 1e-3


def test_no_signal_level_follows_the_intercept_and_skips_nan():
    rng = np.random.default_rng(0)
    pixels = np.abs(rng.normal(0.0, 5.0, (40, 30))) + np.where(np.arange(30) > 10, 400.0, 0.0)
    low = pixels[::4].min()  # every 4th row is read
    assert low < 1.0
    assert no_signal_level(pixels) == pytest.approx(low)
    assert no_signal_level(16.0 * pixels - 3000.0) == pytest.approx(16.0 * low - 3000.0)
    with_nan = pixels.copy()
    with_nan[4, 4] = np.nan
    assert no_signal_level(with_nan) == pytest.approx(low)
    assert no_signal_level(np.full((4, 4), np.nan)) == 0.0


def test_signal_loss_counts_from_the_zero_it_is_given():
    rng = np.random.default_rng(1)
    past = 600.0 + rng.normal(0.0, 10.0, 200)
    now = past.copy()
    now[80:120] = rng.normal(0.0, 10.0, 40) ** 2 / 10.0  # the void grew here: no signal
    loss = signal_loss(now, past)
    for a, b in ((16.0, -3000.0), (0.2, 55.0)):
        mapped = signal_loss(a * now + b, a * past + b, zero=b)
        assert np.allclose(mapped, loss, atol=1e-12)
    # counted from 0 instead, the shifted values lose a different fraction
    assert not np.allclose(signal_loss(16.0 * now - 3000.0, 16.0 * past - 3000.0), loss, atol=0.05)
