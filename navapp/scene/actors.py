"""Scene actors: small objects with ``update(...)``, shown in one or more views.

Each actor keeps its geometry once (a VTK source or poly data, in RAS mm) and
makes one prop with its own mapper per view it is attached to, so a view can be
hosted in its own render window (own OpenGL context) without sharing GPU
resources. Slice views draw an actor only where it lies within the view's slab
around the plane (camera clipping), so a marker shows as a disc on the slice
that passes through it. Lines (the planned path, needles) also draw a dim copy
flattened onto the plane, so the whole path shows on every slice, bright where it
crosses the slab.
"""

from __future__ import annotations

import numpy as np
from vtkmodules.util.numpy_support import numpy_to_vtk
from vtkmodules.vtkCommonCore import vtkPoints
from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData
from vtkmodules.vtkCommonMath import vtkMatrix4x4
from vtkmodules.vtkCommonTransforms import vtkTransform
from vtkmodules.vtkFiltersCore import vtkTubeFilter
from vtkmodules.vtkFiltersGeneral import vtkTransformFilter
from vtkmodules.vtkFiltersSources import (
    vtkCubeSource,
    vtkCylinderSource,
    vtkLineSource,
    vtkSphereSource,
)
from vtkmodules.vtkRenderingCore import (
    vtkActor,
    vtkImageProperty,
    vtkImageSlice,
    vtkImageSliceMapper,
    vtkPolyDataMapper,
    vtkProp,
    vtkRenderer,
)

from navapp.geometry import GeometryError, as_points, is_rigid
from navapp.scene.shapes import needle_curve
from navapp.scene.views import WindowLevel, matrix_to_vtk
from navapp.scene.vtk_image import frame_plane_to_ras, frame_to_vtk_image

__all__ = [
    "FrameActor",
    "NeedleActor",
    "PointMarker",
    "RobotModel",
    "SceneActor",
    "TrajectoryLine",
]

Color = tuple[float, float, float]


def _finite_point(value, name: str) -> np.ndarray:
    p = np.asarray(value, dtype=np.float64).reshape(-1)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise GeometryError(f"{name} must be 3 finite RAS numbers, got {value!r}")
    return p


def _polyline(points: np.ndarray) -> vtkPolyData:
    pts = vtkPoints()
    pts.SetData(numpy_to_vtk(np.ascontiguousarray(points, dtype=np.float64), deep=True))
    lines = vtkCellArray()
    lines.InsertNextCell(len(points))
    for i in range(len(points)):
        lines.InsertCellPoint(i)
    poly = vtkPolyData()
    poly.SetPoints(pts)
    poly.SetLines(lines)
    return poly


class SceneActor:
    """Base class: visibility and the per-view props.

    Subclasses implement :meth:`_make_props` (new props for one view) and their
    own ``update(...)``. An actor starts hidden and becomes visible on its first
    ``update``.
    """

    #: Whether the actor is drawn in slice views (else only in the 3D view).
    in_slice_views = True
    #: In slice views, draw on the overlay layer (over the image and planned line).
    slice_overlay = False
    #: Brightness of the projected copy's colour relative to the actor's.
    PROJECTION_DIMMING = 0.5

    def __init__(self) -> None:
        self._attached: list[tuple[vtkRenderer, list[vtkProp]]] = []
        self._projected: list[tuple[vtkRenderer, list[vtkProp]]] = []
        self._visible = False
        self._projection_visible = True

    @property
    def visible(self) -> bool:
        return self._visible

    @property
    def projection_visible(self) -> bool:
        return self._projection_visible

    def set_visible(self, visible: bool) -> None:
        self._visible = bool(visible)
        for _renderer, props in self._attached:
            for prop in props:
                prop.SetVisibility(self._visible)
        self._show_projections()

    def set_projection_visible(self, visible: bool) -> None:
        """Show or hide the dim copies projected onto the slice planes (when visible)."""
        self._projection_visible = bool(visible)
        self._show_projections()

    def _show_projections(self) -> None:
        shown = self._visible and self._projection_visible
        for _renderer, props in self._projected:
            for prop in props:
                prop.SetVisibility(shown)

    def attach(
        self,
        renderer: vtkRenderer,
        slice_view: bool,
        projection: vtkMatrix4x4 | None = None,
        projection_renderer: vtkRenderer | None = None,
    ) -> None:
        """Add this actor's props for one view to ``renderer``.

        In a slice view, actors that have a projected form (:meth:`_make_projected_props`)
        also add it to ``projection_renderer`` (the view's image layer) with the view's
        ``projection`` matrix as user matrix: a dim copy flattened onto the plane, so
        the parts outside the slab still show where they run.
        """
        props = self._make_props(slice_view)
        for prop in props:
            prop.SetVisibility(self._visible)
            renderer.AddViewProp(prop)
        self._attached.append((renderer, props))
        if slice_view and projection is not None:
            projected = self._make_projected_props()
            target = projection_renderer if projection_renderer is not None else renderer
            for prop in projected:
                prop.SetUserMatrix(projection)
                prop.SetVisibility(self._visible and self._projection_visible)
                target.AddViewProp(prop)
            if projected:
                self._projected.append((target, projected))

    def detach_all(self) -> None:
        """Remove the props from every renderer they were added to."""
        for renderer, props in (*self._attached, *self._projected):
            for prop in props:
                renderer.RemoveViewProp(prop)
        self._attached.clear()
        self._projected.clear()

    def props(self) -> list[vtkProp]:
        """All props made so far, projected copies last (for tests)."""
        return [p for _r, props in (*self._attached, *self._projected) for p in props]

    def projected_props(self) -> list[vtkProp]:
        """The projected copies made so far (for tests)."""
        return [p for _r, props in self._projected for p in props]

    def _make_props(self, slice_view: bool) -> list[vtkProp]:
        raise NotImplementedError

    def _make_projected_props(self) -> list[vtkProp]:
        """Props drawn flattened onto a slice plane; none by default."""
        return []

    def _dim(self, color: Color) -> Color:
        return tuple(self.PROJECTION_DIMMING * c for c in color)

    @staticmethod
    def _colored_actor(port, color: Color) -> vtkActor:
        """An actor drawing the output of ``port`` in one colour."""
        mapper = vtkPolyDataMapper()
        mapper.SetInputConnection(port)
        actor = vtkActor()
        actor.SetMapper(mapper)
        actor.GetProperty().SetColor(*color)
        return actor

    @staticmethod
    def _surface_actor(port, color: Color, slice_view: bool) -> vtkActor:
        actor = SceneActor._colored_actor(port, color)
        if slice_view:
            actor.GetProperty().LightingOff()
        return actor

    @staticmethod
    def _line_actor(port, color: Color, width: float) -> vtkActor:
        actor = SceneActor._colored_actor(port, color)
        prop = actor.GetProperty()
        prop.SetLineWidth(width)
        prop.LightingOff()
        return actor


class PointMarker(SceneActor):
    """A sphere at an RAS point (target, entry, fiducial...)."""

    slice_overlay = True

    def __init__(self, color: Color = (1.0, 0.2, 0.2), radius_mm: float = 2.5) -> None:
        super().__init__()
        self.color = tuple(float(c) for c in color)
        self._sphere = vtkSphereSource()
        self._sphere.SetRadius(float(radius_mm))
        self._sphere.SetThetaResolution(24)
        self._sphere.SetPhiResolution(16)
        self._position: np.ndarray | None = None

    @property
    def position(self) -> np.ndarray | None:
        """(3,) RAS of the marker, or None before the first update."""
        return None if self._position is None else self._position.copy()

    @property
    def radius_mm(self) -> float:
        return float(self._sphere.GetRadius())

    def update(self, ras) -> None:
        """Place the marker at ``ras`` (3,) mm and show it."""
        self._position = _finite_point(ras, "marker position")
        self._sphere.SetCenter(*self._position.tolist())
        self.set_visible(True)

    def _make_props(self, slice_view: bool) -> list[vtkProp]:
        return [self._surface_actor(self._sphere.GetOutputPort(), self.color, slice_view)]


class TrajectoryLine(SceneActor):
    """A straight segment: the planned path from entry to target, or the tracked tip's
    95 % interval along the needle."""

    def __init__(self, color: Color = (1.0, 0.85, 0.1), width: float = 2.0) -> None:
        super().__init__()
        self.color = color
        self.width = float(width)
        self._line = vtkLineSource()

    def update(self, entry_ras, target_ras) -> None:
        """Draw the segment from ``entry_ras`` to ``target_ras`` (each (3,) mm)."""
        entry = _finite_point(entry_ras, "entry")
        target = _finite_point(target_ras, "target")
        self._line.SetPoint1(*entry.tolist())
        self._line.SetPoint2(*target.tolist())
        self.set_visible(True)

    def _make_props(self, slice_view: bool) -> list[vtkProp]:
        return [self._line_actor(self._line.GetOutputPort(), self.color, self.width)]

    def _make_projected_props(self) -> list[vtkProp]:
        return [self._line_actor(self._line.GetOutputPort(), self._dim(self.color), 1.0)]


class NeedleActor(SceneActor):
    """A needle: a straight or constant-radius curve from its entry, and its tip."""

    slice_overlay = True

    def __init__(
        self,
        color: Color = (0.3, 0.9, 1.0),
        tip_color: Color = (1.0, 0.4, 1.0),
        shaft_radius_mm: float = 0.6,
        tip_radius_mm: float = 1.5,
    ) -> None:
        super().__init__()
        self.color = color
        self.tip_color = tip_color
        self._poly = vtkPolyData()
        self._tube = vtkTubeFilter()
        self._tube.SetInputData(self._poly)
        self._tube.SetRadius(float(shaft_radius_mm))
        self._tube.SetNumberOfSides(12)
        self._tube.CappingOn()
        self._tip = vtkSphereSource()
        self._tip.SetRadius(float(tip_radius_mm))
        self._tip.SetThetaResolution(16)
        self._tip.SetPhiResolution(12)
        self._points: np.ndarray | None = None
        self._update_points(np.zeros((2, 3)))

    @property
    def points(self) -> np.ndarray | None:
        """(N, 3) RAS points of the shaft, entry first, tip last; None before an update."""
        return None if self._points is None else self._points.copy()

    @property
    def tip(self) -> np.ndarray | None:
        return None if self._points is None else self._points[-1].copy()

    def update(
        self,
        entry_ras,
        direction_ras,
        length_mm: float,
        radius_mm: float | None = None,
        bend_direction_ras=None,
    ) -> None:
        """Straight (``radius_mm`` None) or arc needle of arc length ``length_mm``
        leaving ``entry_ras`` along ``direction_ras`` (see :func:`needle_curve`)."""
        points = needle_curve(entry_ras, direction_ras, length_mm, radius_mm, bend_direction_ras)
        self.update_points(points)

    def update_points(self, points_ras) -> None:
        """Draw the needle through the given (N >= 2, 3) RAS points; the last is the tip."""
        points = as_points(points_ras, "needle points")
        if len(points) < 2 or not np.all(np.isfinite(points)):
            raise GeometryError("a needle needs at least 2 finite points")
        self._points = points
        self._update_points(points)
        self.set_visible(True)

    def _update_points(self, points: np.ndarray) -> None:
        line = _polyline(points)
        self._poly.ShallowCopy(line)
        self._poly.Modified()
        self._tip.SetCenter(*points[-1].tolist())

    def _make_props(self, slice_view: bool) -> list[vtkProp]:
        if slice_view:
            shaft_mapper = vtkPolyDataMapper()
            shaft_mapper.SetInputData(self._poly)
            shaft = vtkActor()
            shaft.SetMapper(shaft_mapper)
            shaft.GetProperty().SetColor(*self.color)
            shaft.GetProperty().SetLineWidth(3.0)
            shaft.GetProperty().LightingOff()
        else:
            shaft = self._surface_actor(self._tube.GetOutputPort(), self.color, False)
        tip = self._surface_actor(self._tip.GetOutputPort(), self.tip_color, slice_view)
        return [shaft, tip]

    def _make_projected_props(self) -> list[vtkProp]:
        mapper = vtkPolyDataMapper()
        mapper.SetInputData(self._poly)
        shaft = vtkActor()
        shaft.SetMapper(mapper)
        shaft.GetProperty().SetColor(*self._dim(self.color))
        shaft.GetProperty().SetLineWidth(1.5)
        shaft.GetProperty().LightingOff()
        return [shaft]


class FrameActor(SceneActor):
    """A live 2D frame textured at its real pose in 3D (3D view only).

    ``update(frame)`` takes any object with ``pixels`` (rows, columns) and
    ``geometry`` (a :class:`navapp.geometry.PlaneGeometry` in LPS), such as
    :class:`navapp.sequence.Frame`.
    """

    in_slice_views = False

    def __init__(self, opacity: float = 1.0) -> None:
        super().__init__()
        self._property = vtkImageProperty()
        self._property.SetInterpolationTypeToLinear()
        self._property.SetOpacity(float(opacity))
        self._property.SetAmbient(1.0)
        self._property.SetDiffuse(0.0)
        self._mappers: list[vtkImageSliceMapper] = []
        self._user_matrices = []
        self._image = None
        self._plane_to_ras = np.eye(4)
        self._window_level: WindowLevel | None = None
        self._fixed_window_level = False

    @property
    def plane_to_ras(self) -> np.ndarray:
        """4x4 from the frame's plane mm (u along rows, v down columns) to RAS."""
        return self._plane_to_ras.copy()

    @property
    def window_level(self) -> WindowLevel | None:
        return self._window_level

    def set_window_level(self, window: float, level: float) -> None:
        """Fix the display window/level (else each frame gets a percentile default)."""
        self._window_level = WindowLevel(float(window), float(level))
        self._fixed_window_level = True
        self._apply_window_level()

    def update(self, frame) -> None:
        """Show ``frame``'s pixels at its plane geometry."""
        pixels = np.asarray(frame.pixels)
        self._image = frame_to_vtk_image(pixels, frame.geometry)
        self._plane_to_ras = frame_plane_to_ras(frame.geometry)
        if not self._fixed_window_level:
            self._window_level = WindowLevel.from_voxels(pixels)
        self._apply_window_level()
        for mapper in self._mappers:
            mapper.SetInputData(self._image)
        for matrix in self._user_matrices:
            matrix.DeepCopy(self._plane_to_ras.ravel().tolist())
        for _renderer, props in self._attached:
            for prop in props:
                prop.Modified()
        self.set_visible(True)

    def _apply_window_level(self) -> None:
        if self._window_level is not None:
            self._property.SetColorWindow(self._window_level.window)
            self._property.SetColorLevel(self._window_level.level)

    def _make_props(self, slice_view: bool) -> list[vtkProp]:
        mapper = vtkImageSliceMapper()
        mapper.BorderOn()
        if self._image is not None:
            mapper.SetInputData(self._image)
        prop = vtkImageSlice()
        prop.SetMapper(mapper)
        prop.SetProperty(self._property)
        matrix = matrix_to_vtk(self._plane_to_ras)
        prop.SetUserMatrix(matrix)
        self._mappers.append(mapper)
        self._user_matrices.append(matrix)
        return [prop]

    def detach_all(self) -> None:
        for mapper in self._mappers:
            mapper.RemoveAllInputs()
        self._mappers.clear()
        self._user_matrices.clear()
        super().detach_all()


class RobotModel(SceneActor):
    """A two-axis needle-guide robot built from boxes and cylinders (3D view only).

    The model's frame (mm): origin at the needle guide's exit, z along the
    insertion direction, x along the robot's horizontal axis, y along its vertical
    axis. Parts: a base plate, a horizontal (x) rail, a vertical (y) rail, the
    needle guide, an orientation triad (x red, y green, z blue) and the needle,
    which advances along z by the insertion depth.

    :meth:`set_pose` takes the 4x4 rigid transform from this frame to RAS (e.g.
    the robot's reported needle-guide pose converted to RAS).
    """

    in_slice_views = False

    GUIDE_LENGTH_MM = 40.0
    NEEDLE_BEHIND_GUIDE_MM = 60.0

    def __init__(self, color: Color = (0.75, 0.78, 0.85)) -> None:
        super().__init__()
        self.color = color
        self._pose = np.eye(4)
        self._depth_mm = 0.0
        self._pose_transform = vtkTransform()
        self._pose_transform.PostMultiply()
        self._needle_transform = vtkTransform()
        self._needle_transform.PostMultiply()
        self._parts: list[tuple[object, Color, bool]] = []  # (source, colour, moves with needle)
        self._add_box((0.0, -95.0, -70.0), (170.0, 14.0, 80.0), color)  # base plate
        self._add_box((0.0, -80.0, -70.0), (150.0, 10.0, 14.0), (0.55, 0.6, 0.7))  # x rail
        self._add_box((0.0, -40.0, -70.0), (12.0, 80.0, 12.0), (0.55, 0.6, 0.7))  # y rail
        self._add_box((0.0, 0.0, -70.0), (26.0, 26.0, 16.0), color)  # guide carriage
        guide = self._cylinder_along_z(radius=4.0, z0=-self.GUIDE_LENGTH_MM - 10.0, z1=0.0)
        self._parts.append((guide, (0.95, 0.75, 0.3), False))
        for axis, axis_color in zip(range(3), ((1, 0, 0), (0, 1, 0), (0, 0, 1)), strict=True):
            end = [0.0, 0.0, 0.0]
            end[axis] = 30.0
            line = vtkLineSource()
            line.SetPoint1(0.0, 0.0, 0.0)
            line.SetPoint2(*end)
            self._parts.append((line, tuple(float(c) for c in axis_color), False))
        needle = self._cylinder_along_z(radius=0.6, z0=-self.NEEDLE_BEHIND_GUIDE_MM, z1=0.0)
        self._parts.append((needle, (0.3, 0.9, 1.0), True))
        self._update_transforms()

    @property
    def pose(self) -> np.ndarray:
        """4x4 RAS pose of the needle guide."""
        return self._pose.copy()

    @property
    def insertion_depth_mm(self) -> float:
        return self._depth_mm

    @property
    def needle_tip_ras(self) -> np.ndarray:
        """(3,) RAS of the needle tip: ``depth`` mm beyond the guide along its z axis."""
        return (self._pose @ np.array([0.0, 0.0, self._depth_mm, 1.0]))[:3]

    def set_pose(self, pose_ras) -> None:
        """Place the robot: 4x4 rigid transform from the guide frame to RAS."""
        m = np.asarray(pose_ras, dtype=np.float64)
        if not is_rigid(m, tol=1e-4):
            raise GeometryError(f"robot pose must be a 4x4 rigid transform, got {m.tolist()}")
        self._pose = m.copy()
        self._update_transforms()
        self.set_visible(True)

    def set_insertion_depth(self, depth_mm: float) -> None:
        """Advance the needle tip ``depth_mm`` beyond the guide exit (0: flush)."""
        depth = float(depth_mm)
        if not np.isfinite(depth) or depth < 0:
            raise GeometryError(f"insertion depth must be >= 0 mm, got {depth_mm!r}")
        self._depth_mm = depth
        self._update_transforms()

    def update(self, pose_ras, insertion_depth_mm: float | None = None) -> None:
        """Set the pose and, when given, the insertion depth."""
        if insertion_depth_mm is not None:
            self.set_insertion_depth(insertion_depth_mm)
        self.set_pose(pose_ras)

    def _update_transforms(self) -> None:
        self._pose_transform.SetMatrix(matrix_to_vtk(self._pose))
        self._needle_transform.Identity()
        self._needle_transform.Translate(0.0, 0.0, self._depth_mm)
        self._needle_transform.Concatenate(matrix_to_vtk(self._pose))

    def _add_box(self, centre, size, color: Color) -> None:
        cube = vtkCubeSource()
        cube.SetCenter(*centre)
        cube.SetXLength(size[0])
        cube.SetYLength(size[1])
        cube.SetZLength(size[2])
        self._parts.append((cube, tuple(float(c) for c in color), False))

    @staticmethod
    def _cylinder_along_z(radius: float, z0: float, z1: float):
        # vtkCylinderSource is along y and centred at the origin: rotate and shift it.
        cylinder = vtkCylinderSource()
        cylinder.SetRadius(radius)
        cylinder.SetHeight(z1 - z0)
        cylinder.SetResolution(24)
        cylinder.SetCenter(0.0, (z0 + z1) / 2.0, 0.0)
        to_z = vtkTransform()
        to_z.RotateX(90.0)
        transformed = vtkTransformFilter()
        transformed.SetTransform(to_z)
        transformed.SetInputConnection(cylinder.GetOutputPort())
        return transformed

    def _make_props(self, slice_view: bool) -> list[vtkProp]:
        props: list[vtkProp] = []
        for source, color, moves_with_needle in self._parts:
            if isinstance(source, vtkLineSource):
                actor = self._line_actor(source.GetOutputPort(), color, 3.0)
            else:
                actor = self._surface_actor(source.GetOutputPort(), color, slice_view)
            actor.SetUserTransform(
                self._needle_transform if moves_with_needle else self._pose_transform
            )
            props.append(actor)
        return props
