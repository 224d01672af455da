"""The tip stage's faster paths give exactly what the general ones give (speed round 3)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from navapp.tracking import NeedleTracker
from navapp.tracking import tracker as tracker_module
from navapp.tracking.curve import ArcShape
from navapp.tracking.roi import StraightBand, line_lateral_coefficients, line_lateral_offset
from navapp.tracking.simulator import SimulationConfig, simulate_sequence
from navapp.tracking.stats import median_rows, median_sorted, percentile
from navapp.tracking.tip import darkened_start, find_void_end, profile_noise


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
        assert prof_ref.dtype == np.float32 and prof.dtype == np.float64
        np.testing.assert_array_equal(s, s_ref)
        np.testing.assert_array_equal(prof, prof_ref.astype(np.float64))  # NaN where NaN
    assert straight > 40


def _numpy_void_end(s, v, expected_mm, search_mm, noise, inner_mm, min_step=4.0, rel=0.2):
    """find_void_end with its selection and refinement in numpy arrays (the formulation
    the Python-float one replaced): (end, sigma, contrast) or None."""
    s, v = np.asarray(s, dtype=np.float64), np.asarray(v, dtype=np.float64)
    step = float(s[1] - s[0])
    a, b = max(round(inner_mm[0] / step), 1), max(round(inner_mm[1] / step), 1)
    n = len(v)
    first = max(int(s.searchsorted(expected_mm - search_mm, side="left")), b)
    stop = min(int(s.searchsorted(expected_mm + search_mm, side="right")), n - b)
    if len(s) < 8 or stop - first < 3:
        return None
    idx = np.arange(first, stop)
    before = np.median(np.stack([v[j - b : j - a + 1] for j in idx]), axis=1)
    beyond = np.median(np.stack([v[j + a : j + b + 1] for j in idx]), axis=1)
    ok = np.isfinite(before) & np.isfinite(beyond)
    stepv = np.where(ok, beyond - before, -np.inf)
    noise = max(float(noise), 1e-12)
    best_val = float(stepv.max())
    if not np.isfinite(best_val) or best_val < min_step * noise:
        return None
    inner = stepv[1:-1]
    peaks = (inner >= stepv[:-2]) & (inner >= stepv[2:])
    peaks &= inner >= max(rel * best_val, min_step * noise)
    cand = peaks.nonzero()[0] + 1
    if len(cand) == 0:
        cand = np.array([int(stepv.argmax())])
    j = int(cand[np.abs(s[cand + first] - expected_mm).argmin()])
    i = first + j
    half = 0.5 * (before[j] + beyond[j])
    lo_i, hi_i = max(i - b, 0), min(i + b, n - 2)
    seg = v[lo_i : hi_i + 2]
    cross = ((seg[:-1] < half) & (seg[1:] >= half)).nonzero()[0]
    if len(cross):
        k = int(cross[np.abs(cross + lo_i - i).argmin()]) + lo_i
        frac = (half - v[k]) / max(v[k + 1] - v[k], 1e-12)
        end = float(s[k] + frac * step)
        slope = (v[k + 1] - v[k]) / step
    else:
        end = float(s[i])
        slope = stepv[j] / max(inner_mm[1], step)
    sigma = max(0.25, noise / max(abs(slope), 1e-12))
    return end, float(sigma), float(stepv[j] / noise)


@pytest.mark.parametrize("seed", range(3))
def test_find_void_end_equals_its_numpy_formulation(seed):
    rng = np.random.default_rng(seed)
    found = 0
    for trial in range(400):
        m = int(rng.integers(8, 100))
        s = np.arange(m) * float(rng.choice([0.352, 0.25, 0.5])) + float(rng.uniform(-5, 30))
        end_at = float(rng.uniform(s[0], s[-1]))
        prof = np.where(s < end_at, 100.0, 1000.0) + rng.normal(0, rng.choice([1, 30, 200]), m)
        if trial % 4 == 1:
            prof = np.round(prof / 50) * 50  # equal steps and equally near candidates
        if trial % 4 >= 2:
            k = int(rng.integers(0, m))
            prof[k : k + int(rng.integers(1, 20))] = np.nan
        if trial % 5 == 0:
            prof = prof.astype(np.float32)
        expected = float(rng.uniform(s[0] - 5, s[-1] + 5))
        search = float(rng.choice([3.0, 8.0, 20.0]))
        noise = float(rng.choice([1.0, 10.0, 100.0]))
        inner = (0.5, 2.0) if trial % 3 == 0 else (1.0, 3.5)
        got = find_void_end(s, prof, expected, search, noise, inner_mm=inner)
        want = _numpy_void_end(s, prof, expected, search, noise, inner)
        if want is None:
            assert got is None
            continue
        found += 1
        assert (got.arc_mm, got.sigma_mm, got.contrast) == want
    assert found > 50


@pytest.mark.parametrize("k", [3, 8, 9, 16, 17, 26])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_median_rows_nan_rows_and_even_medians_as_numpy(k, dtype):
    rng = np.random.default_rng(k)
    a = rng.normal(0, 100, (60, k))
    a[rng.random(a.shape) < 0.05] = np.nan
    a[rng.random(a.shape) < 0.02] = -np.nan
    a[rng.random(a.shape) < 0.03] = np.inf
    a = a.astype(dtype)
    want = np.median(a.astype(np.float64), axis=1)  # (median_rows computes in float64)
    np.testing.assert_array_equal(median_rows(a), want)
    np.testing.assert_array_equal(median_rows(a.copy(), overwrite_input=True), median_rows(a))


@pytest.mark.parametrize("gap", [2.0, 3.0, 4.5])
def test_find_void_end_ties_as_numpy(gap):
    """Two equal steps equally far from the expectation, flat-topped (equal) step
    values: the first of equally near candidates wins, as argmin's."""
    s = np.arange(80) * 0.5
    prof = np.full(len(s), 100.0)
    prof[(s >= 20.0 - gap) & (s < 20.0)] = 1000.0
    prof[s >= 20.0 + gap] = 1000.0
    for expected in (20.0, 20.0 + 0.5 * gap, 20.0 - 0.25):
        got = find_void_end(s, prof, expected, 12.0, 1.0)
        want = _numpy_void_end(s, prof, expected, 12.0, 1.0, (1.0, 3.5))
        assert want is not None
        assert (got.arc_mm, got.sigma_mm, got.contrast) == want


@pytest.mark.parametrize("seed", range(3))
def test_profile_noise_and_median_sorted_equal_the_percentile_formulation(seed):
    rng = np.random.default_rng(seed)
    for trial in range(300):
        n = int(rng.integers(1, 150))
        x = rng.normal(0, 10 ** float(rng.uniform(-3, 4)), n)
        if trial % 3 == 0:
            x = np.round(x)  # equal values
        if trial % 5 == 0:
            x = x.astype(np.float32)
        assert median_sorted(np.sort(x.astype(np.float64))) == percentile(x, 50.0)
        d = x[1:].astype(np.float64) - x[:-1]
        want = 0.0
        if len(d):
            want = 1.4826 * percentile(np.abs(d - percentile(d, 50.0)), 50.0) / math.sqrt(2.0)
        assert profile_noise(x) == want


def test_line_lateral_coefficients_in_floats_equal_the_array_offsets():
    rng = np.random.default_rng(11)
    for _ in range(200):
        base = ArcShape(float(rng.normal(0, 3)), float(rng.normal(0, 0.3)), 0.0)
        other = ArcShape(float(rng.normal(0, 3)), float(rng.normal(0, 0.3)), 0.0)
        s = np.arange(float(rng.uniform(-5, 40)), 80.0, 0.352)
        intercept, slope = line_lateral_coefficients(base, other)
        want = line_lateral_offset(base, other, s)
        assert [intercept + slope * x for x in s.tolist()] == want.tolist()


def _numpy_darkened_start(s, loss, end_mm, min_loss):
    """darkened_start with its backward scan as numpy calls (the replaced formulation)."""
    j = int(np.searchsorted(s, end_mm)) - 1
    if j < 1 or j >= len(s) or not loss[j] >= min_loss:
        return float("nan")
    below = np.nonzero(~(loss[: j + 1] >= min_loss))[0]
    if len(below) == 0:
        return float("nan")
    k = int(below[-1])
    if not np.isfinite(loss[k]):
        return float("nan")
    frac = (min_loss - loss[k]) / max(loss[k + 1] - loss[k], 1e-12)
    return float(s[k] + frac * (s[k + 1] - s[k]))


def test_darkened_start_equals_its_numpy_formulation():
    rng = np.random.default_rng(4)
    seen = 0
    for trial in range(2000):
        m = int(rng.integers(3, 80))
        s = np.arange(m) * 0.352 + float(rng.uniform(-5, 30))
        loss = rng.uniform(-0.2, 1.0, m)
        if trial % 3 == 0:
            loss[rng.random(m) < 0.2] = np.nan
        if trial % 4 == 0:
            loss = np.round(loss, 1)  # samples exactly at the level
        end_mm = float(rng.uniform(s[0] - 1, s[-1] + 1))
        for min_loss in (0.3, float(rng.uniform(0, 1))):
            want = _numpy_darkened_start(s, loss, end_mm, min_loss)
            got = darkened_start(s, loss, end_mm, min_loss)
            assert (math.isnan(want) and math.isnan(got)) or got == want
            seen += not math.isnan(want)
    assert seen > 100
