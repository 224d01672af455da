"""Segmentation of the needle's dark artifact, adaptive to the frame's value range.

The thesis thresholds the image at a fixed ``< 50``. That only holds for its own
8-bit images, and not even for them: Figure 3.6's blur leaves the needle's centre at
about 130-160 of 255 (see ``shared/notes/thesis-protocol.md``), and real MR DICOM is
12-16 bit with an arbitrary scale. Here the artifact is segmented *relative to its
surroundings*:

1. response = relative darkness ``(closing(I) - I) / (closing(I) - floor)`` of the
   lightly smoothed crop, with a square structuring element wider than the artifact
   (:func:`relative_darkness`): the closing fills dark structures narrower than the
   element with the surrounding level, so the numerator is the local darkness (a
   black-hat) and the ratio says which fraction of the local signal is missing. A
   signal void removes most of it wherever it lies, dim or bright tissue; vessels
   and texture remove less;
2. level = a robust statistic of that response in the *local background* (the crop
   around the ROI band, outside it): the larger of ``median + k * IQR / 1.349`` and
   a high percentile (:func:`darkness_level`).

Both steps are invariant to an affine change of the image values (``a * I + b``,
``a > 0``), which the tests check on 8-bit and 12-bit versions of the same frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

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
    image: np.ndarray,
    normal_px,
    offset_px: float,
    smooth_px: float = 1.0,
    min_contrast: float = 0.15,
) -> np.ndarray:
    """Two-sided relative darkness across a known direction (an oriented valley detector).

    For every pixel ``p`` of ``image`` (h, w), lightly smoothed by a Gaussian of
    ``smooth_px``, the two sides ``I(p + d n)`` and ``I(p - d n)`` at ``d = offset_px``
    along the unit ``normal_px`` (2,) (column, row) are compared with ``I(p)``::

        side = min(I(p + d n), I(p - d n))
        response = max(side - I(p), 0) / max(side - floor, min_contrast * span)

    i.e. which fraction of the signal on *both* sides is missing at ``p``. A needle's
    void (or the thesis' blurred black line) is darker than both its sides; an edge,
    or dark tissue next to a bright structure, is darker than one side only and
    scores zero, where a black-hat would light it up. ``floor`` and ``span`` are the
    crop's 1st percentile and 1st-99th percentile range, so the response (float32,
    0..1) is invariant to ``a * I + b`` with ``a > 0``; a flat image gives zeros.
    """
    img = np.ascontiguousarray(image, dtype=np.float32)
    if smooth_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), smooth_px, borderType=cv2.BORDER_REPLICATE)
    sub = img[::3, ::3]
    lo, hi = np.percentile(sub, [1.0, 99.0])
    span = float(hi - lo)
    if not np.isfinite(span) or span <= 1e-12 * max(abs(float(hi)), 1.0):
        return np.zeros_like(img)
    n = np.asarray(normal_px, dtype=np.float64)
    n = n / max(float(np.hypot(n[0], n[1])), 1e-12)
    h, w = img.shape
    sides = []
    for sign in (1.0, -1.0):
        shift = np.float32([[1, 0, sign * offset_px * n[0]], [0, 1, sign * offset_px * n[1]]])
        sides.append(
            cv2.warpAffine(
                img,
                shift,
                (w, h),
                flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                borderMode=cv2.BORDER_REPLICATE,
            )
        )
    side = np.minimum(sides[0], sides[1])
    den = np.maximum(side - np.float32(lo), np.float32(min_contrast * span))
    return np.maximum(side - img, 0.0) / den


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
    q1, med, q3, qq = (float(v) for v in np.percentile(x, [25.0, 50.0, 75.0, quantile]))
    sigma = (q3 - q1) / 1.349
    level = max(med + noise_factor * sigma, qq)
    return DarknessLevel(med, sigma, qq, level)
