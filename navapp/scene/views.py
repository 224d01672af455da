"""The four views: three slice views (axial, coronal, sagittal) and a 3D view.

Each view owns its renderers, camera set-up and props, and nothing else: a render
window (offscreen here, a Qt ``QVTKRenderWindowInteractor`` in the GUI) only hosts
``view.renderers`` (a slice view has two layers: the image and planned line below,
the needle and markers above; the window needs ``SetNumberOfLayers(2)``). World
coordinates are RAS mm.

Slice views are oriented as in 3D Slicer:

- axial: patient's right on the screen's left, anterior at the top;
- coronal: right on the left, superior at the top;
- sagittal: anterior on the left, superior at the top.

A slice view reslices the volume (``vtkImageReslice``, linear interpolation, in
patient space) on exactly its pixel grid: one reslice sample per screen pixel,
centred on the view centre, which by default is the slice point (so the slice
point is drawn at the centre of the view; see :meth:`SliceView.set_slice_point`).

Display coordinates used by :meth:`SliceView.display_to_ras` and
:meth:`SliceView.ras_to_display` are those of the rendered (H, W, 3) array:
x = column from the left, y = row from the top, pixel centres at integers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from vtkmodules.vtkCommonCore import vtkLookupTable
from vtkmodules.vtkCommonMath import vtkMatrix4x4
from vtkmodules.vtkImagingCore import vtkImageReslice
from vtkmodules.vtkRenderingCore import (
    vtkActor,
    vtkImageProperty,
    vtkImageSlice,
    vtkImageSliceMapper,
    vtkPolyDataMapper,
    vtkRenderer,
)

from navapp.geometry import GeometryError, normalize
from navapp.scene.vtk_image import (
    VolumeGeometryRAS,
    oriented_box_outline,
    volume_geometry_ras,
    volume_to_vtk_image,
)

__all__ = [
    "SLICE_ORIENTATIONS",
    "SliceOrientation",
    "SliceView",
    "View3D",
    "WindowLevel",
    "matrix_to_vtk",
]


@dataclass(frozen=True)
class SliceOrientation:
    """Screen axes of a slice view as RAS unit vectors.

    Attributes:
        right: (3,) RAS direction drawn towards the screen's right.
        up: (3,) RAS direction drawn towards the screen's top.
    """

    right: tuple[float, float, float]
    up: tuple[float, float, float]

    def axes(self) -> np.ndarray:
        """3x3 with columns right, up and the normal (towards the viewer), right-handed."""
        right = normalize(self.right, "slice right axis")
        up = np.asarray(self.up, dtype=np.float64)
        up = normalize(up - np.dot(up, right) * right, "slice up axis")
        return np.column_stack([right, up, np.cross(right, up)])


#: Slicer's conventions (see the module docstring).
SLICE_ORIENTATIONS: dict[str, SliceOrientation] = {
    "axial": SliceOrientation(right=(-1.0, 0.0, 0.0), up=(0.0, 1.0, 0.0)),
    "coronal": SliceOrientation(right=(-1.0, 0.0, 0.0), up=(0.0, 0.0, 1.0)),
    "sagittal": SliceOrientation(right=(0.0, -1.0, 0.0), up=(0.0, 0.0, 1.0)),
}


@dataclass(frozen=True)
class WindowLevel:
    """Display window (width) and level (centre) in the volume's intensity units."""

    window: float
    level: float

    @classmethod
    def from_voxels(cls, voxels: np.ndarray) -> WindowLevel:
        """A robust default: the 0.5th to 99.5th percentile of (a sample of) the voxels."""
        flat = np.asarray(voxels).ravel()
        step = max(1, flat.size // 200_000)
        sample = flat[::step]
        lo, hi = (float(v) for v in np.percentile(sample, [0.5, 99.5]))
        if not hi > lo:
            lo, hi = float(sample.min()), float(sample.max())
        if not hi > lo:  # a constant image shows mid-grey
            lo, hi = lo - 0.5, hi + 0.5
        return cls(window=hi - lo, level=(hi + lo) / 2.0)


def matrix_to_vtk(matrix) -> vtkMatrix4x4:
    """A numpy 4x4 as a ``vtkMatrix4x4``."""
    m = np.asarray(matrix, dtype=np.float64)
    vtk_matrix = vtkMatrix4x4()
    vtk_matrix.DeepCopy(m.ravel().tolist())
    return vtk_matrix


def _identity_direction() -> list[float]:
    return [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]


class SliceView:
    """One 2D view: a reslice through the slice point, its camera, its props.

    Args:
        name: "axial", "coronal", "sagittal", or any name with ``orientation`` given.
        orientation: screen axes in RAS (default from :data:`SLICE_ORIENTATIONS`).
        size: (width, height) in pixels of the reslice grid (the display size).
        slab_mm: props (markers, lines) are drawn when within this distance of the plane.
    """

    #: Distance of the camera from the slice plane, mm (parallel projection).
    CAMERA_DISTANCE_MM = 1000.0
    #: The slice image sits this far behind the plane so props on the plane draw over it.
    IMAGE_OFFSET_MM = 0.05
    #: Lines projected onto the plane (see :attr:`projection`) sit this far behind it:
    #: in front of the image, behind whatever lies in the slab.
    PROJECTION_OFFSET_MM = 0.02

    def __init__(
        self,
        name: str,
        orientation: SliceOrientation | None = None,
        size: tuple[int, int] = (512, 512),
        slab_mm: float = 2.5,
    ) -> None:
        if orientation is None:
            if name not in SLICE_ORIENTATIONS:
                raise ValueError(f"unknown slice view {name!r}; give an orientation")
            orientation = SLICE_ORIENTATIONS[name]
        self.name = name
        self.renderer = vtkRenderer()
        self.renderer.SetBackground(0.0, 0.0, 0.0)
        # Layer 1: drawn over layer 0 whatever the depth (the needle over the planned
        # line, markers over both), with the same camera and slab clipping.
        self.overlay = vtkRenderer()
        self.overlay.SetLayer(1)
        self.overlay.InteractiveOff()
        self.overlay.SetActiveCamera(self.renderer.GetActiveCamera())
        self._axes = orientation.axes()
        self._centre = np.zeros(3)  # RAS at the view centre, always on the plane
        self._slice_point = np.zeros(3)
        self._size = (1, 1)
        self._field_of_view_mm = 250.0
        self._slab_mm = float(slab_mm)
        self._geometry: VolumeGeometryRAS | None = None

        self._reslice = vtkImageReslice()
        self._reslice.SetInterpolationModeToLinear()
        self._reslice.SetOutputDimensionality(2)
        self._reslice.SetOutputDirection(*_identity_direction())
        self._reslice.SetBackgroundLevel(0.0)
        self._reslice_axes = vtkMatrix4x4()
        self._reslice.SetResliceAxes(self._reslice_axes)

        self._image_property = vtkImageProperty()
        self._image_property.SetInterpolationTypeToNearest()
        self._image_mapper = vtkImageSliceMapper()
        self._image_mapper.BorderOn()
        self._image_mapper.SetInputConnection(self._reslice.GetOutputPort())
        self._image = vtkImageSlice()
        self._image.SetMapper(self._image_mapper)
        self._image.SetProperty(self._image_property)
        self._image.SetUserMatrix(vtkMatrix4x4())
        self._image.VisibilityOff()
        self.renderer.AddViewProp(self._image)
        #: RAS -> RAS 4x4 flattening everything onto the plane (just behind it): the
        #: user matrix of the actors' projected copies, kept up to date with the plane.
        self.projection = vtkMatrix4x4()

        camera = self.renderer.GetActiveCamera()
        camera.ParallelProjectionOn()
        self.set_size(size)
        self._update_pipeline()

    # ------------------------------------------------------------ properties
    @property
    def renderers(self) -> tuple[vtkRenderer, ...]:
        """The renderers a window must host, bottom layer first (window layers: 2)."""
        return (self.renderer, self.overlay)

    @property
    def slice_point(self) -> np.ndarray:
        """(3,) RAS point the slice was last set through (:meth:`set_slice_point`)."""
        return self._slice_point.copy()

    @property
    def view_centre(self) -> np.ndarray:
        """(3,) RAS point on the plane drawn at the centre of the view."""
        return self._centre.copy()

    @property
    def axes(self) -> np.ndarray:
        """3x3 RAS columns: screen right, screen up, plane normal (towards the viewer)."""
        return self._axes.copy()

    @property
    def normal(self) -> np.ndarray:
        """(3,) RAS unit normal of the slice plane, pointing towards the viewer."""
        return self._axes[:, 2].copy()

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the display in pixels."""
        return self._size

    @property
    def field_of_view_mm(self) -> float:
        """Height of the displayed area, mm."""
        return self._field_of_view_mm

    @property
    def pixel_spacing_mm(self) -> float:
        """Size of one display pixel, mm (square pixels)."""
        return self._field_of_view_mm / self._size[1]

    @property
    def reslice(self) -> vtkImageReslice:
        """The ``vtkImageReslice`` producing this view's image (output in plane mm)."""
        return self._reslice

    @property
    def image_prop(self) -> vtkImageSlice:
        """The prop showing the resliced image (shared window/level property)."""
        return self._image

    @property
    def image_property(self) -> vtkImageProperty:
        return self._image_property

    def plane_to_ras(self) -> np.ndarray:
        """4x4 from plane mm (u right, v up, w towards the viewer; 0 at the view centre) to RAS."""
        m = np.eye(4)
        m[:3, :3] = self._axes
        m[:3, 3] = self._centre
        return m

    # ------------------------------------------------------------ set-up
    def set_volume_image(self, image, geometry: VolumeGeometryRAS) -> None:
        """Show ``image`` (the scene's shared RAS ``vtkImageData``) in this view."""
        self._reslice.SetInputData(image)
        self._geometry = geometry
        self._image.VisibilityOn()
        self._update_pipeline()

    def clear_volume(self) -> None:
        self._reslice.RemoveAllInputs()
        self._geometry = None
        self._image.VisibilityOff()

    def set_slice_point(self, ras, recentre: bool = True) -> None:
        """Move the plane through ``ras`` (3,) mm.

        With ``recentre`` (default) the view is centred on ``ras``; without, the view
        keeps its in-plane position (as 3D Slicer does when another view is clicked)
        and only follows the plane along its normal.
        """
        p = np.asarray(ras, dtype=np.float64).reshape(-1)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise GeometryError(f"slice point must be 3 finite RAS numbers, got {ras!r}")
        self._slice_point = p.copy()
        if recentre:
            self._centre = p.copy()
        else:
            n = self._axes[:, 2]
            self._centre = self._centre + float(np.dot(p - self._centre, n)) * n
        self._update_pipeline()

    def set_view_centre(self, ras) -> None:
        """Pan so that ``ras`` projected onto the plane is at the view centre."""
        p = np.asarray(ras, dtype=np.float64).reshape(3)
        n = self._axes[:, 2]
        self._centre = p - float(np.dot(p - self._slice_point, n)) * n
        self._update_pipeline()

    def pan(self, dx_px: float, dy_px: float) -> None:
        """Move the picture by (dx, dy) display pixels (x right, y down)."""
        s = self.pixel_spacing_mm
        self._centre = (
            self._centre - float(dx_px) * s * self._axes[:, 0] + float(dy_px) * s * self._axes[:, 1]
        )
        self._update_pipeline()

    def zoom(self, factor: float) -> None:
        """Magnify by ``factor`` (> 1 zooms in) about the view centre."""
        if not factor > 0:
            raise ValueError(f"zoom factor must be positive, got {factor!r}")
        self.set_field_of_view(self._field_of_view_mm / float(factor))

    def set_orientation(self, orientation: SliceOrientation) -> None:
        """Change the screen axes (e.g. an oblique view along a trajectory); the new
        plane passes through the slice point, centred on it."""
        self._axes = orientation.axes()
        self._centre = self._slice_point.copy()
        self._update_pipeline()

    def set_size(self, size: tuple[int, int]) -> None:
        """Set the display size (width, height) in pixels; the reslice grid follows."""
        width, height = (int(v) for v in size)
        if width < 1 or height < 1:
            raise ValueError(f"view size must be positive, got {size!r}")
        if (width, height) != self._size:
            self._size = (width, height)
            self._update_pipeline()

    def set_field_of_view(self, height_mm: float) -> None:
        """Zoom: the displayed height in mm."""
        if not height_mm > 0:
            raise ValueError(f"field of view must be positive, got {height_mm!r}")
        self._field_of_view_mm = float(height_mm)
        self._update_pipeline()

    def set_slab(self, slab_mm: float) -> None:
        """Draw props lying within ``slab_mm`` of the plane."""
        self._slab_mm = float(slab_mm)
        self._update_camera()

    def fit_to_volume(self) -> None:
        """Zoom so that the whole volume fits the view around its current centre
        (5 % margin)."""
        if self._geometry is None:
            return
        corners = self._geometry.corners_ras() - self._centre
        u = corners @ self._axes[:, 0]
        v = corners @ self._axes[:, 1]
        width, height = self._size
        extent_u = 2.0 * float(np.abs(u).max())
        extent_v = 2.0 * float(np.abs(v).max())
        self.set_field_of_view(1.05 * max(extent_v, extent_u * height / width, 1.0))

    # ------------------------------------------------------------ geometry
    def display_to_ras(self, x: float, y: float) -> np.ndarray:
        """RAS point (3,) on the slice plane under display pixel (x column, y row from top)."""
        width, height = self._size
        s = self.pixel_spacing_mm
        u = (float(x) - (width - 1) / 2.0) * s
        v = ((height - 1) / 2.0 - float(y)) * s
        return self._centre + u * self._axes[:, 0] + v * self._axes[:, 1]

    def ras_to_display(self, ras) -> tuple[np.ndarray, float]:
        """Display (x, y) (2,) of the projection of ``ras`` and its signed distance (mm)
        from the plane (positive towards the viewer)."""
        p = np.asarray(ras, dtype=np.float64).reshape(3) - self._centre
        u, v, w = (float(c) for c in p @ self._axes)
        width, height = self._size
        s = self.pixel_spacing_mm
        x = u / s + (width - 1) / 2.0
        y = (height - 1) / 2.0 - v / s
        return np.array([x, y]), w

    # ------------------------------------------------------------ internals
    def _update_pipeline(self) -> None:
        axes = self.plane_to_ras()
        self._reslice_axes.DeepCopy(axes.ravel().tolist())
        width, height = self._size
        s = self.pixel_spacing_mm
        self._reslice.SetOutputSpacing(s, s, 1.0)
        self._reslice.SetOutputOrigin(-(width - 1) / 2.0 * s, -(height - 1) / 2.0 * s, 0.0)
        self._reslice.SetOutputExtent(0, width - 1, 0, height - 1, 0, 0)
        self._reslice.Modified()
        behind = axes.copy()
        behind[:3, 3] -= self.IMAGE_OFFSET_MM * self._axes[:, 2]
        self._image.GetUserMatrix().DeepCopy(behind.ravel().tolist())
        self._image.Modified()
        self.projection.DeepCopy(self.projection_matrix().ravel().tolist())
        self._update_camera()

    def projection_matrix(self) -> np.ndarray:
        """4x4 RAS map onto the plane, moved ``PROJECTION_OFFSET_MM`` behind it:
        ``x - ((x - p) . n) n - offset n`` for the slice point ``p`` and normal ``n``."""
        n = self._axes[:, 2]
        m = np.eye(4)
        m[:3, :3] -= np.outer(n, n)
        m[:3, 3] = (float(self._slice_point @ n) - self.PROJECTION_OFFSET_MM) * n
        return m

    def _update_camera(self) -> None:
        camera = self.renderer.GetActiveCamera()
        focal = self._centre
        position = focal + self.CAMERA_DISTANCE_MM * self._axes[:, 2]
        camera.SetFocalPoint(*focal.tolist())
        camera.SetPosition(*position.tolist())
        camera.SetViewUp(*self._axes[:, 1].tolist())
        camera.SetParallelScale(self._field_of_view_mm / 2.0)
        # Only what lies within the slab around the plane is drawn (the image, just
        # behind the plane, always is). Camera-moving interactor styles would reset
        # this range: a GUI pans and zooms through pan(), zoom(), set_view_centre().
        d = self.CAMERA_DISTANCE_MM
        behind = max(self._slab_mm, 2.0 * self.IMAGE_OFFSET_MM)
        camera.SetClippingRange(d - self._slab_mm, d + behind)

    def close(self) -> None:
        """Drop the props and inputs (the renderers must not be hosted any more)."""
        self.renderer.RemoveAllViewProps()
        self.overlay.RemoveAllViewProps()
        self._reslice.RemoveAllInputs()
        self._image_mapper.RemoveAllInputs()
        self._geometry = None


class View3D:
    """The 3D view: the three slice planes textured in place and the volume outline.

    The planes are resliced separately from the 2D views, cropped to the volume
    (``AutoCropOutput``), at the volume's finest spacing.
    """

    def __init__(self, size: tuple[int, int] = (512, 512)) -> None:
        self.name = "3d"
        self.renderer = vtkRenderer()
        self.renderer.SetBackground(0.08, 0.09, 0.12)
        self._size = (int(size[0]), int(size[1]))
        self._point = np.zeros(3)
        self._geometry: VolumeGeometryRAS | None = None
        self._planes: dict[str, tuple[vtkImageReslice, vtkImageSlice, np.ndarray]] = {}
        # Outside the volume the planes are transparent: the reslices fill with NaN and
        # the lookup table draws NaN with zero alpha.
        self._lookup = vtkLookupTable()
        self._lookup.SetSaturationRange(0.0, 0.0)
        self._lookup.SetHueRange(0.0, 0.0)
        self._lookup.SetValueRange(0.0, 1.0)
        self._lookup.SetNumberOfColors(256)
        self._lookup.SetNanColor(0.0, 0.0, 0.0, 0.0)
        self._lookup.Build()
        self.image_property = vtkImageProperty()
        self.image_property.SetLookupTable(self._lookup)
        self.image_property.SetInterpolationTypeToLinear()
        self.image_property.SetAmbient(1.0)
        self.image_property.SetDiffuse(0.0)
        for name, orientation in SLICE_ORIENTATIONS.items():
            reslice = vtkImageReslice()
            reslice.SetInterpolationModeToLinear()
            reslice.SetOutputDimensionality(2)
            reslice.SetOutputDirection(*_identity_direction())
            reslice.AutoCropOutputOn()
            reslice.SetBackgroundLevel(float("nan"))
            reslice.SetResliceAxes(vtkMatrix4x4())
            mapper = vtkImageSliceMapper()
            mapper.BorderOn()
            mapper.SetInputConnection(reslice.GetOutputPort())
            prop = vtkImageSlice()
            prop.SetMapper(mapper)
            prop.SetProperty(self.image_property)
            prop.SetUserMatrix(vtkMatrix4x4())
            prop.VisibilityOff()
            self.renderer.AddViewProp(prop)
            self._planes[name] = (reslice, prop, orientation.axes())

        self._outline_mapper = vtkPolyDataMapper()
        self._outline = vtkActor()
        self._outline.SetMapper(self._outline_mapper)
        self._outline.GetProperty().SetColor(0.9, 0.9, 0.6)
        self._outline.GetProperty().SetLineWidth(1.5)
        self._outline.GetProperty().LightingOff()
        self._outline.VisibilityOff()
        self.renderer.AddActor(self._outline)
        self._azimuth_deg = 30.0
        self._elevation_deg = 20.0

    @property
    def renderers(self) -> tuple[vtkRenderer, ...]:
        """The renderers a window must host (one)."""
        return (self.renderer,)

    @property
    def size(self) -> tuple[int, int]:
        return self._size

    def set_size(self, size: tuple[int, int]) -> None:
        self._size = (int(size[0]), int(size[1]))

    @property
    def slice_point(self) -> np.ndarray:
        return self._point.copy()

    def set_volume_image(self, image, geometry: VolumeGeometryRAS) -> None:
        self._geometry = geometry
        spacing = float(np.min(geometry.spacing))
        for reslice, prop, _axes in self._planes.values():
            reslice.SetInputData(image)
            reslice.SetOutputSpacing(spacing, spacing, 1.0)
            prop.VisibilityOn()
        self._outline_mapper.SetInputData(oriented_box_outline(geometry.corners_ras()))
        self._outline.VisibilityOn()
        self._update_planes()
        self.reset_camera()

    def clear_volume(self) -> None:
        self._geometry = None
        for reslice, prop, _axes in self._planes.values():
            reslice.RemoveAllInputs()
            prop.VisibilityOff()
        self._outline.VisibilityOff()

    def set_slice_point(self, ras) -> None:
        self._point = np.asarray(ras, dtype=np.float64).reshape(3).copy()
        self._update_planes()

    def set_plane_visible(self, name: str, visible: bool) -> None:
        """Show or hide one of the textured planes ("axial", "coronal", "sagittal")."""
        self._planes[name][1].SetVisibility(bool(visible) and self._geometry is not None)

    @property
    def plane_opacity(self) -> float:
        return float(self.image_property.GetOpacity())

    def set_plane_opacity(self, opacity: float) -> None:
        """Opacity in [0.05, 1] of the three textured planes (below 1 they let the needle,
        the path and the live frame behind them show through)."""
        opacity = float(opacity)
        if not math.isfinite(opacity):
            raise ValueError(f"plane opacity must be a number in [0, 1], got {opacity}")
        self.image_property.SetOpacity(min(max(opacity, 0.05), 1.0))

    def set_camera_angles(self, azimuth_deg: float, elevation_deg: float) -> None:
        """Camera direction relative to looking at the patient from the front (anterior)."""
        self._azimuth_deg = float(azimuth_deg)
        self._elevation_deg = float(elevation_deg)
        self.reset_camera()

    def reset_camera(self) -> None:
        """Look at the volume (without one: the visible props) from anterior (patient's
        right on the left, superior up), turned by the camera angles, framing it all."""
        camera = self.renderer.GetActiveCamera()
        if self._geometry is not None:
            centre = self._geometry.centre_ras()
            radius = 0.5 * float(np.linalg.norm(np.ptp(self._geometry.corners_ras(), axis=0)))
        else:
            bounds = np.array(self.renderer.ComputeVisiblePropBounds()).reshape(3, 2)
            if np.all(bounds[:, 1] >= bounds[:, 0]):
                centre = bounds.mean(axis=1)
                radius = max(1.0, 0.5 * float(np.linalg.norm(bounds[:, 1] - bounds[:, 0])))
            else:
                centre, radius = np.zeros(3), 100.0
        camera.SetFocalPoint(*centre.tolist())
        camera.SetPosition(*(centre + np.array([0.0, 4.0 * radius, 0.0])).tolist())
        camera.SetViewUp(0.0, 0.0, 1.0)
        camera.ParallelProjectionOff()
        camera.SetViewAngle(30.0)
        camera.Azimuth(self._azimuth_deg)
        camera.Elevation(self._elevation_deg)
        camera.OrthogonalizeViewUp()
        self.renderer.ResetCamera(
            centre[0] - radius,
            centre[0] + radius,
            centre[1] - radius,
            centre[1] + radius,
            centre[2] - radius,
            centre[2] + radius,
        )
        camera.Zoom(1.25)

    def _update_planes(self) -> None:
        for reslice, prop, axes in self._planes.values():
            m = np.eye(4)
            m[:3, :3] = axes
            m[:3, 3] = self._point
            reslice.GetResliceAxes().DeepCopy(m.ravel().tolist())
            reslice.Modified()
            prop.GetUserMatrix().DeepCopy(m.ravel().tolist())
            prop.Modified()

    def close(self) -> None:
        self.renderer.RemoveAllViewProps()
        for reslice, prop, _axes in self._planes.values():
            reslice.RemoveAllInputs()
            prop.GetMapper().RemoveAllInputs()
        self._planes.clear()
        self._outline_mapper.RemoveAllInputs()
        self._geometry = None


def volume_pipeline_input(volume):
    """The shared RAS ``vtkImageData`` and its geometry for a volume (one conversion)."""
    return volume_to_vtk_image(volume), volume_geometry_ras(volume)
