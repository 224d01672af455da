"""Kinematic prior projection (oblique planes) and the straightened ROI band."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tracking_frames import NeedleSpec, kinematics_for, oblique_geometry

from navapp.geometry import PlaneGeometry, normalize
from navapp.tracking.curve import ArcShape, Reference
from navapp.tracking.prior import needle_points_lps, project_kinematics
from navapp.tracking.roi import band_half_width, straighten_band


def test_straight_needle_in_an_oblique_plane_projects_onto_itself():
    g = oblique_geometry(tilt_deg=35.0)
    spec = NeedleSpec(entry=(40.0, 50.0), angle=math.radians(35.0))
    kin = kinematics_for(g, spec, [30.0, 40.0])
    prior = project_kinematics(kin, g)
    entry_px = g.plane_to_pixel(prior.reference.point)[0]
    assert np.allclose(entry_px, spec.entry, atol=1e-9)
    assert math.atan2(prior.reference.tangent[1], prior.reference.tangent[0]) == pytest.approx(
        spec.angle, abs=1e-9
    )
    assert prior.kappa == 0.0 and prior.in_plane_fraction == pytest.approx(1.0)
    assert prior.arc_length(40.0) == pytest.approx(40.0, abs=1e-9)
    tip_px = g.plane_to_pixel(prior.tip_uv(40.0))[0]
    assert np.allclose(tip_px, spec.point(40.0 / 0.5), atol=1e-6)


def test_curved_needle_projects_to_its_signed_curvature():
    g = oblique_geometry(tilt_deg=20.0)
    spec = NeedleSpec(radius_px=400.0)
    kin = kinematics_for(g, spec, [20.0, 60.0])
    prior = project_kinematics(kin, g)
    assert prior.kappa == pytest.approx(1.0 / (400.0 * 0.5), rel=1e-6)
    tip = needle_points_lps(kin, [60.0])[0]
    tip_px, off = g.patient_to_pixel(tip)
    assert abs(off[0]) < 1e-9
    assert np.allclose(g.plane_to_pixel(prior.tip_uv(60.0))[0], tip_px[0], atol=1e-6)
    assert np.allclose(tip_px[0], spec.point(120.0), atol=1e-6)
    # the same needle bending the other way has the opposite in-plane curvature
    from dataclasses import replace

    mirrored = replace(
        kin, curvature=replace(kin.curvature, bend_direction=-kin.curvature.bend_direction)
    )
    assert project_kinematics(mirrored, g).kappa == pytest.approx(-prior.kappa, rel=1e-6)


def test_needle_tilted_out_of_the_plane_is_foreshortened_and_crossing_is_flagged():
    g = PlaneGeometry(np.zeros(3), [1, 0, 0], [0, 1, 0], (0.5, 0.5), 200, 200)
    tilt = math.radians(25.0)
    from navapp.sequence import KinematicFrame, Kinematics

    kin = Kinematics(
        np.array([10.0, 10.0, 0.0]),
        np.array([math.cos(tilt), 0.0, math.sin(tilt)]),
        1.2,
        None,
        (KinematicFrame(1, 40.0),),
    )
    prior = project_kinematics(kin, g)
    assert prior.in_plane_fraction == pytest.approx(math.cos(tilt))
    assert prior.arc_length(40.0) == pytest.approx(40.0 * math.cos(tilt), rel=1e-9)
    assert prior.offplane(40.0) == pytest.approx(40.0 * math.sin(tilt), rel=1e-9)
    assert prior.visible_in_plane
    crossing = Kinematics(kin.entry_point, normalize([0.1, 0.0, 1.0]), 1.2, None, kin.frames)
    assert not project_kinematics(crossing, g).visible_in_plane


def test_band_grows_with_depth_and_is_capped():
    s = np.array([0.0, 10.0, 40.0, 200.0])
    w = band_half_width(s, 2.0, 1.0, math.radians(5.0), 0.0, 3.0, 15.0)
    assert w[0] == pytest.approx(2.0 + 3.0)
    assert np.all(np.diff(w) >= 0) and w[-1] == 15.0


def test_straightened_band_follows_the_expected_curve():
    g = PlaneGeometry(np.zeros(3), [1, 0, 0], [0, 1, 0], (0.5, 0.5), 160, 200)
    ref = Reference(np.array([10.0, 20.0]), normalize([0.8, 0.6])[:2])
    shape = ArcShape(0.0, 0.0, 1.0 / 120.0)
    # an image whose value is the lateral distance (mm) from the curve
    rows, cols = np.mgrid[0:160, 0:200].astype(np.float64)
    uv = np.column_stack([cols.ravel() * 0.5, rows.ravel() * 0.5])
    _s_img, lat = shape.coordinates_local(ref.to_local(uv))
    image = lat.reshape(160, 200).astype(np.float32)

    band = straighten_band(g, ref, shape, 0.0, 50.0, lambda s: np.full(np.shape(s), 3.0), 2.0, 0.5)
    strip = band.sample(image)
    assert strip.shape == (len(band.s), len(band.y))
    inside = band.inside_frame
    # every column samples its own lateral offset (bilinear, so to about 1e-3 mm)
    err = np.abs(strip - band.y[None, :])[inside]
    assert float(np.max(err)) < 0.02
    assert band.band_mask().sum() < inside.sum()
    # lateral_of: where another curve crosses each row's normal, against the exact answer
    other = ArcShape(1.5, math.radians(2.0), 1.0 / 100.0)
    pts = other.points_local(np.linspace(-5.0, 60.0, 2000))
    s_o, lat_o = shape.coordinates_local(pts)
    exact = np.interp(band.s, s_o, lat_o)
    assert np.allclose(band.lateral_of(other), exact, atol=0.01)
    # to_local of the band's centre column is the curve itself
    mid = (len(band.y) - 1) / 2
    local = band.to_local(np.arange(len(band.s)), np.full(len(band.s), mid))
    assert np.allclose(local, shape.points_local(band.s), atol=1e-9)


def test_band_outside_the_frame_is_none():
    g = PlaneGeometry(np.zeros(3), [1, 0, 0], [0, 1, 0], (0.5, 0.5), 50, 50)
    ref = Reference(np.array([500.0, 500.0]), np.array([1.0, 0.0]))
    band = straighten_band(g, ref, ArcShape(0, 0, 0), 0.0, 20.0, lambda s: s * 0 + 2.0, 1.0, 0.5)
    assert band is None


@pytest.mark.parametrize("entry", [(40.0, 40.0), (0.5, 40.0), (40.0, 1.0)])
def test_band_inside_flags_match_the_sampling_maps(entry):
    """``all_inside`` (the fast path) holds exactly when every sample is in the frame."""
    g = PlaneGeometry(np.zeros(3), [1, 0, 0], [0, 1, 0], (0.5, 0.5), 160, 200)
    ref = Reference(np.array(entry), normalize([0.8, 0.6])[:2])
    band = straighten_band(g, ref, ArcShape(0, 0, 0), 0.0, 20.0, lambda s: s * 0 + 2.0, 1.0, 0.5)
    explicit = (
        (band.map_cols >= 0)
        & (band.map_cols <= g.columns - 1)
        & (band.map_rows >= 0)
        & (band.map_rows <= g.rows - 1)
    )
    assert np.array_equal(band.inside_frame, explicit)
    assert band.all_inside == bool(explicit.all())
    assert band.all_inside == (entry == (40.0, 40.0))
    assert np.array_equal(band.band_mask(), band.band_mask() & explicit)


@pytest.mark.parametrize("entry", [(40.0, 40.0), (1.0, 30.0)])
def test_sample_across_equals_sampling_the_whole_band(entry):
    """The tip profile's sparse read gives the band's values, interpolated across columns."""
    from navapp.tracking.roi import sample_across
    from navapp.tracking.tracker import NeedleTracker

    rng = np.random.default_rng(3)
    g = PlaneGeometry(np.zeros(3), [1, 0, 0], [0, 1, 0], (0.5, 0.5), 160, 200)
    image = rng.normal(100.0, 20.0, (160, 200)).astype(np.float32)
    ref = Reference(np.array(entry), normalize([0.8, 0.6])[:2])
    shape = ArcShape(0.0, 0.0, 1.0 / 150.0)
    other = ArcShape(0.4, math.radians(1.5), 1.0 / 140.0)
    step, n_half = 0.5, 8
    band = straighten_band(g, ref, shape, 5.0, 30.0, lambda s: np.zeros(np.shape(s)), 4.0, step)
    assert len(band.y) == 2 * n_half + 1
    offsets = np.array([-3.0, -0.5, 0.0, 0.5, 3.0])
    lateral = band.lateral_of(other)
    expected = NeedleTracker._along(band, band.sample(image), lateral, offsets)
    got = sample_across(
        image, g, ref, shape, band.s, lateral[:, None] + offsets[None, :], step, n_half
    )
    assert np.array_equal(np.isnan(got), np.isnan(expected))
    assert np.allclose(got, expected, equal_nan=True, rtol=0, atol=1e-9)
    assert np.isfinite(got).sum() > got.size // 2


def test_straight_band_affine_warp_matches_the_sampling_maps():
    """A straight band samples through one warpAffine; same values as remap on its maps."""
    import cv2

    rng = np.random.default_rng(5)
    g = PlaneGeometry(np.zeros(3), [1, 0, 0], [0, 1, 0], (0.4, 0.5), 160, 200)
    image = cv2.GaussianBlur(rng.normal(100.0, 20.0, (160, 200)).astype(np.float32), (0, 0), 2.0)
    ref = Reference(np.array([12.0, 15.0]), normalize([0.8, 0.6])[:2])
    shape = ArcShape(0.7, math.radians(4.0), 0.0)
    band = straighten_band(
        g, ref, shape, -2.0, 40.0, lambda s: np.full(np.shape(s), 3.0), 2.0, 0.4, 0.7
    )
    assert band.is_straight and band.all_inside
    warped = band.sample(image)
    remapped = cv2.remap(image, band.map_cols, band.map_rows, cv2.INTER_LINEAR)
    # both quantise the sub-pixel position to 1/32 pixel
    assert np.max(np.abs(warped - remapped)) < 0.02 * float(np.ptp(image))
    assert np.allclose(band.centre_plane, shape.points_plane(ref, band.s), atol=1e-12)


def test_line_lateral_offset_is_the_general_formula_in_closed_form():
    from navapp.tracking.roi import lateral_offset, line_lateral_offset

    base = ArcShape(0.3, math.radians(-3.0), 0.0)
    s = np.linspace(-2.0, 80.0, 57)
    centre, tang = base.points_local(s), base.tangents_local(s)
    for other in (ArcShape(1.2, math.radians(2.5)), ArcShape(-0.8, math.radians(-9.0))):
        general = lateral_offset(centre, tang, other, s)
        assert np.allclose(line_lateral_offset(base, other, s), general, rtol=0, atol=1e-12)


def test_tip_rows_of_a_straight_band_read_what_sample_across_reads():
    """The tracker's straight tip profile (a small warped band, then interpolation across
    its columns) gives sample_across's values."""
    import cv2

    from navapp.tracking.roi import StraightBand, line_lateral_offset, sample_across
    from navapp.tracking.tracker import NeedleTracker

    rng = np.random.default_rng(9)
    g = PlaneGeometry(np.zeros(3), [1, 0, 0], [0, 1, 0], (0.35, 0.35), 200, 220)
    image = cv2.GaussianBlur(rng.normal(100.0, 20.0, (200, 220)).astype(np.float32), (0, 0), 1.5)
    ref = Reference(np.array([10.0, 12.0]), normalize([0.7, 0.7])[:2])
    base, det = ArcShape(0.2, math.radians(1.0)), ArcShape(0.4, math.radians(1.5))
    step, n_half = 0.35, 11
    s = np.arange(20.0, 40.0, 0.35)
    offsets = np.array([-3.0, -step, 0.0, step, 3.0])
    y = np.arange(-n_half, n_half + 1) * step
    tip_band = StraightBand(g, ref, base, s, y, np.zeros(len(s)), all_inside=True)
    y_det = line_lateral_offset(base, det, s)
    got = NeedleTracker._along(tip_band, tip_band.sample(image), y_det, offsets)
    expected = sample_across(image, g, ref, base, s, y_det[:, None] + offsets, step, n_half)
    assert np.isfinite(got).all() and np.isfinite(expected).all()
    assert np.max(np.abs(got - expected)) < 0.01 * float(np.ptp(image))


def test_straight_band_to_local_is_the_line_plus_the_lateral_offset():
    g = PlaneGeometry(np.zeros(3), [1, 0, 0], [0, 1, 0], (0.5, 0.5), 160, 200)
    ref = Reference(np.array([20.0, 20.0]), normalize([0.8, 0.6])[:2])
    shape = ArcShape(0.6, math.radians(-5.0), 0.0)
    band = straighten_band(g, ref, shape, -2.0, 30.0, lambda s: s * 0 + 2.0, 3.0, 0.5, 0.9)
    rows = np.array([0, 3, 7, len(band.s) - 1])
    cols = np.array([0.0, 4.5, 10.25, len(band.y) - 1.0])
    y = band.y[0] + cols * band.step_y
    normal = np.array([-math.sin(shape.phi), math.cos(shape.phi)])
    expected = shape.points_local(band.s[rows]) + y[:, None] * normal
    assert np.allclose(band.to_local(rows, cols), expected, rtol=0, atol=1e-12)
    # fractional rows too
    assert np.allclose(
        band.to_local(rows + 0.5, cols)[:, 0], expected[:, 0] + 0.45 * math.cos(shape.phi)
    )


def test_along_two_lines_by_one_warp_equals_the_general_interpolation():
    """_along_lines (one warpAffine of the strip) reads what NeedleTracker._along reads
    for a straight band, a straight fit, equally spaced offsets and rows."""
    import cv2

    from navapp.tracking.tracker import NeedleTracker, _along_lines, _lines_inside

    rng = np.random.default_rng(21)
    g = PlaneGeometry(np.zeros(3), [1, 0, 0], [0, 1, 0], (0.35, 0.35), 300, 300)
    image = cv2.GaussianBlur(rng.normal(100.0, 20.0, (300, 300)).astype(np.float32), (0, 0), 1.5)
    ref = Reference(np.array([20.0, 25.0]), normalize([0.8, 0.6])[:2])
    band_shape, fit = ArcShape(0.1, math.radians(0.5)), ArcShape(0.6, math.radians(2.0))
    band = straighten_band(
        g, ref, band_shape, -2.0, 50.0, lambda s: np.full(np.shape(s), 3.0), 4.0, 0.35, 0.7
    )
    strip = band.sample(image)
    y_fit = band.lateral_of(fit)
    rows = np.arange(3, len(band.s) - 2, 3)
    assert _lines_inside(band, fit, rows)
    offsets = -5.0 + 0.35 * np.arange(29)
    got = _along_lines(band, strip, y_fit, -5.0, 0.35, 29, rows)
    expected = NeedleTracker._along(band, strip, y_fit, offsets, rows)
    finite = np.isfinite(expected)
    assert finite.sum() > 0.8 * finite.size
    # NaN (a neighbour outside the band) alike, except within 1/32 column of the edge
    assert np.count_nonzero(np.isfinite(got) != finite) <= 2
    both = finite & np.isfinite(got)
    assert np.max(np.abs(got[both] - expected[both])) < 0.01 * float(np.ptp(strip))
    assert not _lines_inside(band, ArcShape(0.6, 0.0, 1e-3), rows)
