"""The fit, filter and result fast paths of the third speed round agree exactly with
the general code they replace (seeded inputs)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tracking_references import along_with_clip

from navapp.geometry import PlaneGeometry
from navapp.tracking.curve import ArcShape, Reference
from navapp.tracking.hough import _solve_small, fit_arc
from navapp.tracking.kalman import KalmanFilter, predict
from navapp.tracking.result import NeedleModel, TipSource, TrackResult, TrackStatus
from navapp.tracking.simulator import SimulationConfig, simulate_sequence
from navapp.tracking.stats import percentile
from navapp.tracking.tracker import NeedleTracker, _median_of_floats


def _reference_line_fit(q, w, shape, band_mm, correlation_mm, s_range, iterations):
    """The straight-line refit as the general steps: ArcShape per iteration, the
    rotation from nested lists, an inlier count per pass, _solve_small."""
    lo_s, hi_s = s_range
    bounded = np.isfinite(lo_s) or np.isfinite(hi_s)
    two_sided = bounded and math.isfinite(lo_s) and math.isfinite(hi_s)
    mid_s, half_s = 0.5 * (lo_s + hi_s), 0.5 * (hi_s - lo_s)
    q3 = np.ones((3, len(q)))
    q3[:2] = q.T

    def inliers(shape, band):
        c, sn = math.cos(shape.phi), math.sin(shape.phi)
        e = shape.e
        rows = [[c, sn, -e * sn], [-sn, c, -e * c], [0.0, 0.0, 1.0]]
        if two_sided:
            rows.append([c, sn, -e * sn - mid_s])
        g = np.array(rows) @ q3
        s, lat = g[0], g[1]
        if two_sided:
            inl = np.abs(g[1::2]) <= np.array([[band], [half_s]])
            return g[:3], s, lat, inl[0] & inl[1]
        inl = np.abs(lat) <= band
        if bounded:
            inl &= s >= lo_s
            inl &= s <= hi_s
        return g, s, lat, inl

    unit = w is None
    w_all = np.ones(len(q)) if unit else w
    for it in range(iterations):
        band = band_mm if it == 0 else 0.5 * band_mm + 0.5 * band_mm / (it + 1)
        g, s, lat, inl = inliers(shape, band)
        if int(np.count_nonzero(inl)) < 6:
            return None
        m = ((g * (inl if unit else w_all * inl)) @ g.T).tolist()
        m1 = m[0][2]
        delta = _solve_small((m[2][2], m1, m1, m[0][0]), (m[1][2], m[0][1]))
        if delta is None:
            return None
        shape = ArcShape(shape.e + delta[0], shape.phi + delta[1], shape.kappa)
        if abs(delta[0]) < 1e-4 and abs(delta[1]) < 1e-6:
            break
    g, s, lat, inl = inliers(shape, 0.5 * band_mm)
    if int(np.count_nonzero(inl)) < 6:
        return None
    m = ((g * (inl if unit else w_all * inl)) @ g.T).tolist()
    wsum = m[2][2]
    rms = math.sqrt(m[1][1] / wsum)
    si = s[inl]
    extent = float(si.max() - si.min())
    scale = (max(extent, correlation_mm) / correlation_mm) / wsum
    m1 = m[0][2] * scale
    cov = np.zeros((3, 3))
    inv = _solve_small((wsum * scale, m1, m1, m[0][0] * scale), None)
    if inv is None:
        return None
    cov[:2, :2] = rms * rms * inv
    return shape, cov, rms, inl, s, lat, extent


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("weighted", [False, True])
@pytest.mark.parametrize("s_range", [(-1.0, 40.0), (-np.inf, np.inf), (5.0, np.inf)])
def test_line_fit_equals_the_general_steps(seed, weighted, s_range):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(5, 400))
    x = rng.uniform(-2.0, 50.0, n)
    y = 0.3 + 0.02 * x + rng.normal(0.0, 0.4, n)
    y[: n // 5] += rng.uniform(-6.0, 6.0, n // 5)  # outliers
    q = np.column_stack([x, y])
    w = rng.uniform(0.1, 3.0, n) if weighted else None
    start = ArcShape(float(rng.normal(0.0, 0.5)), float(rng.normal(0.0, 0.03)), 0.0)
    for iterations in (2, 3):
        got = fit_arc(
            q, w, start, band_mm=2.5, fit_kappa=False, s_range=s_range, iterations=iterations
        )
        ref = _reference_line_fit(q, w, start, 2.5, 1.0, s_range, iterations)
        if ref is None:
            assert got is None
            continue
        shape, cov, rms, inl, s, lat, extent = ref
        assert got.shape == shape
        assert np.array_equal(got.covariance, cov)
        assert got.rms == rms and got.inlier_extent == extent
        assert np.array_equal(got.inliers, inl)
        assert np.array_equal(got.s, s) and np.array_equal(got.lateral, lat)


def test_median_of_floats_equals_percentile():
    rng = np.random.default_rng(3)
    for n in range(1, 24):
        for _ in range(20):
            values = rng.normal(0.0, 1.0, n)
            values[rng.random(n) < 0.3] = 0.5  # ties
            assert _median_of_floats(values.tolist()) == percentile(values, 50.0)


def test_needle_model_of_floats_is_the_constructed_model():
    for kind, params in (("line", (12.5, 91.25)), ("arc", (1.0, -2.0, 300.0))):
        fast, built = NeedleModel.of_floats(kind, params), NeedleModel(kind, params)
        assert fast == built and vars(fast) == vars(built)
        with pytest.raises(AttributeError):
            fast.kind = "arc"  # still frozen


def test_track_result_of_is_the_constructed_result():
    args = (
        7,
        TrackStatus.TRACKED,
        np.array([1.0, 2.0, 3.0]),
        np.array([4.0, 5.0]),
        np.array([0.0, 0.0, 1.0]),
        NeedleModel("line", (1.0, 2.0)),
        None,
        NeedleModel("line", (1.5, 2.0)),
        TipSource.FUSED,
        12.0,
        0.5,
    )
    for extra in ((), (np.array([3.0, 4.0]),)):
        fast, built = TrackResult.of(*args, *extra), TrackResult(*args, *extra)
        assert list(vars(fast)) == list(TrackResult.__dataclass_fields__)
        assert vars(fast).keys() == vars(built).keys()
        for name in vars(built):
            a, b = getattr(fast, name), getattr(built, name)
            assert a is b


def _old_gated_update_leading(x, P, z, R, gate):
    """The leading-components update with S as an array sum (before the float sums)."""
    m = len(z)
    S = P[:m, :m] + R
    y = z - x[:m]
    a, b, c, d = S.ravel().tolist()
    det = a * d - b * c
    s_inv = np.array([[d / det, -b / det], [-c / det, a / det]])
    d2 = float(y @ s_inv @ y)
    if d2 > gate:
        return None
    K = P[:, :m] @ s_inv
    ikh = np.eye(len(x))
    ikh[:, :m] -= K
    P_new = ikh @ P @ ikh.T + K @ R @ K.T
    return x + K @ y, 0.5 * (P_new + P_new.T), d2


@pytest.mark.parametrize("seed", range(5))
def test_filter_predict_and_leading_update_equal_the_general_algebra(seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(0.0, 1.0, (4, 4))
    P0 = a @ a.T + np.eye(4)
    Q = np.diag(rng.uniform(0.0, 0.1, 4))
    x0 = rng.normal(0.0, 1.0, 4)
    f = KalmanFilter(x0, P0, Q)
    f.predict()
    x_ref, P_ref = predict(x0, P0, Q)
    assert np.array_equal(f.x, x_ref) and np.array_equal(f.P, P_ref)
    assert f.state() == x_ref.tolist()
    b = rng.normal(0.0, 0.3, (2, 2))
    R = b @ b.T + 0.1 * np.eye(2)
    z = x_ref[:2] + rng.normal(0.0, 0.5, 2)
    old = _old_gated_update_leading(x_ref, P_ref, z, R, 1e9)
    gate = f.gated_update_leading(z, R, 1e9)
    assert gate.accepted and gate.distance2 == old[2]
    assert np.array_equal(f.x, old[0]) and np.array_equal(f.P, old[1])


def test_model_of_reuses_only_an_equal_nonzero_shape(tmp_path):
    from navapp.sequence import TrackingSequence

    folder = tmp_path / "seq"
    from dataclasses import replace

    simulate_sequence(replace(SimulationConfig(), frames=3)).write(folder)
    seq = TrackingSequence.open(folder)
    tracker = NeedleTracker(seq.kinematics)
    frame = next(iter(seq.frames()))
    tracker.step(frame)
    prior = tracker._prior
    for shape in (ArcShape(0.3, 0.01, 0.0), ArcShape(0.0, 0.01, 0.0), ArcShape(-0.0, 0.01)):
        first = tracker._model_of(shape, prior, "line")
        again = tracker._model_of(ArcShape(shape.e, shape.phi, shape.kappa), prior, "line")
        expected = shape.to_model(prior.reference, prior.geometry, "line")
        assert first == expected and again == expected
        assert (again is first) == (shape.e != 0.0)
    # a signed zero is recomputed: the model of -0.0 is its own
    plus = tracker._model_of(ArcShape(0.0, 0.02), prior, "line")
    minus = tracker._model_of(ArcShape(-0.0, 0.02), prior, "line")
    assert minus == ArcShape(-0.0, 0.02).to_model(prior.reference, prior.geometry, "line")
    assert minus is not plus
    assert isinstance(prior.geometry, PlaneGeometry) and isinstance(prior.reference, Reference)


def _reference_coordinates_local(shape, q):
    """ArcShape.coordinates_local of a curved shape with the tiny-curvature test always
    computed from every point (before the one-point lower bound)."""
    c, sn = math.cos(shape.phi), math.sin(shape.phi)
    k = shape.kappa
    n = (-sn, c)
    dx = q[:, 0]
    dy = q[:, 1] - shape.e
    along = dx * c + dy * sn
    across = dy * c - dx * sn
    extent = float(np.abs(along).max()) if along.size else 0.0
    if abs(k) * extent < 1e-6:
        return along, across - 0.5 * k * along * along
    radius = 1.0 / k
    cx, cy = -radius * n[0], -radius * n[1]
    rx, ry = dx - radius * n[0], dy - radius * n[1]
    dist = np.hypot(rx, ry)
    ang = np.arctan2(cx * ry - cy * rx, cx * rx + cy * ry)
    lateral = abs(radius) - dist if k > 0 else dist - abs(radius)
    return ang / k, lateral


@pytest.mark.parametrize("seed", range(8))
def test_curved_coordinates_local_equal_the_full_tiny_curvature_test(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 300))
    q = np.column_stack([rng.uniform(-3.0, 60.0, n), rng.normal(0.0, 2.0, n)])
    if seed == 0:
        q[-1] = (1e-3, 0.0)  # a last point too close to decide: the full test runs
    for kappa in (1e-9, -3e-8, 2e-8, 1e-7, -1e-7, 1e-6, 3e-3, -1 / 300.0):
        shape = ArcShape(float(rng.normal(0.0, 0.5)), float(rng.normal(0.0, 0.05)), kappa)
        s, lat = shape.coordinates_local(q)
        s_ref, lat_ref = _reference_coordinates_local(shape, q)
        assert np.array_equal(s, s_ref) and np.array_equal(lat, lat_ref)


@pytest.mark.parametrize("curved", [False, True])
def test_along_equals_the_clip_version(tmp_path, curved):
    from dataclasses import replace

    from navapp.sequence import TrackingSequence

    folder = tmp_path / "seq"
    simulate_sequence(replace(SimulationConfig(), frames=2, curved=curved)).write(folder)
    seq = TrackingSequence.open(folder)
    tracker = NeedleTracker(seq.kinematics)
    frame = next(iter(seq.frames()))
    tracker.step(frame)
    det = tracker._detect(
        frame,
        tracker._prior,
        ArcShape.from_vector(tracker._filter.state()),
        tracker._filter.P,
        30.0,
    )
    assert det is not None
    band, strip, y_fit = det.band, det.strip, det.lateral
    rng = np.random.default_rng(5)
    # inside, near and beyond the band's edges (NaN there)
    offsets = np.concatenate([rng.uniform(-20.0, 20.0, 40), [0.0, -0.3, 0.3]])
    rows = np.arange(0, strip.shape[0], 3)
    got = NeedleTracker._along(band, strip, y_fit, offsets, rows)
    ref = along_with_clip(band, strip, y_fit, offsets, rows)
    assert np.isnan(got).any() and np.array_equal(got, ref, equal_nan=True)


def test_band_rows_by_one_search_equal_the_two_sided_searches():
    from types import SimpleNamespace

    from navapp.tracking.tracker import _band_rows

    rng = np.random.default_rng(6)
    for _ in range(200):
        s = np.sort(rng.uniform(-2.0, 60.0, int(rng.integers(1, 90))))
        if rng.random() < 0.5:
            s = np.round(s / 0.704) * 0.704  # repeated values and exact hits
        band = SimpleNamespace(s=s)
        for s_hi in (float(rng.choice(s)), float(rng.uniform(-3.0, 70.0)), 0.0, -2.0, math.inf):
            for every in (1, 2, 3):
                first = int(s.searchsorted(0.0, side="left"))
                stop = int(s.searchsorted(s_hi, side="right"))
                expected = np.arange(-(-first // every) * every, stop, every)
                assert np.array_equal(_band_rows(band, 0.0, s_hi, every), expected)
