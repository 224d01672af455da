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

import csv
import json
import math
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


def _geometry_from_dataset(ds, name: str) -> PlaneGeometry:
    """Plane geometry from classic tags or the Enhanced MR functional groups."""
    position = getattr(ds, "ImagePositionPatient", None)
    orientation = getattr(ds, "ImageOrientationPatient", None)
    spacing = getattr(ds, "PixelSpacing", None)
    groups = []
    for seq_name in ("PerFrameFunctionalGroupsSequence", "SharedFunctionalGroupsSequence"):
        seq = getattr(ds, seq_name, None)
        if seq:
            groups.append(seq[0])
    for group in groups:
        if position is None and "PlanePositionSequence" in group:
            position = group.PlanePositionSequence[0].get("ImagePositionPatient")
        if orientation is None and "PlaneOrientationSequence" in group:
            orientation = group.PlaneOrientationSequence[0].get("ImageOrientationPatient")
        if spacing is None and "PixelMeasuresSequence" in group:
            spacing = group.PixelMeasuresSequence[0].get("PixelSpacing")
    missing = [
        tag
        for tag, value in (
            ("ImagePositionPatient (0020,0032)", position),
            ("ImageOrientationPatient (0020,0037)", orientation),
            ("PixelSpacing (0028,0030)", spacing),
        )
        if value is None
    ]
    if missing:
        raise SequenceError(f"{name}: no image geometry: missing {', '.join(missing)}")
    try:
        return PlaneGeometry.from_dicom_values(
            position, orientation, spacing, int(ds.Rows), int(ds.Columns)
        )
    except (GeometryError, TypeError, ValueError) as exc:
        raise SequenceError(f"{name}: unusable image geometry: {exc}") from None


def _rescaled_pixels(ds, name: str) -> np.ndarray:
    try:
        pixels = ds.pixel_array
    except Exception as exc:  # pydicom raises many types for undecodable pixel data
        raise SequenceError(f"{name}: cannot decode pixel data: {exc}") from None
    if pixels.ndim == 3:
        if pixels.shape[0] != 1:
            raise SequenceError(
                f"{name}: {pixels.shape[0]} frames in one file; a sequence frame file holds one"
            )
        pixels = pixels[0]
    if pixels.ndim != 2:
        raise SequenceError(f"{name}: expected a single-channel 2D image, got {pixels.shape}")
    slope = float(getattr(ds, "RescaleSlope", 1.0) or 1.0)
    intercept = float(getattr(ds, "RescaleIntercept", 0.0) or 0.0)
    groups = getattr(ds, "SharedFunctionalGroupsSequence", None)
    if groups and "PixelValueTransformationSequence" in groups[0]:
        tr = groups[0].PixelValueTransformationSequence[0]
        slope = float(tr.get("RescaleSlope", slope))
        intercept = float(tr.get("RescaleIntercept", intercept))
    out = pixels.astype(np.float32)
    if slope != 1.0 or intercept != 0.0:
        out = out * np.float32(slope) + np.float32(intercept)
    return out


def read_dicom_header(path: str | Path):
    """The DICOM dataset of ``path`` without pixel data; :class:`SequenceError` if not DICOM."""
    pydicom = _dicom_module()
    path = Path(path)
    try:
        return pydicom.dcmread(path, stop_before_pixels=True)
    except (pydicom.errors.InvalidDicomError, EOFError, OSError, ValueError) as exc:
        raise SequenceError(f"{path}: not a readable DICOM file ({exc})") from None


def read_dicom_frame(path: str | Path) -> Frame:
    """Read one 2D DICOM frame with its geometry and rescaled pixels."""
    pydicom = _dicom_module()
    path = Path(path)
    try:
        ds = pydicom.dcmread(path)
    except (pydicom.errors.InvalidDicomError, EOFError, OSError, ValueError) as exc:
        raise SequenceError(f"{path}: not a readable DICOM file ({exc})") from None
    if "PixelData" not in ds:
        raise SequenceError(f"{path}: DICOM file has no pixel data")
    geometry = _geometry_from_dataset(ds, str(path))
    pixels = _rescaled_pixels(ds, str(path))
    instance = int(getattr(ds, "InstanceNumber", 0) or 0)
    time_s = None
    trigger = getattr(ds, "TriggerTime", None)
    if trigger not in (None, ""):
        time_s = float(trigger) / 1000.0
    return Frame(pixels, geometry, instance=instance, time_s=time_s, source=str(path))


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
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SequenceError(f"{path}: file not found") from None
    except OSError as exc:
        raise SequenceError(f"{path}: cannot read ({exc.strerror})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise SequenceError(f"{path}: not valid JSON (line {exc.lineno}: {exc.msg})") from None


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
    for i, item in enumerate(raw):
        where = f"{source}: frames[{i}]"
        inst = _field(item, "instance", where)
        if isinstance(inst, bool) or not isinstance(inst, int):
            raise SequenceError(f"{where}.instance: expected an integer, got {inst!r}")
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
        folder = Path(folder)
        if not folder.is_dir():
            raise SequenceError(f"{folder}: not a sequence folder (no such directory)")
        frames_dir = folder / "frames"
        if not frames_dir.is_dir():
            raise SequenceError(f"{folder}: no 'frames' folder")
        kinematics = load_kinematics(folder / "kinematics.json")
        truth_path = folder / "truth.json"
        truth = load_truth(truth_path) if truth_path.exists() else None
        entries = []
        for path in sorted(p for p in frames_dir.iterdir() if p.is_file()):
            ds = read_dicom_header(path)
            if "InstanceNumber" not in ds:
                raise SequenceError(f"{path}: missing InstanceNumber (0020,0013)")
            entries.append((int(ds.InstanceNumber), path))
        if not entries:
            raise SequenceError(f"{frames_dir}: no frame files")
        entries.sort(key=lambda e: e[0])
        instances = [e[0] for e in entries]
        dupes = sorted({i for i in instances if instances.count(i) > 1})
        if dupes:
            raise SequenceError(f"{frames_dir}: duplicate InstanceNumber {dupes[:5]}")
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


def write_results(path: str | Path, rows: Sequence[ResultRow]) -> Path:
    """Write results.csv with the spec's header, one row per frame in order."""
    path = Path(path)
    if path.parent and not path.parent.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh)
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
    return path


def read_results(path: str | Path) -> list[ResultRow]:
    """Read a results.csv written by :func:`write_results` (or any tool following the spec)."""
    path = Path(path)
    try:
        fh = path.open(newline="", encoding="utf-8")
    except OSError as exc:
        raise SequenceError(f"{path}: cannot read ({exc.strerror})") from None
    rows = []
    with fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None or tuple(h.strip() for h in header) != RESULTS_HEADER:
            raise SequenceError(f"{path}: header must be {','.join(RESULTS_HEADER)}")
        for lineno, rec in enumerate(reader, start=2):
            if len(rec) != len(RESULTS_HEADER):
                raise SequenceError(f"{path}:{lineno}: expected {len(RESULTS_HEADER)} fields")
            try:
                vals = [None if x == "" else float(x) for x in rec[2:10]]
                tip = None if vals[0] is None else np.array(vals[0:3])
                px = None if vals[3] is None else np.array(vals[3:5])
                d = None if vals[5] is None else np.array(vals[5:8])
                rows.append(ResultRow(int(rec[0]), rec[1], tip, px, d, float(rec[10] or 0.0)))
            except (ValueError, TypeError) as exc:
                raise SequenceError(f"{path}:{lineno}: {exc}") from None
    return rows
