"""Image-regression helpers for rendering tests (the pytest-pyvista habit).

:func:`compare_to_reference` compares a rendered (H, W, 3) uint8 image with a
stored reference PNG. With the environment variable ``NAVAPP_UPDATE_REFERENCES=1``
it (re)writes the reference instead. On failure it writes the rendered image and
an amplified difference image to ``output_dir`` and names them in the error.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from navapp.geometry import lps_to_ras, ras_to_lps
from navapp.imaging.volume import Volume
from navapp.scene.png import read_png, write_png

__all__ = [
    "ImageComparison",
    "blob_volume",
    "compare_to_reference",
    "image_difference",
    "rotation",
    "scene_phantom",
]

UPDATE_ENV = "NAVAPP_UPDATE_REFERENCES"


@dataclass(frozen=True)
class ImageComparison:
    """How much two images differ.

    Attributes:
        mean_abs_difference: mean over pixels and channels of |a - b| (0-255 scale).
        differing_fraction: fraction of pixels whose largest channel difference > 32.
        max_abs_difference: largest channel difference (0-255).
    """

    mean_abs_difference: float
    differing_fraction: float
    max_abs_difference: int


def image_difference(image: np.ndarray, reference: np.ndarray) -> ImageComparison:
    """Compare two (H, W, 3) uint8 images of the same shape."""
    a = np.asarray(image, dtype=np.int16)
    b = np.asarray(reference, dtype=np.int16)
    if a.shape != b.shape:
        raise ValueError(f"image shape {a.shape} differs from reference shape {b.shape}")
    diff = np.abs(a - b)
    per_pixel = diff.max(axis=2)
    return ImageComparison(
        mean_abs_difference=float(diff.mean()),
        differing_fraction=float(np.mean(per_pixel > 32)),
        max_abs_difference=int(diff.max()),
    )


def compare_to_reference(
    image: np.ndarray,
    name: str,
    reference_dir,
    tolerance: float = 2.0,
    max_differing_fraction: float = 0.01,
    output_dir=None,
) -> ImageComparison:
    """Assert that ``image`` matches ``reference_dir/name.png``.

    Passes when the mean absolute difference is at most ``tolerance`` (0-255 scale)
    and at most ``max_differing_fraction`` of the pixels differ by more than 32.
    Raises ``AssertionError`` otherwise (or when the reference is missing), after
    writing ``name.png`` and ``name.diff.png`` to ``output_dir``.
    """
    reference_path = Path(reference_dir) / f"{name}.png"
    if os.environ.get(UPDATE_ENV, "") not in ("", "0"):
        write_png(reference_path, image)
        return ImageComparison(0.0, 0.0, 0)
    if not reference_path.is_file():
        saved = _save_failure(image, None, name, output_dir)
        raise AssertionError(
            f"no reference image {reference_path}; run with {UPDATE_ENV}=1 to create it"
            + (f" (rendered image saved to {saved[0]})" if saved else "")
        )
    reference = read_png(reference_path)
    if reference.shape != np.asarray(image).shape:
        saved = _save_failure(image, None, name, output_dir)
        raise AssertionError(
            f"{name}: rendered shape {np.asarray(image).shape} differs from reference "
            f"{reference.shape}" + (f" (rendered image saved to {saved[0]})" if saved else "")
        )
    result = image_difference(image, reference)
    if result.mean_abs_difference > tolerance or result.differing_fraction > max_differing_fraction:
        saved = _save_failure(image, reference, name, output_dir)
        where = f"; rendered and difference images: {', '.join(map(str, saved))}" if saved else ""
        raise AssertionError(
            f"{name}: mean |difference| {result.mean_abs_difference:.2f} (tolerance {tolerance}), "
            f"{100 * result.differing_fraction:.2f}% of pixels differ by > 32 "
            f"(allowed {100 * max_differing_fraction:.2f}%){where}; if the change is intended, "
            f"refresh with {UPDATE_ENV}=1"
        )
    return result


def _save_failure(image, reference, name: str, output_dir) -> list[Path]:
    if output_dir is None:
        return []
    out = Path(output_dir)
    saved = [write_png(out / f"{name}.png", np.asarray(image))]
    if reference is not None:
        diff = np.abs(np.asarray(image, dtype=np.int16) - np.asarray(reference, dtype=np.int16))
        amplified = np.clip(diff * 4, 0, 255).astype(np.uint8)
        saved.append(write_png(out / f"{name}.diff.png", amplified))
    return saved


def rotation(axis, angle_rad: float) -> np.ndarray:
    """3x3 rotation by ``angle_rad`` about ``axis`` (Rodrigues)."""
    a = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + np.sin(angle_rad) * k + (1.0 - np.cos(angle_rad)) * (k @ k)


def blob_volume(
    blobs_ras,
    shape=(48, 56, 64),
    spacing=(1.0, 1.1, 1.6),
    direction=None,
    centre_lps=(5.0, -12.0, 30.0),
    sigma_mm: float = 2.0,
    amplitude: float = 1000.0,
    background: float = 10.0,
) -> Volume:
    """A :class:`Volume` of ``shape`` (k, j, i) holding Gaussian blobs at RAS points.

    The grid is centred on ``centre_lps`` with the given spacing (i, j, k) mm and
    direction (3x3, LPS columns); blob values are computed from the volume's own
    affine in numpy, independently of VTK.
    """
    direction = np.eye(3) if direction is None else np.asarray(direction, dtype=np.float64)
    nk, nj, ni = shape
    half = (np.array([ni, nj, nk]) - 1) / 2.0 * np.asarray(spacing, dtype=np.float64)
    origin = np.asarray(centre_lps, dtype=np.float64) - direction @ half
    grid = Volume.from_geometry(np.zeros((1, 1, 1), np.float32), spacing, origin, direction)
    k, j, i = np.meshgrid(np.arange(nk), np.arange(nj), np.arange(ni), indexing="ij")
    ijk = np.column_stack([i.ravel(), j.ravel(), k.ravel()]).astype(np.float64)
    lps = grid.voxel_to_lps(ijk)
    voxels = np.full(len(lps), float(background))
    for centre in blobs_ras:
        d2 = np.sum((lps - ras_to_lps(np.asarray(centre, dtype=np.float64))) ** 2, axis=1)
        voxels += amplitude * np.exp(-d2 / (2.0 * sigma_mm**2))
    return Volume(voxels.reshape(shape).astype(np.float32), grid.ijk_to_lps)


def scene_phantom() -> Volume:
    """A small deterministic MR-like test volume (RAS landmarks make orientation visible).

    An ellipsoidal gel block (value 300) centred at RAS (0, 0, 0), a brighter
    inclusion (600) at RAS (5, 5, 0), and markers: a large blob on the patient's
    right (R 35), a small one anterior (A 30) and a bar towards superior (S 20-35),
    all in a 64 x 64 x 48 grid of 1.5 mm voxels with a slightly oblique direction.
    """
    shape = (48, 64, 64)
    spacing = (1.5, 1.5, 1.5)
    direction = rotation([0.0, 0.0, 1.0], 0.12)
    nk, nj, ni = shape
    half = (np.array([ni, nj, nk]) - 1) / 2.0 * np.asarray(spacing)
    origin = -direction @ half
    grid = Volume.from_geometry(np.zeros((1, 1, 1), np.float32), spacing, origin, direction)
    k, j, i = np.meshgrid(np.arange(nk), np.arange(nj), np.arange(ni), indexing="ij")
    ijk = np.column_stack([i.ravel(), j.ravel(), k.ravel()]).astype(np.float64)
    lps = grid.voxel_to_lps(ijk)
    ras = lps_to_ras(lps)
    values = np.full(len(ras), 20.0)
    gel = (ras[:, 0] / 42.0) ** 2 + (ras[:, 1] / 38.0) ** 2 + (ras[:, 2] / 30.0) ** 2 <= 1.0
    values[gel] = 300.0
    inclusion = np.sum((ras - [5.0, 5.0, 0.0]) ** 2 / np.array([10.0, 8.0, 7.0]) ** 2, axis=1)
    values[inclusion <= 1.0] = 600.0
    values[np.sum((ras - [35.0, 0.0, 0.0]) ** 2, axis=1) <= 5.0**2] = 900.0
    values[np.sum((ras - [0.0, 30.0, 0.0]) ** 2, axis=1) <= 3.0**2] = 900.0
    bar = (np.abs(ras[:, 0]) <= 2.0) & (np.abs(ras[:, 1]) <= 2.0) & (ras[:, 2] >= 20.0)
    values[bar & (ras[:, 2] <= 35.0)] = 900.0
    return Volume(values.reshape(shape).astype(np.float32), grid.ijk_to_lps)
