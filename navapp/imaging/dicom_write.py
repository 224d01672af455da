"""Write a :class:`~navapp.imaging.volume.Volume` as real DICOM MR files.

Two layouts:

- :func:`write_dicom_series`: one classic MR Image Storage file per slice (the way
  most scanners export), with ImagePositionPatient / ImageOrientationPatient /
  PixelSpacing / SliceThickness / SpacingBetweenSlices and RescaleSlope/Intercept.
- :func:`write_enhanced_mr`: one Enhanced MR Image Storage multi-frame file whose
  geometry lives in the shared and per-frame functional groups
  (PixelMeasuresSequence, PlaneOrientationSequence, PlanePositionSequence,
  PixelValueTransformationSequence).

Values are quantised to unsigned integers of ``bits_stored`` bits through a linear
rescale (stored = round((value - intercept) / slope)), so the loader must apply
RescaleSlope/Intercept to get the values back (within slope / 2).

These writers serve the demo phantom, the tests and the benchmarks; they are not a
DICOM export for clinical use (no private tags, minimal modules).
"""

from __future__ import annotations

import datetime as _dt
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pydicom
from pydicom.dataset import Dataset, FileMetaDataset
from pydicom.sequence import Sequence as DicomSequence
from pydicom.uid import PYDICOM_IMPLEMENTATION_UID, ExplicitVRLittleEndian, generate_uid

from navapp.errors import InputError
from navapp.imaging.volume import Volume

__all__ = [
    "ENHANCED_MR_STORAGE",
    "MR_IMAGE_STORAGE",
    "DicomWriteOptions",
    "rotated_about_center",
    "write_dicom_series",
    "write_enhanced_mr",
]

MR_IMAGE_STORAGE = "1.2.840.10008.5.1.4.1.1.4"
ENHANCED_MR_STORAGE = "1.2.840.10008.5.1.4.1.1.4.1"


@dataclass(frozen=True)
class DicomWriteOptions:
    """Tags and encoding of written files.

    Attributes:
        patient_name, patient_id, study_description, series_description, modality:
            the matching DICOM tags.
        series_number: SeriesNumber (0020,0011).
        uid_seed: when set, every UID (study, series, frame of reference, instances) is
            derived from it deterministically; otherwise fresh random UIDs.
        study_uid: explicit StudyInstanceUID (overrides the seed for the study).
        series_uid: explicit SeriesInstanceUID (overrides the seed for the series).
        bits_stored: 8..16; stored values are unsigned in [0, 2**bits_stored - 1].
        rescale: (slope, intercept) to use; None fits the voxel value range onto the
            stored range (slope 1, intercept 0 when the values already are integers in
            that range).
        date: StudyDate / SeriesDate / ContentDate as YYYYMMDD.
    """

    patient_name: str = "Phantom^Navapp"
    patient_id: str = "NAVAPP-PHANTOM"
    study_description: str = "navapp synthetic study"
    series_description: str = "navapp synthetic series"
    modality: str = "MR"
    series_number: int = 1
    uid_seed: str | None = None
    study_uid: str | None = None
    series_uid: str | None = None
    bits_stored: int = 12
    rescale: tuple[float, float] | None = None
    date: str = "20260101"


def _uid(options: DicomWriteOptions, *parts: object) -> str:
    if options.uid_seed is None:
        return generate_uid()
    return generate_uid(entropy_srcs=[options.uid_seed, *(str(p) for p in parts)])


def rotated_about_center(volume: Volume, rotation) -> Volume:
    """The same voxels with the geometry rotated by ``rotation`` (3x3, LPS) about the centre.

    Used to make oblique test series: voxel (i, j, k) moves to
    ``R @ (voxel_to_lps(i, j, k) - c) + c`` where ``c`` is :attr:`Volume.center_lps`.
    """
    r = np.asarray(rotation, dtype=np.float64)
    if r.shape != (3, 3) or not np.allclose(r.T @ r, np.eye(3), atol=1e-6):
        raise InputError(f"rotation must be a 3x3 rotation matrix, got {r.tolist()}")
    c = volume.center_lps
    move = np.eye(4)
    move[:3, :3] = r
    move[:3, 3] = c - r @ c
    return Volume(volume.voxels, move @ volume.ijk_to_lps, volume.metadata)


def _fit_rescale(voxels: np.ndarray, options: DicomWriteOptions) -> tuple[float, float]:
    if options.rescale is not None:
        slope, intercept = (float(v) for v in options.rescale)
        if not slope > 0:
            raise InputError(f"RescaleSlope must be positive, got {slope}")
        return slope, intercept
    top = float(2**options.bits_stored - 1)
    lo, hi = float(np.min(voxels)), float(np.max(voxels))
    if lo >= 0 and hi <= top and np.array_equal(voxels, np.round(voxels)):
        return 1.0, 0.0
    if hi <= lo:
        return 1.0, lo
    return (hi - lo) / top, lo


def _quantise(voxels: np.ndarray, slope: float, intercept: float, bits: int) -> np.ndarray:
    top = 2**bits - 1
    stored = np.rint((voxels.astype(np.float64) - intercept) / slope)
    return np.clip(stored, 0, top).astype(np.uint16)


def _ds_number(value: float) -> str:
    """A DS string of at most 16 characters that round-trips ``value`` as closely as fits."""
    for digits in range(12, 0, -1):
        text = f"{value:.{digits}g}"
        if len(text) <= 16:
            return text
    return f"{value:.1e}"


def _geometry(volume: Volume) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(row_direction, column_direction, slice positions (k, 3), slice spacing)."""
    direction = volume.direction
    spacing = volume.spacing
    nk = volume.shape[0]
    ks = np.arange(nk, dtype=np.float64)
    positions = volume.voxel_to_lps(np.column_stack([np.zeros(nk), np.zeros(nk), ks]))
    return direction[:, 0], direction[:, 1], positions, float(spacing[2])


def _base_dataset(
    volume: Volume, options: DicomWriteOptions, sop_class: str, sop_instance: str
) -> Dataset:
    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = sop_class
    meta.MediaStorageSOPInstanceUID = sop_instance
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    meta.ImplementationClassUID = PYDICOM_IMPLEMENTATION_UID
    ds = Dataset()
    ds.file_meta = meta
    ds.SpecificCharacterSet = "ISO_IR 100"
    ds.SOPClassUID = sop_class
    ds.SOPInstanceUID = sop_instance
    ds.StudyDate = ds.SeriesDate = ds.ContentDate = options.date
    ds.StudyTime = ds.SeriesTime = ds.ContentTime = "120000"
    ds.Modality = options.modality
    ds.Manufacturer = "navapp"
    ds.PatientName = options.patient_name
    ds.PatientID = options.patient_id
    ds.PatientBirthDate = ""
    ds.PatientSex = "O"
    ds.PatientPosition = "HFS"
    ds.StudyDescription = options.study_description
    ds.SeriesDescription = options.series_description
    ds.StudyInstanceUID = options.study_uid or _uid(options, "study")
    ds.SeriesInstanceUID = options.series_uid or _uid(options, "series")
    ds.FrameOfReferenceUID = _uid(options, "frame-of-reference")
    ds.StudyID = "1"
    ds.SeriesNumber = options.series_number
    ds.PositionReferenceIndicator = ""
    ds.SamplesPerPixel = 1
    ds.PhotometricInterpretation = "MONOCHROME2"
    _, j, i = volume.shape
    ds.Rows = j
    ds.Columns = i
    ds.BitsAllocated = 16
    ds.BitsStored = options.bits_stored
    ds.HighBit = options.bits_stored - 1
    ds.PixelRepresentation = 0
    return ds


def _save(ds: Dataset, path: Path) -> None:
    ds.save_as(path, enforce_file_format=True)


def write_dicom_series(
    volume: Volume,
    folder,
    options: DicomWriteOptions | None = None,
    *,
    rotation=None,
    file_names: Callable[[int], str] | Sequence[str] | None = None,
    slice_indices: Sequence[int] | None = None,
) -> list[Path]:
    """Write ``volume`` as one classic MR Image Storage file per slice into ``folder``.

    Args:
        volume: the volume to write; its affine must have orthogonal i and j axes
            (DICOM rows and columns), slices may lie along any direction.
        folder: created if missing.
        options: tags, UIDs and quantisation (:class:`DicomWriteOptions`).
        rotation: optional 3x3 rotation applied about the volume centre first (oblique
            series from an axial volume, see :func:`rotated_about_center`).
        file_names: names per slice index (callable or list); default
            ``IM{k+1:05d}.dcm``.
        slice_indices: which slices to write (default all); a subset makes gaps for tests.

    Returns:
        The written paths, in slice order.
    """
    options = options or DicomWriteOptions()
    if rotation is not None:
        volume = rotated_about_center(volume, rotation)
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    row_dir, col_dir, positions, slice_spacing = _geometry(volume)
    if abs(float(np.dot(row_dir, col_dir))) > 1e-6:
        raise InputError("cannot write DICOM slices whose row and column axes are not orthogonal")
    slope, intercept = _fit_rescale(volume.voxels, options)
    stored = _quantise(volume.voxels, slope, intercept, options.bits_stored)
    spacing = volume.spacing
    orientation = [_ds_number(v) for v in (*row_dir, *col_dir)]
    pixel_spacing = [_ds_number(spacing[1]), _ds_number(spacing[0])]
    indices = range(volume.shape[0]) if slice_indices is None else list(slice_indices)
    written: list[Path] = []
    template = _base_dataset(volume, options, MR_IMAGE_STORAGE, "1.2.3")
    for number, k in enumerate(indices, start=1):
        ds = Dataset()
        ds.update(template)
        sop_instance = _uid(options, "instance", k) if options.uid_seed else generate_uid()
        ds.file_meta = FileMetaDataset(template.file_meta)
        ds.file_meta.MediaStorageSOPInstanceUID = sop_instance
        ds.SOPInstanceUID = sop_instance
        ds.ImageType = ["ORIGINAL", "PRIMARY", "OTHER"]
        ds.InstanceNumber = number
        ds.AcquisitionNumber = 1
        ds.ImagePositionPatient = [_ds_number(v) for v in positions[k]]
        ds.ImageOrientationPatient = orientation
        ds.PixelSpacing = pixel_spacing
        ds.SliceThickness = _ds_number(slice_spacing)
        ds.SpacingBetweenSlices = _ds_number(slice_spacing)
        ds.SliceLocation = _ds_number(float(np.dot(positions[k], np.cross(row_dir, col_dir))))
        ds.RescaleSlope = _ds_number(slope)
        ds.RescaleIntercept = _ds_number(intercept)
        ds.RescaleType = "US"
        ds.PixelData = np.ascontiguousarray(stored[k]).astype("<u2").tobytes()
        if file_names is None:
            name = f"IM{k + 1:05d}.dcm"
        elif callable(file_names):
            name = file_names(k)
        else:
            name = file_names[k]
        path = out / name
        _save(ds, path)
        written.append(path)
    return written


def write_enhanced_mr(
    volume: Volume,
    path,
    options: DicomWriteOptions | None = None,
    *,
    rotation=None,
    frame_order: Sequence[int] | None = None,
) -> Path:
    """Write ``volume`` as one Enhanced MR Image Storage (multi-frame) file.

    PixelMeasures, PlaneOrientation and PixelValueTransformation are in the shared
    functional groups; each frame carries its own PlanePositionSequence and
    FrameContentSequence. ``frame_order`` (a permutation of slice indices) stores the
    frames in another order, to check that the loader sorts by position.
    """
    options = options or DicomWriteOptions()
    if rotation is not None:
        volume = rotated_about_center(volume, rotation)
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    row_dir, col_dir, positions, slice_spacing = _geometry(volume)
    slope, intercept = _fit_rescale(volume.voxels, options)
    stored = _quantise(volume.voxels, slope, intercept, options.bits_stored)
    order = list(range(volume.shape[0])) if frame_order is None else list(frame_order)
    if sorted(order) != list(range(volume.shape[0])):
        raise InputError("frame_order must be a permutation of the slice indices")
    spacing = volume.spacing
    sop_instance = _uid(options, "enhanced-instance")
    ds = _base_dataset(volume, options, ENHANCED_MR_STORAGE, sop_instance)
    ds.ImageType = ["ORIGINAL", "PRIMARY", "M", "NONE"]
    ds.InstanceNumber = 1
    ds.NumberOfFrames = len(order)
    now = _dt.datetime(2026, 1, 1, 12, 0, 0)
    ds.AcquisitionDateTime = now.strftime("%Y%m%d%H%M%S")

    measures = Dataset()
    measures.PixelSpacing = [_ds_number(spacing[1]), _ds_number(spacing[0])]
    measures.SliceThickness = _ds_number(slice_spacing)
    measures.SpacingBetweenSlices = _ds_number(slice_spacing)
    plane_orientation = Dataset()
    plane_orientation.ImageOrientationPatient = [_ds_number(v) for v in (*row_dir, *col_dir)]
    value_transform = Dataset()
    value_transform.RescaleSlope = _ds_number(slope)
    value_transform.RescaleIntercept = _ds_number(intercept)
    value_transform.RescaleType = "US"
    shared = Dataset()
    shared.PixelMeasuresSequence = DicomSequence([measures])
    shared.PlaneOrientationSequence = DicomSequence([plane_orientation])
    shared.PixelValueTransformationSequence = DicomSequence([value_transform])
    ds.SharedFunctionalGroupsSequence = DicomSequence([shared])

    per_frame = []
    for number, k in enumerate(order, start=1):
        item = Dataset()
        position = Dataset()
        position.ImagePositionPatient = [_ds_number(v) for v in positions[k]]
        item.PlanePositionSequence = DicomSequence([position])
        content = Dataset()
        content.StackID = "1"
        content.InStackPositionNumber = k + 1
        content.FrameAcquisitionNumber = number
        item.FrameContentSequence = DicomSequence([content])
        per_frame.append(item)
    ds.PerFrameFunctionalGroupsSequence = DicomSequence(per_frame)
    ds.PixelData = np.ascontiguousarray(stored[order]).astype("<u2").tobytes()
    _save(ds, target)
    return target


def copy_with_changes(source, target, **changes) -> Path:
    """Copy one DICOM file to ``target`` with some top-level tags replaced (for tests).

    Keyword names are DICOM keywords, e.g. ``Rows=32`` or
    ``ImageOrientationPatient=[...]``.
    """
    ds = pydicom.dcmread(source)
    for keyword, value in changes.items():
        setattr(ds, keyword, value)
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    ds.save_as(os.fspath(target), enforce_file_format=True)
    return target
