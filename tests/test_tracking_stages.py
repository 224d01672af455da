"""Segmentation, Hough transforms, refit, tip and Kalman filter on seeded synthetic data."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tracking_frames import background

from navapp.tracking.curve import ArcShape
from navapp.tracking.hough import (
    fit_arc,
    hough_circles_bounded,
    hough_lines_bounded,
    hough_tangent_arcs,
)
from navapp.tracking.kalman import CHI2_999, KalmanFilter, mahalanobis_squared, predict, update
from navapp.tracking.result import TipSource
from navapp.tracking.segmentation import darkness_level, valley_darkness
from navapp.tracking.tip import find_void_end, fuse_tip, tip_source_for_weight


# ------------------------------------------------------------------ segmentation
def _strip_with_needle(rng, scale=1.0, offset=0.0, depth=0.8):
    """A straightened band (rows along the needle): texture, a 5 px dark void at column 40."""
    img = background(rng, (200, 81), level=2000.0)
    cols = np.arange(81)
    cover = np.clip(2.5 + 0.5 - np.abs(cols - 40.0), 0, 1)[None, :]
    img = img * (1.0 - depth * cover)
    return (scale * img + offset).astype(np.float32)


@pytest.mark.parametrize(("scale", "offset"), [(255.0 / 4095.0, 0.0), (0.173, -25.0), (1.0, 0.0)])
def test_valley_response_is_invariant_to_the_value_scale(scale, offset):
    ref = valley_darkness(_strip_with_needle(np.random.default_rng(1)), 8, 1.0)
    got = valley_darkness(_strip_with_needle(np.random.default_rng(1), scale, offset), 8, 1.0)
    assert np.allclose(got, ref, atol=2e-3)


def test_level_separates_the_needle_from_its_surroundings_in_8_and_12_bit():
    for scale in (255.0 / 4095.0, 1.0):  # 8-bit-like and 12-bit
        strip = _strip_with_needle(np.random.default_rng(2), scale)
        resp = valley_darkness(strip, 8, 1.0)
        ring = np.r_[0:28, 53:81]
        level = darkness_level(resp[:, ring].ravel())
        needle = resp[:, 39:42]
        assert level.usable
        assert np.mean(needle > level.level) > 0.95  # the void passes
        assert np.mean(resp[:, ring] > level.level) < 0.06  # the tissue does not


def test_an_edge_is_not_a_valley_and_flat_images_give_nothing():
    edge = np.zeros((50, 60), np.float32)
    edge[:, 30:] = 3000.0
    assert float(np.max(valley_darkness(edge, 8, 1.0)[:, 12:48])) < 1e-3
    for value in (0.0, 4095.0):
        flat = np.full((50, 60), value, np.float32)
        assert not np.any(valley_darkness(flat, 8, 1.0))
        assert not darkness_level(valley_darkness(flat, 8, 1.0).ravel()).usable


# ------------------------------------------------------------------------ Hough
def _line_points(rng, e, phi, length=60.0, n=600, noise=0.3):
    s = rng.uniform(0, length, n)
    pts = ArcShape(e, phi, 0.0).points_local(s)
    return pts + rng.normal(0, noise, pts.shape)


def test_bounded_line_hough_finds_the_line_and_the_refit_sharpens_it():
    rng = np.random.default_rng(3)
    e, phi = 1.3, math.radians(4.0)
    pts = np.vstack([_line_points(rng, e, phi), rng.uniform([0, -10], [60, 10], (300, 2))])
    w = np.ones(len(pts))
    peak = hough_lines_bounded(
        pts,
        w,
        0.0,
        math.pi / 2,
        drho=6.0,
        dtheta=math.radians(15),
        rho_step=0.5,
        theta_step=math.radians(1.0),
    )
    found_phi = peak.theta - math.pi / 2
    assert found_phi == pytest.approx(phi, abs=math.radians(0.5))
    assert peak.rho / math.cos(found_phi) == pytest.approx(e, abs=0.3)
    fit = fit_arc(
        pts, w, ArcShape(peak.rho / math.cos(found_phi), found_phi), band_mm=1.5, fit_kappa=False
    )
    assert fit.shape.e == pytest.approx(e, abs=0.05)
    assert fit.shape.phi == pytest.approx(phi, abs=math.radians(0.1))
    assert fit.covariance[0, 0] > 0 and fit.covariance[2, 2] == 0


def test_line_hough_outside_its_window_sees_nothing():
    pts = _line_points(np.random.default_rng(4), 30.0, 0.0)
    assert hough_lines_bounded(pts, None, 0.0, math.pi / 2, drho=5.0) is None


def test_tangent_arc_hough_and_refit_recover_the_curvature():
    rng = np.random.default_rng(5)
    truth = ArcShape(0.8, math.radians(-3.0), 1.0 / 150.0)
    pts = truth.points_local(rng.uniform(0, 70, 800)) + rng.normal(0, 0.3, (800, 2))
    pts = np.vstack([pts, rng.uniform([0, -12], [70, 12], (300, 2))])
    w = np.ones(len(pts))
    peak = hough_tangent_arcs(
        pts,
        w,
        (-4, 4),
        0.5,
        (math.radians(-10), math.radians(10)),
        math.radians(1.0),
        (0.0, 0.015),
        0.001,
    )
    assert peak.shape.kappa == pytest.approx(truth.kappa, abs=0.0015)
    fit = fit_arc(pts, w, peak.shape, band_mm=2.0, fit_kappa=True)
    tip_err = np.linalg.norm(fit.shape.points_local([70.0]) - truth.points_local([70.0]))
    assert tip_err < 0.15
    assert fit.shape.kappa == pytest.approx(truth.kappa, abs=3e-4)


def test_thesis_circle_hough_finds_a_tight_arc():
    rng = np.random.default_rng(6)
    a, b, r = 40.0, -20.0, 60.0
    ang = rng.uniform(0.2, 1.4, 400)
    pts = np.column_stack([a + r * np.cos(ang), b + r * np.sin(ang)]) + rng.normal(0, 0.2, (400, 2))
    peak = hough_circles_bounded(pts, None, a + 2, b - 2, r * 1.04, 5.0, 5.0, 0.1, 1.0)
    # within about one bin (1 unit) on every axis
    assert peak.a == pytest.approx(a, abs=1.5)
    assert peak.b == pytest.approx(b, abs=1.5)
    assert peak.r == pytest.approx(r, abs=1.5)


def test_large_radius_arcs_tangent_parameters_are_well_conditioned_abr_are_not():
    """Why navapp tracks (e, phi, kappa): same noisy arcs, same fit, two parametrisations.

    A 500 mm radius needle seen over 50 mm: the spread of the fitted centre and radius
    is tens of millimetres while the tip (what matters) moves by a fraction of one;
    the tangent parameters' spreads are of the order of the tip's.
    """
    truth = ArcShape(0.0, 0.0, 1.0 / 500.0)
    abr, tangent, tips = [], [], []
    for seed in range(40):
        rng = np.random.default_rng(100 + seed)
        pts = truth.points_local(rng.uniform(0, 50, 400)) + rng.normal(0, 0.35, (400, 2))
        fit = fit_arc(
            pts, np.ones(len(pts)), ArcShape(0, 0, 1.0 / 450.0), band_mm=2.0, fit_kappa=True
        )
        sh = fit.shape
        p0, _t, n = sh.start_local()
        centre = p0 + n / sh.kappa
        abr.append([centre[0], centre[1], 1.0 / sh.kappa])
        tangent.append([sh.e, sh.phi * 50.0, sh.kappa * 50.0**2 / 2])  # mm at the tip
        tips.append(sh.points_local([50.0])[0])
    abr_sd = np.std(abr, axis=0)
    tangent_sd = np.std(tangent, axis=0)
    tip_sd = float(np.sqrt(np.sum(np.var(tips, axis=0))))
    assert tip_sd < 0.3
    assert np.all(abr_sd[1:] > 30 * tip_sd)  # centre row and radius: tens of mm
    assert np.all(tangent_sd < 0.1 * abr_sd[1:].min())  # each tangent term: a fraction of a mm
    # the filter's conditioning: covariance of (a, b, r) is nearly singular, (e, phi, kappa) is not
    corr_abr = np.corrcoef(np.asarray(abr).T)
    assert abs(corr_abr[1, 2]) > 0.99


# -------------------------------------------------------------------------- tip
def _end_profile(end_mm, step=0.35, blur=0.6, gap=None, rng=None):
    s = np.arange(0.0, 60.0, step)
    v = 100.0 + 900.0 * (0.5 + 0.5 * np.tanh((s - end_mm) / blur))
    if gap is not None:
        g0, g1 = gap
        v = np.where((s > g0) & (s < g1), 900.0, v)
    if rng is not None:
        v = v + rng.normal(0, 10.0, len(v))
    return s, v


def test_void_end_is_found_to_a_tenth_of_a_millimetre():
    s, v = _end_profile(37.3, rng=np.random.default_rng(7))
    end = find_void_end(s, v, 36.0, 8.0, 10.0)
    assert end is not None and end.arc_mm == pytest.approx(37.3, abs=0.1)


def test_void_end_prefers_the_step_nearest_the_expectation():
    # a gap 30-33 mm makes a second step: the one nearer the robot's depth wins
    s, v = _end_profile(40.0, gap=(30.0, 33.0))
    assert find_void_end(s, v, 39.0, 12.0, 10.0).arc_mm == pytest.approx(40.0, abs=0.1)
    assert find_void_end(s, v, 31.0, 12.0, 10.0).arc_mm == pytest.approx(30.0, abs=0.2)


def test_no_step_no_end():
    s = np.arange(0.0, 60.0, 0.35)
    assert find_void_end(s, np.full_like(s, 500.0), 30.0, 8.0, 10.0) is None
    assert find_void_end(s, np.full_like(s, np.nan), 30.0, 8.0, 10.0) is None


def test_tip_fusion_weights_and_sources():
    fused = fuse_tip(50.0, 4.0, 52.0, 1.0)
    assert fused.arc_mm == pytest.approx(51.6) and fused.variance == pytest.approx(0.8)
    assert fused.source is TipSource.IMAGE
    assert fuse_tip(50.0, 1.0, 52.0, 1.0).source is TipSource.FUSED
    assert fuse_tip(50.0, 1.0, None, None).source is TipSource.KINEMATICS
    assert tip_source_for_weight(0.1) is TipSource.KINEMATICS


# ----------------------------------------------------------------------- Kalman
def test_predict_and_update_match_the_closed_form():
    x, P = np.array([1.0, 2.0]), np.diag([4.0, 9.0])
    xp, Pp = predict(x, P, np.eye(2))
    assert np.allclose(xp, x) and np.allclose(Pp, np.diag([5.0, 10.0]))
    xu, Pu = update(xp, Pp, [3.0], [[5.0]], np.array([[1.0, 0.0]]))
    assert xu[0] == pytest.approx(2.0) and xu[1] == pytest.approx(2.0)
    assert Pu[0, 0] == pytest.approx(2.5) and Pu[1, 1] == pytest.approx(10.0)
    assert mahalanobis_squared(np.array([3.0]), np.array([[9.0]])) == pytest.approx(1.0)


def test_filter_converges_and_the_gate_rejects_an_outlier():
    rng = np.random.default_rng(8)
    kf = KalmanFilter([0.0, 0.0], np.diag([9.0, 9.0]), np.diag([1e-4, 1e-4]))
    truth = np.array([1.5, -0.5])
    R = np.diag([0.04, 0.04])
    for _ in range(30):
        kf.predict()
        assert kf.gated_update(truth + rng.normal(0, 0.2, 2), R, np.eye(2)).accepted
    assert np.allclose(kf.x, truth, atol=0.1)
    before = kf.x
    kf.predict()
    outcome = kf.gated_update(truth + np.array([3.0, 0.0]), R, np.eye(2))
    assert not outcome.accepted and outcome.distance2 > CHI2_999[2]
    assert np.allclose(kf.x, before)  # one wrong detection did not move the estimate


def test_gated_update_component_matches_the_general_update():
    """The one-component update (the tip's depth offset) is the general gated update
    with ``H = e_index``: same gate distance, state and covariance; same rejection."""
    rng = np.random.default_rng(5)
    a = rng.normal(size=(4, 4))
    P = a @ a.T + np.eye(4)
    x = rng.normal(size=4)
    general = KalmanFilter(x, P, np.zeros((4, 4)))
    component = KalmanFilter(x, P, np.zeros((4, 4)))
    H = np.array([[0.0, 0.0, 0.0, 1.0]])
    g1 = general.gated_update([x[3] + 0.7], [[0.3]], H, CHI2_999[1])
    g2 = component.gated_update_component(3, x[3] + 0.7, 0.3, CHI2_999[1])
    assert g1.accepted and g2.accepted
    assert g2.distance2 == pytest.approx(g1.distance2, rel=1e-12)
    assert np.allclose(component.x, general.x, rtol=0, atol=1e-12)
    assert np.allclose(component.P, general.P, rtol=0, atol=1e-12)
    far = x[3] + 10.0 * math.sqrt(P[3, 3] + 0.3)
    assert not component.gated_update_component(3, far, 0.3, CHI2_999[1]).accepted
    assert np.array_equal(component.x, general.x)


@pytest.mark.parametrize("m", [2, 3])
def test_gated_update_leading_matches_the_general_update(m):
    """The shape update (the leading e, phi[, kappa] components) is the general gated
    update with ``H = [I 0]``."""
    rng = np.random.default_rng(m)
    a = rng.normal(size=(4, 4))
    P = a @ a.T + np.eye(4)
    x = rng.normal(size=4)
    general = KalmanFilter(x, P, np.zeros((4, 4)))
    leading = KalmanFilter(x, P, np.zeros((4, 4)))
    z = x[:m] + 0.5
    R = np.diag(np.linspace(0.2, 0.4, m))
    g1 = general.gated_update(z, R, np.eye(4)[:m], CHI2_999[m])
    g2 = leading.gated_update_leading(z, R, CHI2_999[m])
    assert g1.accepted and g2.accepted
    assert g2.distance2 == pytest.approx(g1.distance2, rel=1e-12)
    assert np.allclose(leading.x, general.x, rtol=0, atol=1e-12)
    assert np.allclose(leading.P, general.P, rtol=0, atol=1e-12)
    assert not leading.gated_update_leading(x[:m] + 100.0, R, CHI2_999[m]).accepted


def test_two_dimensional_peak_refinement_equals_the_general_one():
    from navapp.tracking.hough import _peak_refined, _peak_refined_2d

    rng = np.random.default_rng(11)
    for shape in [(17, 17), (9, 5), (3, 31)]:
        for _ in range(20):
            acc = rng.random(shape)
            if rng.random() < 0.3:  # maxima on the border too
                acc[0, rng.integers(shape[1])] = 2.0
            _, refined, value = _peak_refined(acc)
            assert _peak_refined_2d(acc) == pytest.approx((*refined, value), abs=1e-12)


@pytest.mark.parametrize("kappa", [0.0, 1.0 / 80.0, -1.0 / 300.0])
def test_coordinates_local_inverts_points_plus_normal_offsets(kappa):
    """A point ``lateral`` mm along the curve's left normal at arc length ``s`` comes
    back as (s, lateral): lines (rotation path) and arcs alike."""
    shape = ArcShape(0.8, math.radians(-7.0), kappa)
    s = np.linspace(-3.0, 60.0, 40)
    lateral = np.linspace(-4.0, 4.0, 40)
    t = shape.tangents_local(s)
    q = shape.points_local(s) + lateral[:, None] * np.column_stack([-t[:, 1], t[:, 0]])
    s_back, lat_back = shape.coordinates_local(q)
    assert np.allclose(s_back, s, atol=1e-9) and np.allclose(lat_back, lateral, atol=1e-9)


@pytest.mark.parametrize("kappa", [0.0, 1.0 / 90.0, -1.0 / 400.0])
def test_pose_plane_is_points_and_tangents_plane_at_one_arc_length(kappa):
    from navapp.tracking.curve import Reference

    ref = Reference(np.array([12.0, -3.0]), np.array([0.6, 0.8]))
    shape = ArcShape(0.7, math.radians(6.0), kappa)
    for s in (-2.0, 0.0, 17.3, 64.0):
        u, v, du, dv = shape.pose_plane(ref, s)
        np.testing.assert_allclose([u, v], shape.points_plane(ref, [s])[0], atol=1e-12)
        np.testing.assert_allclose([du, dv], shape.tangents_plane(ref, [s])[0], atol=1e-12)
