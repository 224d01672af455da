"""Bounded Hough transforms and least-squares refinement (thesis sections 3.1.1-3.1.2).

All transforms vote only with the pixels handed to them (the segmented pixels of the
ROI), over a small window of parameters around the expected needle, with numpy
``bincount`` accumulators (no Python loop over pixels). Peaks are refined below the
bin size by a parabola through the peak bin and its neighbours, and the final needle
shape comes from :func:`fit_arc`, a weighted Gauss-Newton refit on the inliers.

- :func:`hough_lines_bounded`: the Standard Hough Transform restricted to
  ``rho0 +- drho``, ``theta0 +- dtheta`` (thesis: dtheta = 15 degrees).
- :func:`hough_circles_bounded`: the thesis' circle Hough restricted to
  ``(a0 +- da, b0 +- db, r0 +- 10 %)``; kept as the reference for comparison.
- :func:`hough_tangent_arcs`: what the tracker uses for curved needles. Arcs are
  parametrised at the entry by lateral offset ``e``, direction ``phi`` and signed
  curvature ``kappa`` (see :mod:`navapp.tracking.curve` for why: the thesis'
  ``(a, b, r)`` of a large-radius arc are poorly determined while its offset, slope
  and bend are not). Each pixel and each ``(e, phi)`` bin determine ``kappa``
  uniquely and linearly (a circle through ``P0`` tangent to ``t`` satisfies
  ``kappa |p - P0|^2 / 2 = (p - P0) . n``), so the 3D accumulator costs one vote
  per pixel per ``(e, phi)`` bin instead of one per pixel per ``(r, angle)`` sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from navapp.tracking.curve import ArcShape
from navapp.tracking.smallmath import (
    inverse_3x3,
    inverse_3x3_floats,
    solve_3x3,
    solve_3x3_floats,
)

__all__ = [
    "ArcFit",
    "ArcPeak",
    "CirclePeak",
    "LinePeak",
    "fit_arc",
    "hough_circles_bounded",
    "hough_lines_bounded",
    "hough_tangent_arcs",
    "residual_correlation_inflation",
]


def _parabolic_offset(left: float, centre: float, right: float) -> float:
    """Sub-bin offset in [-0.5, 0.5] of the vertex of the parabola through three samples."""
    den = left - 2.0 * centre + right
    if den >= 0.0:  # not a maximum
        return 0.0
    return min(max(float(0.5 * (left - right) / den), -0.5), 0.5)


def _peak_refined(
    acc: np.ndarray, flat_i: int | None = None
) -> tuple[tuple[int, ...], tuple[float, ...], float]:
    """Index of the accumulator's maximum (or of its bin ``flat_i``), its sub-bin
    refinement per axis, and its value."""
    flat = acc.reshape(-1)
    if flat_i is None:
        flat_i = int(flat.argmax())
    idx = []
    rest = flat_i
    for n in reversed(acc.shape):  # np.unravel_index without its overhead
        rest, i = divmod(rest, n)
        idx.append(i)
    idx.reverse()
    centre = float(flat[flat_i])
    refined = []
    stride = 1
    strides = []
    for n in reversed(acc.shape):
        strides.append(stride)
        stride *= n
    strides.reverse()
    for axis, i in enumerate(idx):
        i = int(i)
        if 0 < i < acc.shape[axis] - 1:
            st = strides[axis]
            refined.append(
                i + _parabolic_offset(float(flat[flat_i - st]), centre, float(flat[flat_i + st]))
            )
        else:
            refined.append(float(i))
    return tuple(int(i) for i in idx), tuple(refined), centre


def _climb(acc: np.ndarray, start) -> int:
    """Flat index of the local maximum of ``acc`` (any dimensions) reached from the bin
    ``start`` (a tuple of indices) by steps to the largest neighbour."""
    idx = tuple(int(i) for i in start)
    while True:
        window = tuple(
            slice(max(i - 1, 0), min(i + 2, n)) for i, n in zip(idx, acc.shape, strict=True)
        )
        sub = acc[window]
        best = np.unravel_index(int(sub.argmax()), sub.shape)
        if sub[best] <= acc[idx]:
            return int(np.ravel_multi_index(idx, acc.shape))
        idx = tuple(w.start + int(b) for w, b in zip(window, best, strict=True))


def _peak_refined_2d(acc: np.ndarray) -> tuple[float, float, float]:
    """:func:`_peak_refined` of a 2D accumulator (rows, columns) in scalars:
    the refined row and column of the maximum and its value."""
    i, j = divmod(int(acc.argmax()), acc.shape[1])
    return _refined_at(acc, i, j)


def _refined_at(acc: np.ndarray, i: int, j: int) -> tuple[float, float, float]:
    """The row and column of bin (i, j) of ``acc`` (rows, columns) refined by a parabola
    through each axis' neighbours (none at an edge), and the bin's value."""
    n_r, n_c = acc.shape
    row = acc[i].tolist()
    centre = row[j]
    rf = (
        i + _parabolic_offset(float(acc[i - 1, j]), centre, float(acc[i + 1, j]))
        if 0 < i < n_r - 1
        else float(i)
    )
    cf = j + _parabolic_offset(row[j - 1], centre, row[j + 1]) if 0 < j < n_c - 1 else float(j)
    return rf, cf, float(centre)


#: accumulators of at most this many bins are read as a Python list (:func:`_peak_refined_votes`);
#: Python's per-element cost overtakes numpy's per-call cost from about this size on
_PYTHON_PEAK_BELOW = 64


def _peak_refined_votes(votes: list[float], n_r: int, n_c: int) -> tuple[float, float, float]:
    """:func:`_peak_refined_2d` of a small accumulator's values as a row-major list
    (Python's max and index instead of numpy calls on it). The first maximum, as
    ``argmax``: ``max`` keeps the first of equal values and ``index`` finds the first
    equal one; with a NaN (numpy's argmax returns the first NaN) numpy decides."""
    top = max(votes)
    if math.isnan(sum(votes)):
        flat_i = int(np.argmax(votes))
    else:
        flat_i = votes.index(top)
    i, j = divmod(flat_i, n_c)
    centre = votes[flat_i]
    rf = (
        i + _parabolic_offset(votes[flat_i - n_c], centre, votes[flat_i + n_c])
        if 0 < i < n_r - 1
        else float(i)
    )
    cf = (
        j + _parabolic_offset(votes[flat_i - 1], centre, votes[flat_i + 1])
        if 0 < j < n_c - 1
        else float(j)
    )
    return rf, cf, float(centre)


@dataclass(frozen=True)
class LinePeak:
    """Strongest line ``x cos(theta) + y sin(theta) = rho``: rho in point units, theta rad."""

    rho: float
    theta: float
    votes: float


def hough_lines_bounded(
    points: np.ndarray,
    weights: np.ndarray | None,
    rho0: float,
    theta0: float,
    drho: float,
    dtheta: float = np.radians(15.0),
    rho_step: float = 1.0,
    theta_step: float = np.radians(1.0),
    *,
    points_h: np.ndarray | None = None,
    prior: np.ndarray | None = None,
) -> LinePeak | None:
    """Standard Hough Transform over ``rho0 +- drho`` x ``theta0 +- dtheta`` only.

    ``points`` (N, 2) as (x, y); ``weights`` (N,) votes per point (None: 1 each).
    Angles in radians. Returns None when no point votes inside the window.
    ``points_h``: the same points as homogeneous rows (3, N) (x, y, 1), when the caller
    has them (the window's offset then rides in the one product). ``prior``: the
    covariance (2, 2) of (rho, theta) about (rho0, theta0); with it the peak's bin is
    the maximum of the votes times that Gaussian (a line the prior makes unlikely
    needs many more votes), from which the search climbs to the unweighted
    accumulator's own local maximum, refined there as without a prior.
    """
    if points_h is None:
        pts = np.asarray(points, dtype=np.float64)
        n_points = pts.shape[0]
    else:
        n_points = points_h.shape[1]  # the points are its first two rows
    if n_points == 0:
        return None
    w = np.ones(n_points) if weights is None else np.asarray(weights, dtype=np.float64)
    n_theta = 2 * math.ceil(dtheta / theta_step) + 1
    half_t = n_theta // 2
    thetas = np.arange(-half_t, half_t + 1) * theta_step
    thetas += theta0
    n_rho = 2 * math.ceil(drho / rho_step) + 1
    rho_min = rho0 - (n_rho // 2) * rho_step
    # rho bin of every point for every theta, (N, T): one matrix product
    trig = np.empty((3, n_theta))
    np.cos(thetas, out=trig[0])
    np.sin(thetas, out=trig[1])
    trig[:2] *= 1.0 / rho_step
    trig[2] = -rho_min / rho_step
    if points_h is not None:
        q = points_h.T @ trig  # (x, y, 1) . (cos, sin, -rho_min) / rho_step
    else:
        q = pts @ trig[:2]
        q -= rho_min / rho_step
    np.rint(q, out=q)
    # votes outside the window land in two dump rows (index 0 and n_rho + 1): the
    # flat bin (row + 1) * n_theta + column, in float (exact small integers)
    q.clip(-1.0, float(n_rho), out=q)  # the method: np.clip's dispatch costs more here
    q *= n_theta
    q += np.arange(n_theta, 2 * n_theta, dtype=np.float64)
    ri = q.astype(np.intp).ravel()
    full = np.bincount(ri, weights=w.repeat(n_theta), minlength=(n_rho + 2) * n_theta)
    acc = full[n_theta:-n_theta]  # the (n_rho, n_theta) accumulator, row-major
    if prior is not None and acc.any():
        return _peak_with_prior(
            acc.reshape(n_rho, n_theta), prior, rho_min, rho_step, thetas, theta0, theta_step
        )
    small = acc.size <= _PYTHON_PEAK_BELOW
    if small:
        votes = acc.tolist()
        empty = not any(votes)  # acc.any() of the same values
    else:
        acc = acc.reshape(n_rho, n_theta)
        empty = not acc.any()
    if empty and not ((ri >= n_theta) & (ri < (n_rho + 1) * n_theta)).any():
        # no point inside the window (an all-zero accumulator can also come from
        # zero weights: only the rows tell)
        return None
    if small:
        r_f, t_f, v = _peak_refined_votes(votes, n_rho, n_theta)
    else:
        r_f, t_f, v = _peak_refined_2d(acc)
    return LinePeak(rho_min + r_f * rho_step, float(theta0 + (t_f - n_theta // 2) * theta_step), v)


def _peak_with_prior(
    acc: np.ndarray,
    prior: np.ndarray,
    rho_min: float,
    rho_step: float,
    thetas: np.ndarray,
    theta0: float,
    theta_step: float,
) -> LinePeak:
    """:func:`hough_lines_bounded`'s peak of ``acc`` (n_rho, n_theta) with a Gaussian
    prior of covariance ``prior`` (2, 2) about the window's centre."""
    n_rho, n_theta = acc.shape
    info = np.linalg.inv(np.asarray(prior, dtype=np.float64))
    d_rho = (np.arange(n_rho) - n_rho // 2)[:, None] * rho_step
    d_theta = (thetas - theta0)[None, :]
    d2 = info[0, 0] * d_rho**2 + 2.0 * info[0, 1] * d_rho * d_theta + info[1, 1] * d_theta**2
    start = divmod(int((acc * np.exp(-0.5 * d2)).argmax()), n_theta)
    i, j = divmod(_climb(acc, start), n_theta)  # up the unweighted votes
    rf, cf, centre = _refined_at(acc, i, j)
    return LinePeak(
        rho_min + rf * rho_step, float(theta0 + (cf - n_theta // 2) * theta_step), centre
    )


@dataclass(frozen=True)
class CirclePeak:
    """Strongest circle: centre (a, b) and radius r in point units."""

    a: float
    b: float
    r: float
    votes: float


def hough_circles_bounded(
    points: np.ndarray,
    weights: np.ndarray | None,
    a0: float,
    b0: float,
    r0: float,
    da: float,
    db: float,
    r_fraction: float = 0.1,
    step: float = 1.0,
) -> CirclePeak | None:
    """The thesis' circle Hough ``a = x - r cos(t), b = y - r sin(t)`` over a bounded window.

    Centres within ``(a0 +- da, b0 +- db)``, radii ``r0 (1 +- r_fraction)``, bins of
    ``step`` (point units) on all three axes. Each point only samples the angles whose
    centre can fall inside the window, at a spacing of about one bin.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.shape[0] == 0 or r0 <= 0:
        return None
    w = np.ones(len(pts)) if weights is None else np.asarray(weights, dtype=np.float64)
    dr = r0 * r_fraction
    n_a = 2 * int(np.ceil(da / step)) + 1
    n_b = 2 * int(np.ceil(db / step)) + 1
    n_r = 2 * int(np.ceil(dr / step)) + 1
    a_min = a0 - (n_a // 2) * step
    b_min = b0 - (n_b // 2) * step
    radii = r0 + (np.arange(n_r) - n_r // 2) * step
    radii = radii[radii > 0]
    # angle from each point toward the window's centre, and the half-spread that can land inside
    to_centre = np.arctan2(b0 - pts[:, 1], a0 - pts[:, 0])  # direction point -> centre
    acc = np.zeros(n_a * n_b * n_r)
    window = np.hypot(da, db) + step
    for k, r in enumerate(radii):
        spread = np.arcsin(min(1.0, window / r)) if r > window else np.pi
        n_t = 2 * int(np.ceil(spread * r / step)) + 1
        offsets = np.linspace(-spread, spread, n_t)
        ang = to_centre[:, None] + offsets[None, :]  # (N, T): centre = point + r (cos, sin)
        a = pts[:, :1] + r * np.cos(ang)
        b = pts[:, 1:2] + r * np.sin(ang)
        ai = np.rint((a - a_min) / step).astype(np.int64)
        bi = np.rint((b - b_min) / step).astype(np.int64)
        ok = (ai >= 0) & (ai < n_a) & (bi >= 0) & (bi < n_b)
        if not ok.any():
            continue
        flat = (ai * n_b + bi) * n_r + k
        acc += np.bincount(
            flat[ok], weights=np.broadcast_to(w[:, None], a.shape)[ok], minlength=acc.size
        )
    acc = acc.reshape(n_a, n_b, n_r)
    if not acc.any():
        return None
    _, (ia, ib, ir), v = _peak_refined(acc)
    r_best = float(np.interp(ir, np.arange(len(radii)), radii)) if len(radii) > 1 else radii[0]
    return CirclePeak(a_min + ia * step, b_min + ib * step, r_best, v)


@dataclass(frozen=True)
class ArcPeak:
    """Strongest tangent-parametrised arc (mm, rad, 1/mm) and its (weighted) votes."""

    shape: ArcShape
    votes: float


def hough_tangent_arcs(
    local_points: np.ndarray,
    weights: np.ndarray | None,
    e_range: tuple[float, float],
    e_step: float,
    phi_range: tuple[float, float],
    phi_step: float,
    kappa_range: tuple[float, float],
    kappa_step: float,
    *,
    min_distance: float = 3.0,
    ellipse: tuple[np.ndarray, np.ndarray, float] | None = None,
    prior_weight: bool = False,
) -> ArcPeak | None:
    """Hough over arcs tangent-parametrised at the entry: ``(e, phi, kappa)`` boxes.

    ``local_points`` (N, 2) in reference coordinates (mm along / across the expected
    insertion direction, see :class:`navapp.tracking.curve.Reference`). Points closer
    than ``min_distance`` mm to a candidate start point do not vote (any curvature
    passes through them). ``ellipse`` = (centre (3,), covariance (3, 3), d2) keeps only
    the bins whose squared Mahalanobis distance from ``centre`` is at most ``d2``
    (the box's corners lie up to sqrt(3) times further out than its faces, in
    sigmas). ``prior_weight`` (with ``ellipse``): the peak's bin is the maximum of
    the votes times the ellipse's Gaussian, from which the search climbs to the
    votes' own local maximum, as :func:`hough_lines_bounded` does with ``prior``.
    Returns None when nothing votes inside the box (or the ellipse).
    """
    q = np.asarray(local_points, dtype=np.float64)
    if q.shape[0] == 0:
        return None
    w = np.ones(len(q)) if weights is None else np.asarray(weights, dtype=np.float64)
    es = np.arange(e_range[0], e_range[1] + 0.5 * e_step, e_step)
    phis = np.arange(phi_range[0], phi_range[1] + 0.5 * phi_step, phi_step)
    n_k = int(np.floor((kappa_range[1] - kappa_range[0]) / kappa_step + 1e-9)) + 1
    n_e, n_p = len(es), len(phis)
    # kappa = 2 (d . n) / |d|^2 with d = q - (0, e), n = (-sin phi, cos phi);
    # (E, P, N): the points innermost, so every broadcast runs long inner loops
    dx = q[:, 0]  # (N,)
    dy = q[:, 1][None, :] - es[:, None]  # (E, N)
    r2 = (dx * dx + dy * dy)[:, None, :]  # (E, 1, N)
    dn = (-dx)[None, None, :] * np.sin(phis)[None, :, None] + dy[:, None, :] * np.cos(phis)[
        None, :, None
    ]  # (E, P, N)
    with np.errstate(divide="ignore", invalid="ignore"):
        dn *= 2.0
        dn /= r2
    kappa = dn
    near = r2 >= min_distance**2  # (E, 1, N)
    if not (min_distance > 0 and math.isfinite(float(q.sum()))):
        # (finite points at least min_distance > 0 from the start have a finite kappa)
        near = near & np.isfinite(kappa)
    kappa -= kappa_range[0]
    kappa /= kappa_step
    kappa += 0.5
    ki = np.floor(kappa, out=kappa)
    # votes outside the kappa range, or too near the start, go to two dump columns;
    # every bin sums its votes in the points' order, as a compacted list would
    ki = np.where(near, ki, -1.0)
    ki.clip(-1.0, float(n_k), out=ki)
    nk2 = n_k + 2
    ki += ((np.arange(n_e)[:, None] * n_p + np.arange(n_p)[None, :]) * nk2 + 1.0)[:, :, None]
    flat = ki.astype(np.intp).ravel()
    votes = np.broadcast_to(w, ki.shape).ravel()
    full = np.bincount(flat, weights=votes, minlength=n_e * n_p * nk2)
    acc = full.reshape(n_e, n_p, nk2)[:, :, 1:-1]
    if not acc.any():
        col = flat % nk2  # all-zero votes: only the columns tell whether any fell inside
        if not ((col >= 1) & (col <= n_k)).any():
            return None
    acc = np.ascontiguousarray(acc)
    peak_at = None  # the maximum's bin, unless the prior chooses where to climb from
    if ellipse is not None:
        centre, cov, d2_max = ellipse
        a = inverse_3x3(cov)
        ge = (es - centre[0])[:, None, None]
        gp = (phis - centre[1])[None, :, None]
        gk = (kappa_range[0] + np.arange(n_k) * kappa_step - centre[2])[None, None, :]
        # the quadratic form on the (E, P, K) grid, axis by axis (no (E, P, K, 3) grid)
        d2 = (
            a[0, 0] * ge * ge
            + a[1, 1] * gp * gp
            + a[2, 2] * gk * gk
            + 2.0 * (a[0, 1] * ge * gp + a[0, 2] * ge * gk + a[1, 2] * gp * gk)
        )
        acc[d2 > d2_max] = 0.0
        if not acc.any():
            return None
        if prior_weight:
            start = np.unravel_index(int((acc * np.exp(-0.5 * d2)).argmax()), acc.shape)
            peak_at = _climb(acc, start)
    _, (ie, ip, ik), v = _peak_refined(acc, peak_at)
    return ArcPeak(
        ArcShape(
            float(e_range[0] + ie * e_step),
            float(phi_range[0] + ip * phi_step),
            float(kappa_range[0] + ik * kappa_step),
        ),
        v,
    )


@dataclass(frozen=True)
class ArcFit:
    """Weighted least-squares refit of a needle shape on the inlier pixels.

    Attributes:
        shape: refined shape (reference coordinates, mm, rad, 1/mm).
        covariance: (3, 3) covariance of (e, phi, kappa); the kappa row and column are
            zero when kappa was held fixed.
        rms: weighted RMS lateral residual of the inliers (mm).
        inliers: (N,) bool mask into the points given.
        s: (N,) arc length (mm) of every point given along the refined shape.
        lateral: (N,) signed lateral distance (mm) of every point from the refined shape.
        inlier_extent: ``s[inliers].max() - s[inliers].min()`` (mm), the covered length.
    """

    shape: ArcShape
    covariance: np.ndarray
    rms: float
    inliers: np.ndarray
    s: np.ndarray
    lateral: np.ndarray
    inlier_extent: float


def fit_arc(
    local_points: np.ndarray,
    weights: np.ndarray | None,
    initial: ArcShape,
    *,
    band_mm: float,
    fit_kappa: bool,
    correlation_mm: float = 1.0,
    s_range: tuple[float, float] = (-np.inf, np.inf),
    iterations: int = 3,
    points_h: np.ndarray | None = None,
) -> ArcFit | None:
    """Gauss-Newton refit of ``initial`` on points within ``band_mm`` of the current shape.

    Minimises ``sum w_i lateral_i^2`` over (e, phi[, kappa]); the inlier band is
    re-selected each iteration and shrinks from ``band_mm`` to ``band_mm / 2`` once
    the fit has moved onto the artifact. ``correlation_mm`` is the along-needle
    distance over which neighbouring pixels are not independent (the artifact's
    blur), used to scale the covariance: ``rms^2 (J^T W J)^-1`` with ``W`` normalised
    to one independent sample per ``correlation_mm`` of covered length, so a wide,
    blurred artifact is not mistaken for thousands of independent measurements.
    ``points_h``: the same points as homogeneous rows (3, N) (x, y, 1), when the caller
    has them (the straight line fit works on those). ``weights`` None: one each.
    """
    q = np.asarray(local_points, dtype=np.float64)
    unit = weights is None
    w_all = None if unit else np.asarray(weights, dtype=np.float64)
    shape = initial
    n_par = 3 if fit_kappa else 2
    lo_s, hi_s = s_range
    bounded = math.isfinite(lo_s) or math.isfinite(hi_s)
    if n_par == 2 and initial.kappa == 0.0:
        return _fit_line(
            q,
            w_all,
            initial,
            band_mm,
            correlation_mm,
            lo_s,
            hi_s,
            bounded,
            iterations,
            points_h,
            unit,
        )

    def inliers(shape: ArcShape, band: float):
        s, lat = shape.coordinates_local(q)
        inl = np.abs(lat) <= band
        if bounded:
            inl &= s >= lo_s
            inl &= s <= hi_s
        return s, lat, inl

    for it in range(iterations):
        band = band_mm if it == 0 else 0.5 * band_mm + 0.5 * band_mm / (it + 1)
        s, lat, inl = inliers(shape, band)
        if int(np.count_nonzero(inl)) < 2 * n_par + 2:
            return None
        # d lateral / d (e, phi, kappa) ~ -(1, s, s^2 / 2) for small turning angles;
        # outliers weigh zero (cheaper than gathering the inliers); unit weights: the
        # mask as floats (ones times the mask, the same values)
        w_it = inl.astype(np.float64) if unit else w_all * inl
        jtj, rhs = _normal_equations(s, lat, w_it, n_par)
        delta = _solve_small(jtj, rhs)
        if delta is None:
            return None
        if n_par == 2:
            shape = ArcShape(shape.e + delta[0], shape.phi + delta[1], shape.kappa)
        else:
            shape = ArcShape(
                float(shape.e + delta[0]),
                float(shape.phi + delta[1]),
                float(shape.kappa + delta[2]),
            )
        if abs(delta[0]) < 1e-4 and abs(delta[1]) < 1e-6:
            break
    s, lat, inl = inliers(shape, 0.5 * band_mm)
    n_inliers = int(np.count_nonzero(inl))
    if n_inliers < 2 * n_par + 2:
        return None
    si, yi = s[inl], lat[inl]
    # unit weights: their sum is the count and a product by one changes nothing (the
    # same floats without the ones); np.add.reduce / np.maximum.reduce: ndarray.sum's
    # and .max's values without their Python wrappers
    wi = None if unit else w_all[inl]
    wsum = float(n_inliers) if unit else float(np.add.reduce(wi))
    if wsum <= 0:
        return None
    rms = math.sqrt(float((yi if unit else wi * yi) @ yi) / wsum)
    extent = float(np.maximum.reduce(si) - np.minimum.reduce(si))
    covered = max(extent, correlation_mm)
    n_independent = covered / correlation_mm
    scale = n_independent / wsum
    w_cov = np.full(n_inliers, scale) if unit else wi * scale
    jtj, _ = _normal_equations(si, yi, w_cov, n_par)
    cov = np.zeros((3, 3))
    inv = _solve_small(jtj, None)
    if inv is None:
        return None
    cov[:n_par, :n_par] = rms * rms * inv
    return ArcFit(shape, cov, rms, inl, s, lat, extent)


def residual_correlation_inflation(
    s: np.ndarray, lateral: np.ndarray, bin_mm: float, n_par: int
) -> float:
    """Variance inflation (>= 1) for a fit whose residuals err alike along the needle.

    ``s`` (N,) arc length (mm) and ``lateral`` (N,) residual (mm) of the fit's inliers.
    The residuals are averaged in ``bin_mm`` bins along the needle (the distance over
    which :func:`fit_arc` counts one independent sample), and the lag-1 correlation
    ``rho`` of neighbouring filled bins, corrected for its small-sample bias, is the
    AR(1) estimate of how alike they err: a dark structure beside the void or a bend
    the model lacks pulls many neighbouring rows the same way, which the fit's
    ``rms^2 (J^T W J)^-1`` counts as independent evidence. The estimate's variance
    then grows by ``(1 + rho) / (1 - rho)``, the AR(1) factor for a mean (and, the
    regressor ``s`` being a trend, for a slope too), at most ``n_bins / (n_par + 1)``:
    no fewer than ``n_par + 1`` independent bins. ``rho <= 0``, fewer than
    ``max(n_par + 2, 5)`` filled bins, or non-finite input: 1. A short fit absorbs part of a slow error
    into its own line, where no residual shows it, so there the factor stays low
    (:mod:`tests.test_tracking_residual_correlation`).
    """
    s = np.asarray(s, dtype=np.float64)
    lateral = np.asarray(lateral, dtype=np.float64)
    if s.size < 2 or not bin_mm > 0.0 or not math.isfinite(float(np.add.reduce(lateral))):
        return 1.0
    lo = float(np.minimum.reduce(s))
    span = (float(np.maximum.reduce(s)) - lo) / bin_mm
    if not 0.0 <= span < 1e6:  # NaN or infinite arc lengths: nothing to estimate
        return 1.0
    idx = ((s - lo) * (1.0 / bin_mm)).astype(np.intp)
    counts = np.bincount(idx)
    sums = np.bincount(idx, weights=lateral)
    filled = counts > 0
    n = int(np.count_nonzero(filled))
    if n < max(n_par + 2, 5):
        return 1.0
    # an empty bin counts zero in every sum, so it breaks the chain of neighbours
    means = sums / np.maximum(counts, 1)
    centred = (means - float(np.add.reduce(means)) / n) * filled
    denom = float(centred @ centred)
    n_pairs = int(np.count_nonzero(filled[:-1] & filled[1:]))
    if denom <= 0.0 or not n_pairs:
        return 1.0
    r1 = (float(centred[:-1] @ centred[1:]) / n_pairs) / (denom / n)
    # the sample estimate reads low by about (1 + 4 rho) / n (Marriott and Pope,
    # 1954): unbiased, rho = (n r1 + 1) / (n - 4)
    rho = (n * r1 + 1.0) / (n - 4.0)
    if not math.isfinite(rho) or rho <= 0.0:
        return 1.0
    cap = n / (n_par + 1)  # > 1: at least max(n_par + 2, 5) bins
    if rho >= 1.0:
        return cap
    return min((1.0 + rho) / (1.0 - rho), cap)


def _fit_line(
    q: np.ndarray,
    w_all: np.ndarray | None,
    shape: ArcShape,
    band_mm: float,
    correlation_mm: float,
    lo_s: float,
    hi_s: float,
    bounded: bool,
    iterations: int,
    points_h: np.ndarray | None = None,
    unit_weights: bool = False,
) -> ArcFit | None:
    """:func:`fit_arc` of a straight line (kappa 0 and held fixed), the same steps with
    fewer array passes: the points as homogeneous rows ``(x, y, 1)`` (3, N), so one
    product gives the arc length, the lateral offset and a row of ones, (3, N), and one
    more all the weighted moments of the normal equations (equal up to float rounding).

    The iterations keep ``(e, phi)`` as floats and solve the 2x2 normal equations
    inline (the arithmetic of :func:`_solve_small`, without its dispatch); with unit
    weights the inlier count is the moments' sum of ones (exact), not a second pass.
    ``w_all`` may be None when ``unit_weights``.
    """
    if points_h is not None:
        q3 = points_h
    else:
        q3 = np.ones((3, len(q)))
        q3[:2] = q.T

    two_sided = bounded and math.isfinite(lo_s) and math.isfinite(hi_s)
    mid_s, half_s = 0.5 * (lo_s + hi_s), 0.5 * (hi_s - lo_s)

    def inliers(e: float, phi: float, band: float):
        c, sn = math.cos(phi), math.sin(phi)
        # (s, lateral, 1) of every point: the rotation of coordinates_local, then the
        # start point's offsets; with an s range, a fourth row s - its middle, so one
        # |.| <= limit test covers the band and the range
        if two_sided:
            rows = (c, sn, -e * sn, -sn, c, -e * c, 0.0, 0.0, 1.0, c, sn, -e * sn - mid_s)
            g = np.array(rows).reshape(4, 3) @ q3
            inl = np.abs(g[1::2]) <= np.array(((band,), (half_s,)))
            return g[:3], g[1], inl[0] & inl[1]
        g = np.array((c, sn, -e * sn, -sn, c, -e * c, 0.0, 0.0, 1.0)).reshape(3, 3) @ q3
        s, lat = g[0], g[1]
        inl = np.abs(lat) <= band
        if bounded:
            inl &= s >= lo_s
            inl &= s <= hi_s
        return g, lat, inl

    def moments(g: np.ndarray, inl: np.ndarray) -> list:
        # (3, 3): sum w (s, lat, 1)^T (s, lat, 1)
        return ((g * inl if unit_weights else g * (w_all * inl)) @ g.T).tolist()

    e, phi = shape.e, shape.phi
    for it in range(iterations):
        band = band_mm if it == 0 else 0.5 * band_mm + 0.5 * band_mm / (it + 1)
        g, lat, inl = inliers(e, phi, band)
        if not unit_weights and int(np.count_nonzero(inl)) < 6:
            return None
        m = moments(g, inl)
        if unit_weights and m[2][2] < 6.0:  # the sum of ones: the inlier count
            return None
        # _solve_small((m22, m02, m02, m00), (m12, m01)) in line
        a00, a01, a11 = m[2][2], m[0][2], m[0][0]
        det = a00 * a11 - a01 * a01
        if not math.isfinite(det) or abs(det) <= 1e-300 or abs(det) <= 1e-15 * abs(a00 * a11):
            return None
        b0, b1 = m[1][2], m[0][1]
        d_e = (a11 * b0 - a01 * b1) / det
        d_phi = (a00 * b1 - a01 * b0) / det
        e, phi = e + d_e, phi + d_phi
        if abs(d_e) < 1e-4 and abs(d_phi) < 1e-6:
            break
    g, lat, inl = inliers(e, phi, 0.5 * band_mm)
    if not unit_weights and int(np.count_nonzero(inl)) < 6:
        return None
    m = moments(g, inl)
    wsum = m[2][2]
    if unit_weights and wsum < 6.0:
        return None
    if wsum <= 0:
        return None
    rms = math.sqrt(m[1][1] / wsum)
    si = g[0][inl]
    # np.maximum.reduce: ndarray.max's value without its Python wrapper
    extent = float(np.maximum.reduce(si) - np.minimum.reduce(si))
    covered = max(extent, correlation_mm)
    scale = (covered / correlation_mm) / wsum
    m1 = m[0][2] * scale
    # the inverse of _solve_small((a00, m1, m1, a11), None) scaled by rms^2, in floats
    a00, a11 = wsum * scale, m[0][0] * scale
    det = a00 * a11 - m1 * m1
    if not math.isfinite(det) or abs(det) <= 1e-300 or abs(det) <= 1e-15 * abs(a00 * a11):
        return None
    r2 = rms * rms
    off = r2 * (-m1 / det)
    cov = np.array(((r2 * (a11 / det), off, 0.0), (off, r2 * (a00 / det), 0.0), (0.0, 0.0, 0.0)))
    return ArcFit(ArcShape(e, phi, shape.kappa), cov, rms, inl, g[0], lat, extent)


def _normal_equations(s: np.ndarray, y: np.ndarray, w: np.ndarray, n_par: int):
    """``J^T W J`` (n, n) and ``J^T W y`` (n,) for ``J = (1, s, s^2 / 2)[:n_par]`` from moments.

    For two parameters as tuples of floats, for three ``J^T W J`` as nested lists and
    ``J^T W y`` as a tuple (see :func:`_solve_small`).
    """
    ws = w * s
    # ``@`` of 1-D arrays is their dot product, without np.dot's Python dispatcher;
    # np.add.reduce is ndarray.sum without its Python wrapper
    m0, m1, m2 = float(np.add.reduce(w)), float(np.add.reduce(ws)), float(ws @ s)
    r0, r1 = float(w @ y), float(ws @ y)
    if n_par == 2:
        return (m0, m1, m1, m2), (r0, r1)
    wss = ws * s
    m3, m4 = float(wss @ s), float((wss * s) @ s)
    r2 = 0.5 * float(wss @ y)
    # nested lists: _solve_small inverts them in floats (no array round trip)
    jtj = [[m0, m1, 0.5 * m2], [m1, m2, 0.5 * m3], [0.5 * m2, 0.5 * m3, 0.25 * m4]]
    return jtj, (r0, r1, r2)


def _solve_small(a, b):
    """``a^-1 b`` (or ``a^-1`` when ``b`` is None) for a small symmetric matrix; None if singular.

    ``a`` is an (n, n) array, for 2x2 the tuple ``(a00, a01, a10, a11)``, for 3x3 also
    nested lists; a 2x2 or 3x3 solve returns a tuple of floats, the others arrays, an
    inverse is an array.
    """
    if isinstance(a, list):
        # 3x3 as nested lists of floats (see _normal_equations), read as they are
        try:
            return inverse_3x3_floats(a) if b is None else solve_3x3_floats(a, b)
        except np.linalg.LinAlgError:
            return None
    if isinstance(a, tuple):
        # 2x2 as Python floats (a00, a01, a10, a11): no array round trip
        a00, a01, a10, a11 = a
    elif a.shape == (2, 2):
        a00, a01, a10, a11 = (float(v) for v in a.ravel())
    else:
        a00 = None
    if a00 is not None:
        det = a00 * a11 - a01 * a10
        if not math.isfinite(det) or abs(det) <= 1e-300 or abs(det) <= 1e-15 * abs(a00 * a11):
            return None
        if b is None:
            return np.array([[a11 / det, -a01 / det], [-a10 / det, a00 / det]])
        b0, b1 = float(b[0]), float(b[1])
        return ((a11 * b0 - a01 * b1) / det, (a00 * b1 - a10 * b0) / det)
    try:
        if a.shape == (3, 3):
            return inverse_3x3(a) if b is None else solve_3x3(a, b)
        return np.linalg.inv(a) if b is None else np.linalg.solve(a, b)
    except np.linalg.LinAlgError:
        return None
