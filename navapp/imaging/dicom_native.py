"""A narrow, fast header reader for the common case of uncompressed single-frame DICOM.

Loading a series spends most of its time in pydicom's per-element Python machinery
(about 0.4 ms per file for ~50 elements), while the loader needs ~15 plain tags per
file. For files in Explicit or Implicit VR Little Endian with native (uncompressed)
pixel data, :func:`read_native_header` walks the element stream with ``struct`` and
keeps the raw bytes of the top-level elements up to PixelData, plus a view of the
pixel bytes. Sequences are skipped (defined or undefined length).

It is deliberately conservative: anything else (no ``DICM`` preamble, big endian,
deflate, encapsulated/compressed pixel data, multi-frame files, an undefined-length
UN element, an element running past the end of the file before PixelData, missing
Rows/Columns/PixelData) returns None and the caller reads the file with pydicom
instead. Tests compare its values with pydicom's on every file pydicom ships.
"""

from __future__ import annotations

import struct
from pathlib import Path

__all__ = ["IMPLICIT_VR_LITTLE_ENDIAN", "NativeHeader", "read_native_header"]

EXPLICIT_VR_LITTLE_ENDIAN = "1.2.840.10008.1.2.1"
IMPLICIT_VR_LITTLE_ENDIAN = "1.2.840.10008.1.2"

# Explicit VRs whose length field is 4 bytes after 2 reserved bytes (PS3.5 7.1.2).
_LONG_VRS = frozenset(
    {b"OB", b"OD", b"OF", b"OL", b"OV", b"OW", b"SQ", b"SV", b"UC", b"UN", b"UR", b"UT", b"UV"}
)
_UNDEFINED = 0xFFFFFFFF
_TAG = struct.Struct("<HH")
_U32 = struct.Struct("<I")
_U16 = struct.Struct("<H")
_ITEM = (0xFFFE, 0xE000)
_ITEM_END = (0xFFFE, 0xE00D)
_SEQUENCE_END = (0xFFFE, 0xE0DD)
_TRANSFER_SYNTAX_UID = 0x00020010
_NUMBER_OF_FRAMES = 0x00280008
_ROWS = 0x00280010
_COLUMNS = 0x00280011
_PER_FRAME_GROUPS = 0x52009230
_PIXEL_DATA = 0x7FE00010


class _Unsupported(Exception):
    """Internal: this file is for pydicom."""


class NativeHeader:
    """Raw top-level elements of one uncompressed little-endian DICOM file.

    Attributes:
        path: the file.
        data: the whole file's bytes.
        elements: tag (int) -> raw value bytes of every top-level element before
            PixelData (file meta group included; sequences are not kept).
        transfer_syntax: TransferSyntaxUID.
        pixel_data: memoryview of the PixelData value (shorter than its declared
            length when the file is truncated).
        pixel_length: the declared PixelData length in bytes.
    """

    __slots__ = (
        "data",
        "dataset",
        "elements",
        "path",
        "pixel_data",
        "pixel_length",
        "transfer_syntax",
    )

    def __init__(self, path, data, elements, transfer_syntax, pixel_data, pixel_length) -> None:
        self.path = path
        self.data = data
        self.elements = elements
        self.transfer_syntax = transfer_syntax
        self.pixel_data = pixel_data
        self.pixel_length = pixel_length
        self.dataset = None  # pydicom Dataset, parsed on demand by the caller

    def __contains__(self, tag: int) -> bool:
        return tag in self.elements or tag == _PIXEL_DATA

    def __len__(self) -> int:
        return len(self.elements) + 1


def _explicit_header(data: bytes, pos: int, end: int) -> tuple[int, int, bytes, int]:
    """(tag, value length, VR, value start) of the explicit-VR element at ``pos``."""
    if pos + 8 > end:
        raise _Unsupported
    group, element = _TAG.unpack_from(data, pos)
    vr = data[pos + 4 : pos + 6]
    if not (vr.isalpha() and vr.isupper()):
        raise _Unsupported  # not explicit VR after all (a mislabelled file): pydicom copes
    if vr in _LONG_VRS:
        if pos + 12 > end:
            raise _Unsupported
        return (group << 16) | element, _U32.unpack_from(data, pos + 8)[0], vr, pos + 12
    return (group << 16) | element, _U16.unpack_from(data, pos + 6)[0], vr, pos + 8


def _implicit_header(data: bytes, pos: int, end: int) -> tuple[int, int, bytes, int]:
    if pos + 8 > end:
        raise _Unsupported
    group, element = _TAG.unpack_from(data, pos)
    return (group << 16) | element, _U32.unpack_from(data, pos + 4)[0], b"", pos + 8


def _skip_sequence(data: bytes, pos: int, end: int, explicit: bool) -> int:
    """Position after an undefined-length sequence whose first item starts at ``pos``."""
    header = _explicit_header if explicit else _implicit_header
    while True:
        if pos + 8 > end:
            raise _Unsupported
        tag = _TAG.unpack_from(data, pos)
        length = _U32.unpack_from(data, pos + 4)[0]
        pos += 8
        if tag == _SEQUENCE_END:
            return pos
        if tag != _ITEM:
            raise _Unsupported
        if length != _UNDEFINED:
            pos += length
            continue
        while True:  # undefined-length item: elements until the item delimiter
            if pos + 8 > end:
                raise _Unsupported
            if _TAG.unpack_from(data, pos) == _ITEM_END:
                pos += 8
                break
            _, length, vr, start = header(data, pos, end)
            if length == _UNDEFINED:
                if vr == b"UN":
                    raise _Unsupported  # nested data in implicit VR: leave it to pydicom
                pos = _skip_sequence(data, start, end, explicit)
            else:
                pos = start + length


def read_native_header(path, data: bytes) -> NativeHeader | None:
    """Parse ``data`` (a whole file) if it is an uncompressed single-frame LE image, else None."""
    try:
        return _read(Path(path), data)
    except (_Unsupported, struct.error):
        return None


def _read(path: Path, data: bytes) -> NativeHeader | None:
    end = len(data)
    if end < 144 or data[128:132] != b"DICM":
        return None
    elements: dict[int, bytes] = {}
    pos = 132
    # File meta information: always explicit VR little endian, group 0002.
    while pos + 8 <= end and _TAG.unpack_from(data, pos)[0] == 0x0002:
        tag, length, _, start = _explicit_header(data, pos, end)
        if length == _UNDEFINED or start + length > end:
            return None
        elements[tag] = data[start : start + length]
        pos = start + length
    syntax_raw = elements.get(_TRANSFER_SYNTAX_UID)
    if syntax_raw is None:
        return None
    syntax = syntax_raw.decode("ascii", errors="replace").strip("\x00 ")
    if syntax == EXPLICIT_VR_LITTLE_ENDIAN:
        header = _explicit_header
        explicit = True
    elif syntax == IMPLICIT_VR_LITTLE_ENDIAN:
        header = _implicit_header
        explicit = False
    else:
        return None
    while pos < end:
        tag, length, vr, start = header(data, pos, end)
        if tag == _PIXEL_DATA:
            if length == _UNDEFINED:
                return None  # encapsulated: compressed data for pydicom's handlers
            stop = min(start + length, end)
            if _ROWS not in elements or _COLUMNS not in elements:
                return None
            frames = elements.get(_NUMBER_OF_FRAMES)
            if frames is not None and frames.strip(b"\x00 ") not in (b"", b"1"):
                return None
            return NativeHeader(path, data, elements, syntax, memoryview(data)[start:stop], length)
        if tag == _PER_FRAME_GROUPS:
            return None  # Enhanced multi-frame: functional groups need pydicom
        if length == _UNDEFINED:
            if vr == b"UN":
                return None
            pos = _skip_sequence(data, start, end, explicit)
            continue
        if start + length > end:
            return None  # truncated before the pixels: pydicom says what is wrong
        if vr != b"SQ" and (explicit or tag >> 16 != 0xFFFE):
            elements[tag] = data[start : start + length]
        pos = start + length
    return None  # no PixelData
