"""Tip localisation along the needle model (thesis section 3.1.3, eq. 3.3-3.6, and beyond).

The thesis places the tip at arc length ``l`` (the robot's insertion depth) from the
entry point along the detected line or arc. The robot's depth is biased by tissue
compression and slip; the image often shows where the artifact ends. This module

- evaluates the tip at a given arc length along a shape (:func:`tip_on_shape`),
- measures where the artifact ends along the shape from the black-hat response
  (:func:`find_artifact_end`), with an uncertainty from the profile's slope,
- fuses two Gaussian estimates of the tip's arc length and names the dominant
  evidence (:func:`fuse_tip`, :func:`tip_source_for_weight`).

The tracker keeps the difference between the image's and the robot's arc length as
a filtered state, so a single artifact gap or distractor cannot move the tip.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from navapp.geometry import PlaneGeometry
from navapp.tracking.curve import ArcShape, Reference
from navapp.tracking.result import TipSource

__all__ = [
    "ArtifactEnd",
    "FusedTip",
    "find_artifact_end",
    "fuse_tip",
    "sample_along",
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
    ``contrast``: shaft response above the ROI background, in noise units.
    """

    arc_mm: float
    sigma_mm: float
    contrast: float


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
) -> ArtifactEnd | None:
    """The artifact's end from a response ``profile`` (M,) sampled at arc lengths ``profile_s`` (M,).

    The shaft level is the median response over the ``min_shaft_mm``.. before the
    search window; the end is the last crossing of half-way between the shaft level
    and ``background`` inside ``expected_mm +- search_mm``, linearly interpolated,
    provided the response stays above half-way for ``min_shaft_mm`` before it.
    Returns None when the shaft is not contrasted enough (``min_contrast`` noise
    units) or when no crossing lies inside the window (the artifact ends before the
    window: a gap or a short void; or runs past it).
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
    pf = np.where(ok, p, background)
    above = pf >= half
    win = np.nonzero((s >= lo) & (s <= hi))[0]
    if len(win) < 2:
        return None
    # last index in the window that is above half-way and followed by one below
    starts = win[:-1]
    crossings = starts[above[starts] & ~above[starts + 1]]
    if len(crossings) == 0:
        return None
    i = int(crossings[-1])
    n_shaft = max(int(np.ceil(min_shaft_mm / step)), 1)
    if i - n_shaft < 0 or not above[i - n_shaft : i + 1].mean() >= 0.7:
        return None
    frac = (pf[i] - half) / max(pf[i] - pf[i + 1], 1e-12)
    end = float(s[i] + frac * step)
    slope = abs(pf[i] - pf[i + 1]) / step
    sigma = max(sigma_floor_mm, noise / max(slope, 1e-12))
    return ArtifactEnd(end, float(sigma), float(contrast))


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
    if img_arc is None or img_var is None or not np.isfinite(img_arc) or img_var <= 0:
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
