"""Deterministic synthetic MR-like phantom, written once as a real DICOM series.

The phantom is what a bench-top prostate biopsy phantom looks like on a T2-weighted
axial scan: a gel block filling most of the field of view, a prostate-like
ellipsoidal inclusion (a brighter peripheral zone around a darker central gland)
centred at the patient origin (RAS = LPS = (0, 0, 0)), a few bright spherical
fiducials placed asymmetrically (so a left/right or anterior/posterior flip is
visible), a smooth multiplicative bias field and Rician noise. Values are realistic
12-bit MR magnitudes (air ~ 30, gel ~ 900, inclusion ~ 1150-1500, fiducials ~ 3200).

:func:`demo_volume_path` writes it once as an axial MR Image Storage series (one
file per slice, 16-bit allocated / 12 bits stored, RescaleSlope 1.25) into
``<cache>/demo/phantom-v<N>`` where ``<cache>`` is ``$NAVAPP_CACHE_DIR`` or
``platformdirs.user_cache_dir("navapp")``; :func:`load_demo_volume` loads it through
the ordinary DICOM folder loader, so the demo exercises the real reading path.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from navapp.imaging.dicom import load_dicom_folder
from navapp.imaging.dicom_write import DicomWriteOptions, write_dicom_series
from navapp.imaging.progress import CancelCallback, ProgressCallback
from navapp.imaging.volume import Volume, VolumeMetadata

__all__ = [
    "CACHE_ENV",
    "PHANTOM_VERSION",
    "PhantomSpec",
    "demo_cache_dir",
    "demo_volume_path",
    "load_demo_volume",
    "make_phantom",
]

#: Environment variable that overrides the cache directory (tests point it at tmp dirs).
CACHE_ENV = "NAVAPP_CACHE_DIR"
#: Bump when the phantom changes, so stale cached copies are not reused.
PHANTOM_VERSION = 1


@dataclass(frozen=True)
class PhantomSpec:
    """What the phantom contains (all positions LPS mm, values before noise).

    Attributes:
        shape: (k, j, i) voxels.
        spacing_mm: isotropic voxel size.
        gel_half_size: (3,) half extent of the gel block along L, P, S.
        inclusion_center: (3,) centre of the prostate-like inclusion.
        inclusion_radii: (3,) semi-axes of the inclusion along L, P, S.
        central_gland_radii: (3,) semi-axes of the darker central part.
        fiducials: (N, 3) centres of the bright spherical fiducials.
        fiducial_radius: their radius.
        air, gel, peripheral_zone, central_gland, fiducial: signal levels.
        noise_sigma: standard deviation of each Gaussian channel of the Rician noise.
        seed: random seed of the noise.
    """

    shape: tuple[int, int, int] = (64, 128, 128)
    spacing_mm: float = 1.5
    gel_half_size: tuple[float, float, float] = (80.0, 70.0, 42.0)
    inclusion_center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    inclusion_radii: tuple[float, float, float] = (24.0, 18.0, 20.0)
    central_gland_radii: tuple[float, float, float] = (14.0, 10.0, 12.0)
    fiducials: tuple[tuple[float, float, float], ...] = (
        (50.0, -40.0, 20.0),
        (-45.0, -35.0, -15.0),
        (30.0, 45.0, -25.0),
        (-55.0, 40.0, 30.0),
        (0.0, -50.0, -30.0),
    )
    fiducial_radius: float = 3.0
    air: float = 0.0
    gel: float = 900.0
    peripheral_zone: float = 1500.0
    central_gland: float = 1150.0
    fiducial: float = 3200.0
    noise_sigma: float = 25.0
    seed: int = 20260101

    @property
    def origin_lps(self) -> np.ndarray:
        """(3,) LPS mm of voxel (0, 0, 0): the grid is centred on the patient origin."""
        k, j, i = self.shape
        return -0.5 * self.spacing_mm * np.array([i - 1, j - 1, k - 1], dtype=np.float64)


def _smooth_inside(distance_outside: np.ndarray, edge_mm: float) -> np.ndarray:
    """1 inside, 0 outside, a logistic ramp ~``edge_mm`` wide across the boundary."""
    return 1.0 / (1.0 + np.exp(np.clip(distance_outside / (0.25 * edge_mm), -50, 50)))


def make_phantom(spec: PhantomSpec | None = None) -> Volume:
    """The phantom as an in-memory :class:`Volume` (axial, LPS-aligned, float32)."""
    spec = spec or PhantomSpec()
    nk, nj, ni = spec.shape
    s = spec.spacing_mm
    origin = spec.origin_lps
    x = (origin[0] + s * np.arange(ni)).astype(np.float32)[np.newaxis, np.newaxis, :]
    y = (origin[1] + s * np.arange(nj)).astype(np.float32)[np.newaxis, :, np.newaxis]
    z = (origin[2] + s * np.arange(nk)).astype(np.float32)[:, np.newaxis, np.newaxis]
    edge = 1.0

    # Gel block: distance outside an axis-aligned box (positive outside).
    hx, hy, hz = spec.gel_half_size
    box = np.maximum(np.maximum(np.abs(x) - hx, np.abs(y) - hy), np.abs(z) - hz)
    signal = spec.air + (spec.gel - spec.air) * _smooth_inside(box, edge)

    def ellipsoid(radii) -> np.ndarray:
        cx, cy, cz = spec.inclusion_center
        rx, ry, rz = radii
        r = np.sqrt(((x - cx) / rx) ** 2 + ((y - cy) / ry) ** 2 + ((z - cz) / rz) ** 2)
        return _smooth_inside((r - 1.0) * min(radii), edge)

    outer = ellipsoid(spec.inclusion_radii)
    inner = ellipsoid(spec.central_gland_radii)
    signal = signal + (spec.peripheral_zone - spec.gel) * outer
    signal = signal + (spec.central_gland - spec.peripheral_zone) * inner
    for fx, fy, fz in spec.fiducials:
        d = np.sqrt((x - fx) ** 2 + (y - fy) ** 2 + (z - fz) ** 2) - spec.fiducial_radius
        inside = _smooth_inside(d, edge)
        signal = signal + (spec.fiducial - signal) * inside

    # Smooth receive-coil bias field (about +-12 % across the block).
    bias = (
        1.0
        + 0.12 * (x / hx)
        - 0.08 * (y / hy) ** 2
        + 0.05 * (z / hz)
        - 0.04 * ((x / hx) ** 2 + (z / hz) ** 2)
    )
    signal = signal * bias

    rng = np.random.default_rng(spec.seed)
    noise_re = rng.normal(0.0, spec.noise_sigma, size=signal.shape).astype(np.float32)
    noise_im = rng.normal(0.0, spec.noise_sigma, size=signal.shape).astype(np.float32)
    magnitude = np.sqrt((signal + noise_re) ** 2 + noise_im**2)
    voxels = np.clip(magnitude, 0.0, 4095.0).astype(np.float32)
    return Volume.from_geometry(
        voxels,
        (s, s, s),
        origin,
        np.eye(3),
        VolumeMetadata(
            patient_name="Phantom^Prostate",
            patient_id="NAVAPP-PHANTOM-1",
            study_description="navapp demo phantom",
            series_description=f"T2 AX synthetic phantom v{PHANTOM_VERSION}",
            modality="MR",
        ),
    )


def demo_cache_dir() -> Path:
    """``$NAVAPP_CACHE_DIR`` if set, else ``platformdirs.user_cache_dir("navapp")``."""
    override = os.environ.get(CACHE_ENV)
    if override:
        return Path(override)
    import platformdirs

    return Path(platformdirs.user_cache_dir("navapp"))


def _write_options() -> DicomWriteOptions:
    return DicomWriteOptions(
        patient_name="Phantom^Prostate",
        patient_id="NAVAPP-PHANTOM-1",
        study_description="navapp demo phantom",
        series_description=f"T2 AX synthetic phantom v{PHANTOM_VERSION}",
        modality="MR",
        series_number=3,
        uid_seed=f"navapp-demo-phantom-v{PHANTOM_VERSION}",
        bits_stored=12,
        rescale=(1.25, 0.0),
    )


def demo_volume_path(cache_dir=None) -> Path:
    """Folder of the demo phantom's DICOM series, written on first use.

    Args:
        cache_dir: override of :func:`demo_cache_dir`.

    Returns:
        ``<cache>/demo/phantom-v<PHANTOM_VERSION>``, a folder of 64 ``.dcm`` files.
        It is written to a temporary sibling folder and renamed into place, so a
        half-written series is never returned (and concurrent first calls are safe).
    """
    base = Path(cache_dir) if cache_dir is not None else demo_cache_dir()
    demo_dir = base / "demo"
    target = demo_dir / f"phantom-v{PHANTOM_VERSION}"
    expected = PhantomSpec().shape[0]
    if target.is_dir() and len(list(target.glob("*.dcm"))) == expected:
        return target
    demo_dir.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix=".phantom-", dir=demo_dir))
    try:
        write_dicom_series(make_phantom(), scratch, _write_options())
        if target.exists():
            shutil.rmtree(target, ignore_errors=True)
        try:
            scratch.rename(target)
        except OSError:
            if not (target.is_dir() and len(list(target.glob("*.dcm"))) == expected):
                raise
    finally:
        if scratch.exists():
            shutil.rmtree(scratch, ignore_errors=True)
    return target


def load_demo_volume(
    cache_dir=None,
    *,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
) -> Volume:
    """The demo phantom, loaded from its DICOM series by the ordinary folder loader."""
    return load_dicom_folder(demo_volume_path(cache_dir), progress=progress, cancel=cancel)
