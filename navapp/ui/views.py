"""Qt hosts for the scene's views: one ``QVTKRenderWindowInteractor`` per view.

The scene (:mod:`navapp.scene`) owns each view's renderers (layers); a
:class:`ViewPane` only hosts it, keeps the view's pixel size equal to the render
window's, turns mouse input into view events, and renders on request (renders
are coalesced: many requests in one event-loop turn give one render).

Under the ``offscreen`` Qt platform the render window is a
``vtkOSOpenGLRenderWindow`` (headless.md section C: the default picks EGL and
renders black there); on a real display (X11, Xvfb) VTK's default window.

Slice views take no VTK camera interaction (the scene places their cameras):
left click emits :attr:`ViewPane.clicked`, the wheel steps the slice, mouse
motion emits :attr:`ViewPane.hovered`. The 3D view keeps VTK's trackball camera.
"""

from __future__ import annotations

import numpy as np
from PySide6.QtCore import QPoint, Qt, QTimer, Signal
from PySide6.QtGui import QGuiApplication, QImage
from PySide6.QtWidgets import QFrame, QLabel, QVBoxLayout, QWidget
from vtkmodules.qt.QVTKRenderWindowInteractor import QVTKRenderWindowInteractor
from vtkmodules.util.numpy_support import vtk_to_numpy
from vtkmodules.vtkInteractionStyle import (
    vtkInteractorStyleTrackballCamera,
    vtkInteractorStyleUser,
)
from vtkmodules.vtkRenderingCore import vtkWindowToImageFilter

__all__ = ["ViewPane", "offscreen_platform"]


def offscreen_platform() -> bool:
    """True when Qt runs on the ``offscreen`` platform (no display)."""
    return QGuiApplication.platformName() == "offscreen"


def _new_render_window():
    if offscreen_platform():
        from vtkmodules.vtkRenderingOpenGL2 import vtkOSOpenGLRenderWindow

        from navapp.scene import require_osmesa

        require_osmesa()
        window = vtkOSOpenGLRenderWindow()
        window.SetOffScreenRendering(1)
        window.SetMultiSamples(0)
        window.SetAlphaBitPlanes(0)
        return window
    from vtkmodules.vtkRenderingCore import vtkRenderWindow

    return vtkRenderWindow()


class _Interactor(QVTKRenderWindowInteractor):
    """The VTK widget; slice views keep their mouse and keys away from VTK."""

    def __init__(self, pane: ViewPane, render_window) -> None:
        super().__init__(pane, rw=render_window)
        self._pane = pane
        self.setMouseTracking(True)
        self.setFocusPolicy(Qt.FocusPolicy.ClickFocus)

    def _display_xy(self, pos) -> tuple[float, float]:
        ratio = self.devicePixelRatioF()
        return float(pos.x()) * ratio, float(pos.y()) * ratio

    def mousePressEvent(self, event) -> None:
        if self._pane.is_slice and event.button() == Qt.MouseButton.LeftButton:
            self._pane.clicked.emit(self._pane.name, *self._display_xy(event.position()))
            event.accept()
            return
        if self._pane.is_slice:
            event.accept()
            return
        super().mousePressEvent(event)

    def mouseReleaseEvent(self, event) -> None:
        if self._pane.is_slice:
            event.accept()
            return
        super().mouseReleaseEvent(event)

    def mouseMoveEvent(self, event) -> None:
        if self._pane.is_slice:
            self._pane.hovered.emit(self._pane.name, *self._display_xy(event.position()))
            event.accept()
            return
        super().mouseMoveEvent(event)
        self._pane.request_render()

    def wheelEvent(self, event) -> None:
        if self._pane.is_slice:
            steps = event.angleDelta().y() / 120.0
            if steps:
                self._pane.scrolled.emit(self._pane.name, float(steps))
            event.accept()
            return
        super().wheelEvent(event)
        self._pane.request_render()

    def leaveEvent(self, event) -> None:
        self._pane.left.emit(self._pane.name)
        super().leaveEvent(event)

    # Keys go to the window's shortcuts (T, E, EMERGENCY), never to VTK's default
    # key bindings (where "e" and "q" end the interactor).
    def keyPressEvent(self, event) -> None:
        event.ignore()

    def keyReleaseEvent(self, event) -> None:
        event.ignore()

    def resizeEvent(self, event) -> None:
        super().resizeEvent(event)
        self._pane.sync_size()


class ViewPane(QFrame):
    """One view of the scene in a frame with a title strip.

    Signals carry the view name and display coordinates (x column, y row from
    the top, in render-window pixels, as :meth:`navapp.scene.SliceView.display_to_ras`
    expects).
    """

    clicked = Signal(str, float, float)
    hovered = Signal(str, float, float)
    scrolled = Signal(str, float)
    left = Signal(str)

    def __init__(self, name: str, view, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.name = name
        self.view = view
        self.is_slice = name != "3d"
        self.setFrameShape(QFrame.Shape.StyledPanel)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(1, 1, 1, 1)
        layout.setSpacing(0)
        colours = {"axial": "#c0392b", "coronal": "#27ae60", "sagittal": "#d4ac0d", "3d": "#2e5e9e"}
        self.title = QLabel(f"  {name.upper() if name == '3d' else name.capitalize()}")
        self.title.setStyleSheet(
            f"background:{colours.get(name, '#444')}; color:white; font-weight:bold; padding:1px;"
        )
        layout.addWidget(self.title)
        self.render_window = _new_render_window()
        self.interactor = _Interactor(self, self.render_window)
        layout.addWidget(self.interactor, 1)
        self._renderers = tuple(view.renderers)
        self.render_window.SetNumberOfLayers(max(r.GetLayer() for r in self._renderers) + 1)
        for renderer in self._renderers:
            self.render_window.AddRenderer(renderer)
        iren = self.render_window.GetInteractor()
        self._style = (
            vtkInteractorStyleUser() if self.is_slice else vtkInteractorStyleTrackballCamera()
        )
        iren.SetInteractorStyle(self._style)
        self._render_timer = QTimer(self)
        self._render_timer.setSingleShot(True)
        self._render_timer.setInterval(0)
        self._render_timer.timeout.connect(self.render_now)
        self._initialized = False
        self._closed = False

    # ------------------------------------------------------------ rendering
    def initialize(self) -> None:
        if not self._initialized and not self._closed:
            self.interactor.Initialize()
            self._initialized = True
            self.sync_size()

    def sync_size(self) -> None:
        """Make the scene view's pixel grid match the render window."""
        if self._closed:
            return
        ratio = self.interactor.devicePixelRatioF()
        width = max(1, round(self.interactor.width() * ratio))
        height = max(1, round(self.interactor.height() * ratio))
        if self.render_window.GetSize() != (width, height):
            self.render_window.SetSize(width, height)
        self.view.set_size((width, height))
        self.request_render()

    def request_render(self) -> None:
        if not self._closed:
            self._render_timer.start()

    def render_now(self) -> None:
        if self._closed or not self.isVisible():
            return
        self.initialize()
        self.render_window.Render()

    def display_point(self, x: float, y: float) -> QPoint:
        """Widget position (logical pixels) of display pixel (x, y): for tests and tooltips."""
        ratio = self.interactor.devicePixelRatioF()
        return QPoint(round(x / ratio), round(y / ratio))

    def to_array(self) -> np.ndarray:
        """The view as rendered now: (H, W, 3) uint8, row 0 at the top."""
        self.render_now()
        grab = vtkWindowToImageFilter()
        grab.SetInput(self.render_window)
        grab.ReadFrontBufferOff()
        grab.SetInputBufferTypeToRGB()
        grab.Update()
        image = grab.GetOutput()
        width, height, _ = image.GetDimensions()
        pixels = vtk_to_numpy(image.GetPointData().GetScalars()).reshape(height, width, -1)[
            :, :, :3
        ]
        return np.ascontiguousarray(pixels[::-1])

    def to_qimage(self) -> QImage:
        array = self.to_array()
        height, width, _ = array.shape
        return QImage(array.data, width, height, 3 * width, QImage.Format.Format_RGB888).copy()

    def close_view(self) -> None:
        """Stop rendering and release the render window (before the widget goes)."""
        if self._closed:
            return
        self._render_timer.stop()
        self._closed = True
        for renderer in self._renderers:
            self.render_window.RemoveRenderer(renderer)
        self.interactor.Finalize()
