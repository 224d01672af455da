"""Segmentation of the needle's dark artifact, adaptive to the frame's value range.

The thesis thresholds the image at a fixed ``< 50``. That only holds for its own
8-bit images, and not even for them: Figure 3.6's blur leaves the needle's centre at
about 130-160 of 255 (see ``shared/notes/thesis-protocol.md``), and real MR DICOM is
12-16 bit with an arbitrary scale. Here the artifact is segmented *relative to its
surroundings*:

1. response (:func:`valley_darkness`, what the tracker uses): on the straightened
   ROI band (columns = the lateral direction), the fraction of the signal on *both*
   sides, ``d`` mm to the left and right, that is missing at each sample. A void or
   the thesis' blurred line is darker than both sides; an edge, or dark tissue next
   to the thesis' bright halo, is darker than one side only and scores zero, where a
   black-hat lights it up. :func:`relative_darkness` (a black-hat divided by the
   local level, for any image) is kept for comparison;
2. level = a robust statistic of that response in the *local background* (the band's
   surroundings, outside it): the larger of ``median + k * IQR / 1.349`` and a high
   percentile (:func:`darkness_level`).

Both steps are invariant to an affine change of the image values (``a * I + b``,
``a > 0``), which the tests check on 8-bit and 12-bit versions of the same frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from navapp.tracking.frozen import build_frozen
from navapp.tracking.stats import percentile_list

__all__ = [
    "DarknessLevel",
    "black_hat",
    "darkness_level",
    "relative_darkness",
    "structuring_size_px",
    "valley_darkness",
]


def structuring_size_px(width_mm: float, spacing_mm: float) -> int:
    """Odd side (pixels) of a square element ``width_mm`` wide at ``spacing_mm`` pixels."""
    k = int(np.ceil(width_mm / max(spacing_mm, 1e-6)))
    return max(3, k | 1)


def black_hat(image: np.ndarray, size_px: int) -> np.ndarray:
    """Local darkness ``closing(image) - image`` (same shape, float32, >= 0).

    ``image`` (h, w) any real dtype; ``size_px`` the side of the square element.
    """
    img = np.ascontiguousarray(image, dtype=np.float32)
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (int(size_px), int(size_px)))
    closed = cv2.morphologyEx(img, cv2.MORPH_CLOSE, kernel, borderType=cv2.BORDER_REPLICATE)
    return closed - img


def relative_darkness(
    image: np.ndarray, size_px: int, smooth_px: float = 1.0, min_contrast: float = 0.15
) -> np.ndarray:
    """Darkness relative to the local background: ``(closing - I) / (closing - floor)``.

    ``image`` (h, w) is smoothed by a Gaussian of ``smooth_px`` first (noise would
    otherwise dominate the black-hat), ``closing`` uses a square element of
    ``size_px``. ``floor`` is the image's 1st percentile (the value of "no signal"
    in whatever scale the frame uses) and the denominator is never below
    ``min_contrast`` of the crop's range, so dark air does not amplify noise.

    A signal void multiplies the tissue signal: its relative darkness is the same in
    bright and in dim tissue, while a dark structure that only dims the tissue
    (a vessel, a distractor) scores lower. The result (float32, >= 0, about 0..1)
    is invariant to ``a * I + b`` with ``a > 0``. A flat image gives zeros.
    """
    img = np.ascontiguousarray(image, dtype=np.float32)
    if smooth_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), smooth_px, borderType=cv2.BORDER_REPLICATE)
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (int(size_px), int(size_px)))
    closed = cv2.morphologyEx(img, cv2.MORPH_CLOSE, kernel, borderType=cv2.BORDER_REPLICATE)
    sub = img[::3, ::3]
    lo, hi = np.percentile(sub, [1.0, 99.0])
    span = float(hi - lo)
    if not np.isfinite(span) or span <= 1e-12 * max(abs(float(hi)), 1.0):
        return np.zeros_like(img)
    den = np.maximum(closed - np.float32(lo), np.float32(min_contrast * span))
    return (closed - img) / den


def valley_darkness(
    strip: np.ndarray,
    offset_px: int,
    smooth_px: float | tuple[float, float] = 1.0,
    min_contrast: float = 0.5,
    *,
    with_sides: bool = False,
    value_range: tuple[float, float] | None = None,
):
    """Two-sided relative darkness across the columns of a straightened band.

    ``strip`` (R, C) has the needle running along its rows' axis (see
    :class:`navapp.tracking.roi.StraightBand`: columns are the lateral direction).
    After a light Gaussian smoothing (``smooth_px``, or (columns, rows) sigmas), every sample ``p`` is compared
    with the two samples ``offset_px`` columns to either side::

        side = min(I(r, c + k), I(r, c - k))
        response = max(side - I(r, c), 0) / max(side - floor, min_contrast * span)

    i.e. how much of the signal on *both* sides is missing at ``p``. A needle's void
    (or the thesis' blurred black line) is darker than both its sides; an edge, or
    dark tissue beside a bright structure, is darker than one side only and scores
    zero where a black-hat would light it up. ``floor`` and ``span`` are the strip's
    1st percentile and 1st-99th percentile range, so the response (float32, about
    0..1) is invariant to ``a * I + b`` with ``a > 0``; ``min_contrast`` blends
    between relative darkness (0: a fraction of the local signal) and absolute
    darkness (1: a fraction of the strip's range). A flat strip gives zeros; the
    ``offset_px`` outermost columns on each side compare with replicated edges.
    ``value_range`` (floor, top) may be given instead (e.g. computed once per frame).

    With ``with_sides`` returns ``(response, sides, smoothed)``: ``sides`` is
    ``(side - floor) / span`` (R, C), how much signal surrounds each sample (whether a
    void there could be seen at all), ``smoothed`` the smoothed strip.
    """
    img = np.ascontiguousarray(strip, dtype=np.float32)
    sx, sy = smooth_px if isinstance(smooth_px, (tuple, list, np.ndarray)) else (smooth_px,) * 2
    own = False  # whether ``img`` is this call's own buffer (not the caller's strip)
    if sx > 0 or sy > 0:
        own = True
        kx, ky = _gaussian_kernels(max(float(sx), 1e-3), max(float(sy), 1e-3))
        img = cv2.sepFilter2D(img, -1, kx, ky, None, (-1, -1), 0.0, cv2.BORDER_REPLICATE)
    if value_range is None:
        lo, hi = np.percentile(img[::3, ::3], [1.0, 99.0])
    else:
        lo, hi = value_range
    span = float(hi - lo)
    if not math.isfinite(span) or span <= 1e-12 * max(abs(float(hi)), 1.0):
        zeros = np.zeros_like(img)
        return (zeros, zeros.copy(), img) if with_sides else zeros
    k = max(int(offset_px), 1)
    padded = cv2.copyMakeBorder(img, 0, 0, k, k, cv2.BORDER_REPLICATE)
    # cv2's element-wise float32 operations: the same IEEE results as numpy's, with
    # less per-call overhead on these small arrays
    side = cv2.min(padded[:, 2 * k :], padded[:, : -2 * k])
    if with_sides:
        sides = (side - np.float32(lo)) / np.float32(span)
    # in place where possible: fewer strip-sized buffers keep the caches warmer (the
    # smoothed strip, when this call made it and the caller does not get it back,
    # holds the response: each sample is read before it is overwritten)
    # numpy's subtraction (the same IEEE float32 results) has the lower call cost here,
    # cv2's maximum with a scalar (numpy's checks for NaN)
    response = np.subtract(side, img, out=img if own and not with_sides else None)
    cv2.max(response, 0.0, dst=response)
    den = np.subtract(side, np.float32(lo), out=side)
    den_floor = float(np.float32(min_contrast * span))
    cv2.max(den, den_floor, dst=den)
    if den_floor > 0.0:
        # a positive denominator everywhere: numpy's division (IEEE, as cv2's) costs less
        np.divide(response, den, out=response)
    else:
        cv2.divide(response, den, dst=response)  # 0 where the denominator is 0
    if with_sides:
        return response, sides, img
    return response


@lru_cache(maxsize=8)
def _gaussian_kernels(sigma_x: float, sigma_y: float) -> tuple[np.ndarray, np.ndarray]:
    """The (K, 1) float32 kernels ``cv2.GaussianBlur(img, (0, 0), sigma_x, sigmaY=sigma_y)``
    builds for a float32 image (its size rule ``round(8 sigma + 1)``, made odd), kept:
    ``cv2.sepFilter2D`` with them gives the blur's values (GaussianBlur filters with them
    the same way) without building them on every call. Read-only."""
    kernels = []
    for sigma in (sigma_x, sigma_y):
        kernel = cv2.getGaussianKernel(round(sigma * 4 * 2 + 1) | 1, sigma, cv2.CV_32F)
        kernel.flags.writeable = False
        kernels.append(kernel)
    return kernels[0], kernels[1]


@dataclass(frozen=True)
class DarknessLevel:
    """Robust statistics of the response in the ROI's local background (response units).

    ``background``: median; ``noise``: IQR / 1.349 (a standard deviation for Gaussian
    data); ``peak``: the background's ``quantile``; ``level``: the segmentation threshold.
    """

    background: float
    noise: float
    peak: float
    level: float

    @classmethod
    def _of(cls, background: float, noise: float, peak: float, level: float) -> DarknessLevel:
        """``DarknessLevel(...)`` without ``__init__`` (:func:`build_frozen`; once per
        frame)."""
        return build_frozen(cls, background=background, noise=noise, peak=peak, level=level)

    @property
    def usable(self) -> bool:
        """False for a flat background (all black, all white): nothing can be segmented."""
        return self.level > 0.0

    @property
    def scale(self) -> float:
        """A positive spread of the background: the larger of ``noise`` and ``peak - background``."""
        return max(self.noise, self.peak - self.background, 1e-12)


def darkness_level(
    background_samples: np.ndarray,
    *,
    noise_factor: float = 3.0,
    quantile: float = 95.0,
) -> DarknessLevel:
    """Threshold from response samples (N,) of the local background around the ROI band.

    ``level = max(median + noise_factor * IQR / 1.349, quantile-th percentile)``: a
    pixel is a needle candidate when it is darker (relative to its neighbourhood) than
    all but ``100 - quantile`` % of the surrounding tissue and clear of its spread.
    """
    x = np.asarray(background_samples, dtype=np.float32).ravel()
    if x.size == 0:
        return DarknessLevel(0.0, 0.0, 0.0, 0.0)
    q1, med, q3, qq = percentile_list(x, (25.0, 50.0, 75.0, quantile))
    sigma = (q3 - q1) / 1.349
    level = max(med + noise_factor * sigma, qq)
    return DarknessLevel._of(med, sigma, qq, level)
