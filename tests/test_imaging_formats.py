"""NRRD and NIfTI loading: affines mapped to LPS, index order (k, j, i), dispatch."""

from __future__ import annotations

from pathlib import Path

import nibabel
import nrrd
import numpy as np
import pytest

from navapp.geometry import LPS_RAS_FLIP
from navapp.imaging import (
    LoadCancelled,
    UnreadableFileError,
    UnsupportedFormatError,
    VolumeLoadError,
    load_volume,
    volume_format,
)

NIBABEL_DATA = Path(nibabel.__file__).parent / "tests" / "data"

# A non-trivial LPS geometry: rotated axes, anisotropic spacing, an offset origin.
_ANGLE = np.radians(20.0)
_DIRECTION_LPS = np.array(
    [
        [np.cos(_ANGLE), -np.sin(_ANGLE), 0.0],
        [np.sin(_ANGLE), np.cos(_ANGLE), 0.0],
        [0.0, 0.0, 1.0],
    ]
)
_SPACING = np.array([0.6, 0.8, 2.0])
_ORIGIN_LPS = np.array([-40.0, 25.0, 60.0])


def _ijk_to_lps() -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = _DIRECTION_LPS * _SPACING
    m[:3, 3] = _ORIGIN_LPS
    return m


def _voxels_kji(shape=(4, 5, 6)) -> np.ndarray:
    return np.arange(np.prod(shape), dtype=np.int16).reshape(shape)


# ----------------------------------------------------------------------- NRRD
@pytest.mark.parametrize(
    ("space", "signs"),
    [
        ("left-posterior-superior", (1, 1, 1)),
        ("LPS", (1, 1, 1)),
        ("right-anterior-superior", (-1, -1, 1)),
        ("RAS", (-1, -1, 1)),
        ("left-anterior-superior", (1, -1, 1)),
    ],
)
def test_nrrd_space_is_converted_to_lps(tmp_path, space, signs):
    signs = np.asarray(signs, dtype=float)
    data = _voxels_kji()
    header = {
        "space": space,
        # NRRD rows are the axis vectors (i, j, k), expressed in the file's space.
        "space directions": (_DIRECTION_LPS * _SPACING).T * signs,
        "space origin": _ORIGIN_LPS * signs,
    }
    path = tmp_path / "volume.nrrd"
    nrrd.write(str(path), data, header, index_order="C")
    vol = load_volume(path)
    assert vol.shape == data.shape
    np.testing.assert_array_equal(vol.voxels, data.astype(np.float32))
    np.testing.assert_allclose(vol.ijk_to_lps, _ijk_to_lps(), atol=1e-9)
    assert vol.metadata.source == str(path)


def test_nrrd_index_order_follows_the_file_not_pynrrd_defaults(tmp_path):
    data_ijk = np.zeros((6, 5, 4), dtype=np.float32)  # pynrrd's default 'F' order: (i, j, k)
    data_ijk[5, 1, 2] = 7.0  # i = 5, j = 1, k = 2
    header = {
        "space": "RAS",
        "space directions": np.diag([-1.0, -1.0, 1.0]),
        "space origin": [0, 0, 0],
    }
    path = tmp_path / "f_order.nrrd"
    nrrd.write(str(path), data_ijk, header)  # index_order='F'
    vol = load_volume(path)
    assert vol.shape == (4, 5, 6)
    assert vol.voxels[2, 1, 5] == 7.0
    assert vol.value_at_lps([5.0, 1.0, 2.0]) == 7.0  # RAS diag(-1,-1,1) is LPS identity


def test_detached_nhdr_and_singleton_axis(tmp_path):
    data = _voxels_kji()[np.newaxis]  # a 4th (non-spatial) axis of size 1, slowest
    header = {
        "space": "LPS",
        "kinds": ["domain", "domain", "domain", "list"],
        "space directions": np.vstack([(_DIRECTION_LPS * _SPACING).T, np.full(3, np.nan)]),
        "space origin": _ORIGIN_LPS,
    }
    path = tmp_path / "volume.nhdr"
    nrrd.write(str(path), data, header, detached_header=True, index_order="C")
    vol = load_volume(path)
    assert vol.shape == (4, 5, 6)
    np.testing.assert_allclose(vol.ijk_to_lps, _ijk_to_lps(), atol=1e-9)


def test_nrrd_4d_and_unknown_space_are_refused(tmp_path):
    data = np.zeros((2, 3, 4, 5), dtype=np.float32)
    header = {
        "space": "LPS",
        "space directions": np.vstack([np.eye(3), np.full(3, np.nan)]),
        "space origin": [0, 0, 0],
    }
    four_d = tmp_path / "four_d.nrrd"
    nrrd.write(str(four_d), np.moveaxis(data, 0, -1), header, index_order="C")
    with pytest.raises(UnsupportedFormatError, match="only 3D scalar volumes"):
        load_volume(four_d)


def test_nrrd_without_space_is_read_with_a_warning(tmp_path):
    path = tmp_path / "plain.nrrd"
    nrrd.write(str(path), _voxels_kji(), {"spacings": [0.5, 0.5, 3.0]}, index_order="C")
    vol = load_volume(path)
    np.testing.assert_allclose(vol.spacing, [0.5, 0.5, 3.0])
    assert any("orientation unknown" in w for w in vol.metadata.warnings)


def test_corrupt_nrrd_is_named(tmp_path):
    path = tmp_path / "bad.nrrd"
    path.write_bytes(
        b"NRRD0004\ntype: float\ndimension: 3\nsizes: 4 4 4\nencoding: raw\n\n\x00\x01"
    )
    with pytest.raises(UnreadableFileError, match=r"bad\.nrrd"):
        load_volume(path)


# ---------------------------------------------------------------------- NIfTI
@pytest.mark.parametrize("name", ["anatomical.nii", "example4d.nii.gz", "example_nifti2.nii.gz"])
def test_nibabel_examples_map_ras_to_lps(name):
    path = NIBABEL_DATA / name
    assert path.is_file(), f"nibabel should ship {path}"
    image = nibabel.load(path)
    vol = load_volume(path)
    ni, nj, nk = image.shape[:3]
    assert vol.shape == (nk, nj, ni)
    # Voxel -> LPS is nibabel's RAS affine with x and y negated.
    ijk = np.array(
        [[0, 0, 0], [ni - 1, 0, 0], [0, nj - 1, nk - 1], [ni // 2, nj // 3, nk // 2]], float
    )
    ras = nibabel.affines.apply_affine(image.affine, ijk)
    lps = vol.voxel_to_lps(ijk)
    np.testing.assert_allclose(lps[:, :2], -ras[:, :2], atol=1e-4)
    np.testing.assert_allclose(lps[:, 2], ras[:, 2], atol=1e-4)
    # voxels[k, j, i] is nibabel's data[i, j, k] (first volume of a 4D image).
    data = np.asanyarray(image.dataobj)
    first = data if data.ndim == 3 else data[..., 0]
    i, j, k = (int(v) for v in ijk[3])
    assert vol.voxels[k, j, i] == pytest.approx(float(first[i, j, k]))
    assert vol.value_at_lps(lps[3]) == pytest.approx(float(first[i, j, k]))
    if data.ndim == 4:
        assert any("first 3D volume" in w for w in vol.metadata.warnings)


@pytest.mark.parametrize("use", ["sform", "qform"])
def test_nifti_written_with_nibabel_round_trips(tmp_path, use):
    data_kji = np.random.default_rng(2).normal(size=(4, 5, 6)).astype(np.float32)
    ras_affine = LPS_RAS_FLIP @ _ijk_to_lps()
    image = nibabel.Nifti1Image(np.transpose(data_kji, (2, 1, 0)), None)
    if use == "sform":
        image.set_sform(ras_affine, code=1)
        image.set_qform(None, code=0)
    else:
        image.set_sform(None, code=0)
        image.set_qform(ras_affine, code=1)
    path = tmp_path / f"{use}.nii.gz"
    nibabel.save(image, path)
    vol = load_volume(path)
    np.testing.assert_allclose(vol.ijk_to_lps, _ijk_to_lps(), atol=1e-5)
    np.testing.assert_allclose(vol.voxels, data_kji)


def test_nifti_scaling_is_applied(tmp_path):
    raw = np.arange(24, dtype=np.int16).reshape(2, 3, 4)  # (i, j, k)
    image = nibabel.Nifti1Image(raw, np.eye(4))
    image.header.set_slope_inter(0.5, 10.0)
    path = tmp_path / "scaled.nii"
    nibabel.save(image, path)
    vol = load_volume(path)
    assert vol.voxels[3, 2, 1] == pytest.approx(raw[1, 2, 3] * 0.5 + 10.0)


def test_truncated_nifti_is_named(tmp_path):
    source = (NIBABEL_DATA / "anatomical.nii").read_bytes()
    path = tmp_path / "cut.nii"
    path.write_bytes(source[: len(source) // 2])
    with pytest.raises(UnreadableFileError, match=r"cut\.nii"):
        load_volume(path)


# ------------------------------------------------------------------- dispatch
def test_format_detection_and_errors(tmp_path):
    assert volume_format(tmp_path) == "dicom-folder"
    (tmp_path / "x.nrrd").write_text("")
    (tmp_path / "y.nii.gz").write_text("")
    (tmp_path / "z.txt").write_text("hello")
    assert volume_format(tmp_path / "x.nrrd") == "nrrd"
    assert volume_format(tmp_path / "y.nii.gz") == "nifti"
    with pytest.raises(UnsupportedFormatError, match=r"z\.txt"):
        load_volume(tmp_path / "z.txt")
    with pytest.raises(VolumeLoadError, match="no such file or folder"):
        load_volume(tmp_path / "nothing.nrrd")
    with pytest.raises(VolumeLoadError, match="series_uid applies to DICOM"):
        load_volume(NIBABEL_DATA / "anatomical.nii", series_uid="1.2.3")


def test_progress_and_cancel_for_files():
    calls = []
    load_volume(NIBABEL_DATA / "anatomical.nii", progress=lambda f, m: calls.append(f))
    assert calls[0] == 0.0 and calls[-1] == 1.0 and calls == sorted(calls)
    with pytest.raises(LoadCancelled):
        load_volume(NIBABEL_DATA / "anatomical.nii", cancel=lambda: True)
