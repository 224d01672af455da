"""navapp.scene: VTK views and actors of the navigation scene, rendered offscreen.

VTK only, no Qt: a GUI hosts each view's ``renderer`` in its own render window.
World coordinates are RAS mm (as 3D Slicer's); volumes and frames arrive in LPS
and are converted once, in :mod:`navapp.scene.vtk_image`.
"""

# The OpenGL2 module registers the implementations of VTK's abstract rendering
# classes (mappers, props); FreeType renders text. Both must load before any
# mapper is created, or the mappers draw nothing.
import vtkmodules.vtkRenderingFreeType
import vtkmodules.vtkRenderingOpenGL2  # noqa: F401

from navapp.scene.actors import (
    FrameActor,
    NeedleActor,
    PointMarker,
    RobotModel,
    SceneActor,
    TrajectoryLine,
)
from navapp.scene.offscreen import OffscreenWindow, RenderingUnavailable, require_osmesa
from navapp.scene.png import read_png, write_png
from navapp.scene.scene import FOUR_UP_LAYOUT, SLICE_VIEW_NAMES, VIEW_NAMES, Scene
from navapp.scene.shapes import needle_curve
from navapp.scene.views import SLICE_ORIENTATIONS, SliceOrientation, SliceView, View3D, WindowLevel

__all__ = [
    "FOUR_UP_LAYOUT",
    "SLICE_ORIENTATIONS",
    "SLICE_VIEW_NAMES",
    "VIEW_NAMES",
    "FrameActor",
    "NeedleActor",
    "OffscreenWindow",
    "PointMarker",
    "RenderingUnavailable",
    "RobotModel",
    "Scene",
    "SceneActor",
    "SliceOrientation",
    "SliceView",
    "TrajectoryLine",
    "View3D",
    "WindowLevel",
    "needle_curve",
    "read_png",
    "require_osmesa",
    "write_png",
]
