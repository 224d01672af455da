"""DICOM MR volumes: classic single-frame series from a folder, and multi-frame files.

How a folder becomes a volume (:func:`load_dicom_folder`):

1. Every file under the folder (recursively, sorted by path) is read once
   (``force`` off). Files without the 128-byte preamble and ``DICM`` prefix are *not
   DICOM* (this includes old ACR-NEMA style files without a preamble): they are
   ignored and counted in the warnings. DICOM files without an image (DICOMDIR,
   structured reports...) are ignored and counted too. A file that starts like
   DICOM but cannot be parsed is *unreadable*: loading refuses, naming it (it may be
   a slice of the wanted series).
2. Image files are grouped by SeriesInstanceUID. The requested ``series_uid`` is
   used, or else the largest MR series (most frames; the largest series of any
   modality when there is no MR one). Other series are named in the warnings.
3. Every frame (a single-frame file, or one frame of an Enhanced MR file whose
   geometry comes from the per-frame / shared functional groups
   PlanePositionSequence, PlaneOrientationSequence, PixelMeasuresSequence and
   PixelValueTransformationSequence) gets its position, orientation, pixel spacing
   and rescale.
4. Consistency checks, each a :class:`~navapp.imaging.errors.DicomSeriesError` naming
   files: mixed image sizes, mixed orientations, mixed pixel spacings, two different
   instances at the same position (an identical copy of one instance, same
   SOPInstanceUID, is dropped with a warning), positions that do not lie on one line.
5. Frames are sorted by their position along the slice normal
   (row direction x column direction), never by file name or InstanceNumber, so the
   k axis points along the normal and the affine is right-handed.
6. **Gaps and non-uniform spacing are refused by default** (``irregular="refuse"``):
   stacking them would put every slice after the gap in the wrong place, and
   inventing the missing data silently is not acceptable for planning a needle
   path. The error names the two files on either side of each irregular step.
   With ``irregular="resample"`` the slices are linearly interpolated along the
   normal onto a uniform grid of the most common spacing, and the warnings say so.
7. Pixel data is decoded once into a preallocated float32 array in sorted order,
   applying each frame's RescaleSlope/RescaleIntercept. Uncompressed little-endian
   data is taken straight from the bytes; everything else goes through pydicom's
   pixel handlers (JPEG, JPEG-LS, JPEG 2000, RLE through the pylibjpeg plugins;
   big endian; deflate).

Each file is read from disk once. Uncompressed single-frame little-endian files (the
usual scanner export) have their ~15 needed tags taken by the narrow raw reader of
:mod:`navapp.imaging.dicom_native`, which is several times faster than building a
pydicom Dataset; every other file, and the metadata text of the chosen series, goes
through pydicom.

Slices lying on a line that is not parallel to the normal (gantry tilt) give a
sheared affine (the k column is the real step between slice origins); this is exact
for every voxel, and the warnings say so.
"""

from __future__ import annotations

import io
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pydicom
from pydicom.dataelem import RawDataElement
from pydicom.dataset import Dataset
from pydicom.errors import InvalidDicomError
from pydicom.multival import MultiValue

from navapp.imaging.dicom_native import NativeHeader, read_native_header
from navapp.imaging.errors import (
    DicomSeriesError,
    UnreadableFileError,
    VolumeLoadError,
)
from navapp.imaging.progress import CancelCallback, ProgressCallback, ProgressReporter
from navapp.imaging.volume import Volume, VolumeMetadata

__all__ = [
    "DicomFolderScan",
    "SeriesInfo",
    "list_dicom_series",
    "load_dicom_file",
    "load_dicom_folder",
    "scan_dicom_folder",
]

#: What a file read gives: the fast raw header, or a pydicom Dataset.
Header = NativeHeader | Dataset

_NATIVE_LITTLE_ENDIAN = {"1.2.840.10008.1.2", "1.2.840.10008.1.2.1"}
_ORIENTATION_TOLERANCE = 1e-4  # on unit direction components
_SPACING_TOLERANCE = 1e-3  # relative, on pixel spacing
_IRREGULAR_MODES = ("refuse", "resample")


@dataclass(frozen=True)
class SeriesInfo:
    """One series found in a folder.

    Attributes:
        uid: SeriesInstanceUID.
        description: SeriesDescription (may be empty).
        modality: Modality ("MR", "CT"...).
        number_of_files: files in the series.
        size_bytes: their total size on disk.
        number_of_frames: image frames (slices) in all its files.
        series_number: SeriesNumber, or None.
        rows, columns: image size of its first file.
        files: paths of its files, sorted.
    """

    uid: str
    description: str
    modality: str
    number_of_files: int
    size_bytes: int
    number_of_frames: int
    series_number: int | None
    rows: int
    columns: int
    files: tuple[str, ...] = field(repr=False)


@dataclass(frozen=True)
class DicomFolderScan:
    """What a folder holds: its image series and the files that were skipped.

    Attributes:
        folder: the scanned folder.
        series: image series, default choice first (MR before other modalities, then
            most frames).
        non_dicom_files: files without a DICOM preamble (ignored).
        non_image_files: DICOM files without an image (DICOMDIR, reports...; ignored).
        unreadable_files: (path, reason) of files that look like DICOM but could not be
            parsed.
    """

    folder: str
    series: tuple[SeriesInfo, ...]
    non_dicom_files: tuple[str, ...]
    non_image_files: tuple[str, ...]
    unreadable_files: tuple[tuple[str, str], ...]


@dataclass
class _Frame:
    """One 2D image of a series, with its geometry (LPS mm) and rescale."""

    path: str
    dataset: Header
    frame_index: int  # index in a multi-frame file, 0 for single-frame
    number_of_frames: int
    sop_uid: str
    position: np.ndarray  # (3,) ImagePositionPatient
    row_direction: np.ndarray  # (3,) unit
    column_direction: np.ndarray  # (3,) unit
    pixel_spacing: tuple[float, float]  # (row spacing, column spacing) mm
    rows: int
    columns: int
    slope: float
    intercept: float
    slice_thickness: float | None
    spacing_between_slices: float | None

    @property
    def label(self) -> str:
        if self.number_of_frames > 1:
            return f"{self.path} (frame {self.frame_index + 1})"
        return self.path


# ---------------------------------------------------------------- file reading
def _list_files(folder: Path) -> list[Path]:
    files: list[Path] = []
    for root, dirs, names in os.walk(folder):
        dirs.sort()
        for name in sorted(names):
            files.append(Path(root) / name)
    return files


def _read(path: Path, *, pixels: bool) -> Header | None:
    """Read one file once; None when it is not DICOM; UnreadableFileError when it is broken.

    Uncompressed single-frame little-endian images get a :class:`NativeHeader` (fast,
    see :mod:`navapp.imaging.dicom_native`); everything else a pydicom Dataset parsed
    from the same bytes.
    """
    try:
        with path.open("rb") as fh:
            head = fh.read(132)
            if len(head) < 132 or head[128:132] != b"DICM":
                # No DICOM preamble: pydicom (force off) would refuse it too. Checked
                # before reading the rest, so a large foreign file costs nothing.
                return None
            data = head + fh.read()
    except OSError as exc:
        raise UnreadableFileError(f"{path}: cannot read ({exc.strerror or exc})") from exc
    native = read_native_header(path, data)
    if native is not None:
        return native
    try:
        return pydicom.dcmread(io.BytesIO(data), stop_before_pixels=not pixels)
    except InvalidDicomError:
        return None
    except (OSError, EOFError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise UnreadableFileError(f"{path}: unreadable DICOM file ({exc})") from exc


def _pydicom_dataset(header: Header, *, pixels: bool = False) -> Dataset:
    """The pydicom Dataset of a header (parsed from its bytes for a NativeHeader)."""
    if not isinstance(header, NativeHeader):
        return header
    if pixels:
        return pydicom.dcmread(io.BytesIO(header.data))
    if header.dataset is None:
        header.dataset = pydicom.dcmread(io.BytesIO(header.data), stop_before_pixels=True)
    return header.dataset


def _is_image(ds: Header) -> bool:
    return _ROWS in ds and _COLUMNS in ds


# SOP classes that always carry an image: such a file without Rows/Columns was cut short
# (pydicom returns the elements read before the end of a truncated file).
_IMAGE_SOP_CLASSES = {
    "1.2.840.10008.5.1.4.1.1.2",  # CT Image Storage
    "1.2.840.10008.5.1.4.1.1.2.1",  # Enhanced CT
    "1.2.840.10008.5.1.4.1.1.2.2",  # Legacy Converted Enhanced CT
    "1.2.840.10008.5.1.4.1.1.4",  # MR Image Storage
    "1.2.840.10008.5.1.4.1.1.4.1",  # Enhanced MR
    "1.2.840.10008.5.1.4.1.1.4.3",  # Enhanced MR Color
    "1.2.840.10008.5.1.4.1.1.4.4",  # Legacy Converted Enhanced MR
    "1.2.840.10008.5.1.4.1.1.7",  # Secondary Capture
    "1.2.840.10008.5.1.4.1.1.7.2",  # Multi-frame Grayscale Byte SC
    "1.2.840.10008.5.1.4.1.1.7.3",  # Multi-frame Grayscale Word SC
    "1.2.840.10008.5.1.4.1.1.128",  # PET
    "1.2.840.10008.5.1.4.1.1.130",  # Enhanced PET
}


def _check_not_truncated(path: Path, ds: Dataset) -> None:
    """Raise UnreadableFileError for a DICOM file that should hold an image but stops short."""
    meta = getattr(ds, "file_meta", None)
    sop_class = _raw_str(ds, 0x00080016) or (
        str(meta.get("MediaStorageSOPClassUID", "")) if meta is not None else ""
    )
    if len(ds) == 0 or sop_class in _IMAGE_SOP_CLASSES:
        raise UnreadableFileError(
            f"{path}: incomplete DICOM file (no image attributes after {len(ds)} elements; "
            "truncated?)"
        )


# Tags read on every file. They are parsed from pydicom's raw elements
# (Dataset.get_item), which skips pydicom's per-element conversion machinery: that
# conversion costs more than reading the file.
_SOP_INSTANCE_UID = 0x00080018
_MODALITY = 0x00080060
_SERIES_INSTANCE_UID = 0x0020000E
_SERIES_NUMBER = 0x00200011
_PHOTOMETRIC = 0x00280004
_IMAGE_POSITION = 0x00200032
_IMAGE_ORIENTATION = 0x00200037
_SLICE_THICKNESS = 0x00180050
_SPACING_BETWEEN_SLICES = 0x00180088
_SAMPLES_PER_PIXEL = 0x00280002
_NUMBER_OF_FRAMES = 0x00280008
_ROWS = 0x00280010
_COLUMNS = 0x00280011
_PIXEL_SPACING = 0x00280030
_BITS_ALLOCATED = 0x00280100
_BITS_STORED = 0x00280101
_PIXEL_REPRESENTATION = 0x00280103
_RESCALE_INTERCEPT = 0x00281052
_RESCALE_SLOPE = 0x00281053
_PER_FRAME_GROUPS = 0x52009230
_SHARED_GROUPS = 0x52009229
_PIXEL_DATA = 0x7FE00010


def _raw_text(ds: Header, tag: int) -> list[str] | None:
    """Backslash-separated ASCII values (DS, IS, UI, CS) of ``tag``; None when absent/empty."""
    if isinstance(ds, NativeHeader):
        raw = ds.elements.get(tag)
        if not raw:
            return None
        text = raw.decode("latin-1").strip(" \x00")
        return [v.strip(" \x00") for v in text.split("\\")] if text else None
    elem = ds.get_item(tag)
    if elem is None:
        return None
    if isinstance(elem, RawDataElement):
        raw = elem.value
        if not raw:
            return None
        text = raw.decode("latin-1").strip(" \x00")
        return [v.strip(" \x00") for v in text.split("\\")] if text else None
    value = elem.value
    if value is None or value == "":
        return None
    if isinstance(value, list | tuple | MultiValue):
        return [str(v) for v in value]
    return [str(value)]


def _raw_str(ds: Header, tag: int) -> str:
    values = _raw_text(ds, tag)
    return "\\".join(values) if values else ""


def _raw_uint(ds: Header, tag: int, default: int | None = None) -> int | None:
    """An unsigned short (US) element such as Rows; ``default`` when absent."""
    if isinstance(ds, NativeHeader):
        raw = ds.elements.get(tag)
        return int.from_bytes(raw[:2], "little") if raw and len(raw) >= 2 else default
    elem = ds.get_item(tag)
    if elem is None:
        return default
    if isinstance(elem, RawDataElement):
        raw = elem.value
        if not raw or len(raw) < 2:
            return default
        return int.from_bytes(raw[:2], "little" if elem.is_little_endian else "big")
    value = elem.value
    return default if value is None or value == "" else int(value)


def _text(ds: Header, keyword: str) -> str:
    """A tag's value as text, decoded by pydicom (character sets, person names)."""
    value = _pydicom_dataset(ds).get(keyword, "")
    return "" if value is None else str(value).strip()


def _series_uid(path: Path, ds: Header) -> str:
    uid = _raw_str(ds, _SERIES_INSTANCE_UID)
    if not uid:
        raise UnreadableFileError(f"{path}: DICOM image without SeriesInstanceUID (0020,000E)")
    return uid


@dataclass
class _RawScan:
    by_series: dict[str, list[tuple[Path, Header]]]
    non_dicom: list[Path]
    non_image: list[Path]
    unreadable: list[tuple[Path, str]]


def _scan(files: list[Path], *, pixels: bool, reporter: ProgressReporter, strict: bool) -> _RawScan:
    scan = _RawScan({}, [], [], [])
    total = max(len(files), 1)
    for n, path in enumerate(files):
        reporter.report(n / total, f"reading {path.name}")
        try:
            ds = _read(path, pixels=pixels)
            if ds is None:
                scan.non_dicom.append(path)
                continue
            if not _is_image(ds):
                _check_not_truncated(path, ds)
                scan.non_image.append(path)
                continue
            uid = _series_uid(path, ds)
        except UnreadableFileError as exc:
            if strict:
                raise
            scan.unreadable.append((path, str(exc)))
            continue
        scan.by_series.setdefault(uid, []).append((path, ds))
    reporter.report(1.0, f"read {len(files)} files")
    return scan


def _frame_count(path: Path, ds: Header) -> int:
    try:
        values = _raw_text(ds, _NUMBER_OF_FRAMES)
        return max(int(values[0]), 1) if values else 1
    except (TypeError, ValueError) as exc:
        raise UnreadableFileError(f"{path}: invalid NumberOfFrames ({exc})") from exc


def _series_infos(by_series: dict[str, list[tuple[Path, Header]]]) -> list[SeriesInfo]:
    infos = []
    for uid, items in by_series.items():
        _, first = items[0]
        frames = sum(_frame_count(p, d) for p, d in items)
        number = _raw_text(first, _SERIES_NUMBER)
        try:
            series_number = int(float(number[0])) if number else None
        except (TypeError, ValueError):
            series_number = None
        infos.append(
            SeriesInfo(
                uid=uid,
                description=_text(first, "SeriesDescription"),
                modality=_raw_str(first, _MODALITY),
                number_of_files=len(items),
                size_bytes=sum(p.stat().st_size for p, _ in items),
                number_of_frames=frames,
                series_number=series_number,
                rows=int(_raw_uint(first, _ROWS, 0)),
                columns=int(_raw_uint(first, _COLUMNS, 0)),
                files=tuple(sorted(str(p) for p, _ in items)),
            )
        )
    infos.sort(
        key=lambda s: (
            s.modality.upper() != "MR",
            -s.number_of_frames,
            -s.size_bytes,
            s.series_number if s.series_number is not None else 1 << 30,
            s.uid,
        )
    )
    return infos


def _check_folder(folder) -> Path:
    path = Path(folder)
    if not path.exists():
        raise VolumeLoadError(f"{path}: no such folder")
    if not path.is_dir():
        raise VolumeLoadError(f"{path}: not a folder")
    return path


def scan_dicom_folder(
    folder, progress: ProgressCallback | None = None, cancel: CancelCallback | None = None
) -> DicomFolderScan:
    """Read the headers of every file under ``folder`` (pixels skipped) and list its series.

    Unreadable files are reported in the result, not raised.
    """
    path = _check_folder(folder)
    reporter = ProgressReporter(progress, cancel)
    files = _list_files(path)
    raw = _scan(files, pixels=False, reporter=reporter.sub(0.0, 0.99), strict=False)
    infos = _series_infos(raw.by_series)
    reporter.report(1.0, f"found {len(infos)} series")
    return DicomFolderScan(
        folder=str(path),
        series=tuple(infos),
        non_dicom_files=tuple(str(p) for p in raw.non_dicom),
        non_image_files=tuple(str(p) for p in raw.non_image),
        unreadable_files=tuple((str(p), r) for p, r in raw.unreadable),
    )


def list_dicom_series(
    folder, progress: ProgressCallback | None = None, cancel: CancelCallback | None = None
) -> list[SeriesInfo]:
    """The image series under ``folder``, default choice first (see :func:`scan_dicom_folder`)."""
    return list(scan_dicom_folder(folder, progress, cancel).series)


# ------------------------------------------------------------ frame geometry
def _group_value(item: Dataset | None, sequence: str, keyword: str):
    if item is None or sequence not in item:
        return None
    seq = item[sequence].value
    if not seq:
        return None
    return seq[0].get(keyword, None)


def _floats(path: str, keyword: str, value, count: int) -> np.ndarray:
    if value is None:
        raise DicomSeriesError(f"{path}: missing {keyword}, cannot place the image in space")
    try:
        arr = np.array([float(v) for v in value], dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise DicomSeriesError(f"{path}: invalid {keyword} {value!r}") from exc
    if arr.shape != (count,) or not np.all(np.isfinite(arr)):
        raise DicomSeriesError(f"{path}: {keyword} needs {count} finite numbers, got {value!r}")
    return arr


def _optional_float(value) -> float | None:
    if value is None or value == "":
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if np.isfinite(v) and v > 0 else None


def _rescale(value, default: float) -> float:
    if value is None or value == "":
        return default
    return float(value)


def _classic_frame(path: Path, ds: Header, rows: int, columns: int, sop_uid: str) -> _Frame:
    """The one frame of a single-frame image, geometry from top-level tags."""
    name = str(path)
    position = _floats(name, "ImagePositionPatient", _raw_text(ds, _IMAGE_POSITION), 3)
    orientation = _floats(name, "ImageOrientationPatient", _raw_text(ds, _IMAGE_ORIENTATION), 6)
    spacing = _floats(name, "PixelSpacing", _raw_text(ds, _PIXEL_SPACING), 2)
    row_dir, col_dir = _unit_directions(name, orientation, spacing)
    slope = _raw_text(ds, _RESCALE_SLOPE)
    intercept = _raw_text(ds, _RESCALE_INTERCEPT)
    thickness = _raw_text(ds, _SLICE_THICKNESS)
    between = _raw_text(ds, _SPACING_BETWEEN_SLICES)
    return _Frame(
        path=name,
        dataset=ds,
        frame_index=0,
        number_of_frames=1,
        sop_uid=sop_uid,
        position=position,
        row_direction=row_dir,
        column_direction=col_dir,
        pixel_spacing=(float(spacing[0]), float(spacing[1])),
        rows=rows,
        columns=columns,
        slope=_rescale(slope[0] if slope else None, 1.0),
        intercept=_rescale(intercept[0] if intercept else None, 0.0),
        slice_thickness=_optional_float(thickness[0] if thickness else None),
        spacing_between_slices=_optional_float(between[0] if between else None),
    )


def _unit_directions(label: str, orientation: np.ndarray, spacing: np.ndarray):
    if not np.all(spacing > 0):
        raise DicomSeriesError(f"{label}: PixelSpacing must be positive, got {spacing.tolist()}")
    row_dir, col_dir = orientation[:3], orientation[3:]
    nr, nc = np.linalg.norm(row_dir), np.linalg.norm(col_dir)
    if nr < 1e-6 or nc < 1e-6:
        raise DicomSeriesError(f"{label}: ImageOrientationPatient has a zero vector")
    row_dir, col_dir = row_dir / nr, col_dir / nc
    if abs(float(np.dot(row_dir, col_dir))) > 1e-3:
        raise DicomSeriesError(
            f"{label}: ImageOrientationPatient row and column are not orthogonal"
        )
    return row_dir, col_dir


def _frames_of(path: Path, ds: Header) -> list[_Frame]:
    """Every frame of one file with its geometry; DicomSeriesError for missing geometry."""
    name = str(path)
    try:
        n_frames = _frame_count(path, ds)
        rows, columns = _raw_uint(ds, _ROWS), _raw_uint(ds, _COLUMNS)
        if not rows or not columns:
            raise UnreadableFileError(f"{name}: Rows/Columns missing or zero")
        sop_uid = _raw_str(ds, _SOP_INSTANCE_UID)
        if n_frames == 1 and _PER_FRAME_GROUPS not in ds:
            return [_classic_frame(path, ds, rows, columns, sop_uid)]
        per_frame = ds.get("PerFrameFunctionalGroupsSequence", None)
        shared_seq = ds.get("SharedFunctionalGroupsSequence", None)
        shared = shared_seq[0] if shared_seq else None
        if per_frame is None:
            raise DicomSeriesError(
                f"{name}: multi-frame file ({n_frames} frames) without "
                "PerFrameFunctionalGroupsSequence / PlanePositionSequence: "
                "the frames cannot be placed in space"
            )
        if len(per_frame) != n_frames:
            raise DicomSeriesError(
                f"{name}: PerFrameFunctionalGroupsSequence has {len(per_frame)} items "
                f"for {n_frames} frames"
            )
        frames = []
        for f in range(n_frames):
            item = per_frame[f] if per_frame is not None else None

            def lookup(sequence: str, keyword: str, item=item):
                for source in (item, shared):
                    value = _group_value(source, sequence, keyword)
                    if value is not None:
                        return value
                return ds.get(keyword, None)

            label = f"{name} (frame {f + 1})" if n_frames > 1 else name
            position = _floats(
                label,
                "ImagePositionPatient",
                lookup("PlanePositionSequence", "ImagePositionPatient"),
                3,
            )
            orientation = _floats(
                label,
                "ImageOrientationPatient",
                lookup("PlaneOrientationSequence", "ImageOrientationPatient"),
                6,
            )
            spacing = _floats(
                label, "PixelSpacing", lookup("PixelMeasuresSequence", "PixelSpacing"), 2
            )
            row_dir, col_dir = _unit_directions(label, orientation, spacing)
            frames.append(
                _Frame(
                    path=name,
                    dataset=ds,
                    frame_index=f,
                    number_of_frames=n_frames,
                    sop_uid=sop_uid,
                    position=position,
                    row_direction=row_dir,
                    column_direction=col_dir,
                    pixel_spacing=(float(spacing[0]), float(spacing[1])),
                    rows=rows,
                    columns=columns,
                    slope=_rescale(lookup("PixelValueTransformationSequence", "RescaleSlope"), 1.0),
                    intercept=_rescale(
                        lookup("PixelValueTransformationSequence", "RescaleIntercept"), 0.0
                    ),
                    slice_thickness=_optional_float(
                        lookup("PixelMeasuresSequence", "SliceThickness")
                    ),
                    spacing_between_slices=_optional_float(
                        lookup("PixelMeasuresSequence", "SpacingBetweenSlices")
                    ),
                )
            )
        return frames
    except DicomSeriesError:
        raise
    except (ValueError, TypeError, KeyError, AttributeError, OSError, EOFError) as exc:
        raise UnreadableFileError(f"{name}: unreadable DICOM header ({exc})") from exc


def _describe(frames: list[_Frame], limit: int = 3) -> str:
    paths = sorted({f.label for f in frames})
    shown = ", ".join(paths[:limit])
    more = f" and {len(paths) - limit} more" if len(paths) > limit else ""
    return f"{shown}{more}"


def _check_uniform(frames: list[_Frame], where: str) -> None:
    """Refuse mixed sizes, orientations and pixel spacings within a series."""
    ref = frames[0]
    sizes: dict[tuple[int, int], list[_Frame]] = {}
    for f in frames:
        sizes.setdefault((f.rows, f.columns), []).append(f)
    if len(sizes) > 1:
        parts = "; ".join(
            f"{r}x{c} in {len(fs)} frame(s): {_describe(fs)}" for (r, c), fs in sizes.items()
        )
        raise DicomSeriesError(
            f"{where}: mixed image sizes (rows x columns) in one series: {parts}"
        )
    odd = [
        f
        for f in frames
        if np.max(np.abs(f.row_direction - ref.row_direction)) > _ORIENTATION_TOLERANCE
        or np.max(np.abs(f.column_direction - ref.column_direction)) > _ORIENTATION_TOLERANCE
    ]
    if odd:
        raise DicomSeriesError(
            f"{where}: mixed orientations in one series: {_describe(odd)} differ from "
            f"{ref.label} (ImageOrientationPatient "
            f"{np.round(np.r_[ref.row_direction, ref.column_direction], 4).tolist()})"
        )
    ref_spacing = np.asarray(ref.pixel_spacing)
    odd = [
        f
        for f in frames
        if np.max(np.abs(np.asarray(f.pixel_spacing) - ref_spacing) / ref_spacing)
        > _SPACING_TOLERANCE
    ]
    if odd:
        raise DicomSeriesError(
            f"{where}: mixed pixel spacings in one series: {_describe(odd)} differ from "
            f"{ref.label} (PixelSpacing {list(ref.pixel_spacing)})"
        )


def _slice_tolerance(spacing: float) -> float:
    """How far (mm) a slice may sit from its place on a uniform grid."""
    return 0.01 + 0.01 * spacing


@dataclass
class _Stack:
    frames: list[_Frame]
    ijk_to_lps: np.ndarray
    resample_positions: np.ndarray | None  # target distances along the normal, or None
    distances: np.ndarray  # (n,) distance of each sorted frame along the normal
    warnings: list[str]


def _stack(frames: list[_Frame], where: str, irregular: str) -> _Stack:
    """Sort frames along the normal, run the position checks and build the affine."""
    warnings: list[str] = []
    _check_uniform(frames, where)
    ref = frames[0]
    normal = np.cross(ref.row_direction, ref.column_direction)
    normal /= np.linalg.norm(normal)
    distances = np.array([float(np.dot(f.position, normal)) for f in frames])
    order = np.argsort(distances, kind="stable")
    frames = [frames[i] for i in order]
    distances = distances[order]

    # Duplicated positions.
    kept_frames: list[_Frame] = [frames[0]]
    kept_d: list[float] = [float(distances[0])]
    for f, d in zip(frames[1:], distances[1:], strict=True):
        prev = kept_frames[-1]
        if abs(d - kept_d[-1]) < 0.01 and np.allclose(f.position, prev.position, atol=0.01):
            if f.sop_uid and f.sop_uid == prev.sop_uid and f.frame_index == prev.frame_index:
                warnings.append(
                    f"{f.label} is a copy of {prev.label} (same SOPInstanceUID); copy ignored"
                )
                continue
            raise DicomSeriesError(
                f"{where}: duplicated slice position {np.round(f.position, 3).tolist()} mm "
                f"in {prev.label} and {f.label} (two different images at one place: "
                "several echoes, time points or repeated acquisitions in one series?)"
            )
        kept_frames.append(f)
        kept_d.append(float(d))
    frames = kept_frames
    distances = np.asarray(kept_d)

    row_spacing, col_spacing = ref.pixel_spacing
    affine = np.eye(4)
    affine[:3, 0] = ref.row_direction * col_spacing
    affine[:3, 1] = ref.column_direction * row_spacing
    affine[:3, 3] = frames[0].position
    resample = None
    if len(frames) == 1:
        thickness = ref.spacing_between_slices or ref.slice_thickness
        if thickness is None:
            thickness = 1.0
            warnings.append(
                f"{ref.label}: single slice without SliceThickness or SpacingBetweenSlices; "
                "using 1 mm"
            )
        affine[:3, 2] = normal * thickness
        return _Stack(frames, affine, None, distances, warnings)

    steps = np.diff(distances)
    spacing = float(np.median(steps))
    tol = _slice_tolerance(spacing)
    bad = np.nonzero(np.abs(steps - spacing) > tol)[0]
    if bad.size:
        details = "; ".join(
            f"{steps[b]:.3f} mm between {frames[b].label} and {frames[b + 1].label}"
            for b in bad[:3]
        )
        more = f" (and {bad.size - 3} more)" if bad.size > 3 else ""
        if irregular == "refuse":
            gaps = int(np.sum(np.rint(steps[bad] / spacing) >= 2))
            kind = "missing slice(s)" if gaps else "non-uniform slice spacing"
            raise DicomSeriesError(
                f"{where}: {kind}: slices should be {spacing:.3f} mm apart, found {details}{more}. "
                "Refusing to stack them (positions would be wrong); "
                "load with irregular='resample' to interpolate onto a uniform grid"
            )
        count = int(np.floor((distances[-1] - distances[0]) / spacing + 1e-6)) + 1
        resample = distances[0] + spacing * np.arange(count)
        warnings.append(
            f"{where}: irregular slice spacing ({details}{more}); resampled {len(frames)} slices "
            f"onto {count} slices {spacing:.3f} mm apart by linear interpolation along the normal"
        )

    # Slice origins must lie on one line; its direction may differ from the normal (tilt).
    span = distances[-1] - distances[0]
    line = (frames[-1].position - frames[0].position) / span  # mm per mm along the normal
    expected = frames[0].position + np.outer(distances - distances[0], line)
    actual = np.array([f.position for f in frames])
    off = np.linalg.norm(actual - expected, axis=1)
    worst = int(np.argmax(off))
    if off[worst] > tol:
        raise DicomSeriesError(
            f"{where}: slice positions do not lie on one line: {frames[worst].label} is "
            f"{off[worst]:.3f} mm off the line through the first and last slice"
        )
    affine[:3, 2] = line * spacing
    tilt = float(np.degrees(np.arccos(min(1.0, 1.0 / np.linalg.norm(line)))))
    if tilt > 0.01:
        warnings.append(
            f"{where}: slices are offset in-plane along the stack (gantry tilt {tilt:.2f} deg); "
            "the volume affine is sheared"
        )
    return _Stack(frames, affine, resample, distances, warnings)


# -------------------------------------------------------------- pixel decoding
def _native_dtype(ds: Header) -> np.dtype | None:
    """numpy dtype for pixel bytes we can take as they are, else None (use pydicom)."""
    if isinstance(ds, NativeHeader):
        ts = ds.transfer_syntax
    else:
        meta = getattr(ds, "file_meta", None)
        ts = str(meta.get("TransferSyntaxUID", "")) if meta is not None else ""
    if ts not in _NATIVE_LITTLE_ENDIAN or _PIXEL_DATA not in ds:
        return None
    if _raw_uint(ds, _SAMPLES_PER_PIXEL, 1) != 1:
        return None
    bits = _raw_uint(ds, _BITS_ALLOCATED, 0)
    stored = _raw_uint(ds, _BITS_STORED, bits)
    signed = _raw_uint(ds, _PIXEL_REPRESENTATION, 0) == 1
    if bits not in (8, 16) or (signed and stored != bits):
        return None
    return np.dtype(("<i" if signed else "<u") + str(bits // 8))


def _decode(ds: Header, path: str, n_frames: int, rows: int, columns: int) -> np.ndarray:
    """(frames, rows, columns) stored values of one file."""
    try:
        dtype = _native_dtype(ds)
        if dtype is not None:
            if isinstance(ds, NativeHeader):
                data = ds.pixel_data
            else:
                elem = ds.get_item(_PIXEL_DATA)
                data = elem.value if elem is not None else None
                if not isinstance(data, bytes | bytearray | memoryview):
                    data = ds.PixelData
            expected = n_frames * rows * columns * dtype.itemsize
            if len(data) < expected:
                raise UnreadableFileError(
                    f"{path}: pixel data is truncated ({len(data)} bytes, expected {expected} "
                    f"for {n_frames} frame(s) of {rows}x{columns} at {dtype.itemsize * 8} bits)"
                )
            return np.frombuffer(data, dtype=dtype, count=n_frames * rows * columns).reshape(
                n_frames, rows, columns
            )
        if _PIXEL_DATA not in ds:
            raise UnreadableFileError(f"{path}: no PixelData (7FE0,0010)")
        samples = _raw_uint(ds, _SAMPLES_PER_PIXEL, 1)
        if samples != 1:
            raise UnreadableFileError(
                f"{path}: colour image (SamplesPerPixel {samples}), expected a greyscale MR image"
            )
        arr = _pydicom_dataset(ds, pixels=True).pixel_array
    except UnreadableFileError:
        raise
    except Exception as exc:  # pydicom's handlers raise many types for corrupt data
        raise UnreadableFileError(f"{path}: cannot decode pixel data ({exc})") from exc
    arr = np.asarray(arr)
    if arr.ndim == 2:
        arr = arr[np.newaxis]
    if arr.shape != (n_frames, rows, columns):
        raise UnreadableFileError(
            f"{path}: decoded pixel data has shape {arr.shape}, expected "
            f"({n_frames}, {rows}, {columns})"
        )
    return arr


def _fill(stack: _Stack, reporter: ProgressReporter) -> np.ndarray:
    """Decode the sorted frames into a float32 (k, j, i) array, rescaled."""
    frames = stack.frames
    ref = frames[0]
    voxels = np.empty((len(frames), ref.rows, ref.columns), dtype=np.float32)
    decoded: dict[int, np.ndarray] = {}
    total = len(frames)
    for k, f in enumerate(frames):
        reporter.report(k / total, "decoding pixels")
        key = id(f.dataset)
        arr = decoded.get(key)
        if arr is None:
            arr = _decode(f.dataset, f.path, f.number_of_frames, f.rows, f.columns)
            if f.number_of_frames > 1:
                decoded[key] = arr
        out = voxels[k]
        if f.slope != 1.0:
            np.multiply(arr[f.frame_index], np.float32(f.slope), out=out, casting="unsafe")
        else:
            out[...] = arr[f.frame_index]
        if f.intercept != 0.0:
            out += np.float32(f.intercept)
    reporter.report(1.0, "decoded pixels")
    return voxels


def _resample(voxels: np.ndarray, distances: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Linear interpolation along k from slices at ``distances`` to ``targets`` (both mm)."""
    out = np.empty((len(targets), *voxels.shape[1:]), dtype=np.float32)
    upper = np.clip(np.searchsorted(distances, targets, side="left"), 1, len(distances) - 1)
    for t, (target, hi) in enumerate(zip(targets, upper, strict=True)):
        lo = hi - 1
        d0, d1 = distances[lo], distances[hi]
        w = 0.0 if d1 == d0 else float(np.clip((target - d0) / (d1 - d0), 0.0, 1.0))
        if w <= 1e-6:
            out[t] = voxels[lo]
        elif w >= 1 - 1e-6:
            out[t] = voxels[hi]
        else:
            np.multiply(voxels[lo], np.float32(1.0 - w), out=out[t])
            out[t] += np.float32(w) * voxels[hi]
    return out


# ---------------------------------------------------------------- assembling
def _metadata(header: Header, source: str, warnings: Iterable[str]) -> VolumeMetadata:
    ds = _pydicom_dataset(header)
    return VolumeMetadata(
        patient_name=_text(ds, "PatientName"),
        patient_id=_text(ds, "PatientID"),
        study_description=_text(ds, "StudyDescription"),
        series_description=_text(ds, "SeriesDescription"),
        modality=_text(ds, "Modality"),
        series_uid=_text(ds, "SeriesInstanceUID"),
        source=source,
        warnings=tuple(warnings),
    )


def _build(
    items: list[tuple[Path, Header]],
    where: str,
    source: str,
    irregular: str,
    warnings: list[str],
    reporter: ProgressReporter,
) -> Volume:
    if irregular not in _IRREGULAR_MODES:
        raise VolumeLoadError(f"irregular must be one of {_IRREGULAR_MODES}, got {irregular!r}")
    frames: list[_Frame] = []
    for path, ds in items:
        frames.extend(_frames_of(path, ds))
    stack = _stack(frames, where, irregular)
    reporter.report(0.0, "decoding pixels")
    voxels = _fill(stack, reporter.sub(0.0, 0.95))
    if stack.resample_positions is not None:
        voxels = _resample(voxels, stack.distances, stack.resample_positions)
    photometric = _raw_str(stack.frames[0].dataset, _PHOTOMETRIC)
    all_warnings = [*warnings, *stack.warnings]
    if photometric == "MONOCHROME1":
        all_warnings.append(
            f"{where}: PhotometricInterpretation MONOCHROME1 (low values display bright); "
            "values kept as stored"
        )
    volume = Volume(
        voxels, stack.ijk_to_lps, _metadata(stack.frames[0].dataset, source, all_warnings)
    )
    reporter.report(1.0, f"loaded {volume.shape[0]} slices")
    return volume


def load_dicom_folder(
    folder,
    *,
    series_uid: str | None = None,
    irregular: str = "refuse",
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
) -> Volume:
    """Load one series from a folder of DICOM files (see the module docstring for the rules).

    Args:
        folder: folder searched recursively.
        series_uid: SeriesInstanceUID to load; default the largest MR series.
        irregular: "refuse" (default) or "resample" for gaps / non-uniform spacing.
        progress, cancel: see :mod:`navapp.imaging.progress`.

    Raises:
        VolumeLoadError: no such folder, no image series, unknown ``series_uid``.
        UnreadableFileError: a file that cannot be parsed or decoded (named).
        DicomSeriesError: an inconsistent series (named files).
        LoadCancelled: ``cancel()`` returned True.
    """
    path = _check_folder(folder)
    reporter = ProgressReporter(progress, cancel)
    reporter.report(0.0, f"listing {path}")
    files = _list_files(path)
    raw = _scan(files, pixels=True, reporter=reporter.sub(0.0, 0.6), strict=True)
    warnings: list[str] = []
    if raw.non_dicom:
        names = ", ".join(p.name for p in raw.non_dicom[:5])
        more = " ..." if len(raw.non_dicom) > 5 else ""
        warnings.append(f"{len(raw.non_dicom)} non-DICOM file(s) ignored: {names}{more}")
    if raw.non_image:
        names = ", ".join(p.name for p in raw.non_image[:5])
        warnings.append(f"{len(raw.non_image)} DICOM file(s) without an image ignored: {names}")
    if not raw.by_series:
        raise VolumeLoadError(
            f"{path}: no DICOM image found ({len(files)} files, "
            f"{len(raw.non_dicom)} not DICOM, {len(raw.non_image)} without an image)"
        )
    infos = _series_infos(raw.by_series)
    if series_uid is None:
        chosen = infos[0]
        if chosen.modality.upper() != "MR":
            warnings.append(f"no MR series found; loading the largest {chosen.modality} series")
    else:
        matches = [s for s in infos if s.uid == str(series_uid)]
        if not matches:
            available = "; ".join(f"{s.uid} ({s.description or s.modality})" for s in infos)
            raise VolumeLoadError(f"{path}: no series {series_uid}; available: {available}")
        chosen = matches[0]
    others = [s for s in infos if s.uid != chosen.uid]
    if others:
        listed = "; ".join(
            f"{s.uid} ({s.modality} '{s.description}', {s.number_of_frames} frames)" for s in others
        )
        warnings.append(f"{len(others)} other series in the folder not loaded: {listed}")
    items = raw.by_series[chosen.uid]
    where = f"{path} series {chosen.uid}"
    return _build(items, where, str(path), irregular, warnings, reporter.sub(0.6, 1.0))


def load_dicom_file(
    path,
    *,
    irregular: str = "refuse",
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
) -> Volume:
    """Load one DICOM file: an Enhanced (multi-frame) MR volume, or a single slice."""
    file_path = Path(path)
    reporter = ProgressReporter(progress, cancel)
    reporter.report(0.0, f"reading {file_path.name}")
    if not file_path.is_file():
        raise VolumeLoadError(f"{file_path}: no such file")
    ds = _read(file_path, pixels=True)
    if ds is None:
        raise VolumeLoadError(f"{file_path}: not a DICOM file (no DICM preamble)")
    if not _is_image(ds):
        _check_not_truncated(file_path, ds)
        raise VolumeLoadError(f"{file_path}: DICOM file without an image (no Rows/Columns)")
    _series_uid(file_path, ds)
    return _build(
        [(file_path, ds)], str(file_path), str(file_path), irregular, [], reporter.sub(0.2, 1.0)
    )
