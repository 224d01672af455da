"""The tip stage's faster paths give exactly what the general ones give (speed round 3)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from navapp.tracking import NeedleTracker
from navapp.tracking import tracker as tracker_module
from navapp.tracking.roi import StraightBand, line_lateral_offset
from navapp.tracking.simulator import SimulationConfig, simulate_sequence


class _RecordingTracker(NeedleTracker):
    """A tracker that keeps the arguments of every tip-stage call (the real stage runs)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.tip_calls: list[tuple] = []

    def _artifact_end(self, det, s_expected, s_kin, prior):
        self.tip_calls.append((det, s_expected))
        return super()._artifact_end(det, s_expected, s_kin, prior)


@pytest.fixture(scope="module")
def tip_calls():
    """(tracker, [(detection, expected tip arc)]) of straight simulated sequences."""
    calls = []
    tracker = None
    for kind, seed in (("thesis", 0), ("realistic", 1)):
        cfg = SimulationConfig.realistic() if kind == "realistic" else SimulationConfig()
        seq = simulate_sequence(replace(cfg, seed=seed, frames=40))
        tracker = _RecordingTracker(seq.kinematics)
        for frame in seq.frames:
            tracker.step(frame)
        calls += [(tracker, det, s) for det, s in tracker.tip_calls]
    assert len(calls) > 40
    return calls


def _general_straight_profile(tracker, det, s_expected):
    """_tip_profile's straight branch through a StraightBand and _along_lines (the
    general route the fast one replaces)."""
    c = tracker.config
    band = det.band
    step = band.step_y
    s, _, _ = tracker._tip_profile(det, s_expected)  # the same rows
    y_det = line_lateral_offset(band.shape, det.shape, s)
    reach = c.valley_offset_mm + 2.0 * step + float(np.max(np.abs(y_det)))
    n_half = int(np.ceil(reach / step))
    y = np.arange(-n_half, n_half + 1) * step
    tip_band = StraightBand(
        band.geometry, band.reference, band.shape, s, y, np.zeros(len(s)), all_inside=True
    )
    strip = tip_band.sample(det.pixels)
    rows = range(len(s))
    v = c.valley_offset_mm
    across = tracker_module._along_lines(tip_band, strip, y_det, -step, step, 3, rows)
    sides = tracker_module._along_lines(tip_band, strip, y_det, -v, 2.0 * v, 2, rows)
    centre = (across[:, 0] + across[:, 1] + across[:, 2]) / 3.0
    side = np.minimum(sides[:, 0], sides[:, 1])
    floor, top = det.strip_range
    visibility = (side - floor) / max(top - floor, 1e-12)
    centre[~(visibility >= c.min_visibility)] = np.nan
    return s, centre


def test_straight_tip_profile_equals_the_band_route(tip_calls):
    straight = 0
    for tracker, det, s_expected in tip_calls:
        if not (det.band.is_straight and det.shape.kappa == 0.0 and det.band.all_inside):
            continue
        straight += 1
        s, prof, _ = tracker._tip_profile(det, s_expected)
        s_ref, prof_ref = _general_straight_profile(tracker, det, s_expected)
        assert prof.dtype == prof_ref.dtype
        np.testing.assert_array_equal(s, s_ref)
        np.testing.assert_array_equal(prof, prof_ref)  # NaN where NaN
    assert straight > 40
