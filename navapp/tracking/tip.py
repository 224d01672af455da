"""Tip localisation along the needle model (thesis section 3.1.3, eq. 3.3-3.6, and beyond).

The thesis places the tip at arc length ``l`` (the robot's insertion depth) from the
entry point along the detected line or arc. The robot's depth is biased by tissue
compression and slip; the image often shows where the artifact ends. This module

- evaluates the tip at a given arc length along a shape (:func:`tip_on_shape`),
- measures where the artifact ends along the shape from the black-hat response
  (:func:`find_artifact_end`), with an uncertainty from the profile's slope,
- measures where the void ends from the intensity along the needle
  (:func:`find_void_end`), or from what darkened since an earlier frame as the
  needle advanced (:func:`find_moving_end`, :func:`signal_loss`): static anatomy
  (bright or dark structures beyond the tip, gaps along the shaft) cancels there,
- fuses two Gaussian estimates of the tip's arc length and names the dominant
  evidence (:func:`fuse_tip`, :func:`tip_source_for_weight`).

The tracker keeps the difference between the image's and the robot's arc length as
a filtered state, so a single artifact gap or distractor cannot move the tip.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from navapp.geometry import PlaneGeometry
from navapp.tracking.curve import ArcShape, Reference
from navapp.tracking.result import TipSource
from navapp.tracking.stats import median_rows, median_sorted, percentile

__all__ = [
    "ArtifactEnd",
    "FusedTip",
    "darkened_start",
    "find_artifact_end",
    "find_moving_end",
    "find_void_end",
    "fuse_tip",
    "no_signal_level",
    "profile_noise",
    "sample_along",
    "signal_loss",
    "tip_on_shape",
    "tip_source_for_weight",
]


def tip_on_shape(
    shape: ArcShape, reference: Reference, arc_mm: float
) -> tuple[np.ndarray, np.ndarray]:
    """Tip (2,) plane mm and unit tangent (2,) at arc length ``arc_mm`` (eq. 3.3-3.6)."""
    return (
        shape.points_plane(reference, [arc_mm])[0],
        shape.tangents_plane(reference, [arc_mm])[0],
    )


def sample_along(
    image: np.ndarray,
    origin_rc: tuple[int, int],
    geometry: PlaneGeometry,
    reference: Reference,
    shape: ArcShape,
    s: np.ndarray,
    lateral: np.ndarray,
) -> np.ndarray:
    """Bilinear samples (len(s), len(lateral)) of ``image`` (a crop at ``origin_rc``) on a curve grid.

    Grid points lie at arc lengths ``s`` (mm) and lateral offsets ``lateral`` (mm)
    from ``shape``; samples outside the crop are NaN.
    """
    s = np.asarray(s, dtype=np.float64)
    lateral = np.asarray(lateral, dtype=np.float64)
    centre = shape.points_plane(reference, s)
    tang = shape.tangents_plane(reference, s)
    normal = np.column_stack([-tang[:, 1], tang[:, 0]])
    pts = centre[:, None, :] + lateral[None, :, None] * normal[:, None, :]
    px = geometry.plane_to_pixel(pts.reshape(-1, 2))
    x = px[:, 0] - origin_rc[1]
    y = px[:, 1] - origin_rc[0]
    h, w = image.shape
    x0 = np.floor(x).astype(np.int64)
    y0 = np.floor(y).astype(np.int64)
    ok = (x0 >= 0) & (y0 >= 0) & (x0 < w - 1) & (y0 < h - 1)
    fx, fy = x - x0, y - y0
    x0c, y0c = np.clip(x0, 0, w - 2), np.clip(y0, 0, h - 2)
    v = (
        image[y0c, x0c] * (1 - fx) * (1 - fy)
        + image[y0c, x0c + 1] * fx * (1 - fy)
        + image[y0c + 1, x0c] * (1 - fx) * fy
        + image[y0c + 1, x0c + 1] * fx * fy
    )
    v = np.where(ok, v, np.nan)
    return v.reshape(len(s), len(lateral))


@dataclass(frozen=True)
class ArtifactEnd:
    """Where the dark artifact ends along the shape.

    ``arc_mm``: arc length of the end (mm); ``sigma_mm``: its standard deviation;
    ``contrast``: shaft response above the ROI background, in noise units;
    ``moved``: the end is confirmed by the needle's motion (the stretch behind it
    darkened since an earlier frame, :func:`find_moving_end`).
    """

    arc_mm: float
    sigma_mm: float
    contrast: float
    moved: bool = False


def find_artifact_end(
    profile_s: np.ndarray,
    profile: np.ndarray,
    expected_mm: float,
    search_mm: float,
    background: float,
    noise: float,
    *,
    min_shaft_mm: float = 3.0,
    min_contrast: float = 3.0,
    sigma_floor_mm: float = 0.25,
    visibility: np.ndarray | None = None,
    min_visibility: float = 0.0,
    beyond_mm: float = 3.0,
) -> ArtifactEnd | None:
    """The artifact's end from a response ``profile`` (M,) sampled at arc lengths ``profile_s`` (M,).

    The shaft level is the median response over the ``min_shaft_mm``.. before the
    search window; the end is the downward crossing of half-way between the shaft
    level and ``background`` inside ``expected_mm +- search_mm`` nearest to
    ``expected_mm`` (nearest-neighbour association: a gap before the tip or a dark
    structure beyond it make other crossings), linearly interpolated, provided the
    response stays above half-way for ``min_shaft_mm`` before it.
    Returns None when the shaft is not contrasted enough (``min_contrast`` noise
    units) or when no crossing lies inside the window (the artifact ends before the
    window: a gap or a short void; or runs past it).

    ``visibility`` (M,), when given, is the signal around the profile (0 = none,
    1 = the frame's bright end): a void can only end *visibly* where there is tissue
    signal to lose, so an end whose next ``beyond_mm`` average below
    ``min_visibility`` is not an end but dark tissue, and None is returned.
    """
    s = np.asarray(profile_s, dtype=np.float64)
    p = np.asarray(profile, dtype=np.float64)
    ok = np.isfinite(p)
    if ok.sum() < 5:
        return None
    step = float(s[1] - s[0])
    lo, hi = expected_mm - search_mm, expected_mm + search_mm
    shaft_sel = ok & (s < lo) & (s >= max(lo - 20.0, 0.5 * lo))
    if shaft_sel.sum() < 3:
        shaft_sel = ok & (s < expected_mm - 0.5 * search_mm) & (s > 0)
    if shaft_sel.sum() < 3:
        return None
    shaft = float(np.median(p[shaft_sel]))
    noise = max(float(noise), 1e-12 * max(abs(shaft), 1.0))
    contrast = (shaft - background) / noise
    if contrast < min_contrast:
        return None
    half = 0.5 * (shaft + background)
    # unknown samples (NaN: no signal to lose) count as "still dark": never an end
    pf = np.where(ok, p, np.inf)
    above = pf >= half
    win = np.nonzero((s >= lo) & (s <= hi))[0]
    if len(win) < 2:
        return None
    # last index in the window that is above half-way and followed by one below
    starts = win[:-1]
    crossings = starts[above[starts] & ~above[starts + 1]]
    n_shaft = max(int(np.ceil(min_shaft_mm / step)), 1)
    best = None
    for i in crossings.tolist():
        # a shaft before the crossing
        if i - n_shaft < 0 or above[i - n_shaft : i + 1].mean() < 0.7 or not np.isfinite(pf[i]):
            continue
        frac = (pf[i] - half) / max(pf[i] - pf[i + 1], 1e-12)
        end = float(s[i] + frac * step)
        if visibility is not None and min_visibility > 0:
            beyond = (s > end) & (s <= end + beyond_mm) & np.isfinite(visibility)
            if not beyond.any() or float(np.mean(visibility[beyond])) < min_visibility:
                continue
        if best is None or abs(end - expected_mm) < abs(best[0] - expected_mm):
            best = (end, i)
    if best is None:
        return None
    end, i = best
    slope = abs(pf[i] - pf[i + 1]) / step
    sigma = max(sigma_floor_mm, noise / max(slope, 1e-12))
    return ArtifactEnd(end, float(sigma), float(contrast))


def find_void_end(
    profile_s: np.ndarray,
    intensity: np.ndarray,
    expected_mm: float,
    search_mm: float,
    noise: float,
    *,
    inner_mm: tuple[float, float] = (1.0, 3.5),
    min_step: float = 4.0,
    relative_peak: float = 0.2,
    sigma_floor_mm: float = 0.25,
) -> ArtifactEnd | None:
    """Where the needle's dark void ends along the needle, from the centreline intensity.

    ``intensity`` (M,) is the (smoothed) image along the needle at arc lengths
    ``profile_s`` (M,) mm (ascending, equally spaced). A void ends with a *step up*: for
    every candidate ``s`` in ``expected_mm +- search_mm`` the step is
    ``median(I beyond) - median(I before)``, the medians taken over ``inner_mm``
    (from, to) mm on either side, a robust
    matched filter for a step that ignores the texture further away. Candidates are
    the local maxima of the step at least ``min_step`` noise units and
    ``relative_peak`` of the largest one; the one nearest ``expected_mm`` wins
    (a gap or a dark structure make other steps). The end is refined to where the
    intensity crosses half-way between the two medians, linearly interpolated.
    Returns None when no step qualifies (the tip is in dark tissue, or beyond the view).
    """
    s = np.asarray(profile_s, dtype=np.float64)
    v = np.asarray(intensity, dtype=np.float64)
    if len(s) < 8:
        return None
    step = float(s[1] - s[0])
    a, b = max(round(inner_mm[0] / step), 1), max(round(inner_mm[1] / step), 1)
    width = b - a + 1
    n = len(v)
    # candidates: s within the search window (s ascending) with both windows inside
    first = max(int(s.searchsorted(expected_mm - search_mm, side="left")), b)
    stop = min(int(s.searchsorted(expected_mm + search_mm, side="right")), n - b)
    if stop - first < 3:
        return None
    m = stop - first  # candidates j = first .. stop - 1
    # both windows of every candidate j, v[j - b : j - a + 1] (before) and
    # v[j + a : j + b + 1] (beyond), are sliding windows of v starting at j - b and
    # j + a: one copy and one median of the windows starting at first - b .. stop + a - 1
    # (m + a + b of them, each window's median once; the before windows are the first
    # m, the beyond windows the m from a + b on)
    # (np.ndarray over v's buffer: as_strided's Python wrapper costs more than the rest)
    vc = np.ascontiguousarray(v)
    win = np.ndarray((n - width + 1, width), np.float64, vc, 0, (8, 8))
    med = median_rows(win[first - b : stop + a].copy(), overwrite_input=True)
    before, beyond = med[:m], med[a + b : a + b + m]
    stepv = beyond - before
    if not math.isfinite(float(stepv.sum())):
        # (a finite difference means both medians are finite)
        finite = np.isfinite(med)
        stepv = np.where(finite[:m] & finite[a + b : a + b + m], stepv, -np.inf)
    noise = max(float(noise), 1e-12)
    # the rest reads a few dozen values: Python floats (the same IEEE comparisons and
    # arithmetic as numpy's element-wise ones, without a dozen small-array calls)
    steps = stepv.tolist()  # no NaN (a non-finite step is -inf or +inf)
    best_val = max(steps)  # np.max's value
    if not math.isfinite(best_val) or best_val < min_step * noise:
        return None
    # the local maximum among the interior candidates of at least ``threshold`` nearest
    # to expected_mm (the first of equally near ones, as argmin)
    threshold = max(relative_peak * best_val, min_step * noise)
    s_cand = s[first:stop].tolist()
    j, nearest = -1, math.inf
    for q in range(1, m - 1):
        x = steps[q]
        if x >= threshold and x >= steps[q - 1] and x >= steps[q + 1]:
            d = abs(s_cand[q] - expected_mm)
            if d < nearest:
                j, nearest = q, d
    if j < 0:
        j = steps.index(best_val)  # argmax: the first largest
    i = first + j
    half = 0.5 * (float(before[j]) + float(beyond[j]))
    # refine: the upward crossing of half-way nearest to the candidate, within the windows
    lo_i, hi_i = max(i - b, 0), min(i + b, n - 2)
    seg = v[lo_i : hi_i + 2].tolist()
    k, nearest = -1, math.inf
    for q in range(len(seg) - 1):
        if seg[q] < half <= seg[q + 1]:
            d = abs(q + lo_i - i)
            if d < nearest:
                k, nearest = q, d
    if k >= 0:
        v0, v1 = seg[k], seg[k + 1]
        frac = (half - v0) / max(v1 - v0, 1e-12)
        end = float(s[k + lo_i]) + frac * step
        slope = (v1 - v0) / step
    else:
        end = float(s[i])
        slope = steps[j] / max(inner_mm[1], step)
    sigma = max(sigma_floor_mm, noise / max(abs(slope), 1e-12))
    return ArtifactEnd(end, float(sigma), steps[j] / noise)


def profile_noise(values: np.ndarray) -> float:
    """Noise sd of a profile (M,) (finite) from the MAD of its successive differences."""
    v = np.asarray(values, dtype=np.float64)
    d = v[1:] - v[:-1]  # np.diff without its wrapper
    if len(d) == 0:
        return 0.0
    # percentile(abs(d - percentile(d, 50)), 50) in d's own buffer: sorted, the deviations
    # from its median in place, sorted again (the same order statistics, no copies)
    d.sort()
    d -= median_sorted(d)
    np.abs(d, out=d)
    d.sort()
    return 1.4826 * median_sorted(d) / math.sqrt(2.0)


def no_signal_level(pixels: np.ndarray) -> float:
    """The value that means no signal in a frame ``pixels`` (H, W): its smallest finite
    value over every 4th row.

    A needle's void holds no signal (only the noise floor, whose magnitude reaches
    about 0), so every frame with a needle in it has near-zero-signal pixels; where
    the pixels were mapped to ``a * I + b`` (a rescale intercept, the simulator's
    12-bit option) this follows ``b``. Every 4th row reads a quarter of the frame
    (13 against 32 us for 576x584) and still crosses a void several pixels wide
    whatever its direction. 0.0 when those rows hold no finite value.
    """
    a = np.asarray(pixels)
    rows = a[::4] if a.ndim == 2 and a.shape[0] >= 4 else a
    low = float(rows.min()) if rows.size else 0.0
    if math.isfinite(low):
        return low
    finite = rows[np.isfinite(rows)]
    return float(finite.min()) if finite.size else 0.0


def signal_loss(
    now: np.ndarray, past: np.ndarray, floor_fraction: float = 0.5, zero: float = 0.0
) -> np.ndarray:
    """Fraction (M,) of ``past``'s signal that ``now`` lost, sample by sample (NaN kept).

    ``now`` and ``past`` (M,) are the intensity along the needle in this frame and in
    an earlier frame of the same plane. The anatomy is static, the needle is not:
    the loss is about 0 everywhere except where the void grew since, where it is the
    void's depth (most of the signal). Signal counts from ``zero``, the value that
    means no signal (0 in MR magnitude images; the frame's minimum when a rescale
    intercept or an arbitrary scale moved it), so the loss does not change when the
    intensities are mapped to ``a * I + b``. Intensities below ``floor_fraction`` of
    the tissue level (the 90th percentile of ``past``) count as that floor: inside a
    void that was already there, or in dark tissue, a ratio would be noise.
    """
    past = np.asarray(past, dtype=np.float64) - zero
    seen = past[np.isfinite(past)]
    level = percentile(seen, 90.0) if len(seen) else 0.0
    if level <= 0:
        return np.full(past.shape, np.nan)
    now = np.asarray(now, dtype=np.float64) - zero
    return (past - now) / np.maximum(past, floor_fraction * level)


def darkened_start(
    profile_s: np.ndarray, loss: np.ndarray, end_mm: float, min_loss: float
) -> float:
    """Where the darkened stretch that ends at ``end_mm`` starts (mm), or NaN.

    ``loss`` (M,) is :func:`signal_loss` at arc lengths ``profile_s`` (M,) mm (evenly
    spaced). From the last sample before ``end_mm`` back, the stretch holds the
    samples that lost at least ``min_loss``; its start is the crossing of
    ``min_loss`` linearly interpolated between the first sample that did not and
    the next. NaN when the sample before ``end_mm`` is not darkened or the stretch
    reaches the profile's start (or an unknown sample).
    """
    s = np.asarray(profile_s, dtype=np.float64)
    loss = np.asarray(loss, dtype=np.float64)
    j = int(s.searchsorted(end_mm)) - 1
    if j < 1 or j >= len(s) or not loss[j] >= min_loss:
        return float("nan")
    # the last sample not darkened (NaN: not darkened), scanning back from j in Python
    # floats (the stretch is a few dozen samples at most; the same comparisons)
    values = loss[: j + 1].tolist()
    k = j
    while k >= 0 and values[k] >= min_loss:
        k -= 1
    if k < 0 or not math.isfinite(values[k]):  # k + 1 .. j are darkened
        return float("nan")
    frac = (min_loss - values[k]) / max(values[k + 1] - values[k], 1e-12)
    s_k, s_next = float(s[k]), float(s[k + 1])
    return s_k + frac * (s_next - s_k)


def find_moving_end(
    profile_s: np.ndarray,
    loss: np.ndarray,
    advance_mm: float,
    expected_mm: float,
    search_mm: float,
    *,
    inner_mm: tuple[float, float] = (0.5, 2.0),
    min_step: float = 4.0,
    length_tolerance_mm: float = 0.8,
    sigma_floor_mm: float = 0.25,
) -> ArtifactEnd | None:
    """The void's end now: the far edge of the stretch that darkened since an earlier frame.

    ``loss`` (M,) is :func:`signal_loss` along the needle at arc lengths
    ``profile_s`` (M,) mm, between an earlier frame and this one, the robot having
    advanced the needle by ``advance_mm`` in between. Static dark structures, gaps
    along the shaft and bright tissue beyond the tip cancel in it. The edge is a step
    down of the loss, found with :func:`find_void_end` on ``-loss`` (``inner_mm``
    windows, ``min_step`` noise units, the noise from the loss profile itself), and
    kept only if the darkened stretch behind it (losing at least half the edge's
    step, :func:`darkened_start`) is as long as the advance, less
    ``length_tolerance_mm`` (the robot's advance is noisy): an edge that stands
    still while the needle advances, the start of a gap the tip has entered (where
    the void fades), leaves a shorter stretch, shorter every frame. None when no
    edge qualifies.
    """
    s = np.asarray(profile_s, dtype=np.float64)
    loss = np.asarray(loss, dtype=np.float64)
    gain = -loss
    seen = gain[np.isfinite(gain)]
    if len(seen) < 8 or advance_mm <= inner_mm[1]:
        return None
    noise = max(profile_noise(seen), 1e-9)
    end = find_void_end(
        s,
        gain,
        expected_mm,
        search_mm,
        noise,
        inner_mm=inner_mm,
        min_step=min_step,
        sigma_floor_mm=sigma_floor_mm,
    )
    if end is None:
        return None
    start = darkened_start(s, loss, end.arc_mm, 0.5 * end.contrast * noise)
    if not end.arc_mm - start >= advance_mm - length_tolerance_mm:  # NaN: no stretch
        return None
    return ArtifactEnd(end.arc_mm, end.sigma_mm, end.contrast, True)  # replace(moved=True)


@dataclass(frozen=True)
class FusedTip:
    """Fused arc length (mm), its variance (mm^2) and the image evidence's weight in [0, 1]."""

    arc_mm: float
    variance: float
    image_weight: float

    @property
    def source(self) -> TipSource:
        return tip_source_for_weight(self.image_weight)


def fuse_tip(
    kin_arc: float, kin_var: float, img_arc: float | None, img_var: float | None
) -> FusedTip:
    """Inverse-variance fusion of the robot's and the image's tip arc length (mm, mm^2)."""
    if img_arc is None or img_var is None or not math.isfinite(img_arc) or img_var <= 0:
        return FusedTip(float(kin_arc), float(kin_var), 0.0)
    w = kin_var / (kin_var + img_var)
    return FusedTip(
        float(kin_arc + w * (img_arc - kin_arc)),
        float(kin_var * img_var / (kin_var + img_var)),
        float(w),
    )


def tip_source_for_weight(image_weight: float) -> TipSource:
    """KINEMATICS below 1/4 image weight, IMAGE above 3/4, FUSED in between."""
    if image_weight < 0.25:
        return TipSource.KINEMATICS
    if image_weight > 0.75:
        return TipSource.IMAGE
    return TipSource.FUSED
