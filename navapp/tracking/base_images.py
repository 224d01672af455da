"""Real MR base images for the simulator, taken from files that ship inside installed wheels.

The thesis painted its needles over a real 576x584 prostate MR frame at 0.352 mm.
That image is not public; navapp uses real abdominal MR slices that ship with
pydicom's data packages, and never downloads anything:

1. ``MR-SIEMENS-DICOM-WithOverlays.dcm`` from the ``pydicom-data`` wheel (484x484,
   12-bit, 0.723 mm, axial abdomen), found through pydicom's external data sources
   with ``download=False``;
2. fallback ``examples_overlay.dcm`` from pydicom's own test files (300x484, same study).

:func:`load_base_image` returns the slice resampled (bilinear, about its centre) to the
requested pixel spacing and frame size, in the slice's own patient geometry, so the
simulated frames carry the real scanner geometry of the slice.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from navapp.errors import InputError
from navapp.geometry import PlaneGeometry

__all__ = ["BASE_IMAGE_CANDIDATES", "BaseImage", "base_image_path", "load_base_image"]

#: File names tried in order; the first found locally is used.
BASE_IMAGE_CANDIDATES = ("MR-SIEMENS-DICOM-WithOverlays.dcm", "examples_overlay.dcm")


@dataclass(frozen=True, eq=False)
class BaseImage:
    """A real MR slice resampled to the simulation grid.

    Attributes:
        pixels: (rows, columns) float32, the slice's rescaled values (12-bit range).
        geometry: the resampled grid in the slice's LPS geometry (same centre and plane).
        source: path of the DICOM file it came from.
    """

    pixels: np.ndarray
    geometry: PlaneGeometry
    source: str

    def as_8bit(self, percentile: float = 99.5) -> np.ndarray:
        """The pixels mapped linearly to 0..255 (0 -> 0, the ``percentile`` value -> 255), uint8.

        This is the thesis' 8-bit working range (ImageJ shows 12-bit MR as 8-bit).
        """
        top = float(np.percentile(self.pixels, percentile))
        top = top if top > 0 else 1.0
        return np.clip(np.rint(self.pixels * (255.0 / top)), 0, 255).astype(np.uint8)


def base_image_path(name: str | None = None) -> Path:
    """Local path of the base MR file (``name`` or the first available candidate).

    Raises :class:`InputError` naming the files when none is installed. Never downloads.
    """
    from pydicom.data import get_testdata_file

    names = (name,) if name else BASE_IMAGE_CANDIDATES
    for candidate in names:
        try:
            path = get_testdata_file(candidate, download=False)
        except (ValueError, OSError):
            path = None
        if path and Path(path).is_file():
            return Path(path)
    raise InputError(
        f"no base MR image installed: looked for {', '.join(names)} in pydicom's data "
        "(install the pydicom-data package)"
    )


def load_base_image(
    pixel_spacing_mm: float = 0.352,
    columns: int = 576,
    rows: int = 584,
    *,
    name: str | None = None,
    centre_offset_mm: tuple[float, float] = (0.0, 0.0),
) -> BaseImage:
    """Resample the base MR slice to ``rows`` x ``columns`` square pixels of ``pixel_spacing_mm``.

    The new grid is centred on the slice's centre shifted by ``centre_offset_mm``
    (along its rows, then its columns, mm); areas outside the slice are 0.
    """
    import pydicom

    if pixel_spacing_mm <= 0 or rows <= 0 or columns <= 0:
        raise InputError(
            f"base image: spacing and size must be positive, got {pixel_spacing_mm} mm, "
            f"{columns}x{rows}"
        )
    path = base_image_path(name)
    ds = pydicom.dcmread(path)
    src = ds.pixel_array.astype(np.float32)
    slope = float(getattr(ds, "RescaleSlope", 1.0) or 1.0)
    intercept = float(getattr(ds, "RescaleIntercept", 0.0) or 0.0)
    src = src * np.float32(slope) + np.float32(intercept)
    src_geometry = PlaneGeometry.from_dicom_values(
        ds.ImagePositionPatient,
        ds.ImageOrientationPatient,
        ds.PixelSpacing,
        int(ds.Rows),
        int(ds.Columns),
    )
    src_row_spacing, src_col_spacing = src_geometry.pixel_spacing
    centre = (
        src_geometry.centre
        + centre_offset_mm[0] * src_geometry.row_direction
        + centre_offset_mm[1] * src_geometry.column_direction
    )
    geometry = PlaneGeometry.from_centre(
        centre,
        src_geometry.row_direction,
        src_geometry.column_direction,
        (pixel_spacing_mm, pixel_spacing_mm),
        rows,
        columns,
    )
    # Source pixel (column, row) of destination pixel (0, 0), and the per-pixel steps.
    origin_src, _ = src_geometry.patient_to_pixel(geometry.origin)
    col0, row0 = origin_src[0]
    sx = pixel_spacing_mm / src_col_spacing
    sy = pixel_spacing_mm / src_row_spacing
    # dst -> src affine: src = M @ [c, r, 1]
    m = np.array([[sx, 0.0, col0], [0.0, sy, row0]], dtype=np.float64)
    pixels = cv2.warpAffine(
        src,
        m,
        (columns, rows),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0.0,
    )
    return BaseImage(pixels.astype(np.float32), geometry, str(path))
