"""The scene: four views of one volume and the navigation actors, rendered offscreen.

>>> scene = Scene(view_size=(256, 256))              # doctest: +SKIP
>>> scene.set_volume(volume)                          # any Volume (voxels + ijk_to_lps)
>>> scene.set_slice_point([10.0, -5.0, 20.0])         # RAS mm
>>> scene.target.update([10.0, -5.0, 20.0])
>>> rgb = scene.render_to_array("axial")              # (256, 256, 3) uint8
>>> scene.save_png("shot.png")                        # the four views tiled
>>> scene.close()

The scene owns the renderers (``scene.views[name].renderers``) and, for
offscreen rendering, one :class:`OffscreenWindow` per view created on first
use. A GUI hosts ``scene.views[name].renderers`` in its own render windows instead
and never calls the offscreen methods.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from vtkmodules.vtkRenderingCore import vtkTextActor

from navapp.geometry import GeometryError
from navapp.scene.actors import (
    FrameActor,
    NeedleActor,
    PointMarker,
    RobotModel,
    SceneActor,
    TrajectoryLine,
)
from navapp.scene.offscreen import OffscreenWindow
from navapp.scene.png import write_png
from navapp.scene.views import SLICE_ORIENTATIONS, SliceView, View3D, WindowLevel
from navapp.scene.vtk_image import volume_geometry_ras, volume_to_vtk_image

__all__ = ["FOUR_UP_LAYOUT", "SLICE_VIEW_NAMES", "VIEW_NAMES", "Scene"]

SLICE_VIEW_NAMES = ("axial", "coronal", "sagittal")
VIEW_NAMES = (*SLICE_VIEW_NAMES, "3d")

#: 3D Slicer's "Four-Up" layout: rows of views, top row first.
FOUR_UP_LAYOUT = (("axial", "3d"), ("sagittal", "coronal"))

_LABEL_COLORS = {
    "axial": (0.95, 0.4, 0.4),
    "coronal": (0.45, 0.85, 0.45),
    "sagittal": (0.95, 0.85, 0.35),
    "3d": (0.6, 0.7, 0.95),
}
_OFFSET_AXIS = {"axial": ("S", "I", 2), "coronal": ("A", "P", 1), "sagittal": ("R", "L", 0)}


class Scene:
    """Axial, coronal, sagittal and 3D views of a volume with navigation actors.

    Args:
        view_size: (width, height) in pixels of each view when rendered offscreen.

    Attributes:
        views: "axial", "coronal", "sagittal" (:class:`SliceView`) and "3d"
            (:class:`View3D`), each owning its ``renderer``.
        target, entry: :class:`PointMarker` (red, green).
        trajectory: :class:`TrajectoryLine` from entry to target.
        needle: :class:`NeedleActor` (straight or arc, with its tip).
        frame: :class:`FrameActor`, the live 2D image at its pose (3D view).
        robot: :class:`RobotModel` (3D view).
    """

    def __init__(self, view_size: tuple[int, int] = (512, 512), labels: bool = True) -> None:
        self.views: dict[str, SliceView | View3D] = {
            name: SliceView(name, size=view_size) for name in SLICE_ORIENTATIONS
        }
        self.views["3d"] = View3D(size=view_size)
        self._view_size = (int(view_size[0]), int(view_size[1]))
        self._windows: dict[str, OffscreenWindow] = {}
        self._actors: list[SceneActor] = []
        self._labels: dict[str, vtkTextActor] = {}
        self._volume = None
        self._image = None
        self._window_level: WindowLevel | None = None
        self._point = np.zeros(3)
        self._closed = False

        self.target = PointMarker(color=(1.0, 0.15, 0.15), radius_mm=2.5)
        self.entry = PointMarker(color=(0.15, 1.0, 0.15), radius_mm=2.5)
        self.trajectory = TrajectoryLine()
        self.needle = NeedleActor()
        self.frame = FrameActor()
        self.robot = RobotModel()
        for actor in (
            self.trajectory,
            self.needle,
            self.target,
            self.entry,
            self.frame,
            self.robot,
        ):
            self.add_actor(actor)
        if labels:
            for name, view in self.views.items():
                self._labels[name] = self._make_label(view.renderer, _LABEL_COLORS[name])
            self._update_labels()

    # ------------------------------------------------------------ content
    @property
    def volume(self):
        """The volume shown, or None."""
        return self._volume

    @property
    def slice_point(self) -> np.ndarray:
        """(3,) RAS point all three slices pass through."""
        return self._point.copy()

    @property
    def window_level(self) -> WindowLevel | None:
        return self._window_level

    def slice_view(self, name: str) -> SliceView:
        """The slice view ``name`` ("axial", "coronal" or "sagittal")."""
        view = self._view(name)
        if not isinstance(view, SliceView):
            raise ValueError(f"{name!r} is not a slice view (choose from {SLICE_VIEW_NAMES})")
        return view

    def add_actor(self, actor: SceneActor) -> SceneActor:
        """Show ``actor`` in the 3D view and, if it draws there, in the slice views."""
        self._check_open()
        for name, view in self.views.items():
            if name == "3d":
                actor.attach(view.renderer, slice_view=False)
            elif actor.in_slice_views:
                layer = view.overlay if actor.slice_overlay else view.renderer
                actor.attach(
                    layer,
                    slice_view=True,
                    projection=view.projection,
                    projection_renderer=view.renderer,
                )
        self._actors.append(actor)
        return actor

    def set_volume(self, volume, reset_view: bool = True) -> None:
        """Show ``volume`` (an object with ``voxels`` (k, j, i) and ``ijk_to_lps`` 4x4).

        With ``reset_view`` the slice point moves to the volume centre, the slice
        views zoom to fit it and the window/level is set from its intensities.
        """
        self._check_open()
        geometry = volume_geometry_ras(volume)
        image = volume_to_vtk_image(volume)
        self._volume = volume
        self._image = image
        for view in self.views.values():
            view.set_volume_image(image, geometry)
        if reset_view or self._window_level is None:
            wl = WindowLevel.from_voxels(np.asarray(volume.voxels))
            self.set_window_level(wl.window, wl.level)
        if reset_view:
            self.set_slice_point(geometry.centre_ras())
            for name in SLICE_VIEW_NAMES:
                self.views[name].fit_to_volume()
        else:
            self.set_slice_point(self._point)

    def clear_volume(self) -> None:
        """Stop showing the volume (the actors stay)."""
        self._check_open()
        for view in self.views.values():
            view.clear_volume()
        self._volume = None
        self._image = None

    def set_slice_point(self, ras, recentre: bool = True) -> None:
        """Move the three slices through ``ras`` (3,) mm; with ``recentre`` (default)
        centre the slice views on it, else keep their in-plane position."""
        p = np.asarray(ras, dtype=np.float64).reshape(-1)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise GeometryError(f"slice point must be 3 finite RAS numbers, got {ras!r}")
        self._point = p.copy()
        for name, view in self.views.items():
            if name == "3d":
                view.set_slice_point(p)
            else:
                view.set_slice_point(p, recentre=recentre)
        self._update_labels()

    def set_window_level(self, window: float, level: float) -> None:
        """Display window (width > 0) and level in intensity units, for all views."""
        window, level = float(window), float(level)
        if not (window > 0 and np.isfinite(window) and np.isfinite(level)):
            raise ValueError(f"window must be > 0 and level finite, got {window}, {level}")
        self._window_level = WindowLevel(window, level)
        for view in self.views.values():
            prop = view.image_property
            prop.SetColorWindow(window)
            prop.SetColorLevel(level)

    def set_projections_visible(self, visible: bool) -> None:
        """Show or hide, in the slice views, the dim copies of the planned path and the
        needles projected onto each plane (the parts outside the slab included)."""
        for actor in self._actors:
            actor.set_projection_visible(visible)

    def set_plan(self, target_ras=None, entry_ras=None) -> None:
        """Show the target and entry markers and, with both, the trajectory line."""
        if target_ras is not None:
            self.target.update(target_ras)
        if entry_ras is not None:
            self.entry.update(entry_ras)
        if target_ras is not None and entry_ras is not None:
            self.trajectory.update(entry_ras, target_ras)

    # ------------------------------------------------------------ coordinates
    def display_to_ras(self, view: str, x: float, y: float) -> np.ndarray:
        """RAS (3,) under pixel (x column, y row from the top) of a slice view."""
        return self.slice_view(view).display_to_ras(x, y)

    def ras_to_display(self, view: str, ras) -> np.ndarray:
        """Pixel (x, y) (2,) where ``ras`` projects in a slice view (see
        :meth:`SliceView.ras_to_display` for the distance off the plane)."""
        return self.slice_view(view).ras_to_display(ras)[0]

    # ------------------------------------------------------------ rendering
    def set_view_size(self, size: tuple[int, int]) -> None:
        """Size (width, height) of every view for offscreen rendering."""
        for name in VIEW_NAMES:
            self._resize_view(name, size)
        self._view_size = (int(size[0]), int(size[1]))

    def render_to_array(self, view: str, size: tuple[int, int] | None = None) -> np.ndarray:
        """Render one view offscreen; (H, W, 3) uint8, row 0 at the top."""
        self._check_open()
        v = self._view(view)
        if size is not None:
            self._resize_view(view, size)
        window = self._windows.get(view)
        if window is None:
            window = OffscreenWindow(v.size)
            self._windows[view] = window
        window.set_size(v.size)
        return window.render(v.renderers)

    def compose_four_views(self, size: tuple[int, int] | None = None) -> np.ndarray:
        """The four views tiled as in Slicer's Four-Up layout (axial | 3D over
        sagittal | coronal); ``size`` is the whole image (W, H), default twice the view size."""
        if size is None:
            size = (2 * self._view_size[0], 2 * self._view_size[1])
        width, height = (int(v) for v in size)
        if width < 2 or height < 2:
            raise ValueError(f"image size must be at least 2x2, got {size!r}")
        widths = (width // 2, width - width // 2)
        heights = (height // 2, height - height // 2)
        rows = []
        for r, names in enumerate(FOUR_UP_LAYOUT):
            tiles = [
                self.render_to_array(name, (widths[c], heights[r])) for c, name in enumerate(names)
            ]
            rows.append(np.concatenate(tiles, axis=1))
        image = np.concatenate(rows, axis=0)
        # Thin separators between the tiles, as in a viewer's layout.
        image[heights[0] - 1 : heights[0] + 1, :] = 90
        image[:, widths[0] - 1 : widths[0] + 1] = 90
        return image

    def save_png(self, path, view: str | None = None, size: tuple[int, int] | None = None) -> Path:
        """Write one view (``view``) or the four-up composition (None) as a PNG."""
        image = self.compose_four_views(size) if view is None else self.render_to_array(view, size)
        return write_png(path, image)

    def render_windows(self) -> dict[str, OffscreenWindow]:
        """The offscreen windows created so far, by view (for tests)."""
        return dict(self._windows)

    def vtk_objects(self) -> list:
        """The VTK objects this scene holds: render windows, renderers, the volume
        image, the props of every actor (for leak checks: after :meth:`close` only
        the caller's references remain)."""
        objects = [w.vtk_window for w in self._windows.values()]
        for view in self.views.values():
            objects.extend(view.renderers)
        if self._image is not None:
            objects.append(self._image)
        for actor in self._actors:
            objects.extend(actor.props())
        return objects

    # ------------------------------------------------------------ life cycle
    def close(self) -> None:
        """Release windows, props and pipelines. The scene cannot render afterwards."""
        if self._closed:
            return
        for window in self._windows.values():
            window.close()
        self._windows.clear()
        for actor in self._actors:
            actor.detach_all()
        self._actors.clear()
        for view in self.views.values():
            view.close()
        self._labels.clear()
        self._image = None
        self._volume = None
        self._closed = True

    def __enter__(self) -> Scene:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------ internals
    def _view(self, name: str):
        try:
            return self.views[name]
        except KeyError:
            raise ValueError(f"unknown view {name!r}; choose from {VIEW_NAMES}") from None

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("the scene is closed")

    def _resize_view(self, name: str, size) -> None:
        view = self._view(name)
        view.set_size((int(size[0]), int(size[1])))
        label = self._labels.get(name)
        if label is not None:
            label.GetTextProperty().SetFontSize(self._label_font_size(view.size[1]))

    @staticmethod
    def _label_font_size(view_height: int) -> int:
        return int(max(9, min(16, round(view_height / 28))))

    def _make_label(self, renderer, color) -> vtkTextActor:
        label = vtkTextActor()
        prop = label.GetTextProperty()
        prop.SetColor(*color)
        prop.SetFontSize(self._label_font_size(self._view_size[1]))
        prop.SetFontFamilyToArial()
        prop.BoldOn()
        label.SetPosition(6, 6)
        renderer.AddViewProp(label)
        return label

    def _update_labels(self) -> None:
        for name, label in self._labels.items():
            text = "3D" if name == "3d" else name.capitalize()
            if name in _OFFSET_AXIS:
                positive, negative, axis = _OFFSET_AXIS[name]
                value = float(self._point[axis])
                text += f"  {positive if value >= 0 else negative} {abs(value):.1f} mm"
            label.SetInput(text)
