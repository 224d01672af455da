"""The one volume type of navapp: voxels in patient space (LPS, mm).

A :class:`Volume` is a 3D voxel array plus the affine that places every voxel
in DICOM patient coordinates (LPS: x to the patient's Left, y Posterior, z
Superior, millimetres) and the few tags a planner needs.

Index conventions (the same as VTK/ITK/DICOM, written once here):

- ``voxels`` has shape ``(slices, rows, columns)`` = ``(k, j, i)``; so
  ``voxels[k, j, i]`` is column ``i`` of row ``j`` of slice ``k``.
- ``ijk_to_lps`` maps homogeneous ``(i, j, k, 1)`` (note: column first) to LPS
  mm. Its first three columns are ``direction[:, n] * spacing[n]``, its last
  column the origin (the centre of voxel (0, 0, 0)). For a DICOM series,
  ``direction[:, 0]`` is ImageOrientationPatient[0:3] (along a row),
  ``direction[:, 1]`` is ImageOrientationPatient[3:6] (down a column),
  ``direction[:, 2]`` the slice stacking direction and ``origin`` the
  ImagePositionPatient of the first slice.

Voxel coordinates are continuous: integer ``(i, j, k)`` is a voxel centre; a
voxel covers ``[i - 0.5, i + 0.5)`` along each axis.

RAS (3D Slicer, OpenIGTLink) appears only through :func:`navapp.geometry`
conversions (:attr:`Volume.ijk_to_ras`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from navapp.errors import InputError
from navapp.geometry import LPS_RAS_FLIP, as_points, matrix_lps_to_ras

__all__ = ["Volume", "VolumeError", "VolumeMetadata"]


class VolumeError(InputError):
    """A voxel array or affine that cannot form a volume (wrong shape, singular affine...)."""


@dataclass(frozen=True)
class VolumeMetadata:
    """The tags a planner needs, plus where the volume came from.

    Attributes:
        patient_name, patient_id: DICOM PatientName / PatientID (empty when unknown).
        study_description, series_description: DICOM StudyDescription / SeriesDescription.
        modality: DICOM Modality ("MR", "CT"...), empty for NRRD/NIfTI without one.
        series_uid: DICOM SeriesInstanceUID (empty for NRRD/NIfTI).
        source: path of the folder or file the volume was loaded from (empty when built
            in memory).
        warnings: human-readable notes from loading that did not stop it (non-DICOM
            files ignored and counted, other series present, resampling done...).
    """

    patient_name: str = ""
    patient_id: str = ""
    study_description: str = ""
    series_description: str = ""
    modality: str = ""
    series_uid: str = ""
    source: str = ""
    warnings: tuple[str, ...] = ()


def _frozen(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class Volume:
    """A 3D image placed in patient space.

    Attributes:
        voxels: (k, j, i) = (slices, rows, columns) float32 array of rescaled values
            (e.g. after DICOM RescaleSlope/Intercept). Stored C-contiguous and read-only.
        ijk_to_lps: (4, 4) float64 affine: homogeneous (i, j, k, 1) -> LPS mm, where
            i = column, j = row, k = slice. Read-only.
        metadata: :class:`VolumeMetadata`.

    Volumes compare and hash by identity (comparing arrays element-wise is not what
    ``==`` should do for a 50 MB image).

    Construction converts ``voxels`` to float32 (copying only when needed: a float32
    C-contiguous array is shared, so the caller must not modify it afterwards) and
    checks that the affine is finite, invertible and has last row (0, 0, 0, 1).
    """

    voxels: np.ndarray
    ijk_to_lps: np.ndarray
    metadata: VolumeMetadata = field(default_factory=VolumeMetadata)
    _lps_to_ijk: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        voxels = np.asarray(self.voxels)
        if voxels.ndim != 3 or min(voxels.shape) < 1:
            raise VolumeError(
                f"voxels must be a non-empty 3D array (k, j, i), got shape {voxels.shape}"
            )
        # A float32 C-contiguous array is shared, not copied (a loader hands over a
        # 50 MB array); the volume keeps a read-only view of it.
        voxels = np.ascontiguousarray(voxels, dtype=np.float32).view()
        affine = np.array(self.ijk_to_lps, dtype=np.float64)
        if affine.shape != (4, 4) or not np.all(np.isfinite(affine)):
            raise VolumeError(f"ijk_to_lps must be a finite 4x4 matrix, got shape {affine.shape}")
        if not np.allclose(affine[3], [0.0, 0.0, 0.0, 1.0]):
            raise VolumeError(f"ijk_to_lps last row must be (0, 0, 0, 1), got {affine[3].tolist()}")
        affine[3] = [0.0, 0.0, 0.0, 1.0]
        if abs(np.linalg.det(affine[:3, :3])) < 1e-12:
            raise VolumeError("ijk_to_lps is singular (a zero spacing or parallel axes)")
        if not isinstance(self.metadata, VolumeMetadata):
            raise VolumeError(
                f"metadata must be a VolumeMetadata, got {type(self.metadata).__name__}"
            )
        object.__setattr__(self, "voxels", _frozen(voxels))
        object.__setattr__(self, "ijk_to_lps", _frozen(affine))
        object.__setattr__(self, "_lps_to_ijk", _frozen(np.linalg.inv(affine)))

    # ------------------------------------------------------------ builders
    @classmethod
    def from_geometry(
        cls,
        voxels,
        spacing,
        origin,
        direction=None,
        metadata: VolumeMetadata | None = None,
    ) -> Volume:
        """Build from spacing (i, j, k) mm, origin (3,) LPS mm and direction (3x3, unit columns).

        ``direction`` defaults to the identity (i along L, j along P, k along S).
        """
        spacing_arr = np.asarray(spacing, dtype=np.float64).reshape(-1)
        if spacing_arr.shape != (3,) or not np.all(spacing_arr > 0):
            raise VolumeError(f"spacing must be 3 positive numbers (i, j, k) mm, got {spacing!r}")
        dir_arr = np.eye(3) if direction is None else np.asarray(direction, dtype=np.float64)
        if dir_arr.shape != (3, 3):
            raise VolumeError(f"direction must be 3x3, got shape {dir_arr.shape}")
        norms = np.linalg.norm(dir_arr, axis=0)
        if np.any(norms < 1e-9):
            raise VolumeError("direction has a zero column")
        affine = np.eye(4)
        affine[:3, :3] = (dir_arr / norms) * spacing_arr
        affine[:3, 3] = np.asarray(origin, dtype=np.float64).reshape(3)
        return cls(voxels, affine, metadata if metadata is not None else VolumeMetadata())

    def with_metadata(self, **changes) -> Volume:
        """Same voxels and affine with some metadata fields replaced (no voxel copy)."""
        return Volume(self.voxels, self.ijk_to_lps, replace(self.metadata, **changes))

    # ---------------------------------------------------------- properties
    @property
    def shape(self) -> tuple[int, int, int]:
        """Array shape (k, j, i) = (slices, rows, columns)."""
        return tuple(int(n) for n in self.voxels.shape)  # type: ignore[return-value]

    @property
    def size_ijk(self) -> tuple[int, int, int]:
        """Number of voxels along (i, j, k) = (columns, rows, slices)."""
        k, j, i = self.shape
        return (i, j, k)

    @property
    def spacing(self) -> np.ndarray:
        """(3,) voxel spacing along (i, j, k) in mm."""
        return np.linalg.norm(self.ijk_to_lps[:3, :3], axis=0)

    @property
    def direction(self) -> np.ndarray:
        """(3, 3) LPS unit vectors of the i, j, k axes as columns.

        Orthonormal for scanner data, except a DICOM series acquired with gantry tilt,
        whose k column leans (the loader warns); NIfTI sforms may also be sheared.
        """
        return self.ijk_to_lps[:3, :3] / self.spacing

    @property
    def origin(self) -> np.ndarray:
        """(3,) LPS mm of the centre of voxel (i, j, k) = (0, 0, 0)."""
        return self.ijk_to_lps[:3, 3].copy()

    @property
    def lps_to_ijk(self) -> np.ndarray:
        """(4, 4) inverse of :attr:`ijk_to_lps`: LPS mm -> continuous (i, j, k)."""
        return self._lps_to_ijk

    @property
    def ijk_to_ras(self) -> np.ndarray:
        """(4, 4) homogeneous (i, j, k, 1) -> RAS mm (for 3D Slicer / VTK's RAS-facing API)."""
        # ijk_to_lps is "voxel -> LPS"; flipping only the output side is
        # LPS_RAS_FLIP @ ijk_to_lps, which equals matrix_lps_to_ras(ijk_to_lps) @ LPS_RAS_FLIP.
        return matrix_lps_to_ras(self.ijk_to_lps) @ LPS_RAS_FLIP

    @property
    def bounds_lps(self) -> np.ndarray:
        """(8, 3) LPS mm of the corner voxel centres: i, j, k each in {0, n - 1}, i fastest."""
        ni, nj, nk = self.size_ijk
        corners = np.array(
            [[i, j, k] for k in (0, nk - 1) for j in (0, nj - 1) for i in (0, ni - 1)],
            dtype=np.float64,
        )
        return self.voxel_to_lps(corners)

    @property
    def center_lps(self) -> np.ndarray:
        """(3,) LPS mm of the centre of the voxel grid (i, j, k) = ((n - 1) / 2)."""
        ni, nj, nk = self.size_ijk
        return self.voxel_to_lps([(ni - 1) / 2.0, (nj - 1) / 2.0, (nk - 1) / 2.0])[0]

    @property
    def value_range(self) -> tuple[float, float]:
        """(min, max) voxel value, ignoring NaN."""
        return (float(np.nanmin(self.voxels)), float(np.nanmax(self.voxels)))

    # --------------------------------------------------------- conversions
    def voxel_to_lps(self, ijk) -> np.ndarray:
        """Continuous voxel coordinates (N, 3) as (i, j, k) -> LPS mm (N, 3)."""
        p = as_points(ijk, "voxel coordinates")
        return p @ self.ijk_to_lps[:3, :3].T + self.ijk_to_lps[:3, 3]

    def lps_to_voxel(self, points) -> np.ndarray:
        """LPS mm (N, 3) -> continuous voxel coordinates (N, 3) as (i, j, k)."""
        p = as_points(points, "LPS points")
        return p @ self._lps_to_ijk[:3, :3].T + self._lps_to_ijk[:3, 3]

    def contains_voxel(self, ijk) -> bool:
        """True when continuous (i, j, k) lies inside the volume (voxel edges included)."""
        v = as_points(ijk, "voxel coordinates")[0]
        size = np.asarray(self.size_ijk, dtype=np.float64)
        return bool(np.all(v >= -0.5) and np.all(v < size - 0.5))

    def value_at_lps(self, point) -> float | None:
        """Nearest-voxel value at one LPS point (3,) mm, or None outside the volume."""
        v = self.lps_to_voxel(point)[0]
        if not self.contains_voxel(v):
            return None
        i, j, k = (int(np.floor(c + 0.5)) for c in v)
        return float(self.voxels[k, j, i])
