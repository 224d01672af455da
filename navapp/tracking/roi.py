"""Region of interest around the expected needle path (thesis section 3.1, step 2).

The ROI is a band around the expected in-plane curve, from just before the entry
point to a little past the expected tip; its half width grows with arc length as the
uncertainty of the expected path does (a direction error moves the path by
``s * dphi`` at arc length ``s``, a curvature error by ``s^2 dkappa / 2``). Only the
bounding rectangle of the band is cropped and filtered; band membership is then
evaluated for the few pixels that matter (candidates, a sparse sample for
statistics), which keeps the per-frame cost proportional to the needle, not the crop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from navapp.geometry import PlaneGeometry
from navapp.tracking.curve import ArcShape, Reference

__all__ = ["RegionOfInterest", "band_half_width", "roi_around_path"]


def band_half_width(
    s,
    base_mm: float,
    sigma_e: float,
    sigma_phi: float,
    sigma_kappa: float,
    n_sigma: float,
    max_mm: float,
) -> np.ndarray:
    """Half width (mm) of the band at arc lengths ``s`` (N,): base + n_sigma * path std.

    The path's lateral standard deviation at ``s`` is approximated by the independent
    sum ``sqrt(sigma_e^2 + (s sigma_phi)^2 + (s^2 sigma_kappa / 2)^2)`` (mm, rad, 1/mm).
    """
    s = np.maximum(np.asarray(s, dtype=np.float64), 0.0)
    std = np.sqrt(sigma_e**2 + (s * sigma_phi) ** 2 + (0.5 * s * s * sigma_kappa) ** 2)
    return np.minimum(base_mm + n_sigma * std, max_mm)


@dataclass(frozen=True)
class RegionOfInterest:
    """A crop of the frame and the band inside it.

    Attributes:
        geometry: the frame's plane.
        reference, shape: the expected curve (see :mod:`navapp.tracking.curve`).
        s_start_mm, s_end_mm: arc-length extent of the band (mm).
        width_s, width_mm: (K,) half width (mm) of the band sampled at arc lengths (mm).
        row0, col0, rows, cols: the crop in frame pixels (half-open ``row0 .. row0 + rows``).
    """

    geometry: PlaneGeometry
    reference: Reference
    shape: ArcShape
    s_start_mm: float
    s_end_mm: float
    width_s: np.ndarray
    width_mm: np.ndarray
    row0: int
    col0: int
    rows: int
    cols: int

    def crop(self, image: np.ndarray) -> np.ndarray:
        """The crop of ``image`` (rows, cols) covered by this ROI (a view)."""
        return image[self.row0 : self.row0 + self.rows, self.col0 : self.col0 + self.cols]

    def half_width(self, s) -> np.ndarray:
        """Band half width (mm) at arc lengths ``s``."""
        return np.interp(s, self.width_s, self.width_mm)

    def local_coordinates(self, crop_rc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arc length and lateral offset (mm) of crop pixels ``crop_rc`` (N, 2) as (row, col)."""
        sr, sc = self.geometry.pixel_spacing
        uv = np.column_stack([(crop_rc[:, 1] + self.col0) * sc, (crop_rc[:, 0] + self.row0) * sr])
        return self.shape.coordinates_local(self.reference.to_local(uv))

    def contains(self, s: np.ndarray, lateral: np.ndarray) -> np.ndarray:
        """Band membership (N,) bool of points with arc length ``s`` and offset ``lateral``."""
        inside = (s >= self.s_start_mm) & (s <= self.s_end_mm)
        return inside & (np.abs(lateral) <= self.half_width(s))

    def mask(self, step: int = 1) -> np.ndarray:
        """(rows, cols) bool band mask of the crop (every ``step``-th pixel when step > 1)."""
        rr, cc = np.mgrid[0 : self.rows : step, 0 : self.cols : step]
        rc = np.column_stack([rr.ravel(), cc.ravel()]).astype(np.float64)
        s, lat = self.local_coordinates(rc)
        return self.contains(s, lat).reshape(rr.shape)


def roi_around_path(
    geometry: PlaneGeometry,
    reference: Reference,
    shape: ArcShape,
    s_end_mm: float,
    half_width,
    *,
    s_start_mm: float = -2.0,
    pad_px: int = 0,
) -> RegionOfInterest | None:
    """The band ``|lateral| <= half_width(s)``, ``s_start_mm <= s <= s_end_mm``, around ``shape``.

    ``half_width`` maps arc lengths (N,) mm to half widths (N,) mm. ``pad_px`` extra
    pixels of context are kept around the band's bounding box (for a background
    filter). Returns None when the band misses the image.
    """
    s_end_mm = max(float(s_end_mm), s_start_mm + 1.0)
    s_samples = np.linspace(s_start_mm, s_end_mm, 33)
    widths = np.asarray(half_width(s_samples), dtype=np.float64)
    centre = shape.points_plane(reference, s_samples)
    px = geometry.plane_to_pixel(centre)
    # the band's outline: centre points pushed sideways by the local half width
    tangents = shape.tangents_plane(reference, s_samples)
    normals = np.column_stack([-tangents[:, 1], tangents[:, 0]])
    outline = np.vstack([centre + normals * widths[:, None], centre - normals * widths[:, None]])
    opx = np.vstack([px, geometry.plane_to_pixel(outline)])
    c_lo = max(int(np.floor(opx[:, 0].min())) - pad_px, 0)
    c_hi = min(int(np.ceil(opx[:, 0].max())) + pad_px + 1, geometry.columns)
    r_lo = max(int(np.floor(opx[:, 1].min())) - pad_px, 0)
    r_hi = min(int(np.ceil(opx[:, 1].max())) + pad_px + 1, geometry.rows)
    if c_hi - c_lo < 3 or r_hi - r_lo < 3:
        return None
    return RegionOfInterest(
        geometry,
        reference,
        shape,
        float(s_start_mm),
        float(s_end_mm),
        s_samples,
        widths,
        r_lo,
        c_lo,
        r_hi - r_lo,
        c_hi - c_lo,
    )
