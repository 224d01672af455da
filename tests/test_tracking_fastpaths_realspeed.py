"""The realistic-sequence paths made faster in speed round 4 give exactly what the
general ones give (seeded inputs, exact equality)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from tracking_references import along_with_clip

from navapp.tracking import NeedleTracker
from navapp.tracking import tracker as tracker_module
from navapp.tracking.curve import ArcShape
from navapp.tracking.hough import fit_arc
from navapp.tracking.simulator import SimulationConfig, simulate_sequence


def _edge_cuts_per_side(prof, floor, left_lv, right_lv, mid, step):
    """The edge cuts of _refine_on_edges as written before round 4 (rows already kept)."""
    n = len(floor)
    left, right = prof[:, mid::-1], prof[:, mid:]
    width_lr = max(left.shape[1], right.shape[1])
    if left.shape[1] == right.shape[1]:
        seg = np.concatenate((left, right), dtype=np.float64)
    else:
        seg = np.full((2 * n, width_lr), np.nan)
        seg[:n, : left.shape[1]] = left
        seg[n:, : right.shape[1]] = right
    level = 0.5 * (np.concatenate([floor, floor]) + np.concatenate([left_lv, right_lv]))
    above = seg >= level[:, None]
    first = above.argmax(axis=1)
    r2 = np.arange(2 * n)
    found = above[r2, first] & (first > 0)
    j1 = np.maximum(first, 1)
    a = seg[r2, j1 - 1]
    b = seg[r2, j1]
    frac = ((level - a) / np.maximum(b - a, 1e-12)).clip(0.0, 1.0)
    pos = (j1 - 1 + frac) * step
    cut = np.where(found, pos, np.nan)
    cuts = (-cut[:n], cut[n:])
    width = cuts[1] - cuts[0]
    centre_off = 0.5 * (cuts[0] + cuts[1])
    good = np.isfinite(centre_off) & (width > 0.5) & (width < 2 * 5.0 - 1.0)
    return width, centre_off, good


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("off_centre", [0, 3])
def test_edge_cuts_equal_the_per_side_cuts_of_the_kept_rows(dtype, off_centre):
    rng = np.random.default_rng(7 + off_centre)
    step = 0.3125
    for _ in range(300):
        rows, cols = int(rng.integers(8, 60)), 33
        x = (np.arange(cols) - cols // 2) * step - rng.normal(0.0, 0.6)
        depth = rng.uniform(0.0, 1.0, (rows, 1))
        half = rng.uniform(0.5, 3.0, (rows, 1))
        prof = (1.0 - depth * np.exp(-((x / half) ** 2))).astype(dtype)
        prof += rng.normal(0.0, rng.uniform(0.0, 0.2), prof.shape).astype(dtype)
        if rng.random() < 0.2:  # flat rows: a side without a cut
            prof[rng.random(rows) < 0.3] = dtype(0.5)
        mid = cols // 2 - off_centre
        floor = prof[:, mid - 2 : mid + 3].min(axis=1)
        left_lv = np.median(prof[:, :5], axis=1)
        right_lv = np.median(prof[:, -5:], axis=1)
        ok = rng.random(rows) < 0.8
        side_lv = np.concatenate((left_lv, right_lv))
        width, centre_off = tracker_module._edge_cuts(prof, floor, side_lv, mid, step)
        good = (width > 0.5) & (width < 2 * 5.0 - 1.0)
        good &= ok
        w_ref, c_ref, g_ref = _edge_cuts_per_side(
            prof[ok], floor[ok], left_lv[ok], right_lv[ok], mid, step
        )
        np.testing.assert_array_equal(good[ok], g_ref)
        assert not good[~ok].any()
        assert width[good].tobytes() == w_ref[g_ref].tobytes()
        assert centre_off[good].tobytes() == c_ref[g_ref].tobytes()


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("n_side", [4, 5])
def test_both_sides_median_equals_two_medians(dtype, n_side):
    rng = np.random.default_rng(11 + n_side)
    for _ in range(200):
        prof = rng.normal(0.0, 1.0, (int(rng.integers(8, 60)), 33)).astype(dtype)
        left, right = slice(0, n_side), slice(33 - n_side, 33)
        stacked = tracker_module.median_rows(
            np.concatenate((prof[:, left], prof[:, right])), finite=True, overwrite_input=True
        )
        two = np.concatenate(
            (
                tracker_module.median_rows(prof[:, left], finite=True),
                tracker_module.median_rows(prof[:, right], finite=True),
            )
        )
        assert stacked.tobytes() == two.tobytes()


class _AlongRecorder(NeedleTracker):
    """A tracker that keeps the arguments of every _along call (the real one runs)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.along_calls: list[tuple] = []

    def _along(self, band, values, shape, offsets, rows=None):
        self.along_calls.append((band, values, shape, offsets, rows))
        return NeedleTracker._along(band, values, shape, offsets, rows)


def test_along_without_the_mask_equals_the_masked_read():
    """Curved bands of a realistic sequence, their fits shifted so that some positions
    leave the band (the masked path) and most do not (the fast one)."""
    seq = simulate_sequence(replace(SimulationConfig.realistic(), curved=True, seed=1, frames=30))
    tracker = _AlongRecorder(seq.kinematics)
    for frame in seq.frames:
        tracker.step(frame)
    assert tracker.along_calls
    rng = np.random.default_rng(2)
    fast = 0
    for band, values, shape, offsets, rows in tracker.along_calls:
        y_fit = shape if isinstance(shape, np.ndarray) else band.lateral_of(shape)
        idx = np.arange(values.shape[0]) if rows is None else rows
        if idx.dtype == bool:
            idx = idx.nonzero()[0]
        for shift in (0.0, float(rng.normal(0.0, 2.0)), 50.0):
            y = y_fit + shift
            got = NeedleTracker._along(band, values, y, offsets, idx)
            want = along_with_clip(band, values, y.copy(), offsets, idx)
            assert got.tobytes() == want.tobytes()
            fast += bool(np.isfinite(got).all())
    assert fast > 0


def test_arc_fit_with_unit_weights_equals_explicit_ones():
    """fit_arc's unit-weight arc path (no ones array, the count as the weights' sum)
    against the general weighted path given ones."""
    rng = np.random.default_rng(13)
    fitted = 0
    for _ in range(300):
        kappa = float(rng.uniform(-0.02, 0.02))
        truth = ArcShape(float(rng.normal(0, 1)), float(rng.normal(0, 0.05)), kappa)
        s = np.sort(rng.uniform(0.0, 60.0, int(rng.integers(10, 400))))
        pts = truth.points_local(s) + rng.normal(0.0, rng.uniform(0.05, 0.6), (len(s), 2))
        start = ArcShape(
            truth.e + float(rng.normal(0, 0.3)),
            truth.phi + float(rng.normal(0, 0.01)),
            kappa + float(rng.normal(0, 0.002)),
        )
        kw = dict(
            band_mm=float(rng.uniform(0.8, 3.0)), fit_kappa=True, iterations=int(rng.integers(1, 4))
        )
        got = fit_arc(pts, None, start, **kw)
        want = fit_arc(pts, np.ones(len(pts)), start, **kw)
        if want is None:
            assert got is None
            continue
        fitted += 1
        assert got.shape == want.shape
        assert got.rms == want.rms and got.inlier_extent == want.inlier_extent
        for name in ("covariance", "inliers", "s", "lateral"):
            assert getattr(got, name).tobytes() == getattr(want, name).tobytes()
    assert fitted > 200
