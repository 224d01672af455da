"""Patient-space geometry: LPS/RAS, image planes, rigid transforms.

Every coordinate conversion in navapp lives here, so that there is one place to
read and one place to test:

- DICOM patient coordinates are LPS (x to the patient's Left, y Posterior,
  z Superior), millimetres. navapp's engine works in LPS throughout.
- OpenIGTLink and 3D Slicer use RAS (x Right, y Anterior, z Superior). The two
  differ by negating x and y; the boundary modules (``navapp.igtl``, the
  Markups JSON writer, the scene's RAS-facing API) call :func:`lps_to_ras` /
  :func:`ras_to_lps` and never negate by hand.
- A 2D image lies on a :class:`PlaneGeometry`: pixel (column c, row r) is at
  ``origin + c * col_spacing * row_direction + r * row_spacing * column_direction``
  (DICOM C.7.6.2.1.1, with ``pixel_spacing = (row_spacing, col_spacing)`` as in
  PixelSpacing (0028,0030)).
- "Plane" coordinates (u, v) are millimetres in the image plane from pixel (0, 0)
  along ``row_direction`` and ``column_direction``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from navapp.errors import InputError

__all__ = [
    "LPS_RAS_FLIP",
    "GeometryError",
    "PlaneGeometry",
    "as_points",
    "is_rigid",
    "lps_to_ras",
    "make_rigid",
    "matrix_lps_to_ras",
    "matrix_ras_to_lps",
    "normalize",
    "orthonormal_frame",
    "ras_to_lps",
]

#: Diagonal that maps LPS to RAS and back (its own inverse), as a 4x4 matrix.
LPS_RAS_FLIP = np.diag([-1.0, -1.0, 1.0, 1.0])


class GeometryError(InputError):
    """A geometry that cannot place pixels in space (degenerate, non-orthogonal...)."""


def as_points(points, name: str = "points") -> np.ndarray:
    """Return ``points`` as a float64 array of shape (N, 3) (a single point becomes N=1)."""
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[np.newaxis, :]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise GeometryError(f"{name} must have shape (3,) or (N, 3), got {arr.shape}")
    return arr


def _flip_xy(points) -> np.ndarray:
    arr = np.array(points, dtype=np.float64, copy=True)
    if arr.shape[-1] != 3:
        raise GeometryError(f"expected 3-vectors, got shape {arr.shape}")
    arr[..., 0] *= -1.0
    arr[..., 1] *= -1.0
    return arr


def lps_to_ras(points) -> np.ndarray:
    """Points or vectors (..., 3) from LPS to RAS: negate x and y. Returns a new array."""
    return _flip_xy(points)


def ras_to_lps(points) -> np.ndarray:
    """Points or vectors (..., 3) from RAS to LPS: negate x and y. Returns a new array."""
    return _flip_xy(points)


def matrix_lps_to_ras(matrix) -> np.ndarray:
    """A 4x4 transform expressed in LPS (maps LPS to LPS) re-expressed in RAS."""
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (4, 4):
        raise GeometryError(f"expected a 4x4 matrix, got shape {m.shape}")
    return LPS_RAS_FLIP @ m @ LPS_RAS_FLIP


def matrix_ras_to_lps(matrix) -> np.ndarray:
    """A 4x4 transform expressed in RAS re-expressed in LPS (the same flip, it is an involution)."""
    return matrix_lps_to_ras(matrix)


def normalize(vector, name: str = "vector") -> np.ndarray:
    """Unit vector along ``vector`` (3,); raises :class:`GeometryError` for a zero vector."""
    v = np.asarray(vector, dtype=np.float64).reshape(-1)
    n = float(np.linalg.norm(v))
    if not np.isfinite(n) or n < 1e-12:
        raise GeometryError(f"{name} has zero or non-finite length: {v.tolist()}")
    return v / n


def orthonormal_frame(z_axis, hint=None) -> np.ndarray:
    """A 3x3 rotation whose third column is ``z_axis`` (normalised).

    The first column is the component of ``hint`` (default: the coordinate axis
    least aligned with z) orthogonal to z, so the frame is deterministic.
    """
    z = normalize(z_axis, "z axis")
    if hint is None:
        hint = np.eye(3)[int(np.argmin(np.abs(z)))]
    h = np.asarray(hint, dtype=np.float64)
    x = h - np.dot(h, z) * z
    if np.linalg.norm(x) < 1e-9:
        x = np.eye(3)[int(np.argmin(np.abs(z)))]
        x = x - np.dot(x, z) * z
    x = normalize(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def make_rigid(rotation=None, translation=None) -> np.ndarray:
    """A 4x4 homogeneous transform from a 3x3 rotation and a 3-vector (mm)."""
    m = np.eye(4)
    if rotation is not None:
        m[:3, :3] = np.asarray(rotation, dtype=np.float64)
    if translation is not None:
        m[:3, 3] = np.asarray(translation, dtype=np.float64).reshape(3)
    return m


def is_rigid(matrix, tol: float = 1e-5) -> bool:
    """True when the 3x3 part of a 4x4 (or 3x3) matrix has unit, mutually orthogonal columns.

    This is the BRP protocol's calibration check (columns of unit length within
    ``tol`` and orthogonal); a reflection is not rigid.
    """
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape not in ((4, 4), (3, 3)) or not np.all(np.isfinite(m)):
        return False
    r = m[:3, :3]
    if not np.allclose(r.T @ r, np.eye(3), atol=tol):
        return False
    if m.shape == (4, 4) and not np.allclose(m[3], [0, 0, 0, 1], atol=tol):
        return False
    return bool(np.linalg.det(r) > 0)


@dataclass(frozen=True)
class PlaneGeometry:
    """Where a 2D image lies in patient space (LPS, mm).

    Attributes:
        origin: (3,) centre of pixel (column 0, row 0), DICOM ImagePositionPatient.
        row_direction: (3,) unit vector along a row (increasing column index),
            ImageOrientationPatient[0:3].
        column_direction: (3,) unit vector along a column (increasing row index),
            ImageOrientationPatient[3:6].
        pixel_spacing: (row_spacing, col_spacing) mm, as DICOM PixelSpacing:
            distance between rows, then between columns.
        rows, columns: image size in pixels (array shape is (rows, columns)).
    """

    origin: np.ndarray
    row_direction: np.ndarray
    column_direction: np.ndarray
    pixel_spacing: tuple[float, float]
    rows: int
    columns: int
    normal: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        origin = np.asarray(self.origin, dtype=np.float64).reshape(-1)
        if origin.shape != (3,) or not np.all(np.isfinite(origin)):
            raise GeometryError(f"origin must be 3 finite numbers, got {self.origin!r}")
        rd = normalize(self.row_direction, "row direction")
        cd = normalize(self.column_direction, "column direction")
        if abs(float(np.dot(rd, cd))) > 1e-3:
            raise GeometryError(
                f"row and column directions are not orthogonal (dot = {np.dot(rd, cd):.4f})"
            )
        # Re-orthogonalise the column direction so rounding in files does not accumulate.
        cd = normalize(cd - np.dot(cd, rd) * rd)
        sr, sc = (float(s) for s in self.pixel_spacing)
        if not (sr > 0 and sc > 0 and np.isfinite(sr) and np.isfinite(sc)):
            raise GeometryError(f"pixel spacing must be positive, got {self.pixel_spacing!r}")
        if int(self.rows) <= 0 or int(self.columns) <= 0:
            raise GeometryError(f"image size must be positive, got {self.rows}x{self.columns}")
        for name, value in (
            ("origin", origin),
            ("row_direction", rd),
            ("column_direction", cd),
        ):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "pixel_spacing", (sr, sc))
        object.__setattr__(self, "rows", int(self.rows))
        object.__setattr__(self, "columns", int(self.columns))
        normal = np.cross(rd, cd)
        normal.setflags(write=False)
        object.__setattr__(self, "normal", normal)

    # ----------------------------------------------------------------- builders
    @classmethod
    def from_dicom_values(cls, position, orientation, spacing, rows, columns) -> PlaneGeometry:
        """Build from ImagePositionPatient (3), ImageOrientationPatient (6), PixelSpacing (2)."""
        o = [float(v) for v in orientation]
        if len(o) != 6:
            raise GeometryError(f"ImageOrientationPatient needs 6 values, got {len(o)}")
        s = [float(v) for v in spacing]
        if len(s) != 2:
            raise GeometryError(f"PixelSpacing needs 2 values, got {len(s)}")
        return cls(
            origin=np.asarray([float(v) for v in position]),
            row_direction=np.asarray(o[:3]),
            column_direction=np.asarray(o[3:]),
            pixel_spacing=(s[0], s[1]),
            rows=rows,
            columns=columns,
        )

    @classmethod
    def from_centre(
        cls, centre, row_direction, column_direction, pixel_spacing, rows, columns
    ) -> PlaneGeometry:
        """Build from the image centre (LPS), as OpenIGTLink IMAGE messages carry it."""
        g = cls(np.zeros(3), row_direction, column_direction, pixel_spacing, rows, columns)
        offset = g.centre  # centre relative to a zero origin
        return cls(
            np.asarray(centre, dtype=np.float64) - offset,
            g.row_direction,
            g.column_direction,
            g.pixel_spacing,
            rows,
            columns,
        )

    @classmethod
    def from_matrix(cls, matrix, rows: int, columns: int) -> PlaneGeometry:
        """Inverse of :meth:`pixel_to_patient_matrix` (columns scaled by spacing)."""
        m = np.asarray(matrix, dtype=np.float64)
        sc = float(np.linalg.norm(m[:3, 0]))
        sr = float(np.linalg.norm(m[:3, 1]))
        return cls(m[:3, 3], m[:3, 0], m[:3, 1], (sr, sc), rows, columns)

    # ------------------------------------------------------------- properties
    @property
    def shape(self) -> tuple[int, int]:
        """Array shape (rows, columns)."""
        return (self.rows, self.columns)

    @property
    def image_orientation(self) -> list[float]:
        """DICOM ImageOrientationPatient (6 values)."""
        return [*self.row_direction.tolist(), *self.column_direction.tolist()]

    @property
    def centre(self) -> np.ndarray:
        """(3,) LPS position of the image centre (between pixels for even sizes)."""
        return self.pixel_to_patient([(self.columns - 1) / 2.0, (self.rows - 1) / 2.0])[0]

    @property
    def rotation(self) -> np.ndarray:
        """3x3 rotation with columns row_direction, column_direction, normal."""
        return np.column_stack([self.row_direction, self.column_direction, self.normal])

    def pixel_to_patient_matrix(self) -> np.ndarray:
        """4x4 affine mapping homogeneous (column, row, 0, 1) to LPS mm."""
        sr, sc = self.pixel_spacing
        m = np.eye(4)
        m[:3, 0] = self.row_direction * sc
        m[:3, 1] = self.column_direction * sr
        m[:3, 2] = self.normal
        m[:3, 3] = self.origin
        return m

    def plane_to_patient_matrix(self) -> np.ndarray:
        """4x4 rigid transform from plane mm (u, v, w) to LPS mm."""
        return make_rigid(self.rotation, self.origin)

    # ------------------------------------------------------------ conversions
    def pixel_to_plane(self, pixels) -> np.ndarray:
        """Pixel (column, row) pairs (N, 2) to plane mm (u, v) (N, 2)."""
        p = np.atleast_2d(np.asarray(pixels, dtype=np.float64))
        sr, sc = self.pixel_spacing
        return np.column_stack([p[:, 0] * sc, p[:, 1] * sr])

    def plane_to_pixel(self, uv) -> np.ndarray:
        """Plane mm (u, v) (N, 2) to pixel (column, row) (N, 2)."""
        q = np.atleast_2d(np.asarray(uv, dtype=np.float64))
        sr, sc = self.pixel_spacing
        return np.column_stack([q[:, 0] / sc, q[:, 1] / sr])

    def plane_to_patient(self, uv) -> np.ndarray:
        """Plane mm (u, v) (N, 2) to LPS points (N, 3)."""
        q = np.atleast_2d(np.asarray(uv, dtype=np.float64))
        return (
            self.origin[np.newaxis, :]
            + q[:, :1] * self.row_direction[np.newaxis, :]
            + q[:, 1:2] * self.column_direction[np.newaxis, :]
        )

    def patient_to_plane(self, points) -> tuple[np.ndarray, np.ndarray]:
        """LPS points (N, 3) to plane mm (u, v) (N, 2) and signed distance off the plane (N,) mm."""
        d = as_points(points) - self.origin[np.newaxis, :]
        uv = np.column_stack([d @ self.row_direction, d @ self.column_direction])
        return uv, d @ self.normal

    def pixel_to_patient(self, pixels) -> np.ndarray:
        """Pixel (column, row) pairs (N, 2), fractional allowed, to LPS points (N, 3)."""
        return self.plane_to_patient(self.pixel_to_plane(pixels))

    def patient_to_pixel(self, points) -> tuple[np.ndarray, np.ndarray]:
        """LPS points (N, 3) to pixel (column, row) (N, 2) and distance off the plane (N,) mm."""
        uv, w = self.patient_to_plane(points)
        return self.plane_to_pixel(uv), w

    def direction_to_plane(self, directions) -> tuple[np.ndarray, np.ndarray]:
        """LPS vectors (N, 3) to in-plane components (N, 2) (mm units) and normal component (N,)."""
        d = as_points(directions, "directions")
        return np.column_stack([d @ self.row_direction, d @ self.column_direction]), d @ self.normal

    def plane_direction_to_patient(self, duv) -> np.ndarray:
        """In-plane vectors (N, 2) (mm units) to LPS vectors (N, 3)."""
        q = np.atleast_2d(np.asarray(duv, dtype=np.float64))
        return q[:, :1] * self.row_direction + q[:, 1:2] * self.column_direction

    def contains_pixel(self, column: float, row: float, margin: float = 0.0) -> bool:
        """True when (column, row) lies inside the image, ``margin`` pixels from the border."""
        return (
            -0.5 + margin <= column <= self.columns - 0.5 - margin
            and -0.5 + margin <= row <= self.rows - 0.5 - margin
        )

    def resized(self, rows: int, columns: int, pixel_spacing) -> PlaneGeometry:
        """Same plane and image centre with another pixel grid (used when resampling)."""
        return PlaneGeometry.from_centre(
            self.centre, self.row_direction, self.column_direction, pixel_spacing, rows, columns
        )
