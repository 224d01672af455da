"""The tracker's faster paths give what the general ones give (up to float rounding)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navapp.geometry import PlaneGeometry
from navapp.tracking.curve import ArcShape, Reference
from navapp.tracking.hough import fit_arc, hough_lines_bounded, hough_tangent_arcs
from navapp.tracking.roi import StraightBand, column_mask_tables, straighten_band


def _noisy_line(seed: int, e: float = 1.1, phi: float = math.radians(3.0)):
    rng = np.random.default_rng(seed)
    s = rng.uniform(0, 60, 500)
    pts = ArcShape(e, phi, 0.0).points_local(s) + rng.normal(0, 0.3, (500, 2))
    pts = np.vstack([pts, rng.uniform([0, -10], [60, 10], (200, 2))])
    return pts, rng.uniform(0.2, 1.0, len(pts))


def _homogeneous(pts: np.ndarray) -> np.ndarray:
    h = np.ones((3, len(pts)))
    h[:2] = pts.T
    return h


@pytest.mark.parametrize("seed", range(4))
def test_line_hough_and_fit_on_homogeneous_points_match(seed):
    pts, w = _noisy_line(seed)
    args = (0.0, math.pi / 2, 6.0, math.radians(12.0), 0.4, math.radians(0.8))
    a = hough_lines_bounded(pts, w, *args)
    b = hough_lines_bounded(pts, w, *args, points_h=_homogeneous(pts))
    assert b.rho == pytest.approx(a.rho, abs=1e-9)
    assert b.theta == pytest.approx(a.theta, abs=1e-12)
    assert b.votes == pytest.approx(a.votes, rel=1e-12)
    start = ArcShape(a.rho / math.cos(a.theta - math.pi / 2), a.theta - math.pi / 2)
    f1 = fit_arc(pts, w, start, band_mm=2.5, fit_kappa=False, s_range=(-1.0, 55.0))
    f2 = fit_arc(
        pts,
        w,
        start,
        band_mm=2.5,
        fit_kappa=False,
        s_range=(-1.0, 55.0),
        points_h=_homogeneous(pts),
    )
    assert (f1.inliers == f2.inliers).all()
    assert f2.shape.e == pytest.approx(f1.shape.e, abs=1e-12)
    assert f2.shape.phi == pytest.approx(f1.shape.phi, abs=1e-14)
    np.testing.assert_allclose(f2.covariance, f1.covariance, rtol=1e-9, atol=1e-20)
    assert f2.rms == pytest.approx(f1.rms, rel=1e-12)


def test_line_hough_with_zero_weights_inside_still_votes():
    pts, _ = _noisy_line(7)
    w = np.zeros(len(pts))
    peak = hough_lines_bounded(pts, w, 0.0, math.pi / 2, 6.0, points_h=_homogeneous(pts))
    assert peak is not None and peak.votes == 0.0
    assert hough_lines_bounded(pts + np.array([0.0, 40.0]), w, 0.0, math.pi / 2, 6.0) is None


def test_tangent_arc_hough_ignores_points_at_the_start_and_votes_in_order():
    rng = np.random.default_rng(2)
    truth = ArcShape(0.5, math.radians(2.0), 1.0 / 200.0)
    pts = truth.points_local(rng.uniform(0, 60, 400)) + rng.normal(0, 0.2, (400, 2))
    pts = np.vstack([pts, [[0.0, 0.5], [0.0, 0.0]]])  # at (or next to) a start point
    w = rng.uniform(0.5, 1.0, len(pts))
    peak = hough_tangent_arcs(
        pts,
        w,
        (-2, 2),
        0.5,
        (math.radians(-6), math.radians(6)),
        math.radians(1.0),
        (0.0, 0.01),
        0.001,
    )
    assert peak.shape.kappa == pytest.approx(truth.kappa, abs=0.001)
    far = pts + np.array([0.0, 300.0])  # nothing inside the kappa range
    assert hough_tangent_arcs(far, w, (-2, 2), 0.5, (-0.1, 0.1), 0.02, (0.0, 0.001), 0.0005) is None


def test_straight_band_homogeneous_local_coordinates_match_to_local():
    g = PlaneGeometry.from_centre(
        np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), (0.5, 0.5), 200, 200
    )
    ref = Reference(np.array([10.0, 20.0]), np.array([math.cos(0.4), math.sin(0.4)]))
    shape = ArcShape(0.7, 0.05, 0.0)
    s = np.arange(-2.0, 40.0, 0.7)
    y = np.arange(-20, 21) * 0.5
    band = StraightBand(g, ref, shape, s, y, np.full(len(s), 5.0), all_inside=True)
    rows = np.array([0, 3, 10, 50])
    cols = np.array([0.0, 7.25, 20.0, 40.0])
    h = band.to_local_h(rows, cols)
    assert (h[2] == 1.0).all()
    # the same points from the band's curve, by the general formula
    centre, tang = shape.points_local(s[rows]), shape.tangents_local(s[rows])
    yy = y[0] + cols * band.step_y
    expected = np.column_stack([centre[:, 0] - yy * tang[:, 1], centre[:, 1] + yy * tang[:, 0]])
    np.testing.assert_allclose(h[:2].T, expected, atol=1e-12)
    np.testing.assert_allclose(band.to_local(rows, cols), expected, atol=1e-12)


@pytest.mark.parametrize("fit_kappa", [False, True])
def test_fit_without_weights_is_the_fit_with_unit_weights(fit_kappa):
    pts, _ = _noisy_line(11)
    ones = np.ones(len(pts))
    start = ArcShape(1.0, math.radians(3.0), 0.0)
    a = fit_arc(pts, ones, start, band_mm=2.5, fit_kappa=fit_kappa, iterations=2)
    b = fit_arc(pts, None, start, band_mm=2.5, fit_kappa=fit_kappa, iterations=2)
    assert (a.inliers == b.inliers).all()
    assert (b.shape.e, b.shape.phi, b.shape.kappa) == (a.shape.e, a.shape.phi, a.shape.kappa)
    np.testing.assert_array_equal(b.covariance, a.covariance)
    assert b.rms == a.rms


@pytest.mark.parametrize("seed", range(6))
def test_band_masks_from_row_tables_equal_the_broadcast_masks(seed):
    rng = np.random.default_rng(seed)
    g = PlaneGeometry.from_centre(
        np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), (0.352, 0.352), 256, 256
    )
    # the band partly leaves the frame for odd seeds (the masks then also need inside_frame)
    point = np.array([30.0, 30.0]) if seed % 2 == 0 else np.array([3.0, 45.0])
    ref = Reference(point, np.array([math.cos(0.3 * seed), math.sin(0.3 * seed)]))
    shape = ArcShape(rng.uniform(-1, 1), rng.uniform(-0.1, 0.1), 0.0)
    step = 0.352
    widths = rng.uniform(1.0, 9.0, 3)

    def half_width(s):
        hw = widths[0] + widths[1] * s / 40.0
        # some half widths exactly on a column's |y| (the comparison's boundary)
        hw[::7] = np.round(hw[::7] / step) * step
        return hw

    band = straighten_band(g, ref, shape, -2.0, 30.0, half_width, 10.0, step, 0.704)
    assert band is not None and band.all_inside == (seed % 2 == 0)
    k = int(rng.integers(1, 9))
    tables = column_mask_tables(len(band.y) // 2, k)
    for gap in (0.0, 1.0, float(np.abs(band.y[3]))):
        inside, ring = band.masks_by_table(tables, gap, 3)
        expected_ring = ~band.band_mask(gap)[::3] & band.inside_frame[::3]
        expected_ring[:, :k] = False
        expected_ring[:, -k:] = False
        np.testing.assert_array_equal(inside, band.band_mask())
        np.testing.assert_array_equal(ring, expected_ring)


def test_column_extremes_equal_the_short_axis_reductions():
    from navapp.tracking.tracker import _column_extreme

    rng = np.random.default_rng(3)
    values = rng.normal(size=(40, 9)).astype(np.float32)
    values[5, 2] = np.nan
    for start, stop in ((0, 1), (0, 3), (2, 7), (4, 9)):
        np.testing.assert_array_equal(
            _column_extreme(np.minimum, values, start, stop), values[:, start:stop].min(axis=1)
        )
        np.testing.assert_array_equal(
            _column_extreme(np.maximum, values, start, stop), values[:, start:stop].max(axis=1)
        )
