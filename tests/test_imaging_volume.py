"""The Volume contract: index order, affine, LPS/RAS, nearest-voxel lookups."""

from __future__ import annotations

import numpy as np
import pytest

from navapp.errors import InputError
from navapp.geometry import lps_to_ras
from navapp.imaging import Volume, VolumeError, VolumeMetadata


def _oblique_volume() -> Volume:
    rng = np.random.default_rng(3)
    angle = np.radians(25.0)
    rotation = np.array(
        [
            [np.cos(angle), 0.0, np.sin(angle)],
            [0.0, 1.0, 0.0],
            [-np.sin(angle), 0.0, np.cos(angle)],
        ]
    )
    return Volume.from_geometry(
        rng.normal(100.0, 10.0, size=(4, 5, 6)),
        spacing=(0.5, 0.75, 2.0),
        origin=(10.0, -20.0, 30.0),
        direction=rotation,
        metadata=VolumeMetadata(modality="MR", series_description="oblique"),
    )


def test_index_order_and_affine_columns():
    vol = _oblique_volume()
    assert vol.shape == (4, 5, 6)
    assert vol.size_ijk == (6, 5, 4)
    assert vol.voxels.dtype == np.float32
    np.testing.assert_allclose(vol.spacing, [0.5, 0.75, 2.0])
    np.testing.assert_allclose(vol.direction.T @ vol.direction, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(vol.origin, [10.0, -20.0, 30.0])
    # Voxel (i, j, k) = (1, 2, 3) is origin + 1*0.5*d_i + 2*0.75*d_j + 3*2*d_k.
    expected = vol.origin + vol.direction @ np.array([0.5, 1.5, 6.0])
    np.testing.assert_allclose(vol.voxel_to_lps([1, 2, 3])[0], expected)
    # ... and that voxel is voxels[k, j, i].
    assert vol.value_at_lps(expected) == pytest.approx(float(vol.voxels[3, 2, 1]))


def test_lps_to_voxel_inverts_voxel_to_lps():
    vol = _oblique_volume()
    ijk = np.array([[0.0, 0.0, 0.0], [5.0, 4.0, 3.0], [2.25, 1.5, 0.75]])
    np.testing.assert_allclose(vol.lps_to_voxel(vol.voxel_to_lps(ijk)), ijk, atol=1e-12)
    np.testing.assert_allclose(vol.lps_to_ijk @ vol.ijk_to_lps, np.eye(4), atol=1e-12)


def test_ijk_to_ras_is_lps_flipped():
    vol = _oblique_volume()
    ijk = np.array([[1.0, 2.0, 3.0], [0.0, 4.0, 1.0]])
    ras = (np.c_[ijk, np.ones(2)] @ vol.ijk_to_ras.T)[:, :3]
    np.testing.assert_allclose(ras, lps_to_ras(vol.voxel_to_lps(ijk)))


def test_value_at_lps_nearest_and_outside():
    vol = _oblique_volume()
    centre = vol.voxel_to_lps([2, 3, 1])[0]
    nudge = vol.direction @ np.array([0.2, -0.3, 0.9])  # less than half a voxel each way
    assert vol.value_at_lps(centre + nudge) == pytest.approx(float(vol.voxels[1, 3, 2]))
    assert vol.value_at_lps(vol.voxel_to_lps([-0.6, 0, 0])[0]) is None
    assert vol.value_at_lps(vol.voxel_to_lps([0, 0, 3.6])[0]) is None
    assert vol.value_at_lps(vol.voxel_to_lps([-0.4, 0, 3.4])[0]) is not None


def test_bounds_centre_and_range():
    vol = _oblique_volume()
    corners = vol.bounds_lps
    assert corners.shape == (8, 3)
    np.testing.assert_allclose(corners[0], vol.origin)
    np.testing.assert_allclose(corners[-1], vol.voxel_to_lps([5, 4, 3])[0])
    np.testing.assert_allclose(vol.center_lps, corners.mean(axis=0))
    lo, hi = vol.value_range
    assert lo == pytest.approx(float(vol.voxels.min()))
    assert hi == pytest.approx(float(vol.voxels.max()))


def test_volume_is_read_only_and_converts_to_float32():
    source = np.arange(24, dtype=np.int16).reshape(2, 3, 4)
    vol = Volume.from_geometry(source, (1, 1, 1), (0, 0, 0))
    assert vol.voxels.dtype == np.float32
    assert vol.voxels.flags.c_contiguous
    shared = np.zeros((2, 3, 4), dtype=np.float32)
    Volume.from_geometry(shared, (1, 1, 1), (0, 0, 0))
    assert shared.flags.writeable  # the caller's own array is left as it was
    with pytest.raises(ValueError):
        vol.voxels[0, 0, 0] = 1.0
    with pytest.raises(ValueError):
        vol.ijk_to_lps[0, 3] = 1.0


@pytest.mark.parametrize(
    ("voxels", "affine", "message"),
    [
        (np.zeros((3, 4)), np.eye(4), "3D"),
        (np.zeros((2, 2, 2)), np.eye(3), "4x4"),
        (np.zeros((2, 2, 2)), np.diag([1.0, 1.0, 0.0, 1.0]), "singular"),
        (
            np.zeros((2, 2, 2)),
            np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [1, 0, 0, 1]]),
            "last row",
        ),
    ],
)
def test_invalid_volumes_raise_input_errors(voxels, affine, message):
    with pytest.raises(VolumeError, match=message) as info:
        Volume(voxels, affine)
    assert isinstance(info.value, InputError)


def test_with_metadata_keeps_voxels():
    vol = _oblique_volume()
    renamed = vol.with_metadata(series_description="renamed")
    assert renamed.metadata.series_description == "renamed"
    assert renamed.metadata.modality == "MR"
    assert np.shares_memory(renamed.voxels, vol.voxels)


def test_volumes_compare_and_hash_by_identity():
    vol = _oblique_volume()
    same_data = Volume(vol.voxels, vol.ijk_to_lps, vol.metadata)
    assert vol == vol and vol != same_data
    assert len({vol, same_data}) == 2
