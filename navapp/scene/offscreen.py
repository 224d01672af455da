"""Offscreen rendering with OSMesa: a render window of a given size, read back to numpy.

VTK's ``vtkOSOpenGLRenderWindow`` prints "libOSMesa not found" and then crashes
the process when the library is missing, so :func:`require_osmesa` looks for it
first and raises :class:`RenderingUnavailable` naming the Debian package.

An :class:`OffscreenWindow` hosts one view's renderers at a time; they belong
to the view (see :mod:`navapp.scene.views`), so the same renderer
can later be hosted by a Qt ``QVTKRenderWindowInteractor`` instead.
"""

from __future__ import annotations

import ctypes.util
import glob
import os

import numpy as np
from vtkmodules.util.numpy_support import vtk_to_numpy
from vtkmodules.vtkCommonCore import vtkUnsignedCharArray
from vtkmodules.vtkRenderingCore import vtkRenderer

from navapp.errors import NavappError

__all__ = ["OffscreenWindow", "RenderingUnavailable", "find_osmesa", "require_osmesa"]

_LIBRARY_DIRS = (
    "/usr/lib/x86_64-linux-gnu",
    "/usr/lib/aarch64-linux-gnu",
    "/usr/lib64",
    "/usr/lib",
    "/usr/local/lib",
)


class RenderingUnavailable(NavappError, RuntimeError):
    """Offscreen rendering cannot work on this machine (libOSMesa is missing)."""


def find_osmesa() -> str | None:
    """Name or path of the OSMesa shared library, or None when it is not installed."""
    found = ctypes.util.find_library("OSMesa")
    if found:
        return found
    for directory in _LIBRARY_DIRS:
        matches = sorted(glob.glob(os.path.join(directory, "libOSMesa.so*")))
        if matches:
            return matches[0]
    return None


def require_osmesa() -> str:
    """Return the OSMesa library name; raise :class:`RenderingUnavailable` when missing."""
    found = find_osmesa()
    if found is None:
        raise RenderingUnavailable(
            "offscreen rendering needs the OSMesa library (libOSMesa.so), which is not "
            "installed; on Debian/Ubuntu install it with: apt-get install libosmesa6"
        )
    return found


class OffscreenWindow:
    """A ``vtkOSOpenGLRenderWindow`` of ``size`` = (width, height) pixels.

    :meth:`render` draws one view's renderers (layers) filling the window and returns the image as an
    (height, width, 3) uint8 array, row 0 at the top (like a PNG or a Qt image).
    """

    def __init__(self, size: tuple[int, int] = (512, 512)) -> None:
        require_osmesa()
        from vtkmodules.vtkRenderingOpenGL2 import vtkOSOpenGLRenderWindow

        self._window = vtkOSOpenGLRenderWindow()
        self._window.SetOffScreenRendering(1)
        self._window.SetMultiSamples(0)
        self._window.SetAlphaBitPlanes(0)
        self._renderers: tuple[vtkRenderer, ...] = ()
        self._pixels = vtkUnsignedCharArray()
        self.set_size(size)

    @property
    def vtk_window(self):
        """The underlying ``vtkOSOpenGLRenderWindow`` (for tests and advanced use)."""
        return self._window

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        w, h = self._window.GetSize()
        return int(w), int(h)

    def set_size(self, size: tuple[int, int]) -> None:
        """Resize to (width, height) pixels (each at least 1)."""
        width, height = (int(v) for v in size)
        if width < 1 or height < 1:
            raise ValueError(f"window size must be positive, got {size!r}")
        if (width, height) != tuple(self._window.GetSize()):
            self._window.SetSize(width, height)

    def host(self, renderers) -> None:
        """Make ``renderers`` (one ``vtkRenderer`` or a sequence, bottom layer first)
        the ones drawn by this window, each over the full window."""
        if isinstance(renderers, vtkRenderer):
            renderers = (renderers,)
        renderers = tuple(renderers)
        if renderers == self._renderers:
            return
        for renderer in self._renderers:
            self._window.RemoveRenderer(renderer)
        self._window.SetNumberOfLayers(max(1, *(r.GetLayer() + 1 for r in renderers)))
        for renderer in renderers:
            renderer.SetViewport(0.0, 0.0, 1.0, 1.0)
            self._window.AddRenderer(renderer)
        self._renderers = renderers

    def render(self, renderers=None) -> np.ndarray:
        """Render (``renderers`` if given, else the hosted ones); (H, W, 3) uint8."""
        if renderers is not None:
            self.host(renderers)
        if not self._renderers:
            raise RuntimeError("OffscreenWindow.render: no renderer hosted")
        self._window.Render()
        width, height = self.size
        self._window.GetPixelData(0, 0, width - 1, height - 1, 0, self._pixels, 0)
        flat = vtk_to_numpy(self._pixels)
        image = flat.reshape(height, width, 3)[::-1]
        return np.ascontiguousarray(image)

    def close(self) -> None:
        """Release the OpenGL context and the hosted renderer. Safe to call twice."""
        if self._window is None:
            return
        for renderer in self._renderers:
            self._window.RemoveRenderer(renderer)
        self._renderers = ()
        self._window.Finalize()
        self._window = None

    def __enter__(self) -> OffscreenWindow:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
