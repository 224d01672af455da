"""DICOM loading on real files: pydicom's shipped MR files and series written to tmp_path."""

from __future__ import annotations

import random
import shutil
from pathlib import Path

import numpy as np
import pydicom
import pytest
from pydicom.data import get_testdata_file
from pydicom.dataset import Dataset
from pydicom.sequence import Sequence

from navapp.errors import InputError
from navapp.geometry import PlaneGeometry
from navapp.imaging import (
    DicomSeriesError,
    DicomWriteOptions,
    LoadCancelled,
    UnreadableFileError,
    Volume,
    VolumeLoadError,
    list_dicom_series,
    load_volume,
    rotated_about_center,
    scan_dicom_folder,
    write_dicom_series,
    write_enhanced_mr,
)
from navapp.imaging.dicom_write import copy_with_changes


def _rotation(axis, degrees) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    a = np.radians(degrees)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * (k @ k)


def _small_volume(shape=(6, 10, 12), seed=0) -> Volume:
    """Random MR-like values with non-integer rescale (exercises slope and intercept)."""
    rng = np.random.default_rng(seed)
    voxels = rng.uniform(-50.0, 1800.0, size=shape).astype(np.float32)
    return Volume.from_geometry(voxels, (0.8, 0.7, 2.5), (-30.0, 12.5, 40.0))


def _options(**changes) -> DicomWriteOptions:
    base = {"series_description": "T2 small", "uid_seed": None}
    base.update(changes)
    return DicomWriteOptions(**base)


def _plane_of(ds) -> PlaneGeometry:
    """The image plane the file's own DICOM attributes give (independent of the loader)."""
    return PlaneGeometry.from_dicom_values(
        ds.ImagePositionPatient, ds.ImageOrientationPatient, ds.PixelSpacing, ds.Rows, ds.Columns
    )


def _stored_values(path: str) -> np.ndarray:
    ds = pydicom.dcmread(path)
    return ds.pixel_array.astype(np.float64) * float(ds.RescaleSlope) + float(ds.RescaleIntercept)


def _tolerance(written: Volume) -> float:
    lo, hi = written.value_range
    return (hi - lo) / 4095 / 2 + 1e-3  # half a quantisation step of the 12-bit writer


# ------------------------------------------------------------- generated series
def test_axial_series_round_trip(tmp_path):
    vol = _small_volume()
    write_dicom_series(vol, tmp_path, _options())
    loaded = load_volume(tmp_path)
    assert loaded.shape == vol.shape
    np.testing.assert_allclose(loaded.ijk_to_lps, vol.ijk_to_lps, atol=1e-6)
    np.testing.assert_allclose(loaded.voxels, vol.voxels, atol=_tolerance(vol))
    assert loaded.metadata.series_description == "T2 small"
    assert loaded.metadata.modality == "MR"
    assert loaded.metadata.patient_id == "NAVAPP-PHANTOM"
    assert loaded.metadata.source == str(tmp_path)
    assert loaded.metadata.warnings == ()


def test_rescale_slope_and_intercept_are_applied(tmp_path):
    vol = _small_volume()
    paths = write_dicom_series(vol, tmp_path, _options(rescale=(0.5, -100.0), bits_stored=16))
    ds = pydicom.dcmread(paths[0])
    assert float(ds.RescaleSlope) == 0.5 and float(ds.RescaleIntercept) == -100.0
    loaded = load_volume(tmp_path)
    stored_first = pydicom.dcmread(paths[0]).pixel_array
    np.testing.assert_allclose(loaded.voxels[0], stored_first * 0.5 - 100.0)
    np.testing.assert_allclose(loaded.voxels, vol.voxels, atol=0.25 + 1e-3)


def test_oblique_series_matches_the_dicom_pixel_formula(tmp_path):
    vol = _small_volume(shape=(7, 9, 11))
    rotation = _rotation([0.3, -0.5, 0.8], 33.0)
    paths = write_dicom_series(vol, tmp_path, _options(), rotation=rotation)
    loaded = load_volume(tmp_path)
    expected = rotated_about_center(vol, rotation)
    np.testing.assert_allclose(loaded.ijk_to_lps, expected.ijk_to_lps, atol=1e-5)
    # Independently of the loader's sorting: each file's pixel (column c, row r) lies at
    # IPP + c * col_spacing * row_dir + r * row_spacing * col_dir, and the volume must
    # hold that file's value there.
    rng = np.random.default_rng(1)
    for path in paths:
        ds = pydicom.dcmread(path)
        plane = _plane_of(ds)
        values = _stored_values(str(path))
        for _ in range(5):
            c, r = int(rng.integers(ds.Columns)), int(rng.integers(ds.Rows))
            point = plane.pixel_to_patient([c, r])[0]
            ijk = loaded.lps_to_voxel(point)[0]
            np.testing.assert_allclose(ijk[:2], [c, r], atol=1e-4)
            assert loaded.value_at_lps(point) == pytest.approx(values[r, c], abs=1e-3)


def test_slices_sorted_by_position_not_file_name(tmp_path):
    vol = _small_volume()
    names = [f"slice_{n}.dcm" for n in range(vol.shape[0])]
    random.Random(4).shuffle(names)
    paths = write_dicom_series(vol, tmp_path, _options(), file_names=names)
    # InstanceNumber reversed too, so neither names nor numbers give the order.
    for number, path in enumerate(reversed(paths), start=1):
        copy_with_changes(path, path, InstanceNumber=number)
    loaded = load_volume(tmp_path)
    np.testing.assert_allclose(loaded.voxels, vol.voxels, atol=_tolerance(vol))
    np.testing.assert_allclose(loaded.origin, vol.origin, atol=1e-6)


def test_descending_slices_give_a_right_handed_k_axis(tmp_path):
    vol = _small_volume()
    flipped = Volume(
        vol.voxels[::-1],
        vol.ijk_to_lps
        @ np.array(
            [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, -1, vol.shape[0] - 1], [0, 0, 0, 1]], dtype=float
        ),
    )
    write_dicom_series(flipped, tmp_path, _options())
    loaded = load_volume(tmp_path)
    assert np.linalg.det(loaded.direction) > 0
    np.testing.assert_allclose(loaded.ijk_to_lps, vol.ijk_to_lps, atol=1e-6)
    np.testing.assert_allclose(loaded.voxels, vol.voxels, atol=_tolerance(vol))


def test_missing_slice_is_refused_naming_the_neighbours(tmp_path):
    vol = _small_volume()
    write_dicom_series(vol, tmp_path, _options(), slice_indices=[0, 1, 2, 4, 5])
    with pytest.raises(DicomSeriesError, match="missing slice") as info:
        load_volume(tmp_path)
    message = str(info.value)
    assert "IM00003.dcm" in message and "IM00005.dcm" in message
    assert "5.000 mm" in message and "2.500 mm apart" in message
    assert isinstance(info.value, InputError)


def test_missing_slice_can_be_resampled(tmp_path):
    vol = _small_volume()
    write_dicom_series(vol, tmp_path, _options(), slice_indices=[0, 1, 2, 4, 5])
    loaded = load_volume(tmp_path, irregular="resample")
    assert loaded.shape == vol.shape
    np.testing.assert_allclose(loaded.ijk_to_lps, vol.ijk_to_lps, atol=1e-6)
    tol = _tolerance(vol)
    for k in (0, 1, 2, 4, 5):
        np.testing.assert_allclose(loaded.voxels[k], vol.voxels[k], atol=tol)
    np.testing.assert_allclose(
        loaded.voxels[3], 0.5 * (vol.voxels[2] + vol.voxels[4]), atol=2 * tol
    )
    assert any("resampled" in w for w in loaded.metadata.warnings)


def test_non_uniform_spacing_is_refused(tmp_path):
    vol = _small_volume()
    paths = write_dicom_series(vol, tmp_path, _options())
    ds = pydicom.dcmread(paths[3])
    moved = [float(v) for v in ds.ImagePositionPatient]
    moved[2] += 0.7  # 0.7 mm off a 2.5 mm grid
    copy_with_changes(paths[3], paths[3], ImagePositionPatient=moved)
    with pytest.raises(DicomSeriesError, match="non-uniform slice spacing"):
        load_volume(tmp_path)


def test_identical_copy_of_a_slice_is_ignored_with_a_warning(tmp_path):
    vol = _small_volume()
    paths = write_dicom_series(vol, tmp_path, _options())
    shutil.copy(paths[2], tmp_path / "copy_of_3.dcm")
    loaded = load_volume(tmp_path)
    assert loaded.shape == vol.shape
    assert any("copy_of_3.dcm" in w and "copy" in w for w in loaded.metadata.warnings)


def test_two_images_at_one_position_are_refused(tmp_path):
    vol = _small_volume()
    paths = write_dicom_series(vol, tmp_path, _options())
    copy_with_changes(
        paths[2], tmp_path / "second_echo.dcm", SOPInstanceUID=pydicom.uid.generate_uid()
    )
    with pytest.raises(DicomSeriesError, match="duplicated slice position") as info:
        load_volume(tmp_path)
    assert "second_echo.dcm" in str(info.value) and "IM00003.dcm" in str(info.value)


def test_mixed_orientations_are_refused(tmp_path):
    vol = _small_volume()
    paths = write_dicom_series(vol, tmp_path, _options())
    c, s = np.cos(0.2), np.sin(0.2)
    copy_with_changes(paths[4], paths[4], ImageOrientationPatient=[c, s, 0, -s, c, 0])
    with pytest.raises(DicomSeriesError, match="mixed orientations") as info:
        load_volume(tmp_path)
    assert "IM00005.dcm" in str(info.value)


def test_mixed_sizes_are_refused(tmp_path):
    vol = _small_volume()
    write_dicom_series(vol, tmp_path, _options(series_uid="1.2.826.0.1.3680043.8.498.1"))
    small = Volume(vol.voxels[:, :5, :6], vol.ijk_to_lps @ np.diag([1, 1, 1, 1.0]))
    shifted = Volume(small.voxels, small.ijk_to_lps.copy())
    write_dicom_series(
        shifted,
        tmp_path / "sub",
        _options(series_uid="1.2.826.0.1.3680043.8.498.1"),
        file_names=lambda k: f"small_{k}.dcm",
        slice_indices=[0],
    )
    with pytest.raises(DicomSeriesError, match="mixed image sizes") as info:
        load_volume(tmp_path)
    assert "5x6" in str(info.value) and "10x12" in str(info.value)


def test_two_series_default_to_the_largest_mr_and_can_be_chosen(tmp_path):
    big = _small_volume(shape=(6, 10, 12), seed=1)
    small = _small_volume(shape=(3, 8, 8), seed=2)
    ct = _small_volume(shape=(9, 8, 8), seed=3)
    write_dicom_series(big, tmp_path / "a", _options(series_description="big MR"))
    write_dicom_series(
        small, tmp_path / "b", _options(series_description="small MR", series_number=2)
    )
    write_dicom_series(ct, tmp_path / "c", _options(series_description="CT", modality="CT"))

    series = list_dicom_series(tmp_path)
    assert [s.description for s in series] == ["big MR", "small MR", "CT"]
    assert [s.number_of_files for s in series] == [6, 3, 9]
    assert series[0].modality == "MR" and series[0].rows == 10 and series[0].columns == 12
    assert all(s.size_bytes > 0 for s in series)

    default = load_volume(tmp_path)
    assert default.metadata.series_description == "big MR"
    assert default.metadata.series_uid == series[0].uid
    assert any("2 other series" in w for w in default.metadata.warnings)

    chosen = load_volume(tmp_path, series_uid=series[1].uid)
    assert chosen.shape == small.shape
    np.testing.assert_allclose(chosen.voxels, small.voxels, atol=_tolerance(small))

    with pytest.raises(VolumeLoadError, match=r"no series 1\.2\.3\.4"):
        load_volume(tmp_path, series_uid="1.2.3.4")


def test_non_dicom_files_are_ignored_and_counted(tmp_path):
    vol = _small_volume()
    write_dicom_series(vol, tmp_path, _options())
    (tmp_path / "notes.txt").write_text("scan notes\n")
    (tmp_path / "thumbnail.png").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(200))
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "empty").write_bytes(b"")
    loaded = load_volume(tmp_path)
    assert loaded.shape == vol.shape
    assert any(w.startswith("3 non-DICOM file(s) ignored") for w in loaded.metadata.warnings)
    scan = scan_dicom_folder(tmp_path)
    names = sorted(Path(p).name for p in scan.non_dicom_files)
    assert names == ["empty", "notes.txt", "thumbnail.png"]


def test_folder_without_images_is_an_input_error(tmp_path):
    (tmp_path / "readme.txt").write_text("nothing here")
    with pytest.raises(VolumeLoadError, match="no DICOM image found"):
        load_volume(tmp_path)
    with pytest.raises(VolumeLoadError, match="no such file or folder"):
        load_volume(tmp_path / "missing")


def test_truncated_file_in_a_series_is_named(tmp_path):
    vol = _small_volume()
    paths = write_dicom_series(vol, tmp_path, _options())
    data = paths[3].read_bytes()
    paths[3].write_bytes(data[: len(data) - 100])
    with pytest.raises(UnreadableFileError, match=r"IM00004\.dcm") as info:
        load_volume(tmp_path)
    assert "truncated" in str(info.value)


@pytest.mark.parametrize("keep_bytes", [140, 400, 900])
def test_file_cut_inside_its_header_is_named(tmp_path, keep_bytes):
    vol = _small_volume()
    paths = write_dicom_series(vol, tmp_path, _options())
    broken = tmp_path / "broken.dcm"
    broken.write_bytes(paths[0].read_bytes()[:keep_bytes])
    with pytest.raises(UnreadableFileError, match=r"broken\.dcm"):
        load_volume(tmp_path)
    scan = scan_dicom_folder(tmp_path)  # listing reports it without failing
    assert [Path(p).name for p, _ in scan.unreadable_files] == ["broken.dcm"]
    assert len(scan.series) == 1 and scan.series[0].number_of_files == vol.shape[0]


def test_progress_is_monotonic_and_ends_at_one(tmp_path):
    vol = _small_volume()
    write_dicom_series(vol, tmp_path, _options())
    calls: list[tuple[float, str]] = []
    load_volume(tmp_path, progress=lambda f, m: calls.append((f, m)))
    fractions = [f for f, _ in calls]
    assert len(calls) >= vol.shape[0]
    assert all(0.0 <= f <= 1.0 for f in fractions)
    assert fractions == sorted(fractions)
    assert fractions[-1] == 1.0 and fractions.count(1.0) == 1
    assert all(isinstance(m, str) and m for _, m in calls)
    assert any("reading" in m for _, m in calls) and any("decoding" in m for _, m in calls)


def test_cancel_stops_loading(tmp_path):
    vol = _small_volume()
    write_dicom_series(vol, tmp_path, _options())
    polls = []

    def cancel() -> bool:
        polls.append(1)
        return len(polls) > 3

    with pytest.raises(LoadCancelled):
        load_volume(tmp_path, cancel=cancel)
    assert len(polls) == 4  # stopped at the first True, mid-way through the files
    with pytest.raises(LoadCancelled):
        list_dicom_series(tmp_path, cancel=lambda: True)


# ------------------------------------------------------------ Enhanced MR
def test_enhanced_multiframe_oblique_with_shuffled_frames(tmp_path):
    vol = _small_volume(shape=(5, 8, 9))
    rotation = _rotation([1.0, 0.2, 0.1], -20.0)
    path = write_enhanced_mr(
        vol, tmp_path / "enhanced.dcm", _options(), rotation=rotation, frame_order=[3, 0, 4, 1, 2]
    )
    ds = pydicom.dcmread(path)
    assert ds.SOPClassUID == "1.2.840.10008.5.1.4.1.1.4.1" and int(ds.NumberOfFrames) == 5
    assert "ImagePositionPatient" not in ds  # geometry only in the functional groups
    loaded = load_volume(path)
    expected = rotated_about_center(vol, rotation)
    np.testing.assert_allclose(loaded.ijk_to_lps, expected.ijk_to_lps, atol=1e-5)
    np.testing.assert_allclose(loaded.voxels, vol.voxels, atol=_tolerance(vol))
    # The folder path gives the same volume.
    from_folder = load_volume(tmp_path)
    np.testing.assert_array_equal(from_folder.voxels, loaded.voxels)


def _with_functional_groups(source: str, target: Path, rotation: np.ndarray) -> np.ndarray:
    """Add Enhanced MR geometry to pydicom's emri_small file (which ships without any).

    Returns the expected ijk_to_lps affine.
    """
    ds = pydicom.dcmread(source)
    row_dir, col_dir, normal = rotation[:, 0], rotation[:, 1], rotation[:, 2]
    origin = np.array([-12.0, 30.0, 5.0])
    shared = Dataset()
    measures = Dataset()
    measures.PixelSpacing = [0.9, 0.8]  # row spacing, column spacing
    measures.SliceThickness = 1.2
    shared.PixelMeasuresSequence = Sequence([measures])
    orientation = Dataset()
    orientation.ImageOrientationPatient = [f"{v:.10f}" for v in (*row_dir, *col_dir)]
    shared.PlaneOrientationSequence = Sequence([orientation])
    transform = Dataset()
    transform.RescaleSlope = 2
    transform.RescaleIntercept = -7
    shared.PixelValueTransformationSequence = Sequence([transform])
    ds.SharedFunctionalGroupsSequence = Sequence([shared])
    frames = []
    for f in range(int(ds.NumberOfFrames)):
        item = Dataset()
        position = Dataset()
        position.ImagePositionPatient = [f"{v:.10f}" for v in origin + 1.2 * f * normal]
        item.PlanePositionSequence = Sequence([position])
        frames.append(item)
    ds.PerFrameFunctionalGroupsSequence = Sequence(frames)
    ds.save_as(target)
    affine = np.eye(4)
    affine[:3, 0] = row_dir * 0.8
    affine[:3, 1] = col_dir * 0.9
    affine[:3, 2] = normal * 1.2
    affine[:3, 3] = origin
    return affine


@pytest.mark.parametrize(
    "name",
    [
        "emri_small.dcm",
        "emri_small_big_endian.dcm",
        "emri_small_RLE.dcm",
        "emri_small_jpeg_ls_lossless.dcm",
        "emri_small_jpeg_2k_lossless.dcm",
    ],
)
def test_pydicom_enhanced_mr_in_several_transfer_syntaxes(tmp_path, name):
    source = get_testdata_file(name)
    assert source is not None, f"pydicom-data should ship {name}"
    reference = pydicom.dcmread(get_testdata_file("emri_small.dcm")).pixel_array
    rotation = _rotation([0.0, 1.0, 0.3], 15.0)
    affine = _with_functional_groups(source, tmp_path / name, rotation)
    loaded = load_volume(tmp_path / name)
    assert loaded.shape == (10, 64, 64)
    np.testing.assert_allclose(loaded.ijk_to_lps, affine, atol=1e-8)
    np.testing.assert_array_equal(loaded.voxels, reference.astype(np.float32) * 2 - 7)


def test_multiframe_without_geometry_is_refused():
    path = get_testdata_file("emri_small.dcm")
    with pytest.raises(DicomSeriesError, match="PerFrameFunctionalGroupsSequence"):
        load_volume(path)


# ---------------------------------------------------------- pydicom MR_small
MR_SMALL_VARIANTS = [
    "MR_small.dcm",
    "MR_small_implicit.dcm",
    "MR_small_bigendian.dcm",
    "MR_small_expb.dcm",
    "MR_small_padded.dcm",
    "MR_small_RLE.dcm",
    "MR_small_jpeg_ls_lossless.dcm",
    "MR_small_jp2klossless.dcm",
]


@pytest.mark.filterwarnings("ignore:The pixel data is 8320 bytes long")
@pytest.mark.parametrize("name", MR_SMALL_VARIANTS)
def test_pydicom_mr_small_transfer_syntaxes_decode_alike(name):
    path = get_testdata_file(name)
    assert path is not None, f"pydicom should ship {name}"
    reference = pydicom.dcmread(get_testdata_file("MR_small.dcm")).pixel_array
    volume = load_volume(path)
    assert volume.shape == (1, 64, 64)
    np.testing.assert_array_equal(volume.voxels[0], reference.astype(np.float32))
    # ImagePositionPatient (-83.9063, -91.2, 6.6406), axial, 0.3125 mm pixels, 0.8 mm slice.
    np.testing.assert_allclose(volume.origin, [-83.9063, -91.2, 6.6406])
    np.testing.assert_allclose(volume.spacing, [0.3125, 0.3125, 0.8])
    np.testing.assert_allclose(volume.direction, np.eye(3), atol=1e-6)
    assert volume.metadata.modality == "MR"


def test_pydicom_mr_small_in_a_folder_with_its_copies(tmp_path):
    shutil.copy(get_testdata_file("MR_small.dcm"), tmp_path / "a.dcm")
    shutil.copy(get_testdata_file("MR_small_RLE.dcm"), tmp_path / "b.dcm")
    volume = load_volume(tmp_path)
    # Same SOPInstanceUID at one position: one slice, the copy reported.
    assert volume.shape == (1, 64, 64)
    assert any("copy" in w for w in volume.metadata.warnings)


def test_pydicom_truncated_file_is_named():
    path = get_testdata_file("MR_truncated.dcm")
    with pytest.raises(UnreadableFileError, match=r"MR_truncated\.dcm") as info:
        load_volume(path)
    assert "truncated" in str(info.value) or "pixel data" in str(info.value)


def test_gantry_tilt_gives_an_exact_sheared_affine(tmp_path):
    vol = _small_volume()
    paths = write_dicom_series(vol, tmp_path, _options())
    shift_per_slice = np.array([0.0, 0.4, 0.0])  # slice origins move posterior along the stack
    for k, path in enumerate(paths):
        ds = pydicom.dcmread(path)
        moved = np.array([float(v) for v in ds.ImagePositionPatient]) + k * shift_per_slice
        copy_with_changes(path, path, ImagePositionPatient=[f"{v:.6f}" for v in moved])
    loaded = load_volume(tmp_path)
    np.testing.assert_allclose(loaded.ijk_to_lps[:3, 2], [0.0, 0.4, 2.5], atol=1e-6)
    assert any("gantry tilt" in w for w in loaded.metadata.warnings)
    for path in paths:  # every file's pixel (c, r) is where the DICOM formula puts it
        ds = pydicom.dcmread(path)
        plane = _plane_of(ds)
        point = plane.pixel_to_patient([7, 3])[0]
        assert loaded.value_at_lps(point) == pytest.approx(
            _stored_values(str(path))[3, 7], abs=1e-3
        )


def test_slice_origins_off_a_line_are_refused(tmp_path):
    vol = _small_volume()
    paths = write_dicom_series(vol, tmp_path, _options())
    ds = pydicom.dcmread(paths[2])
    moved = [float(v) for v in ds.ImagePositionPatient]
    moved[0] += 3.0  # one slice shifted 3 mm to the left
    copy_with_changes(paths[2], paths[2], ImagePositionPatient=moved)
    with pytest.raises(DicomSeriesError, match=r"do not lie on one line: .*IM00003\.dcm"):
        load_volume(tmp_path)


def test_oblique_series_agrees_with_simpleitk(tmp_path):
    sitk = pytest.importorskip("SimpleITK")
    vol = _small_volume(shape=(7, 9, 11))
    rotation = _rotation([-0.4, 0.7, 0.2], 41.0)
    names = [f"f{n:02d}.dcm" for n in range(7)]
    random.Random(9).shuffle(names)
    write_dicom_series(vol, tmp_path, _options(), rotation=rotation, file_names=names)
    ours = load_volume(tmp_path)
    reader = sitk.ImageSeriesReader()
    reader.SetFileNames(reader.GetGDCMSeriesFileNames(str(tmp_path)))
    image = reader.Execute()
    np.testing.assert_allclose(ours.origin, image.GetOrigin(), atol=1e-4)
    np.testing.assert_allclose(ours.spacing, image.GetSpacing(), atol=1e-4)
    np.testing.assert_allclose(ours.direction, np.reshape(image.GetDirection(), (3, 3)), atol=1e-5)
    np.testing.assert_allclose(ours.voxels, sitk.GetArrayFromImage(image), atol=1e-3)
