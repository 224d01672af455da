"""Scene geometry: volumes placed in RAS, reslices through RAS points, view orientation.

Synthetic volumes carry Gaussian blobs at known patient positions (computed in
numpy from the volume's own affine, independently of VTK); the rendered views
must show them where patient geometry says.
"""

from __future__ import annotations

import numpy as np
import pytest

from navapp.geometry import GeometryError, lps_to_ras
from navapp.scene import Scene, SliceView, needle_curve
from navapp.scene.testing import blob_volume, rotation
from navapp.scene.vtk_image import volume_geometry_ras, volume_to_vtk_image

OBLIQUE = rotation([1.0, 2.0, 0.5], 0.45)


def bright_centroid(image: np.ndarray) -> np.ndarray:
    """(x, y) centroid of the pixels above 60 % of the brightest one."""
    grey = image.astype(np.float64).sum(axis=2)
    ys, xs = np.nonzero(grey >= 0.6 * grey.max())
    return np.array([xs.mean(), ys.mean()])


@pytest.fixture
def scene():
    s = Scene(view_size=(121, 121), labels=False)
    yield s
    s.close()


def test_volume_geometry_in_ras_matches_the_volume_affine():
    volume = blob_volume([], direction=OBLIQUE)
    geometry = volume_geometry_ras(volume)
    np.testing.assert_allclose(geometry.ijk_to_ras, volume.ijk_to_ras, atol=1e-12)
    np.testing.assert_allclose(geometry.spacing, volume.spacing)
    np.testing.assert_allclose(geometry.centre_ras(), lps_to_ras(volume.center_lps))


@pytest.mark.parametrize("direction", [None, OBLIQUE, np.diag([-1.0, -1.0, 1.0])])
def test_vtk_image_places_each_voxel_at_its_patient_position(direction):
    volume = blob_volume([], shape=(5, 6, 7), direction=direction)
    image = volume_to_vtk_image(volume)
    for ijk in ([0, 0, 0], [6, 5, 4], [3, 1, 2]):
        physical = [0.0, 0.0, 0.0]
        image.TransformIndexToPhysicalPoint(ijk, physical)
        expected = lps_to_ras(volume.voxel_to_lps(ijk)[0])
        np.testing.assert_allclose(physical, expected, atol=1e-9)
    # (k, j, i) array order: VTK's x index is the column.
    k, j, i = 4, 5, 6
    assert image.GetScalarComponentAsDouble(i, j, k, 0) == volume.voxels[k, j, i]


@pytest.mark.parametrize("direction", [None, OBLIQUE], ids=["axis-aligned", "oblique"])
def test_reslice_through_a_ras_point_shows_it_at_the_view_centre(scene, direction):
    blob_ras = np.array([-8.0, 14.0, 33.0])  # RAS, off the volume centre
    volume = blob_volume([blob_ras], direction=direction)
    scene.set_volume(volume)
    scene.set_window_level(1000.0, 500.0)
    scene.set_slice_point(blob_ras)
    for name in ("axial", "coronal", "sagittal"):
        image = scene.render_to_array(name)
        assert image.shape == (121, 121, 3)
        grey = image.astype(int).sum(axis=2)
        brightest = np.unravel_index(np.argmax(grey), grey.shape)
        assert abs(brightest[0] - 60) <= 1 and abs(brightest[1] - 60) <= 1, (name, brightest)
        np.testing.assert_allclose(bright_centroid(image), [60.0, 60.0], atol=0.6)
        # Elsewhere the slice is the dim background: the blob is really only there.
        assert grey[5, 5] < 0.05 * grey.max()


def test_reslice_output_samples_patient_space_not_voxel_indices(scene):
    blob_ras = np.array([3.0, -20.0, 25.0])
    volume = blob_volume([blob_ras], direction=OBLIQUE)
    scene.set_volume(volume)
    view = scene.slice_view("axial")
    view.set_slice_point(blob_ras)
    view.reslice.Update()
    out = view.reslice.GetOutput()
    from vtkmodules.util.numpy_support import vtk_to_numpy

    values = vtk_to_numpy(out.GetPointData().GetScalars()).reshape(121, 121)
    row, col = np.unravel_index(np.argmax(values), values.shape)
    # Output rows run upwards (plane v), columns rightwards (plane u); centre (60, 60).
    assert (abs(row - 60), abs(col - 60)) <= (1, 1)
    assert values.max() > 800  # the Gaussian peak (1000 + 10) sampled near its centre


@pytest.mark.parametrize(
    ("name", "offset_ras", "where"),
    [
        ("axial", (30, 0, 0), "left"),  # patient right on the screen's left
        ("axial", (0, 30, 0), "top"),  # anterior at the top
        ("coronal", (30, 0, 0), "left"),
        ("coronal", (0, 0, 20), "top"),  # superior at the top
        ("sagittal", (0, 30, 0), "left"),  # anterior on the left
        ("sagittal", (0, 0, 20), "top"),
    ],
)
def test_views_are_oriented_like_3d_slicer(scene, name, offset_ras, where):
    centre = np.array([-5.0, 12.0, 30.0])  # RAS of the volume centre (LPS 5, -12, 30)
    blob = centre + np.asarray(offset_ras, dtype=float)
    scene.set_volume(blob_volume([blob], sigma_mm=2.5))
    scene.set_window_level(1000.0, 500.0)
    scene.set_slice_point(centre)
    x, y = bright_centroid(scene.render_to_array(name))
    if where == "left":
        assert x < 45 and abs(y - 60) < 2
    else:
        assert y < 45 and abs(x - 60) < 2


def test_voxel_order_does_not_change_the_picture(scene):
    """The same anatomy stored LPS-ordered and RAS-ordered (as NIfTI often is) looks the same."""
    blobs = [(-5.0, 12.0, 30.0), (10.0, 20.0, 35.0), (-20.0, 0.0, 22.0)]
    images = []
    for direction in (np.eye(3), np.diag([-1.0, -1.0, 1.0]), OBLIQUE):
        scene.set_volume(blob_volume(blobs, direction=direction, spacing=(1.0, 1.0, 1.0)))
        scene.set_window_level(1000.0, 500.0)
        scene.set_slice_point(blobs[1])
        images.append([scene.render_to_array(n).astype(int) for n in ("axial", "coronal")])
    for other in images[1:]:
        for a, b in zip(images[0], other, strict=True):
            assert np.abs(a - b).mean() < 3.0


def test_display_and_ras_round_trip():
    view = SliceView("sagittal", size=(200, 100))
    view.set_field_of_view(50.0)
    view.set_slice_point([4.0, 5.0, 6.0])
    np.testing.assert_allclose(view.display_to_ras(99.5, 49.5), [4.0, 5.0, 6.0])
    # One pixel right in a sagittal view is one pixel spacing towards posterior.
    step = view.display_to_ras(100.5, 49.5) - view.display_to_ras(99.5, 49.5)
    np.testing.assert_allclose(step, [0.0, -0.5, 0.0])
    ras = np.array([4.0, -3.0, 15.0])
    xy, distance = view.ras_to_display(ras)
    assert distance == pytest.approx(0.0)
    np.testing.assert_allclose(view.display_to_ras(*xy), ras)
    _xy, off = view.ras_to_display([7.0, 5.0, 6.0])  # 3 mm to the right of the plane
    assert off == pytest.approx(-3.0)  # the sagittal viewer looks from the patient's left


def test_scene_display_to_ras_places_a_click_on_the_plane(scene):
    scene.set_volume(blob_volume([]))
    scene.set_slice_point([-5.0, 12.0, 30.0])
    clicked = scene.display_to_ras("coronal", 10.0, 100.0)
    assert clicked[1] == pytest.approx(12.0)  # on the coronal plane A = 12
    np.testing.assert_allclose(scene.ras_to_display("coronal", clicked), [10.0, 100.0])
    with pytest.raises(ValueError, match="not a slice view"):
        scene.display_to_ras("3d", 1, 1)


def test_straight_and_curved_needles():
    straight = needle_curve([0, 0, 0], [0, 0, 2], 50.0)
    np.testing.assert_allclose(straight[-1], [0, 0, 50])
    radius = 100.0
    arc = needle_curve([0, 0, 0], [0, 0, 1], 60.0, radius_mm=radius, bend_direction=[1, 0, 1])
    centre = np.array([radius, 0.0, 0.0])  # bends towards +x
    np.testing.assert_allclose(np.linalg.norm(arc - centre, axis=1), radius, rtol=1e-12)
    length = np.sum(np.linalg.norm(np.diff(arc, axis=0), axis=1))
    assert length == pytest.approx(60.0, rel=1e-3)
    assert arc[-1][0] > 0  # curved towards the bend direction
    first_step = arc[1] - arc[0]
    np.testing.assert_allclose(first_step / np.linalg.norm(first_step), [0, 0, 1], atol=0.02)
    with pytest.raises(GeometryError):
        needle_curve([0, 0, 0], [0, 0, 1], 10.0, radius_mm=50.0)
    with pytest.raises(GeometryError):
        needle_curve([0, 0, 0], [0, 0, 0], 10.0)


def test_slice_point_without_recentring_keeps_the_view_in_place():
    view = SliceView("axial", size=(100, 100))
    view.set_field_of_view(100.0)  # 1 mm per pixel
    view.set_slice_point([10.0, 20.0, 30.0])
    before = view.ras_to_display([0.0, 0.0, 30.0])[0]
    view.set_slice_point([-40.0, 5.0, 12.0], recentre=False)
    np.testing.assert_allclose(view.slice_point, [-40.0, 5.0, 12.0])
    np.testing.assert_allclose(view.view_centre, [10.0, 20.0, 12.0])  # followed the normal only
    xy, distance = view.ras_to_display([-40.0, 5.0, 12.0])
    assert distance == pytest.approx(0.0)
    np.testing.assert_allclose(view.ras_to_display([0.0, 0.0, 12.0])[0], before)
    view.pan(10.0, 0.0)  # the picture moves 10 px right
    np.testing.assert_allclose(
        view.ras_to_display([-40.0, 5.0, 12.0])[0], xy + np.array([10.0, 0.0])
    )
    view.zoom(2.0)
    assert view.pixel_spacing_mm == pytest.approx(0.5)
    view.set_view_centre([-40.0, 5.0, 99.0])  # projected onto the plane
    np.testing.assert_allclose(view.view_centre, [-40.0, 5.0, 12.0])
