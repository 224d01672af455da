"""The fast native header reader agrees with pydicom on every DICOM file pydicom ships."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pydicom
import pytest
from pydicom.data import get_testdata_file

from navapp.imaging import load_volume, write_dicom_series
from navapp.imaging.dicom import _decode, _raw_text, _raw_uint
from navapp.imaging.dicom_native import NativeHeader, read_native_header
from navapp.imaging.volume import Volume

_TEXT_TAGS = [
    0x00080016,  # SOPClassUID
    0x00080018,  # SOPInstanceUID
    0x00080060,  # Modality
    0x0020000E,  # SeriesInstanceUID
    0x00200011,  # SeriesNumber
    0x00200032,  # ImagePositionPatient
    0x00200037,  # ImageOrientationPatient
    0x00280030,  # PixelSpacing
    0x00180050,  # SliceThickness
    0x00281052,  # RescaleIntercept
    0x00281053,  # RescaleSlope
    0x00280004,  # PhotometricInterpretation
]
_UINT_TAGS = [0x00280002, 0x00280010, 0x00280011, 0x00280100, 0x00280101, 0x00280103]


def _shipped_files() -> list[Path]:
    roots = {
        Path(get_testdata_file("MR_small.dcm")).parent,
        Path(get_testdata_file("emri_small.dcm")).parent,
    }
    return sorted(p for root in roots for p in root.glob("*.dcm"))


@pytest.mark.filterwarnings("ignore:The pixel data is 8320 bytes long")
def test_native_reader_matches_pydicom_on_shipped_files():
    accepted, declined, grey = [], [], []
    for path in _shipped_files():
        data = path.read_bytes()
        header = read_native_header(path, data)
        if header is None:
            declined.append(path.name)
            continue
        accepted.append(path.name)
        ds = pydicom.dcmread(path)
        for tag in _TEXT_TAGS:
            assert _raw_text(header, tag) == _raw_text(ds, tag), (path.name, hex(tag))
        for tag in _UINT_TAGS:
            assert _raw_uint(header, tag) == _raw_uint(ds, tag), (path.name, hex(tag))
        pixels = bytes(header.pixel_data)
        assert ds.PixelData[: len(pixels)] == pixels, path.name
        assert header.pixel_length == len(ds.PixelData) or path.name == "MR_truncated.dcm"
        if ds.get("SamplesPerPixel", 1) == 1 and path.name != "MR_truncated.dcm":
            decoded = _decode(header, str(path), 1, ds.Rows, ds.Columns)[0]
            np.testing.assert_array_equal(decoded, ds.pixel_array, err_msg=path.name)
            grey.append(path.name)
    # The common uncompressed cases go the fast way...
    for name in ("MR_small.dcm", "MR_small_implicit.dcm", "CT_small.dcm", "MR_truncated.dcm"):
        assert name in accepted
    # ... and compressed, big-endian, deflated and multi-frame files go to pydicom.
    for name in (
        "MR_small_RLE.dcm",
        "MR_small_jpeg_ls_lossless.dcm",
        "MR_small_bigendian.dcm",
        "image_dfl.dcm",
        "emri_small.dcm",
        "no_meta.dcm",
        "rtplan.dcm",
    ):
        assert name in declined
    assert len(accepted) >= 8 and len(grey) >= 8


def test_native_reader_skips_nested_sequences_of_undefined_length(tmp_path):
    vol = Volume.from_geometry(np.arange(2 * 3 * 4).reshape(2, 3, 4), (1, 1, 2), (0, 0, 0))
    paths = write_dicom_series(vol, tmp_path / "src")
    ds = pydicom.dcmread(paths[0])
    inner = pydicom.Dataset()
    inner.CodeValue = "T2"
    inner.CodingSchemeDesignator = "99NAVAPP"
    item = pydicom.Dataset()
    item.ReferencedSOPInstanceUID = "1.2.3"
    item.ConceptNameCodeSequence = pydicom.Sequence([inner])
    ds.ReferencedImageSequence = pydicom.Sequence([item, item])
    target = tmp_path / "seq" / "a.dcm"
    target.parent.mkdir()
    ds.save_as(target, enforce_file_format=True)
    # Rewrite with undefined lengths for the sequences and items (as many scanners do).
    ds2 = pydicom.dcmread(target)
    for elem in ds2.iterall():
        if elem.VR == "SQ":
            elem.is_undefined_length = True
            for it in elem.value:
                it.is_undefined_length_sequence_item = True
    ds2.save_as(target, enforce_file_format=True)
    raw = target.read_bytes()
    assert b"\xfe\xff\xdd\xe0" in raw  # a sequence delimiter is really there
    header = read_native_header(target, raw)
    assert isinstance(header, NativeHeader)
    assert _raw_text(header, 0x00200032) == _raw_text(ds2, 0x00200032)
    assert bytes(header.pixel_data) == ds2.PixelData
    loaded = load_volume(target)
    np.testing.assert_array_equal(loaded.voxels[0], vol.voxels[0])


@pytest.mark.parametrize("cut", [0.3, 0.6, 0.95])
def test_native_reader_declines_or_reports_truncation(tmp_path, cut):
    vol = Volume.from_geometry(np.ones((1, 8, 8)), (1, 1, 1), (0, 0, 0))
    path = write_dicom_series(vol, tmp_path)[0]
    data = path.read_bytes()
    short = data[: int(len(data) * cut)]
    header = read_native_header(path, short)
    if header is not None:  # cut inside the pixels: the header knows it is short
        assert len(header.pixel_data) < header.pixel_length
