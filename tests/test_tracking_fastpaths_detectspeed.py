"""The detection front's faster paths (speed round 3) give exactly what the general ones give."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from navapp.geometry import PlaneGeometry
from navapp.tracking.curve import ArcShape, Reference
from navapp.tracking.hough import (
    _parabolic_offset,
    _peak_refined_2d,
    _peak_refined_votes,
    hough_lines_bounded,
)
from navapp.tracking.roi import StraightBand, _column_grid, _row_grid
from navapp.tracking.segmentation import (
    DarknessLevel,
    _gaussian_kernels,
    darkness_level,
    valley_darkness,
)


def _valley_reference(strip, offset_px, smooth_px, min_contrast, value_range):
    """valley_darkness as written before the round: GaussianBlur, a padded copy, cv2 ops."""
    img = np.ascontiguousarray(strip, dtype=np.float32)
    sx, sy = smooth_px
    img = cv2.GaussianBlur(
        img, (0, 0), max(sx, 1e-3), sigmaY=max(sy, 1e-3), borderType=cv2.BORDER_REPLICATE
    )
    lo, hi = value_range
    span = float(hi - lo)
    k = max(int(offset_px), 1)
    padded = cv2.copyMakeBorder(img, 0, 0, k, k, cv2.BORDER_REPLICATE)
    side = cv2.min(padded[:, 2 * k :], padded[:, : -2 * k])
    response = cv2.subtract(side, img)
    cv2.max(response, 0.0, dst=response)
    den = cv2.subtract(side, float(np.float32(lo)))
    cv2.max(den, float(np.float32(min_contrast * span)), dst=den)
    return cv2.divide(response, den)


@pytest.mark.parametrize("seed", range(6))
def test_gaussian_kernels_filter_as_gaussian_blur(seed):
    rng = np.random.default_rng(seed)
    for _ in range(20):
        img = (rng.random(tuple(rng.integers(6, 140, 2))) * rng.uniform(1, 4000)).astype(np.float32)
        sx, sy = rng.uniform(0.05, 3.0, 2).tolist()
        kx, ky = _gaussian_kernels(sx, sy)
        got = cv2.sepFilter2D(img, -1, kx, ky, None, (-1, -1), 0.0, cv2.BORDER_REPLICATE)
        ref = cv2.GaussianBlur(img, (0, 0), sx, sigmaY=sy, borderType=cv2.BORDER_REPLICATE)
        assert np.array_equal(got, ref)


@pytest.mark.parametrize("seed", range(4))
def test_valley_darkness_equals_the_reference(seed):
    rng = np.random.default_rng(seed)
    for _ in range(10):
        rows, cols = rng.integers(20, 120, 2).tolist()
        strip = (rng.random((rows, cols)) * 250).astype(np.float32)
        strip[:, cols // 2 - 2 : cols // 2 + 2] *= 0.2  # a valley
        smooth = (float(rng.uniform(0.3, 2.0)), float(rng.uniform(0.3, 2.0)))
        k = int(rng.integers(2, 10))
        lo, hi = np.percentile(strip[::3, ::3], [1.0, 99.0]).tolist()
        for contrast in (0.5, 0.15, 0.0):  # 0: cv2's division (0 where den is 0)
            got = valley_darkness(strip, k, smooth, contrast, value_range=(lo, hi))
            ref = _valley_reference(strip, k, smooth, contrast, (lo, hi))
            assert np.array_equal(got, ref)


def test_row_grid_is_the_arange_and_read_only():
    rng = np.random.default_rng(0)
    for _ in range(2000):
        start = float(rng.choice([-2.0, 0.0, rng.uniform(-5, 5)]))
        step = float(rng.choice([0.5, 0.4971590909090909, rng.uniform(0.05, 2.0)]))
        stop = start + float(rng.uniform(-1.0, 400.0)) * step
        got = _row_grid(start, stop, step)
        ref = np.arange(start, stop, step)
        assert got.shape == ref.shape and np.array_equal(got, ref)
    assert not _row_grid(-2.0, 30.0, 0.5).flags.writeable


def test_column_grid_is_the_arange_and_read_only():
    for n_half in (0, 1, 7, 60):
        for step in (0.1, 0.5, 0.9765625, 1.1):
            ref = np.arange(-n_half, n_half + 1) * step
            got = _column_grid(n_half, step)
            assert np.array_equal(got, ref) and not got.flags.writeable
            # masks_by_table reads |y| from the upper half: the same values
            assert np.array_equal(got[n_half:], np.abs(ref)[n_half:])
            assert np.array_equal(got[n_half:][::-1], np.abs(ref)[: n_half + 1])


def test_band_of_equals_the_dataclass_constructor():
    g = PlaneGeometry(np.zeros(3), [1, 0, 0], [0, 1, 0], (0.5, 0.5), 200, 200)
    ref = Reference(np.array([20.0, 30.0]), np.array([0.8, 0.6]))
    s, y = np.arange(0.0, 10.0, 0.5), np.arange(-5, 6) * 0.5
    args = (g, ref, ArcShape(0.1, 0.02, 0.0), s, y, np.full(len(s), 2.0), True)
    fast, slow = StraightBand._of(*args), StraightBand(*args)
    for field in dataclasses.fields(StraightBand):
        assert getattr(fast, field.name) is getattr(slow, field.name)
    assert np.array_equal(
        fast.sample(np.ones((200, 200), np.float32)), slow.sample(np.ones((200, 200), np.float32))
    )
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.s = s


def _peak_reference(acc: np.ndarray) -> tuple[float, float, float]:
    """The 2-D peak refinement by numpy's argmax (as before the round)."""
    n_r, n_c = acc.shape
    flat_i = int(acc.argmax())
    i, j = divmod(flat_i, n_c)
    row = acc[i].tolist()
    centre = row[j]
    rf = (
        i + _parabolic_offset(float(acc[i - 1, j]), centre, float(acc[i + 1, j]))
        if 0 < i < n_r - 1
        else float(i)
    )
    cf = j + _parabolic_offset(row[j - 1], centre, row[j + 1]) if 0 < j < n_c - 1 else float(j)
    return rf, cf, float(centre)


def test_peak_from_the_vote_list_equals_argmax():
    rng = np.random.default_rng(3)
    for trial in range(3000):
        shape = tuple(rng.integers(1, 8, 2).tolist())
        acc = rng.integers(-2, 4, shape).astype(np.float64) * rng.choice([1.0, 0.37])
        if trial % 5 == 0:
            acc[rng.random(shape) < 0.3] = -0.0
        if trial % 7 == 0:
            acc.flat[int(rng.integers(acc.size))] = np.nan
        got = _peak_refined_votes(acc.ravel().tolist(), *shape)
        ref = _peak_reference(acc)
        assert _peak_refined_2d(acc) == ref or any(math.isnan(v) for v in ref)
        assert len(got) == 3
        for a, b in zip(got, ref, strict=True):
            assert (math.isnan(a) and math.isnan(b)) or (
                a == b and math.copysign(1, a) == math.copysign(1, b)
            )


def _hough_reference(points, weights, rho0, theta0, drho, dtheta, rho_step, theta_step):
    """hough_lines_bounded as written before the round (numpy angles, numpy peak)."""
    n_theta = 2 * math.ceil(dtheta / theta_step) + 1
    half_t = n_theta // 2
    thetas = np.arange(-half_t, half_t + 1) * theta_step
    thetas += theta0
    n_rho = 2 * math.ceil(drho / rho_step) + 1
    rho_min = rho0 - (n_rho // 2) * rho_step
    trig = np.empty((3, n_theta))
    np.cos(thetas, out=trig[0])
    np.sin(thetas, out=trig[1])
    trig[:2] *= 1.0 / rho_step
    trig[2] = -rho_min / rho_step
    points_h = np.ones((3, len(points)))
    points_h[:2] = points.T
    q = points_h.T @ trig
    np.rint(q, out=q)
    q.clip(-1.0, float(n_rho), out=q)
    q *= n_theta
    q += np.arange(n_theta, 2 * n_theta, dtype=np.float64)
    ri = q.astype(np.intp).ravel()
    full = np.bincount(ri, weights=weights.repeat(n_theta), minlength=(n_rho + 2) * n_theta)
    acc = full[n_theta:-n_theta].reshape(n_rho, n_theta)
    if not acc.any() and not ((ri >= n_theta) & (ri < (n_rho + 1) * n_theta)).any():
        return None
    r_f, t_f, v = _peak_reference(acc)
    return (rho_min + r_f * rho_step, float(theta0 + (t_f - n_theta // 2) * theta_step), v)


@pytest.mark.parametrize("seed", range(4))
def test_line_hough_equals_the_reference(seed):
    rng = np.random.default_rng(seed)
    for trial in range(60):
        n = int(rng.integers(1, 400))
        s = rng.uniform(0, 60, n)
        phi = float(rng.normal(0, 0.05))
        pts = np.column_stack([s * math.cos(phi), 0.5 + s * math.sin(phi)])
        pts += rng.normal(0, 0.3, pts.shape)
        w = rng.uniform(0.0, 1.0, n)
        kw = dict(
            rho0=float(rng.normal(0, 0.5)),
            theta0=math.pi / 2 + float(rng.normal(0, 0.02)),
            drho=float(rng.uniform(0.5, 6.0)),
            dtheta=float(rng.uniform(0.005, 0.3 if trial % 2 else 0.04)),  # large, small
            rho_step=float(rng.uniform(0.2, 0.8)),
            theta_step=float(rng.uniform(0.003, 0.03)),
        )
        h = np.ones((3, n))
        h[:2] = pts.T
        got = hough_lines_bounded(h[:2].T, w, points_h=h, **kw)
        ref = _hough_reference(pts, w, **kw)
        if ref is None:
            assert got is None
        else:
            assert (got.rho, got.theta, got.votes) == ref


def test_darkness_level_of_equals_the_dataclass_constructor():
    level = darkness_level(np.random.default_rng(0).random(500).astype(np.float32))
    same = DarknessLevel(level.background, level.noise, level.peak, level.level)
    assert level == same and level.usable and level.scale == same.scale
    with pytest.raises(dataclasses.FrozenInstanceError):
        level.level = 0.0


def test_band_pixel_affine_is_the_nested_formula():
    g = PlaneGeometry(np.zeros(3), [1, 0, 0], [0, 1, 0], (0.7, 0.4), 200, 200)
    ref = Reference(np.array([20.0, 30.0]), np.array([0.8, 0.6]))
    band = StraightBand(
        g,
        ref,
        ArcShape(0.3, 0.05, 0.0),
        np.arange(-2.0, 30.0, 0.5),
        np.arange(-8, 9) * 0.4,
        np.full(64, 2.0),
        True,
    )
    sr, sc = g.pixel_spacing
    u0, v0, tu, tv = band.shape.pose_plane(ref, float(band.s[0]))
    dy, ds, y0 = band.step_y, band.step_s, float(band.y[0])
    nested = np.array(
        [
            [-tv * dy / sc, tu * ds / sc, (u0 - y0 * tv) / sc],
            [tu * dy / sr, tv * ds / sr, (v0 + y0 * tu) / sr],
        ]
    )
    got = band._pixel_affine
    assert got.shape == (2, 3) and got.flags.c_contiguous and np.array_equal(got, nested)


def test_line_hough_with_and_without_homogeneous_points_agree():
    rng = np.random.default_rng(5)
    pts = rng.uniform([0, -3], [50, 3], (300, 2))
    w = rng.uniform(0.1, 1.0, 300)
    h = np.ones((3, 300))
    h[:2] = pts.T
    kw = dict(rho0=0.0, theta0=math.pi / 2, drho=3.0, dtheta=0.1, rho_step=0.4, theta_step=0.01)
    a = hough_lines_bounded(pts, w, **kw)
    b = hough_lines_bounded(h[:2].T, w, points_h=h, **kw)
    assert a.theta == b.theta and a.rho == pytest.approx(b.rho, abs=1e-12)
    assert hough_lines_bounded(np.empty((0, 2)), None, **kw) is None
    assert hough_lines_bounded(np.empty((0, 2)), None, points_h=np.empty((3, 0)), **kw) is None
