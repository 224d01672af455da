"""Tracking sequences at rest: the navapp-sequence/1 folder format.

A sequence is what one needle insertion leaves behind (see
``shared/specs/tracking-sequence.md``)::

    SEQUENCE_DIR/
      frames/            one 2D MR image per DICOM file, any file names, ordered by InstanceNumber
      kinematics.json    what the robot knows (LPS mm); required
      truth.json         the real needle, for evaluation only; optional

and the tracker writes ``results.csv``. This module reads and writes all four,
and defines :class:`Frame`, the one 2D-image-with-geometry type shared by the
tracker, the scanner link and the scene.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import logging
import math
import os
import secrets
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from navapp.errors import InputError
from navapp.geometry import GeometryError, PlaneGeometry, normalize

__all__ = [
    "RESULTS_HEADER",
    "Curvature",
    "Frame",
    "KinematicFrame",
    "Kinematics",
    "ResultRow",
    "SequenceError",
    "TrackingSequence",
    "Truth",
    "TruthFrame",
    "load_kinematics",
    "load_truth",
    "read_dicom_frame",
    "read_results",
    "write_dicom_frame",
    "write_kinematics",
    "write_results",
    "write_sequence",
    "write_truth",
]

KINEMATICS_FORMAT = "navapp-kinematics/1"
TRUTH_FORMAT = "navapp-truth/1"
RESULTS_HEADER = (
    "instance",
    "status",
    "tip_x",
    "tip_y",
    "tip_z",
    "tip_col",
    "tip_row",
    "dir_x",
    "dir_y",
    "dir_z",
    "time_ms",
)
RESULT_STATUSES = ("tracked", "predicted", "lost")

_log = logging.getLogger(__name__)


class SequenceError(InputError):
    """A sequence folder, frame file, kinematics or truth file that cannot be used."""


# --------------------------------------------------------------------------- frames
@dataclass(frozen=True, eq=False)
class Frame:
    """One real-time 2D MR image placed in patient space.

    Attributes:
        pixels: (rows, columns) float32, rescaled values (RescaleSlope/Intercept applied).
        geometry: where the pixels lie, LPS mm.
        instance: InstanceNumber (frame order within a sequence).
        time_s: acquisition time in seconds when known.
        source: file name or device the frame came from, for messages.
    """

    pixels: np.ndarray
    geometry: PlaneGeometry
    instance: int = 0
    time_s: float | None = None
    source: str = ""

    def __post_init__(self) -> None:
        pixels = np.asarray(self.pixels)
        if pixels.ndim != 2:
            raise SequenceError(
                f"{self.source or 'frame'}: expected a 2D image, got {pixels.shape}"
            )
        if pixels.dtype != np.float32:
            pixels = pixels.astype(np.float32)
        if pixels.shape != self.geometry.shape:
            raise SequenceError(
                f"{self.source or 'frame'}: pixel array {pixels.shape} does not match "
                f"geometry {self.geometry.shape}"
            )
        object.__setattr__(self, "pixels", pixels)


def _dicom_module():
    import pydicom

    return pydicom


#: Transfer syntaxes whose pixel data are stored as is: their byte count is known from the header.
_UNCOMPRESSED_SYNTAXES = frozenset(
    {
        "1.2.840.10008.1.2",  # implicit VR little endian
        "1.2.840.10008.1.2.1",  # explicit VR little endian
        "1.2.840.10008.1.2.2",  # explicit VR big endian
    }
)
_MEDIA_STORAGE_DIRECTORY = "1.2.840.10008.1.3.10"  # a DICOMDIR: an index, not an image
_PIXEL_DATA_TAGS = (0x7FE00010, 0x7FE00008, 0x7FE00009)  # PixelData, Float, DoubleFloat
_TAGS = {
    "ImagePositionPatient": (0x00200032, "(0020,0032)"),
    "ImageOrientationPatient": (0x00200037, "(0020,0037)"),
    "PixelSpacing": (0x00280030, "(0028,0030)"),
    "InstanceNumber": (0x00200013, "(0020,0013)"),
    "RescaleSlope": (0x00281053, "(0028,1053)"),
    "RescaleIntercept": (0x00281052, "(0028,1052)"),
    "TriggerTime": (0x00181060, "(0018,1060)"),
    "NumberOfFrames": (0x00280008, "(0028,0008)"),
}


def _tag_name(keyword: str) -> str:
    return f"{keyword} {_TAGS[keyword][1]}"


def _text_values(ds, keyword: str) -> list[str] | None:
    """The values of a text element (DS, IS) of ``ds`` as stripped strings, None when absent.

    The raw bytes are read when pydicom has not converted them yet, so an invalid value
    becomes this module's one-line message instead of pydicom's validation warnings.
    """
    elem = ds.get_item(_TAGS[keyword][0])
    if elem is None:
        return None
    value = elem.value
    if isinstance(value, bytes | bytearray):
        text = bytes(value).decode("ascii", errors="replace")
    elif value is None:
        text = ""
    elif isinstance(value, str):
        text = value
    elif isinstance(value, Sequence):  # a converted multi-valued element (MultiValue)
        text = "\\".join(str(getattr(v, "original_string", v)) for v in value)
    else:
        text = str(getattr(value, "original_string", value))
    text = text.strip(" \0")
    return [] if not text else [v.strip(" \0") for v in text.split("\\")]


def _finite_number(text: str, where: str) -> float:
    """``text`` as a finite float; a :class:`SequenceError` naming ``where`` otherwise."""
    try:
        x = float(text)
    except ValueError:
        raise SequenceError(f"{where}: {text!r} is not a number") from None
    if not math.isfinite(x):
        raise SequenceError(f"{where}: {text!r} is not a finite number")
    return x


def _numbers(values: list[str], where: str, count: int) -> list[float]:
    if len(values) != count:
        raise SequenceError(f"{where} needs {count} numbers, got {len(values)} ({values!r})")
    return [_finite_number(v, where) for v in values]


def _image_size(ds, name: str) -> tuple[int, int]:
    size = []
    for keyword, tag in (("Rows", "(0028,0010)"), ("Columns", "(0028,0011)")):
        try:
            value = ds.get(keyword)
        except Exception:  # an undecodable binary value
            value = None
        if isinstance(value, Sequence) and not isinstance(value, str | bytes):
            value = value[0] if len(value) == 1 else None
        if not isinstance(value, int) or value <= 0:
            raise SequenceError(f"{name}: {keyword} {tag} is missing or not a positive number")
        size.append(int(value))
    return size[0], size[1]


def _geometry_from_dataset(ds, name: str) -> PlaneGeometry:
    """Plane geometry from classic tags or the Enhanced MR functional groups."""
    values = {
        keyword: _text_values(ds, keyword)
        for keyword in ("ImagePositionPatient", "ImageOrientationPatient", "PixelSpacing")
    }
    groups = []
    for seq_name in ("PerFrameFunctionalGroupsSequence", "SharedFunctionalGroupsSequence"):
        seq = ds.get(seq_name)
        if seq:
            groups.append(seq[0])
    for group in groups:
        for seq_name, keyword in (
            ("PlanePositionSequence", "ImagePositionPatient"),
            ("PlaneOrientationSequence", "ImageOrientationPatient"),
            ("PixelMeasuresSequence", "PixelSpacing"),
        ):
            if values[keyword] is None and group.get(seq_name):
                values[keyword] = _text_values(group.get(seq_name)[0], keyword)
    missing = [_tag_name(k) for k, v in values.items() if not v]
    if missing:
        raise SequenceError(f"{name}: no image geometry: missing {', '.join(missing)}")
    position = _numbers(
        values["ImagePositionPatient"], f"{name}: {_tag_name('ImagePositionPatient')}", 3
    )
    orientation = _numbers(
        values["ImageOrientationPatient"], f"{name}: {_tag_name('ImageOrientationPatient')}", 6
    )
    spacing = _numbers(values["PixelSpacing"], f"{name}: {_tag_name('PixelSpacing')}", 2)
    for label, cosines in (("row", orientation[:3]), ("column", orientation[3:])):
        length = math.sqrt(sum(c * c for c in cosines))
        if abs(length - 1.0) > 1e-3:
            raise SequenceError(
                f"{name}: {_tag_name('ImageOrientationPatient')}: the {label} direction "
                f"cosines {cosines} are not a unit vector (length {length:.4g})"
            )
    if not (spacing[0] > 0 and spacing[1] > 0):
        raise SequenceError(f"{name}: {_tag_name('PixelSpacing')} must be positive, got {spacing}")
    rows, columns = _image_size(ds, name)
    try:
        return PlaneGeometry.from_dicom_values(position, orientation, spacing, rows, columns)
    except (GeometryError, TypeError, ValueError) as exc:
        raise SequenceError(f"{name}: unusable image geometry: {exc}") from None


def _instance_number(ds, name: str) -> int:
    values = _text_values(ds, "InstanceNumber")
    if values is None:
        raise SequenceError(f"{name}: missing {_tag_name('InstanceNumber')}")
    if len(values) != 1:
        raise SequenceError(
            f"{name}: {_tag_name('InstanceNumber')} must be one integer, got {values!r}"
        )
    text = values[0]
    try:
        return int(text)
    except ValueError:
        pass
    try:
        x = float(text)
    except ValueError:
        x = math.nan
    if math.isfinite(x) and x.is_integer():
        return int(x)
    raise SequenceError(f"{name}: {_tag_name('InstanceNumber')} must be an integer, got {text!r}")


def _check_single_grey_frame(ds, name: str) -> None:
    """Refuse colour and multi-frame images from their header, before decoding them."""
    samples = ds.get("SamplesPerPixel", 1)
    if isinstance(samples, int) and samples != 1:
        photometric = ds.get("PhotometricInterpretation", "")
        raise SequenceError(
            f"{name}: a colour image (SamplesPerPixel {samples}, {photometric or 'no'} "
            "PhotometricInterpretation); a sequence frame is a single-channel MR image"
        )
    frames = _text_values(ds, "NumberOfFrames")
    if frames:
        n = int(_numbers(frames[:1], f"{name}: {_tag_name('NumberOfFrames')}", 1)[0])
        if n > 1:
            raise SequenceError(f"{name}: {n} frames in one file; a sequence frame file holds one")


def _check_pixel_data(ds, path: Path) -> None:
    """The file carries pixel data, and (uncompressed) at least as many bytes as it needs."""
    if not any(tag in ds for tag in _PIXEL_DATA_TAGS):
        size = path.stat().st_size if path.exists() else 0
        raise SequenceError(
            f"{path}: DICOM file has no pixel data (PixelData (7FE0,0010)); it is not an "
            f"image or it is truncated ({size} bytes)"
        )
    meta = getattr(ds, "file_meta", None)
    syntax = str(meta.get("TransferSyntaxUID", "")) if meta is not None else ""
    if syntax not in _UNCOMPRESSED_SYNTAXES:
        return
    try:
        rows, columns = _image_size(ds, str(path))
        bits = int(ds.get("BitsAllocated", 16))
        samples = int(ds.get("SamplesPerPixel", 1))
    except (SequenceError, TypeError, ValueError):
        return  # reported with a better message by the geometry or decoding step
    needed = rows * columns * samples * max(bits, 1) // 8
    size = path.stat().st_size
    if size < needed:
        raise SequenceError(
            f"{path}: truncated DICOM file (or wrong Rows/Columns/BitsAllocated): {size} "
            f"bytes, its {rows}x{columns} {bits}-bit pixel data alone need {needed}"
        )


def _rescale(ds, name: str) -> tuple[float, float]:
    """RescaleSlope and RescaleIntercept (classic or Enhanced MR), checked."""
    sources = [ds]
    groups = ds.get("SharedFunctionalGroupsSequence")
    if groups and groups[0].get("PixelValueTransformationSequence"):
        sources.insert(0, groups[0].PixelValueTransformationSequence[0])
    result = []
    for keyword, default in (("RescaleSlope", 1.0), ("RescaleIntercept", 0.0)):
        value = default
        for source in sources:
            values = _text_values(source, keyword)
            if values:
                value = _numbers(values, f"{name}: {_tag_name(keyword)}", 1)[0]
                break
        result.append(value)
    if result[0] == 0.0:
        raise SequenceError(
            f"{name}: {_tag_name('RescaleSlope')} is 0 (every pixel would have one value)"
        )
    return result[0], result[1]


def _one_line(exc: BaseException) -> str:
    """An exception's message on one line (pydicom's list one plugin per line)."""
    return " ".join(str(exc).split()) or type(exc).__name__


class _DropDecoderErrors(logging.Filter):
    """Drops pydicom's decoder-plugin error records (each with a traceback): the
    :class:`SequenceError` raised for the frame reports the failure in one line."""

    def filter(self, record: logging.LogRecord) -> bool:
        return record.levelno < logging.ERROR or not record.name.startswith("pydicom.pixels")


@contextlib.contextmanager
def _quiet_pydicom_decoders():
    logger = logging.getLogger("pydicom")
    quiet = _DropDecoderErrors()
    handlers = [*logging.getLogger().handlers, *logger.handlers]
    for h in handlers:
        h.addFilter(quiet)
    try:
        yield
    finally:
        for h in handlers:
            h.removeFilter(quiet)


def _rescaled_pixels(ds, name: str) -> np.ndarray:
    _check_single_grey_frame(ds, name)
    slope, intercept = _rescale(ds, name)
    try:
        with _quiet_pydicom_decoders():
            pixels = ds.pixel_array
    except Exception as exc:  # pydicom raises many types for undecodable pixel data
        syntax = getattr(getattr(ds, "file_meta", {}).get("TransferSyntaxUID"), "name", "")
        raise SequenceError(
            f"{name}: cannot decode pixel data{f' ({syntax})' if syntax else ''}: {_one_line(exc)}"
        ) from None
    if pixels.ndim == 3 and pixels.shape[0] == 1:
        pixels = pixels[0]
    if pixels.ndim != 2:
        raise SequenceError(f"{name}: expected a single-channel 2D image, got {pixels.shape}")
    out = pixels.astype(np.float32)
    if slope != 1.0 or intercept != 0.0:
        with np.errstate(over="ignore", invalid="ignore"):
            out = out * np.float32(slope) + np.float32(intercept)
    if not np.isfinite(out).all():
        raise SequenceError(
            f"{name}: pixel values are not finite after RescaleSlope {slope:g} and "
            f"RescaleIntercept {intercept:g}"
        )
    return out


def _trigger_time_s(ds, name: str) -> float | None:
    values = _text_values(ds, "TriggerTime")
    if not values:
        return None
    try:
        return _numbers(values, f"{name}: {_tag_name('TriggerTime')}", 1)[0] / 1000.0
    except SequenceError as exc:
        _log.warning("%s; the frame's time is left unknown", exc)
        return None


def _dcmread(path: Path, **kwargs):
    pydicom = _dicom_module()
    try:
        return pydicom.dcmread(path, **kwargs)
    except IsADirectoryError:
        raise SequenceError(f"{path}: is a folder, not a DICOM file") from None
    except PermissionError:
        raise SequenceError(f"{path}: cannot read (permission denied)") from None
    except pydicom.errors.InvalidDicomError:
        raise SequenceError(
            f"{path}: not a DICOM file (no 'DICM' marker after the 128-byte preamble)"
        ) from None
    except Exception as exc:  # a corrupt file makes pydicom raise almost anything
        raise SequenceError(
            f"{path}: not a readable DICOM file ({type(exc).__name__}: {_one_line(exc)})"
        ) from None


def read_dicom_header(path: str | Path):
    """The DICOM dataset of ``path`` without pixel data; :class:`SequenceError` if not DICOM."""
    return _dcmread(Path(path), stop_before_pixels=True)


@dataclass(frozen=True)
class FrameHeader:
    """What :meth:`TrackingSequence.open` checks in a frame file before any pixel is read."""

    path: Path
    instance: int
    geometry: PlaneGeometry


def read_frame_header(path: str | Path) -> FrameHeader:
    """Read and check one frame file's header: DICOM, one grey frame, InstanceNumber,
    geometry, and pixel data present (not truncated, for uncompressed syntaxes).

    Raises :class:`SequenceError` naming the file and the tag at fault.
    """
    path = Path(path)
    return _checked_header(_dcmread(path, defer_size="4 KB"), path)


def _checked_header(ds, path: Path) -> FrameHeader:
    name = str(path)
    _check_pixel_data(ds, path)
    _check_single_grey_frame(ds, name)
    instance = _instance_number(ds, name)
    geometry = _geometry_from_dataset(ds, name)
    _rescale(ds, name)
    return FrameHeader(path, instance, geometry)


def read_frame_geometry(path: str | Path) -> PlaneGeometry:
    """The plane geometry of one frame file, from its header (pixels are not read)."""
    path = Path(path)
    return _geometry_from_dataset(read_dicom_header(path), str(path))


def read_dicom_frame(path: str | Path) -> Frame:
    """Read one 2D DICOM frame with its geometry and rescaled pixels."""
    path = Path(path)
    ds = _dcmread(path)
    name = str(path)
    _check_pixel_data(ds, path)
    geometry = _geometry_from_dataset(ds, name)
    pixels = _rescaled_pixels(ds, name)
    if pixels.shape != geometry.shape:
        raise SequenceError(
            f"{name}: decoded pixels are {pixels.shape[0]}x{pixels.shape[1]} but Rows/Columns "
            f"say {geometry.rows}x{geometry.columns}"
        )
    instance = _instance_number(ds, name) if ds.get_item(_TAGS["InstanceNumber"][0]) else 0
    time_s = _trigger_time_s(ds, name)
    return Frame(pixels, geometry, instance=instance, time_s=time_s, source=name)


@dataclass(frozen=True)
class DicomSeriesIds:
    """UIDs shared by the frames of one written sequence."""

    study_uid: str
    series_uid: str
    frame_of_reference_uid: str

    @classmethod
    def new(cls) -> DicomSeriesIds:
        from pydicom.uid import generate_uid

        return cls(generate_uid(), generate_uid(), generate_uid())


def write_dicom_frame(
    path: str | Path,
    frame: Frame,
    *,
    ids: DicomSeriesIds | None = None,
    bits_stored: int = 16,
    rescale_slope: float = 1.0,
    rescale_intercept: float = 0.0,
    series_description: str = "navapp real-time",
) -> Path:
    """Write ``frame`` as an MR Image Storage file (explicit VR little endian).

    Stored values are ``round((pixels - intercept) / slope)`` clipped to
    ``[0, 2**bits_stored - 1]`` in a 16-bit container (8-bit container when
    ``bits_stored <= 8``), so a reader applying RescaleSlope/Intercept gets the
    frame's values back to within half a slope step.
    """
    from pydicom.dataset import FileDataset, FileMetaDataset
    from pydicom.uid import ExplicitVRLittleEndian, MRImageStorage, generate_uid

    if not 8 <= bits_stored <= 16:
        raise SequenceError(f"bits_stored must be 8..16, got {bits_stored}")
    ids = ids or DicomSeriesIds.new()
    path = Path(path)
    g = frame.geometry
    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = MRImageStorage
    meta.MediaStorageSOPInstanceUID = generate_uid()
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds = FileDataset(str(path), {}, file_meta=meta, preamble=b"\0" * 128)
    ds.SOPClassUID = MRImageStorage
    ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
    ds.Modality = "MR"
    ds.StudyInstanceUID = ids.study_uid
    ds.SeriesInstanceUID = ids.series_uid
    ds.FrameOfReferenceUID = ids.frame_of_reference_uid
    ds.SeriesDescription = series_description
    ds.PatientName = "navapp^simulated"
    ds.PatientID = "NAVAPP-SIM"
    ds.SeriesNumber = 1
    ds.InstanceNumber = int(frame.instance)
    if frame.time_s is not None:
        ds.TriggerTime = round(float(frame.time_s) * 1000.0, 3)
    ds.ImagePositionPatient = [round(float(v), 6) for v in g.origin]
    ds.ImageOrientationPatient = [round(float(v), 8) for v in g.image_orientation]
    ds.PixelSpacing = [round(float(v), 8) for v in g.pixel_spacing]
    ds.SliceThickness = 5.0
    ds.Rows, ds.Columns = g.rows, g.columns
    ds.SamplesPerPixel = 1
    ds.PhotometricInterpretation = "MONOCHROME2"
    ds.PixelRepresentation = 0
    container = 8 if bits_stored <= 8 else 16
    ds.BitsAllocated = container
    ds.BitsStored = bits_stored
    ds.HighBit = bits_stored - 1
    if rescale_slope != 1.0 or rescale_intercept != 0.0:
        ds.RescaleSlope = float(rescale_slope)
        ds.RescaleIntercept = float(rescale_intercept)
    stored = np.rint((frame.pixels.astype(np.float64) - rescale_intercept) / rescale_slope)
    stored = np.clip(stored, 0, 2**bits_stored - 1).astype(
        np.uint8 if container == 8 else np.uint16
    )
    ds.PixelData = stored.tobytes()
    if container == 8:
        ds["PixelData"].VR = "OB"  # bytes, not 16-bit words: no byte swapping in big endian
    path.parent.mkdir(parents=True, exist_ok=True)
    ds.save_as(path, enforce_file_format=True)
    return path


# ----------------------------------------------------------------------- kinematics
@dataclass(frozen=True)
class Curvature:
    """The robot's estimate of a curved needle: radius (mm) and unit bend direction (LPS)."""

    radius_mm: float
    bend_direction: np.ndarray


@dataclass(frozen=True)
class KinematicFrame:
    """What the robot reported when one frame was acquired."""

    instance: int
    insertion_depth_mm: float
    time_s: float | None = None


@dataclass(frozen=True)
class Kinematics:
    """The robot's view of one insertion (kinematics.json), LPS mm.

    ``entry_point`` (3,), ``direction`` (3,) unit; ``curvature`` None for a needle
    expected to stay straight; ``frames`` in file order.
    """

    entry_point: np.ndarray
    direction: np.ndarray
    needle_diameter_mm: float
    curvature: Curvature | None
    frames: tuple[KinematicFrame, ...]
    _by_instance: Mapping[int, KinematicFrame] = field(
        init=False, repr=False, compare=False, default_factory=dict
    )

    def __post_init__(self) -> None:
        object.__setattr__(self, "_by_instance", {f.instance: f for f in self.frames})

    def frame(self, instance: int) -> KinematicFrame:
        """The kinematic entry of ``instance``; :class:`SequenceError` when there is none."""
        try:
            return self._by_instance[int(instance)]
        except KeyError:
            raise SequenceError(
                f"kinematics.json: no entry for frame instance {instance}"
            ) from None

    def depth_at(self, instance: int) -> float:
        """Robot-reported insertion depth (mm) for ``instance``."""
        return self.frame(instance).insertion_depth_mm

    def to_dict(self) -> dict:
        curvature = None
        if self.curvature is not None:
            curvature = {
                "radius_mm": float(self.curvature.radius_mm),
                "bend_direction": [float(v) for v in self.curvature.bend_direction],
            }
        return {
            "format": KINEMATICS_FORMAT,
            "coordinates": "LPS",
            "entry_point": [float(v) for v in self.entry_point],
            "direction": [float(v) for v in self.direction],
            "needle_diameter_mm": float(self.needle_diameter_mm),
            "curvature": curvature,
            "frames": [
                {
                    "instance": f.instance,
                    "insertion_depth_mm": float(f.insertion_depth_mm),
                    **({"time_s": float(f.time_s)} if f.time_s is not None else {}),
                }
                for f in self.frames
            ],
        }


def _field(data: Mapping, key: str, where: str):
    if not isinstance(data, Mapping):
        raise SequenceError(f"{where}: expected a JSON object")
    if key not in data:
        raise SequenceError(f"{where}: missing field '{key}'")
    return data[key]


def _number(value, where: str, *, positive: bool = False, allow_zero: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise SequenceError(f"{where}: expected a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise SequenceError(f"{where}: expected a finite number, got {value!r}")
    if positive and (x < 0 or (x == 0 and not allow_zero)):
        raise SequenceError(f"{where}: must be positive, got {value!r}")
    return x


def _vector3(value, where: str, *, unit: bool = False) -> np.ndarray:
    if not isinstance(value, list | tuple) or len(value) != 3:
        raise SequenceError(f"{where}: expected 3 numbers [x, y, z], got {value!r}")
    v = np.array([_number(x, where) for x in value])
    if unit:
        n = float(np.linalg.norm(v))
        if n < 1e-9:
            raise SequenceError(f"{where}: direction has zero length")
        if abs(n - 1.0) > 1e-3:
            raise SequenceError(f"{where}: expected a unit vector, its length is {n:.4f}")
        v = v / n
    return v


def parse_kinematics(data, source: str = "kinematics.json") -> Kinematics:
    """Validate a parsed kinematics.json; every error names the offending field."""
    fmt = _field(data, "format", source)
    if fmt != KINEMATICS_FORMAT:
        raise SequenceError(f"{source}: field 'format' must be '{KINEMATICS_FORMAT}', got {fmt!r}")
    coords = _field(data, "coordinates", source)
    if coords != "LPS":
        raise SequenceError(f"{source}: field 'coordinates' must be 'LPS', got {coords!r}")
    entry = _vector3(_field(data, "entry_point", source), f"{source}: field 'entry_point'")
    direction = _vector3(
        _field(data, "direction", source), f"{source}: field 'direction'", unit=True
    )
    diameter = _number(
        _field(data, "needle_diameter_mm", source),
        f"{source}: field 'needle_diameter_mm'",
        positive=True,
        allow_zero=False,
    )
    curvature = None
    raw_curv = data.get("curvature")
    if raw_curv is not None:
        where = f"{source}: field 'curvature'"
        radius = _number(
            _field(raw_curv, "radius_mm", where),
            f"{where}.radius_mm",
            positive=True,
            allow_zero=False,
        )
        bend = _vector3(
            _field(raw_curv, "bend_direction", where), f"{where}.bend_direction", unit=True
        )
        if abs(float(np.dot(bend, direction))) > 1e-2:
            raise SequenceError(f"{where}.bend_direction: must be perpendicular to 'direction'")
        bend = normalize(bend - np.dot(bend, direction) * direction)
        curvature = Curvature(radius, bend)
    raw_frames = _field(data, "frames", source)
    if not isinstance(raw_frames, list) or not raw_frames:
        raise SequenceError(f"{source}: field 'frames' must be a non-empty list")
    frames = []
    seen = set()
    for i, item in enumerate(raw_frames):
        where = f"{source}: frames[{i}]"
        inst = _field(item, "instance", where)
        if isinstance(inst, bool) or not isinstance(inst, int):
            raise SequenceError(f"{where}.instance: expected an integer, got {inst!r}")
        if inst in seen:
            raise SequenceError(f"{where}.instance: duplicate instance {inst}")
        seen.add(inst)
        depth = _number(
            _field(item, "insertion_depth_mm", where), f"{where}.insertion_depth_mm", positive=True
        )
        t = item.get("time_s")
        time_s = None if t is None else _number(t, f"{where}.time_s")
        frames.append(KinematicFrame(inst, depth, time_s))
    return Kinematics(entry, direction, diameter, curvature, tuple(frames))


def _load_json(path: Path):
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise SequenceError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise SequenceError(f"{path}: is a folder, not a JSON file") from None
    except OSError as exc:
        raise SequenceError(f"{path}: cannot read ({exc.strerror})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise SequenceError(
            f"{path}: not UTF-8 text (byte {exc.start}: {raw[exc.start : exc.start + 1]!r})"
        ) from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise SequenceError(f"{path}: not valid JSON (line {exc.lineno}: {exc.msg})") from None
    except RecursionError:
        raise SequenceError(f"{path}: not usable JSON (nested too deeply)") from None


def load_kinematics(path: str | Path) -> Kinematics:
    """Read and validate a kinematics.json file."""
    path = Path(path)
    return parse_kinematics(_load_json(path), str(path))


def write_kinematics(path: str | Path, kinematics: Kinematics) -> Path:
    path = Path(path)
    path.write_text(json.dumps(kinematics.to_dict(), indent=2) + "\n", encoding="utf-8")
    return path


# ---------------------------------------------------------------------------- truth
@dataclass(frozen=True)
class TruthFrame:
    """The real needle in one frame: tip (3,) LPS mm, unit tangent at the tip, visibility."""

    instance: int
    tip: np.ndarray
    direction: np.ndarray
    visible: bool = True


@dataclass(frozen=True)
class Truth:
    """truth.json: the real needle per frame (evaluation only)."""

    frames: tuple[TruthFrame, ...]

    def by_instance(self) -> dict[int, TruthFrame]:
        return {f.instance: f for f in self.frames}

    def to_dict(self) -> dict:
        return {
            "format": TRUTH_FORMAT,
            "frames": [
                {
                    "instance": f.instance,
                    "tip": [float(v) for v in f.tip],
                    "direction": [float(v) for v in f.direction],
                    "visible": bool(f.visible),
                }
                for f in self.frames
            ],
        }


def parse_truth(data, source: str = "truth.json") -> Truth:
    fmt = _field(data, "format", source)
    if fmt != TRUTH_FORMAT:
        raise SequenceError(f"{source}: field 'format' must be '{TRUTH_FORMAT}', got {fmt!r}")
    raw = _field(data, "frames", source)
    if not isinstance(raw, list):
        raise SequenceError(f"{source}: field 'frames' must be a list")
    frames = []
    seen: set[int] = set()
    for i, item in enumerate(raw):
        where = f"{source}: frames[{i}]"
        inst = _field(item, "instance", where)
        if isinstance(inst, bool) or not isinstance(inst, int):
            raise SequenceError(f"{where}.instance: expected an integer, got {inst!r}")
        if inst in seen:
            raise SequenceError(f"{where}.instance: duplicate instance {inst}")
        seen.add(inst)
        tip = _vector3(_field(item, "tip", where), f"{where}.tip")
        direction = _vector3(_field(item, "direction", where), f"{where}.direction", unit=True)
        visible = item.get("visible", True)
        if not isinstance(visible, bool):
            raise SequenceError(f"{where}.visible: expected true or false, got {visible!r}")
        frames.append(TruthFrame(inst, tip, direction, visible))
    return Truth(tuple(frames))


def load_truth(path: str | Path) -> Truth:
    path = Path(path)
    return parse_truth(_load_json(path), str(path))


def write_truth(path: str | Path, truth: Truth) -> Path:
    path = Path(path)
    path.write_text(json.dumps(truth.to_dict(), indent=2) + "\n", encoding="utf-8")
    return path


# ------------------------------------------------------------------------- sequence
def _frame_header_or_index(path: Path) -> FrameHeader | None:
    """The checked header of a frame file, or None for a DICOMDIR (an index of files)."""
    ds = _dcmread(path, defer_size="4 KB")  # large values (the pixels) stay on disk
    meta = getattr(ds, "file_meta", None)
    sop_class = str(meta.get("MediaStorageSOPClassUID", "")) if meta is not None else ""
    if sop_class == _MEDIA_STORAGE_DIRECTORY or "DirectoryRecordSequence" in ds:
        return None
    return _checked_header(ds, path)


@dataclass(frozen=True)
class TrackingSequence:
    """An opened sequence folder: kinematics, optional truth, frame files in InstanceNumber order.

    Frames are read lazily (:meth:`frames`), so opening a long sequence is cheap
    and a bad frame file is reported when it is reached, by name.
    """

    folder: Path
    kinematics: Kinematics
    truth: Truth | None
    frame_files: tuple[tuple[int, Path], ...]

    @classmethod
    def open(cls, folder: str | Path) -> TrackingSequence:
        """Open ``folder`` and check every frame file's header (not its pixels).

        Hidden files (``.DS_Store``, ``._name`` AppleDouble files) and a DICOMDIR index
        in ``frames/`` are skipped with a logged warning; any other file that is not a
        usable frame raises :class:`SequenceError` naming it.
        """
        folder = Path(folder)
        if not folder.is_dir():
            what = "a file, not a folder" if folder.exists() else "no such directory"
            raise SequenceError(f"{folder}: not a sequence folder ({what})")
        frames_dir = folder / "frames"
        if not frames_dir.is_dir():
            raise SequenceError(f"{folder}: no 'frames' folder")
        kinematics = load_kinematics(folder / "kinematics.json")
        truth_path = folder / "truth.json"
        truth = load_truth(truth_path) if truth_path.exists() else None
        try:
            paths = sorted(p for p in frames_dir.iterdir() if p.is_file())
        except OSError as exc:
            raise SequenceError(f"{frames_dir}: cannot list the folder ({exc.strerror})") from None
        entries = []
        for path in paths:
            if path.name.startswith("."):
                _log.warning("%s: skipped (a hidden file, not a frame)", path)
                continue
            header = _frame_header_or_index(path)
            if header is None:
                _log.warning("%s: skipped (a DICOMDIR index, not a frame)", path)
                continue
            entries.append((header.instance, path))
        if not entries:
            raise SequenceError(f"{frames_dir}: no frame files")
        entries.sort(key=lambda e: e[0])
        first_file: dict[int, Path] = {}
        for inst, path in entries:
            if inst in first_file:
                raise SequenceError(
                    f"{frames_dir}: duplicate InstanceNumber {inst} "
                    f"({first_file[inst].name} and {path.name})"
                )
            first_file[inst] = path
        for inst, path in entries:
            if inst not in kinematics._by_instance:
                raise SequenceError(
                    f"{folder / 'kinematics.json'}: field 'frames' has no entry for instance "
                    f"{inst} ({path.name})"
                )
        return cls(folder, kinematics, truth, tuple(entries))

    def __len__(self) -> int:
        return len(self.frame_files)

    @property
    def instances(self) -> list[int]:
        return [inst for inst, _ in self.frame_files]

    def frames(self) -> Iterator[Frame]:
        """Read frames in order, one at a time."""
        for _, path in self.frame_files:
            yield read_dicom_frame(path)


def write_sequence(
    folder: str | Path,
    frames: Sequence[Frame],
    kinematics: Kinematics,
    truth: Truth | None = None,
    *,
    bits_stored: int = 16,
    rescale_slope: float = 1.0,
    rescale_intercept: float = 0.0,
) -> Path:
    """Write a navapp-sequence/1 folder; frames go to ``frames/frame_NNNN.dcm``."""
    folder = Path(folder)
    frames_dir = folder / "frames"
    frames_dir.mkdir(parents=True, exist_ok=True)
    ids = DicomSeriesIds.new()
    for frame in frames:
        write_dicom_frame(
            frames_dir / f"frame_{frame.instance:04d}.dcm",
            frame,
            ids=ids,
            bits_stored=bits_stored,
            rescale_slope=rescale_slope,
            rescale_intercept=rescale_intercept,
        )
    write_kinematics(folder / "kinematics.json", kinematics)
    if truth is not None:
        write_truth(folder / "truth.json", truth)
    return folder


# -------------------------------------------------------------------------- results
@dataclass(frozen=True)
class ResultRow:
    """One row of results.csv. Fields are None only for ``lost`` rows."""

    instance: int
    status: str
    tip_lps: np.ndarray | None
    tip_pixel: np.ndarray | None
    direction_lps: np.ndarray | None
    time_ms: float

    def __post_init__(self) -> None:
        if self.status not in RESULT_STATUSES:
            raise SequenceError(f"status must be one of {RESULT_STATUSES}, got {self.status!r}")
        if self.status != "lost" and (
            self.tip_lps is None or self.tip_pixel is None or self.direction_lps is None
        ):
            raise SequenceError(f"instance {self.instance}: only 'lost' rows may have empty fields")


def _fmt(v) -> str:
    return "" if v is None else f"{float(v):.6g}"


def write_text_atomically(path: str | Path, text: str, what: str = "file") -> Path:
    """Write ``text`` to ``path`` so that a failure leaves the old file as it was.

    The text goes to a temporary file next to ``path`` that replaces it only once
    complete; a missing parent folder is created. A path that is not a regular file
    (``/dev/stdout``, a pipe) is written directly. Raises :class:`SequenceError` naming
    the path when it cannot be written.
    """
    path = Path(path)
    if path.is_symlink():
        path = Path(os.path.realpath(path))  # replace the file the link names, keep the link
    try:
        if path.exists() and not path.is_file():
            if path.is_dir():
                raise SequenceError(f"{path}: is a folder; give the {what} to write")
            with path.open("w", encoding="utf-8", newline="") as fh:
                fh.write(text)
            return path
        parent = path.parent
        if parent.exists() and not parent.is_dir():
            raise SequenceError(f"{path}: cannot write the {what}: {parent} is not a folder")
        parent.mkdir(parents=True, exist_ok=True)
        # created like any new file (mode 0o666 less the umask), never over another one
        tmp = parent / f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp"
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    except OSError as exc:
        raise SequenceError(f"{path}: cannot write the {what} ({exc.strerror or exc})") from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        if path.exists():
            os.chmod(tmp, path.stat().st_mode & 0o7777)
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise SequenceError(f"{path}: cannot write the {what} ({exc.strerror or exc})") from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def results_csv_text(rows: Sequence[ResultRow]) -> str:
    """results.csv's text: the spec's header, then one row per frame in order."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\r\n")
    writer.writerow(RESULTS_HEADER)
    for r in rows:
        tip = r.tip_lps if r.tip_lps is not None else (None, None, None)
        px = r.tip_pixel if r.tip_pixel is not None else (None, None)
        d = r.direction_lps if r.direction_lps is not None else (None, None, None)
        writer.writerow(
            [
                r.instance,
                r.status,
                *map(_fmt, tip),
                *map(_fmt, px),
                *map(_fmt, d),
                f"{r.time_ms:.4f}",
            ]
        )
    return buffer.getvalue()


def write_results(path: str | Path, rows: Sequence[ResultRow]) -> Path:
    """Write results.csv with the spec's header, one row per frame in order.

    The file is replaced only once complete (see :func:`write_text_atomically`): a
    failure leaves an existing results.csv untouched.
    """
    return write_text_atomically(path, results_csv_text(rows), "results.csv")


_RESULT_GROUPS = (
    ("tip_x,tip_y,tip_z", 2, 5),
    ("tip_col,tip_row", 5, 7),
    ("dir_x,dir_y,dir_z", 7, 10),
)


def _result_row(rec: list[str]) -> ResultRow:
    """One parsed results.csv record; ValueError (SequenceError) names the field at fault."""
    try:
        instance = int(rec[0])
    except ValueError:
        raise SequenceError(f"instance: expected an integer, got {rec[0]!r}") from None
    status = rec[1].strip()
    groups = []
    for names, lo, hi in _RESULT_GROUPS:
        texts = [x.strip() for x in rec[lo:hi]]
        if all(t == "" for t in texts):
            groups.append(None)
            continue
        values = []
        for name, t in zip(names.split(","), texts, strict=True):
            if t == "":
                raise SequenceError(f"{name} is empty while {names} has values")
            values.append(_finite_number(t, name))
        groups.append(np.array(values))
    text = rec[10].strip()
    try:
        time_ms = float(text) if text else 0.0
    except ValueError:
        raise SequenceError(f"time_ms: {text!r} is not a number") from None
    if not math.isfinite(time_ms) or time_ms < 0:
        raise SequenceError(f"time_ms: {text!r} is not a finite, non-negative number")
    return ResultRow(instance, status, groups[0], groups[1], groups[2], time_ms)


def read_results(path: str | Path) -> list[ResultRow]:
    """Read a results.csv written by :func:`write_results` (or any tool following the spec).

    Every bad row raises :class:`SequenceError` naming the file, the line and the field;
    an instance given twice is refused.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except IsADirectoryError:
        raise SequenceError(f"{path}: is a folder, not a results.csv file") from None
    except OSError as exc:
        raise SequenceError(f"{path}: cannot read ({exc.strerror})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise SequenceError(f"{path}: not a text (UTF-8) CSV file (byte {exc.start})") from None
    rows = []
    lines: dict[int, int] = {}
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        header = next(reader, None)
        if header is None or tuple(h.strip() for h in header) != RESULTS_HEADER:
            raise SequenceError(f"{path}: header must be {','.join(RESULTS_HEADER)}")
        for rec in reader:
            lineno = reader.line_num
            if not rec or all(not x.strip() for x in rec):
                continue
            if len(rec) != len(RESULTS_HEADER):
                raise SequenceError(
                    f"{path}:{lineno}: expected {len(RESULTS_HEADER)} fields, got {len(rec)}"
                )
            try:
                row = _result_row(rec)
            except (ValueError, TypeError) as exc:
                raise SequenceError(f"{path}:{lineno}: {exc}") from None
            if row.instance in lines:
                raise SequenceError(
                    f"{path}:{lineno}: instance {row.instance} already has a row "
                    f"(line {lines[row.instance]})"
                )
            lines[row.instance] = lineno
            rows.append(row)
    except csv.Error as exc:
        raise SequenceError(f"{path}:{reader.line_num}: not valid CSV ({exc})") from None
    return rows
