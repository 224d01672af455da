"""Volumes and 2D frames as VTK objects, in RAS: the scene's one LPS-to-RAS boundary.

The engine's :class:`navapp.imaging.volume.Volume` carries an IJK-to-LPS affine;
the scene's world coordinates are RAS (as 3D Slicer's), so every conversion from
an engine LPS quantity to a VTK object goes through the functions of this module,
which call :mod:`navapp.geometry` and never negate coordinates by hand.

Only the ``voxels`` (k, j, i) array and the ``ijk_to_lps`` 4x4 affine of a volume
are read, so any object with those two attributes can be shown.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from vtkmodules.util.numpy_support import numpy_to_vtk
from vtkmodules.vtkCommonCore import vtkPoints
from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkImageData, vtkPolyData

from navapp.geometry import LPS_RAS_FLIP, GeometryError

__all__ = [
    "VolumeGeometryRAS",
    "frame_plane_to_ras",
    "frame_to_vtk_image",
    "oriented_box_outline",
    "volume_geometry_ras",
    "volume_to_vtk_image",
]


@dataclass(frozen=True)
class VolumeGeometryRAS:
    """Where a volume's voxels lie in RAS.

    Attributes:
        ijk_to_ras: 4x4, homogeneous (i, j, k, 1) -> RAS mm.
        spacing: (3,) mm between voxel centres along i, j, k.
        direction: 3x3, columns the RAS unit vectors along i, j, k.
        origin: (3,) RAS mm of voxel (0, 0, 0).
        dimensions: (ni, nj, nk) voxel counts along i, j, k.
    """

    ijk_to_ras: np.ndarray
    spacing: np.ndarray
    direction: np.ndarray
    origin: np.ndarray
    dimensions: tuple[int, int, int]

    def corners_ras(self) -> np.ndarray:
        """(8, 3) RAS corners of the voxel grid's outer faces (voxel centres +- half a voxel)."""
        ni, nj, nk = self.dimensions
        lo, hi = -0.5, np.array([ni, nj, nk]) - 0.5
        corners = np.array(
            [[x, y, z, 1.0] for z in (lo, hi[2]) for y in (lo, hi[1]) for x in (lo, hi[0])]
        )
        return (self.ijk_to_ras @ corners.T).T[:, :3]

    def bounds_ras(self) -> np.ndarray:
        """(3, 2) axis-aligned RAS min/max of :meth:`corners_ras`."""
        c = self.corners_ras()
        return np.column_stack([c.min(axis=0), c.max(axis=0)])

    def centre_ras(self) -> np.ndarray:
        """(3,) RAS position of the grid's centre."""
        ni, nj, nk = self.dimensions
        centre = np.array([(ni - 1) / 2.0, (nj - 1) / 2.0, (nk - 1) / 2.0, 1.0])
        return (self.ijk_to_ras @ centre)[:3]


def volume_geometry_ras(volume) -> VolumeGeometryRAS:
    """Split a volume's IJK-to-LPS affine into RAS spacing, direction and origin."""
    voxels = np.asarray(volume.voxels)
    if voxels.ndim != 3 or min(voxels.shape) < 1:
        raise GeometryError(f"volume voxels must be a (k, j, i) array, got shape {voxels.shape}")
    affine_lps = np.asarray(volume.ijk_to_lps, dtype=np.float64)
    if affine_lps.shape != (4, 4) or not np.all(np.isfinite(affine_lps)):
        raise GeometryError(f"volume ijk_to_lps must be a finite 4x4 matrix, got {affine_lps!r}")
    # The affine maps index space to LPS; flipping its output space gives IJK -> RAS.
    ijk_to_ras = LPS_RAS_FLIP @ affine_lps
    columns = ijk_to_ras[:3, :3]
    spacing = np.linalg.norm(columns, axis=0)
    if np.any(spacing <= 0):
        raise GeometryError(f"volume affine has a zero-length axis: spacing {spacing.tolist()}")
    direction = columns / spacing
    nk, nj, ni = voxels.shape
    return VolumeGeometryRAS(
        ijk_to_ras=ijk_to_ras,
        spacing=spacing,
        direction=direction,
        origin=ijk_to_ras[:3, 3].copy(),
        dimensions=(int(ni), int(nj), int(nk)),
    )


def volume_to_vtk_image(volume) -> vtkImageData:
    """A float32 ``vtkImageData`` in RAS with spacing, origin and direction matrix set.

    VTK's x, y, z index axes are the volume's i (column), j (row), k (slice), so the
    C-ordered (k, j, i) voxel array is copied as is.
    """
    geometry = volume_geometry_ras(volume)
    voxels = np.ascontiguousarray(volume.voxels, dtype=np.float32)
    image = vtkImageData()
    image.SetDimensions(*geometry.dimensions)
    image.SetSpacing(*geometry.spacing.tolist())
    image.SetOrigin(*geometry.origin.tolist())
    image.SetDirectionMatrix(geometry.direction.ravel().tolist())
    scalars = numpy_to_vtk(voxels.ravel(), deep=True)
    scalars.SetName("intensity")
    image.GetPointData().SetScalars(scalars)
    return image


def frame_plane_to_ras(geometry) -> np.ndarray:
    """4x4 rigid transform from a 2D frame's plane mm (u, v, w) to RAS mm.

    ``geometry`` is a :class:`navapp.geometry.PlaneGeometry` (LPS). The plane's u axis
    is its row direction, v its column direction, the origin the centre of pixel (0, 0).
    """
    return LPS_RAS_FLIP @ geometry.plane_to_patient_matrix()


def frame_to_vtk_image(pixels, geometry) -> vtkImageData:
    """A 2D frame's (rows, columns) pixels as a ``vtkImageData`` in plane mm.

    Pixel (column c, row r) sits at (c * column_spacing, r * row_spacing, 0); place the
    image in RAS with :func:`frame_plane_to_ras` as the prop's user matrix.
    """
    array = np.ascontiguousarray(pixels, dtype=np.float32)
    if array.ndim != 2:
        raise GeometryError(f"frame pixels must be (rows, columns), got shape {array.shape}")
    if array.shape != tuple(geometry.shape):
        raise GeometryError(
            f"frame pixels shape {array.shape} does not match its geometry {geometry.shape}"
        )
    row_spacing, column_spacing = geometry.pixel_spacing
    image = vtkImageData()
    image.SetDimensions(array.shape[1], array.shape[0], 1)
    image.SetSpacing(column_spacing, row_spacing, 1.0)
    image.SetOrigin(0.0, 0.0, 0.0)
    scalars = numpy_to_vtk(array.ravel(), deep=True)
    scalars.SetName("intensity")
    image.GetPointData().SetScalars(scalars)
    return image


def oriented_box_outline(corners: np.ndarray) -> vtkPolyData:
    """The 12 edges of a box given its 8 corners ordered x fastest, then y, then z."""
    points = vtkPoints()
    for p in np.asarray(corners, dtype=np.float64):
        points.InsertNextPoint(*p.tolist())
    lines = vtkCellArray()
    along_x = [(0, 1), (2, 3), (4, 5), (6, 7)]
    along_y = [(0, 2), (1, 3), (4, 6), (5, 7)]
    along_z = [(0, 4), (1, 5), (2, 6), (3, 7)]
    edges = along_x + along_y + along_z
    for a, b in edges:
        lines.InsertNextCell(2)
        lines.InsertCellPoint(a)
        lines.InsertCellPoint(b)
    outline = vtkPolyData()
    outline.SetPoints(points)
    outline.SetLines(lines)
    return outline
