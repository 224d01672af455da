"""Offscreen rendering (real OSMesa): reference images, marker pixels, actors, release.

Reference PNGs live in tests/reference_images/; refresh them with
``NAVAPP_UPDATE_REFERENCES=1 .venv/bin/python -m pytest tests/test_scene_rendering.py``
after checking the new pictures by eye. A failing comparison writes the rendered
image and an amplified difference next to the test's tmp_path.
"""

from __future__ import annotations

import gc
import weakref
from pathlib import Path

import numpy as np
import pytest

from navapp.geometry import PlaneGeometry, lps_to_ras, make_rigid, ras_to_lps
from navapp.scene import OffscreenWindow, RenderingUnavailable, Scene, read_png, write_png
from navapp.scene import offscreen as offscreen_module
from navapp.scene.testing import (
    blob_volume,
    compare_to_reference,
    image_difference,
    rotation,
    scene_phantom,
)
from navapp.sequence import Frame

REFERENCES = Path(__file__).parent / "reference_images"
TARGET = np.array([5.0, 5.0, 0.0])
ENTRY = np.array([5.0, -40.0, 25.0])


def is_red(rgb: np.ndarray) -> np.ndarray:
    r, g, b = (rgb[..., c].astype(int) for c in range(3))
    return (r > 200) & (g < 70) & (b < 70)


@pytest.fixture
def released_scene():
    """A Scene whose VTK objects must be released once the test (or this fixture)
    closes it: afterwards no VTK object holds any of them (each reference count is
    our wrapper's alone), and those the scene dropped (windows, volume image, actor
    props) are destroyed when our references go."""
    scene = Scene(view_size=(96, 96), labels=False)
    yield scene
    tracked = scene.vtk_objects()
    scene.close()
    gc.collect()
    held = [
        (type(o).__name__, o.GetReferenceCount()) for o in tracked if o.GetReferenceCount() != 1
    ]
    assert not held, f"VTK objects still referenced after Scene.close(): {held}"
    kept = {id(o) for o in scene.vtk_objects()}  # the views' renderers stay with the views
    dropped = [weakref.ref(o) for o in tracked if id(o) not in kept]
    del tracked
    gc.collect()
    alive = [r() for r in dropped if r() is not None]
    assert not alive, f"VTK objects outlived Scene.close(): {[type(o).__name__ for o in alive]}"


def planned_scene(scene: Scene) -> Scene:
    """The phantom with a plan, a curved needle, a live frame and the robot."""
    scene.set_volume(scene_phantom())
    scene.set_window_level(1000.0, 450.0)
    scene.set_plan(TARGET, ENTRY)
    scene.set_slice_point(TARGET)
    direction = (TARGET - ENTRY) / np.linalg.norm(TARGET - ENTRY)
    scene.needle.update(ENTRY, direction, 40.0, radius_mm=250.0, bend_direction_ras=[0, 0, -1])
    geometry = PlaneGeometry.from_centre(
        ras_to_lps([-15.0, 0.0, 0.0]),
        ras_to_lps([0.0, 1.0, 0.0]),
        ras_to_lps([0.0, 0.0, -1.0]),
        (1.0, 1.0),
        48,
        64,
    )
    rows, cols = np.mgrid[0:48, 0:64]
    pixels = (100 + 80 * np.sin(cols / 4.0) * np.cos(rows / 6.0)).astype(np.float32)
    scene.frame.update(Frame(pixels, geometry))
    guide = np.column_stack([[1.0, 0.0, 0.0], np.cross(direction, [1.0, 0.0, 0.0]), direction])
    scene.robot.set_pose(make_rigid(guide, ENTRY - 15.0 * direction))
    scene.robot.set_insertion_depth(15.0)
    return scene


# ---------------------------------------------------------------- regression
def test_four_views_match_the_reference(released_scene, tmp_path):
    image = planned_scene(released_scene).compose_four_views((256, 256))
    assert image.shape == (256, 256, 3) and image.dtype == np.uint8
    compare_to_reference(
        image, "four_views_phantom", REFERENCES, tolerance=2.0, output_dir=tmp_path
    )


def test_oblique_axial_slice_matches_the_reference(released_scene, tmp_path):
    volume = blob_volume(
        [(-5.0, 12.0, 30.0), (10.0, 20.0, 33.0), (-22.0, 4.0, 28.0)],
        direction=rotation([1.0, 2.0, 0.5], 0.45),
        sigma_mm=3.0,
    )
    released_scene.set_volume(volume)
    released_scene.set_window_level(900.0, 400.0)
    released_scene.set_slice_point([-5.0, 12.0, 30.0])
    image = released_scene.render_to_array("axial", (128, 128))
    compare_to_reference(image, "axial_oblique_blobs", REFERENCES, output_dir=tmp_path)


def test_real_anatomy_from_an_installed_wheel_matches_the_reference(tmp_path):
    """nibabel's anatomical.nii (a real T1 brain, RAS-ordered voxels) through the real
    loader, with the view labels: the picture checked by eye when stored (frontal horns
    at the top of the axial view, the genu of the corpus callosum on the sagittal
    view's left)."""
    nibabel = pytest.importorskip("nibabel")
    from navapp.imaging import load_volume

    path = Path(nibabel.__file__).parent / "tests" / "data" / "anatomical.nii"
    with Scene(view_size=(128, 128)) as scene:
        scene.set_volume(load_volume(path))
        image = scene.compose_four_views()
    compare_to_reference(image, "four_views_anatomical", REFERENCES, output_dir=tmp_path)


def test_compare_to_reference_reports_and_saves_a_difference(tmp_path, monkeypatch):
    monkeypatch.delenv("NAVAPP_UPDATE_REFERENCES", raising=False)
    reference = np.zeros((20, 30, 3), np.uint8)
    write_png(tmp_path / "ref" / "square.png", reference)
    changed = reference.copy()
    changed[5:15, 5:15] = 255
    with pytest.raises(AssertionError, match="square: mean"):
        compare_to_reference(changed, "square", tmp_path / "ref", output_dir=tmp_path / "out")
    assert read_png(tmp_path / "out" / "square.png").shape == (20, 30, 3)
    assert (tmp_path / "out" / "square.diff.png").is_file()
    assert compare_to_reference(reference, "square", tmp_path / "ref").mean_abs_difference == 0
    monkeypatch.setenv("NAVAPP_UPDATE_REFERENCES", "1")
    compare_to_reference(changed, "square", tmp_path / "ref")
    assert (
        image_difference(read_png(tmp_path / "ref" / "square.png"), changed).max_abs_difference == 0
    )


# ---------------------------------------------------------------- pixels
@pytest.mark.parametrize("name", ["axial", "coronal", "sagittal"])
def test_target_marker_is_drawn_where_its_ras_point_projects(released_scene, name):
    scene = released_scene
    scene.set_volume(scene_phantom())
    scene.target.update(TARGET)
    view = scene.slice_view(name)
    # Move the plane's centre away from the target, keeping the target on the plane.
    in_plane = 17.0 * view.axes[:, 0] - 11.0 * view.axes[:, 1]
    view.set_slice_point(TARGET + in_plane)
    image = scene.render_to_array(name)
    x, y = scene.ras_to_display(name, TARGET)
    assert abs(x - 48) > 10 and abs(y - 48) > 5  # really off-centre
    red = is_red(image)
    assert red[round(y), round(x)]
    ys, xs = np.nonzero(red)
    np.testing.assert_allclose([xs.mean(), ys.mean()], [x, y], atol=0.75)
    # The marker's disc is the sphere's section by the plane (2.5 mm radius).
    diameter_px = 2 * scene.target.radius_mm / view.pixel_spacing_mm
    assert abs((xs.max() - xs.min() + 1) - diameter_px) <= 2


def test_marker_off_the_slab_is_not_drawn(released_scene):
    scene = released_scene
    scene.set_volume(scene_phantom())
    scene.target.update(TARGET + np.array([0.0, 0.0, 6.0]))  # 6 mm above the axial plane
    scene.set_slice_point(TARGET)
    assert not is_red(scene.render_to_array("axial")).any()
    assert is_red(scene.render_to_array("coronal")).any()  # it lies on the coronal plane


def test_trajectory_and_needle_pixels(released_scene):
    scene = released_scene
    scene.set_volume(scene_phantom())
    scene.set_plan(TARGET, ENTRY)
    scene.set_slice_point(TARGET)
    image = scene.render_to_array("sagittal")
    # Halfway along the plan the line is yellow.
    x, y = scene.ras_to_display("sagittal", (TARGET + ENTRY) / 2)
    r, g, b = image[round(y), round(x)].astype(int)
    assert r > 200 and g > 170 and b < 80
    # A needle along the plan is drawn over it (cyan), its tip magenta.
    direction = (TARGET - ENTRY) / np.linalg.norm(TARGET - ENTRY)
    scene.needle.update(ENTRY, direction, 30.0)
    image = scene.render_to_array("sagittal")
    x, y = scene.ras_to_display("sagittal", ENTRY + 12.0 * direction)
    r, g, b = image[round(y), round(x)].astype(int)
    assert r < 120 and g > 180 and b > 200
    x, y = scene.ras_to_display("sagittal", scene.needle.tip)
    r, g, b = image[round(y), round(x)].astype(int)
    assert r > 200 and g < 150 and b > 200


def test_window_level_maps_intensities(released_scene):
    scene = released_scene
    scene.set_volume(scene_phantom())  # gel = 300
    scene.set_slice_point([-20.0, -10.0, 0.0])  # inside the gel, off the inclusion
    scene.set_window_level(200.0, 300.0)
    grey = scene.render_to_array("axial")[48, 48]
    assert abs(int(grey[0]) - 128) <= 3 and grey[0] == grey[1] == grey[2]
    scene.set_window_level(200.0, 150.0)
    assert scene.render_to_array("axial")[48, 48][0] == 255
    scene.set_window_level(100.0, 500.0)
    assert scene.render_to_array("axial")[48, 48][0] == 0
    with pytest.raises(ValueError):
        scene.set_window_level(0.0, 10.0)


def test_compose_four_views_layout(released_scene):
    scene = released_scene
    scene.set_volume(scene_phantom())
    scene.target.update(TARGET)
    scene.set_slice_point(TARGET)
    image = scene.compose_four_views((201, 151))
    assert image.shape == (151, 201, 3)
    # Four-Up: axial top-left, sagittal bottom-left; each shows the target at its centre.
    axial = scene.render_to_array("axial", (100, 75))
    np.testing.assert_array_equal(image[:74, :99], axial[:74, :99])
    assert is_red(image[:75, :100]).any() and is_red(image[75:, :100]).any()


# ---------------------------------------------------------------- actors in 3D
def test_live_frame_is_placed_at_its_patient_pose(released_scene):
    scene = released_scene
    geometry = PlaneGeometry.from_dicom_values(
        position=[10.0, -20.0, 35.0],
        orientation=[*rotation([0, 0, 1], 0.3)[:, 0], *rotation([0, 0, 1], 0.3)[:, 2]],
        spacing=[0.8, 1.2],
        rows=30,
        columns=40,
    )
    scene.frame.update(Frame(np.ones((30, 40), np.float32), geometry))
    m = scene.frame.plane_to_ras
    for col, row in ((0, 0), (39, 0), (0, 29), (17, 11)):
        in_plane = np.array([col * 1.2, row * 0.8, 0.0, 1.0])
        expected = lps_to_ras(geometry.pixel_to_patient([col, row])[0])
        np.testing.assert_allclose((m @ in_plane)[:3], expected, atol=1e-9)
    prop = scene.frame.props()[0]
    bounds = np.array(prop.GetBounds()).reshape(3, 2)
    corners = lps_to_ras(
        geometry.pixel_to_patient([[-0.5, -0.5], [39.5, -0.5], [-0.5, 29.5], [39.5, 29.5]])
    )
    np.testing.assert_allclose(bounds[:, 0], corners.min(axis=0), atol=1e-6)
    np.testing.assert_allclose(bounds[:, 1], corners.max(axis=0), atol=1e-6)
    # And it is drawn: the 3D view is no longer only background.
    scene.views["3d"].reset_camera()
    image = scene.render_to_array("3d")
    assert (np.abs(image.astype(int) - image[0, 0].astype(int)).sum(axis=2) > 60).mean() > 0.01


def test_robot_pose_and_insertion_depth(released_scene):
    robot = released_scene.robot
    pose = make_rigid(rotation([1.0, 1.0, 0.0], 0.7), [10.0, 20.0, -30.0])
    robot.set_pose(pose)
    robot.set_insertion_depth(25.0)
    np.testing.assert_allclose(robot.needle_tip_ras, (pose @ [0.0, 0.0, 25.0, 1.0])[:3])
    needle_prop = robot.props()[-1]  # the needle is the last part
    tip_local = np.array([0.0, 0.0, 25.0, 1.0])
    transform = np.array(
        [needle_prop.GetMatrix().GetElement(i, j) for i in range(4) for j in range(4)]
    ).reshape(4, 4)
    np.testing.assert_allclose(transform @ [0.0, 0.0, 0.0, 1.0], pose @ tip_local, atol=1e-9)
    assert robot.visible
    released_scene.views["3d"].reset_camera()
    image = released_scene.render_to_array("3d")
    assert (np.abs(image.astype(int) - image[0, 0].astype(int)).sum(axis=2) > 60).mean() > 0.01
    with pytest.raises(ValueError, match="rigid"):
        robot.set_pose(np.diag([1.0, 1.0, 2.0, 1.0]))
    with pytest.raises(ValueError, match="depth"):
        robot.set_insertion_depth(-1.0)


# ---------------------------------------------------------------- resources
def test_close_releases_windows_and_the_scene_refuses_to_render(released_scene):
    planned_scene(released_scene).compose_four_views((128, 128))
    windows = released_scene.render_windows()
    assert set(windows) == {"axial", "coronal", "sagittal", "3d"}
    vtk_windows = [weakref.ref(w.vtk_window) for w in windows.values()]
    del windows
    released_scene.close()
    gc.collect()
    assert all(w() is None for w in vtk_windows)
    assert released_scene.render_windows() == {}
    with pytest.raises(RuntimeError, match="closed"):
        released_scene.render_to_array("axial")


def test_osmesa_is_found_here_and_missing_osmesa_is_a_clear_error(monkeypatch):
    assert offscreen_module.find_osmesa() is not None  # this machine has libosmesa6
    monkeypatch.setattr(offscreen_module, "find_osmesa", lambda: None)
    with pytest.raises(RenderingUnavailable, match="libosmesa6"):
        OffscreenWindow((32, 32))
    scene = Scene(view_size=(32, 32))
    try:
        with pytest.raises(RenderingUnavailable, match="apt-get install libosmesa6"):
            scene.render_to_array("axial")
    finally:
        scene.close()


def test_clear_volume_leaves_the_actors(released_scene):
    scene = released_scene
    scene.set_volume(scene_phantom())
    scene.target.update(TARGET)
    scene.set_slice_point(TARGET)
    scene.clear_volume()
    assert scene.volume is None
    image = scene.render_to_array("axial")
    red = is_red(image)
    assert red.any()
    assert image[~red].max() < 60  # black background (and the anti-aliased disc edge)


def test_a_view_renders_the_same_in_a_window_it_does_not_own(released_scene):
    """A GUI hosts view.renderers in its own window (e.g. QVTKRenderWindowInteractor's,
    with two layers): the picture is the scene's offscreen one."""
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkCommonCore import vtkUnsignedCharArray
    from vtkmodules.vtkRenderingOpenGL2 import vtkOSOpenGLRenderWindow

    scene = planned_scene(released_scene)
    view = scene.views["sagittal"]
    host = vtkOSOpenGLRenderWindow()
    host.SetOffScreenRendering(1)
    host.SetSize(*view.size)
    host.SetNumberOfLayers(2)
    for renderer in view.renderers:
        host.AddRenderer(renderer)
    host.Render()
    pixels = vtkUnsignedCharArray()
    host.GetPixelData(0, 0, view.size[0] - 1, view.size[1] - 1, 0, pixels, 0)
    hosted = vtk_to_numpy(pixels).reshape(view.size[1], view.size[0], 3)[::-1].copy()
    for renderer in view.renderers:
        host.RemoveRenderer(renderer)
    host.Finalize()
    del host
    offscreen = scene.render_to_array("sagittal")
    assert is_red(hosted).any()  # the target marker is there
    assert image_difference(hosted, offscreen).mean_abs_difference < 0.5


def test_translucent_3d_planes_let_the_background_through(released_scene):
    scene = released_scene
    scene.set_volume(scene_phantom())
    scene.set_window_level(1000.0, 450.0)
    view = scene.views["3d"]
    for name in ("coronal", "sagittal"):
        view.set_plane_visible(name, False)
    view.reset_camera()
    assert view.plane_opacity == 1.0
    opaque = scene.render_to_array("3d").astype(float)
    view.set_plane_opacity(0.3)
    assert view.plane_opacity == pytest.approx(0.3)
    translucent = scene.render_to_array("3d").astype(float)
    background = opaque[0, 0]
    # the axial plane's pixels (not the outline) blend 30 % plane, 70 % background
    grey = (opaque.max(axis=2) - opaque.min(axis=2)) < 20
    plane = grey & (np.abs(opaque - background).sum(axis=2) > 60)
    assert plane.mean() > 0.02
    ratio = np.abs(translucent[plane] - background).sum() / np.abs(opaque[plane] - background).sum()
    assert ratio == pytest.approx(0.3, abs=0.1)
    view.set_plane_opacity(0.0)
    assert view.plane_opacity == pytest.approx(0.05)  # never invisible: hide them instead
    with pytest.raises(ValueError, match="opacity"):
        view.set_plane_opacity(float("nan"))


def is_dim_yellow(rgb) -> bool:
    r, g, b = (int(v) for v in rgb)
    return 90 <= r <= 170 and 70 <= g <= 150 and b < 60


def dim_yellow_near(image: np.ndarray, x: float, y: float) -> bool:
    """A dim yellow pixel within one pixel of display (x, y) (a 1-pixel line)."""
    cx, cy = round(x), round(y)
    return any(is_dim_yellow(image[cy + dy, cx + dx]) for dy in (-1, 0, 1) for dx in (-1, 0, 1))


def test_the_path_off_the_slab_is_drawn_dim_projected_onto_the_plane(released_scene):
    scene = released_scene
    scene.set_volume(scene_phantom())
    scene.set_window_level(1000.0, 450.0)
    scene.set_plan(TARGET, ENTRY)
    middle = (TARGET + ENTRY) / 2
    # The sagittal plane 8 mm to the side of the whole path: only its projection shows.
    for offset in (8.0, -6.0):  # the projection follows the plane when it moves
        scene.set_slice_point(middle + np.array([offset, 0.0, 0.0]))
        image = scene.render_to_array("sagittal")
        x, y = scene.ras_to_display("sagittal", middle)
        assert dim_yellow_near(image, x, y)
        assert not is_red(image).any()  # the target marker stays clipped to the slab
    # On the plane, the path is drawn bright over its projection.
    scene.set_slice_point(middle)
    image = scene.render_to_array("sagittal")
    r, g, b = image[round(y), round(x)].astype(int)
    assert r > 200 and g > 170 and b < 80
    # Projections off: nothing of the path off the slab.
    scene.set_slice_point(middle + np.array([8.0, 0.0, 0.0]))
    scene.set_projections_visible(False)
    image = scene.render_to_array("sagittal")
    assert not dim_yellow_near(image, x, y)
    assert all(not p.GetVisibility() for p in scene.trajectory.projected_props())
    assert len(scene.trajectory.projected_props()) == 3  # one per slice view
