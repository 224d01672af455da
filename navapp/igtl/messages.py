"""OpenIGTLink messages as navapp sees them: frozen dataclasses in LPS millimetres.

These are the engine-side types. The wire (and 3D Slicer) is RAS; the conversion
happens in :mod:`navapp.igtl.codec`, once, so nothing above this package ever sees
a RAS coordinate.

Common fields:
    device_name: the OpenIGTLink device name (at most 20 bytes as UTF-8, no control
        characters; ASCII in practice).
    timestamp: seconds since the Unix epoch (float); 0.0 means "not set" (the wire
        carries 0).
    metadata: key/value strings; carried only by header version 2 messages (a
        version 1 encode drops them).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import IntEnum
from types import MappingProxyType

import numpy as np

from navapp.geometry import PlaneGeometry, as_points

__all__ = [
    "MAX_DEVICE_NAME_BYTES",
    "ImageMessage",
    "Message",
    "PointMessage",
    "StatusCode",
    "StatusMessage",
    "StringMessage",
    "TransformMessage",
]

#: Device names are a 20-byte, NUL-padded field in the header.
MAX_DEVICE_NAME_BYTES = 20

_EMPTY: Mapping[str, str] = MappingProxyType({})


class StatusCode(IntEnum):
    """OpenIGTLink STATUS codes (igtlStatusMessage.h; 0 is "invalid", the BRP spec's "unknown")."""

    UNKNOWN = 0
    OK = 1
    UNKNOWN_ERROR = 2
    PANIC_MODE = 3
    NOT_FOUND = 4
    ACCESS_DENIED = 5
    BUSY = 6
    TIME_OUT = 7
    OVERFLOW = 8
    CHECKSUM_ERROR = 9
    CONFIG_ERROR = 10
    RESOURCE_ERROR = 11
    UNKNOWN_INSTRUCTION = 12
    NOT_READY = 13
    MANUAL_MODE = 14
    DISABLED = 15
    NOT_PRESENT = 16
    UNKNOWN_VERSION = 17
    HARDWARE_FAILURE = 18
    SHUT_DOWN = 19


def _check_device_name(name: str) -> str:
    if not isinstance(name, str):
        raise TypeError(f"device_name must be a str, got {type(name).__name__}")
    raw = name.encode("utf-8", errors="replace")
    if len(raw) > MAX_DEVICE_NAME_BYTES:
        raise ValueError(
            f"device name {name!r} is {len(raw)} bytes, OpenIGTLink allows {MAX_DEVICE_NAME_BYTES}"
        )
    if any(c < 0x20 or c == 0x7F for c in raw):
        raise ValueError(f"device name {name!r} contains control characters")
    return name


def _freeze_common(obj) -> None:
    _check_device_name(obj.device_name)
    object.__setattr__(obj, "timestamp", float(obj.timestamp))
    md = obj.metadata
    if not isinstance(md, MappingProxyType):
        md = MappingProxyType({str(k): str(v) for k, v in dict(md).items()})
    object.__setattr__(obj, "metadata", md)


def _readonly(arr: np.ndarray) -> np.ndarray:
    if arr.flags.writeable:
        arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class StringMessage:
    """STRING: a text (ASCII or UTF-8 on the wire, at most 65535 bytes)."""

    device_name: str
    text: str
    timestamp: float = 0.0
    metadata: Mapping[str, str] = field(default_factory=lambda: _EMPTY)

    def __post_init__(self) -> None:
        _freeze_common(self)
        if not isinstance(self.text, str):
            raise TypeError(f"text must be a str, got {type(self.text).__name__}")


@dataclass(frozen=True)
class StatusMessage:
    """STATUS: a code (see :class:`StatusCode`), a sub-code, a short error name and a text.

    ``code`` is a :class:`StatusCode` when the value is a known one, else the plain int.
    ``error_name`` is at most 20 bytes on the wire (longer names are refused).
    """

    device_name: str
    code: int
    subcode: int = 0
    error_name: str = ""
    status_string: str = ""
    timestamp: float = 0.0
    metadata: Mapping[str, str] = field(default_factory=lambda: _EMPTY)

    def __post_init__(self) -> None:
        _freeze_common(self)
        code = int(self.code)
        if not 0 <= code <= 0xFFFF:
            raise ValueError(f"status code must fit in 16 bits, got {code}")
        try:
            code = StatusCode(code)
        except ValueError:
            pass
        object.__setattr__(self, "code", code)
        subcode = int(self.subcode)
        if not -(2**63) <= subcode < 2**63:
            raise ValueError(f"status subcode must fit in int64, got {subcode}")
        object.__setattr__(self, "subcode", subcode)
        if len(self.error_name.encode("utf-8")) > 20:
            raise ValueError(f"status error name {self.error_name!r} is longer than 20 bytes")

    @property
    def ok(self) -> bool:
        """True when the code is OK (1)."""
        return self.code == StatusCode.OK


@dataclass(frozen=True, eq=False)
class TransformMessage:
    """TRANSFORM: a 4x4 homogeneous transform, LPS mm (the wire carries it in RAS)."""

    device_name: str
    matrix_lps: np.ndarray
    timestamp: float = 0.0
    metadata: Mapping[str, str] = field(default_factory=lambda: _EMPTY)

    def __post_init__(self) -> None:
        _freeze_common(self)
        m = np.array(self.matrix_lps, dtype=np.float64)
        if m.shape != (4, 4):
            raise ValueError(f"matrix_lps must be 4x4, got shape {m.shape}")
        if not np.all(np.isfinite(m)):
            raise ValueError("matrix_lps contains non-finite values")
        object.__setattr__(self, "matrix_lps", _readonly(m))


#: numpy dtypes an IMAGE message can carry (OpenIGTLink scalar types 2..11).
IMAGE_DTYPES = tuple(
    np.dtype(t)
    for t in (
        np.int8,
        np.uint8,
        np.int16,
        np.uint16,
        np.int32,
        np.uint32,
        np.float32,
        np.float64,
    )
)


@dataclass(frozen=True, eq=False)
class ImageMessage:
    """IMAGE: a 2D image (rows, cols) or a volume (slices, rows, cols) with its geometry.

    Attributes:
        pixels: (rows, cols) or (slices, rows, cols) array of int8, uint8, int16,
            uint16, int32, uint32, float32 or float64 (kept as given; read-only).
        geometry: where slice 0 lies, LPS mm (:class:`navapp.geometry.PlaneGeometry`,
            its rows/columns equal the array's).
        slice_spacing: mm between slices along ``geometry.normal`` (volumes; for a 2D
            image it is the slab thickness put in the wire's third axis).

    On the wire the position field is the image centre (RAS), the direction
    columns are scaled by the spacings, as the reference implementation and
    3D Slicer do.
    """

    device_name: str
    pixels: np.ndarray
    geometry: PlaneGeometry
    timestamp: float = 0.0
    metadata: Mapping[str, str] = field(default_factory=lambda: _EMPTY)
    slice_spacing: float = 1.0

    def __post_init__(self) -> None:
        _freeze_common(self)
        px = np.asarray(self.pixels)
        if px.ndim not in (2, 3):
            raise ValueError(f"pixels must be (rows, cols) or (slices, rows, cols), got {px.shape}")
        if px.dtype.newbyteorder("=") not in IMAGE_DTYPES:
            raise ValueError(f"pixel type {px.dtype} cannot be sent in an IMAGE message")
        if not isinstance(self.geometry, PlaneGeometry):
            raise TypeError("geometry must be a navapp.geometry.PlaneGeometry")
        if px.shape[-2:] != self.geometry.shape:
            raise ValueError(
                f"pixels {px.shape} do not match the geometry's {self.geometry.shape} (rows, cols)"
            )
        if max(px.shape) > 0xFFFF:
            raise ValueError(f"IMAGE dimensions are 16-bit, got {px.shape}")
        spacing = float(self.slice_spacing)
        if not (spacing > 0 and np.isfinite(spacing)):
            raise ValueError(f"slice_spacing must be positive, got {self.slice_spacing}")
        object.__setattr__(self, "slice_spacing", spacing)
        object.__setattr__(self, "pixels", _readonly(px))

    @property
    def num_slices(self) -> int:
        """1 for a 2D image, else the first array dimension."""
        return 1 if self.pixels.ndim == 2 else int(self.pixels.shape[0])

    @property
    def centre_lps(self) -> np.ndarray:
        """(3,) LPS mm of the centre of the pixel grid (what the wire's position field holds)."""
        return self.geometry.centre + (self.num_slices - 1) / 2.0 * self.slice_spacing * (
            self.geometry.normal
        )


@dataclass(frozen=True, eq=False)
class PointMessage:
    """POINT: named points, LPS mm.

    Attributes:
        points_lps: (N, 3) float64.
        names: N names (at most 64 bytes each); empty means unnamed.
        group_name: group of every point (at most 32 bytes).
        rgba: (r, g, b, a) 0..255 of every point.
        radius: mm, of every point.
        owner: device name owning the points (at most 20 bytes).
    """

    device_name: str
    points_lps: np.ndarray
    names: tuple[str, ...] = ()
    timestamp: float = 0.0
    metadata: Mapping[str, str] = field(default_factory=lambda: _EMPTY)
    group_name: str = ""
    rgba: tuple[int, int, int, int] = (255, 255, 255, 255)
    radius: float = 0.0
    owner: str = ""

    def __post_init__(self) -> None:
        _freeze_common(self)
        pts = (
            np.array(as_points(self.points_lps, "points_lps"))
            if len(np.asarray(self.points_lps).reshape(-1))
            else np.zeros((0, 3))
        )
        names = tuple(str(n) for n in self.names)
        if names and len(names) != len(pts):
            raise ValueError(f"{len(names)} names for {len(pts)} points")
        object.__setattr__(self, "points_lps", _readonly(pts))
        object.__setattr__(self, "names", names or ("",) * len(pts))
        object.__setattr__(self, "rgba", tuple(int(c) & 0xFF for c in self.rgba))
        object.__setattr__(self, "radius", float(self.radius))


Message = StringMessage | StatusMessage | TransformMessage | ImageMessage | PointMessage
