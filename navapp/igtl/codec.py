"""OpenIGTLink wire codec: bytes <-> :mod:`navapp.igtl.messages`, RAS <-> LPS here, once.

Header (58 bytes, big-endian): version u16, type char[12], device name char[20],
timestamp u64 (seconds << 32 | fraction of a second * 2**32), body size u64,
CRC-64 of the body u64.

Header version 2 bodies are: extended header (size u16 = 12, metadata header
size u16, metadata size u32, message id u32), the content, the metadata header
(count u16, then per entry key size u16, value encoding u16, value size u32) and
the metadata (keys and values). Version 1 bodies are the content alone. The
contents implemented (OpenIGTLink 1/2 body formats):

- TRANSFORM: 12 float32, rotation columns then translation (RAS).
- STRING: encoding u16 (MIBenum: 3 US-ASCII, 106 UTF-8), length u16, bytes.
- STATUS: code u16, subcode int64, error name char[20], status string NUL-terminated.
- IMAGE: 72-byte image header (version u16, components u8, scalar type u8,
  endian u8 (1 big, 2 little), coordinate u8 (1 RAS, 2 LPS), size u16x3,
  matrix float32x12 (tx ty tz sx sy sz nx ny nz px py pz: direction columns scaled
  by spacing, then the centre), sub-volume offset u16x3, sub-volume size u16x3),
  then the pixels, i fastest.
- POINT: 136 bytes per point: name char[64], group char[32], rgba u8x4,
  position float32x3, radius float32, owner char[20].

Errors: :class:`ProtocolError` and its subclasses. :class:`FramingError` means the
byte stream can no longer be trusted (garbage header, oversized body): the
connection must be dropped. :class:`ChecksumError` and :class:`ContentError`
concern one message whose framing was fine: it is dropped, the stream goes on.
:class:`UnsupportedTypeError` is a well-formed message of a type navapp does not
decode (e.g. GET_CAPABIL, POSITION).
"""

from __future__ import annotations

import struct
import time
from dataclasses import dataclass

import numpy as np

from navapp.errors import InputError
from navapp.geometry import (
    PlaneGeometry,
    lps_to_ras,
    matrix_lps_to_ras,
    matrix_ras_to_lps,
    ras_to_lps,
)
from navapp.igtl.crc import crc64
from navapp.igtl.messages import (
    ImageMessage,
    Message,
    PointMessage,
    StatusMessage,
    StringMessage,
    TransformMessage,
)

__all__ = [
    "HEADER_SIZE",
    "ChecksumError",
    "ContentError",
    "FramingError",
    "Header",
    "ProtocolError",
    "UnsupportedTypeError",
    "crc64",
    "decode",
    "decode_body",
    "decode_header",
    "encode",
    "encode_parts",
    "pack_timestamp",
    "unpack_timestamp",
]

HEADER_SIZE = 58
_HEADER = struct.Struct(">H12s20sQQQ")
_EXT_HEADER = struct.Struct(">HHII")
_META_ENTRY = struct.Struct(">HHI")
_STATUS_HEAD = struct.Struct(">Hq20s")
_IMAGE_HEAD = struct.Struct(">HBBBB3H12f3H3H")
_POINT_ELEMENT = struct.Struct(">64s32s4B3ff20s")
_STRING_HEAD = struct.Struct(">HH")
_TRANSFORM = struct.Struct(">12f")

_ENC_ASCII = 3
_ENC_UTF8 = 106

_SCALAR_TO_DTYPE = {
    2: np.dtype(np.int8),
    3: np.dtype(np.uint8),
    4: np.dtype(np.int16),
    5: np.dtype(np.uint16),
    6: np.dtype(np.int32),
    7: np.dtype(np.uint32),
    10: np.dtype(np.float32),
    11: np.dtype(np.float64),
}
_DTYPE_TO_SCALAR = {dt: code for code, dt in _SCALAR_TO_DTYPE.items()}


class ProtocolError(InputError):
    """A peer sent bytes that are not a valid OpenIGTLink message navapp can decode."""


class FramingError(ProtocolError):
    """The header is garbage or announces an impossible body: the stream is lost."""


class ChecksumError(ProtocolError):
    """The body's CRC-64 does not match the header's."""


class ContentError(ProtocolError):
    """The body of a correctly framed message is malformed for its type."""


class UnsupportedTypeError(ProtocolError):
    """A well-formed message of a type navapp does not decode."""


@dataclass(frozen=True)
class Header:
    """A decoded 58-byte header."""

    version: int
    type_name: str
    device_name: str
    timestamp: float
    body_size: int
    crc: int


# ---------------------------------------------------------------- timestamps
def pack_timestamp(seconds: float) -> int:
    """Seconds since the epoch to OpenIGTLink's 32.32 fixed point (0.0 stays 0)."""
    if seconds <= 0 or not np.isfinite(seconds):
        return 0
    sec = int(seconds)
    frac = round((seconds - sec) * 2**32)
    if frac >= 2**32:
        sec, frac = sec + 1, 0
    return ((sec & 0xFFFFFFFF) << 32) | frac


def unpack_timestamp(value: int) -> float:
    """OpenIGTLink 32.32 fixed point to seconds since the epoch."""
    return (value >> 32) + (value & 0xFFFFFFFF) / 2**32


def _cstr(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("utf-8", errors="replace")


def _fixed(text: str, size: int, what: str) -> bytes:
    raw = text.encode("utf-8")
    if len(raw) > size:
        raise ValueError(f"{what} {text!r} is longer than {size} bytes")
    return raw


# ------------------------------------------------------------------- header
def decode_header(header_bytes) -> Header:
    """Parse a 58-byte header; raises :class:`FramingError` if it cannot be one."""
    if len(header_bytes) != HEADER_SIZE:
        raise FramingError(f"header must be {HEADER_SIZE} bytes, got {len(header_bytes)}")
    version, type_raw, name_raw, ts, body_size, crc = _HEADER.unpack(header_bytes)
    if version not in (1, 2):
        raise FramingError(f"header version {version} is not an OpenIGTLink header version (1, 2)")
    type_name = type_raw.split(b"\0", 1)[0]
    if (
        not type_name
        or not all(0x20 < c < 0x7F for c in type_name)
        or type_raw[len(type_name) :].strip(b"\0")
    ):
        raise FramingError(f"message type {type_raw!r} is not a NUL-padded ASCII name")
    name = name_raw.split(b"\0", 1)[0]
    if any(c < 0x20 or c == 0x7F for c in name):
        raise FramingError(f"device name {name_raw!r} contains control characters")
    return Header(
        version=version,
        type_name=type_name.decode("ascii"),
        device_name=name.decode("utf-8", errors="replace"),
        timestamp=unpack_timestamp(ts),
        body_size=body_size,
        crc=crc,
    )


# ---------------------------------------------------------------- contents
def _encode_transform(m: TransformMessage) -> bytes:
    ras = matrix_lps_to_ras(m.matrix_lps)
    values = [*ras[:3, 0], *ras[:3, 1], *ras[:3, 2], *ras[:3, 3]]
    return _TRANSFORM.pack(*values)


def _decode_transform(h: Header, content, metadata) -> TransformMessage:
    if len(content) < _TRANSFORM.size:
        raise ContentError(f"TRANSFORM {h.device_name!r}: body is {len(content)} bytes, needs 48")
    v = np.array(_TRANSFORM.unpack_from(content), dtype=np.float64)
    if not np.all(np.isfinite(v)):
        raise ContentError(f"TRANSFORM {h.device_name!r}: non-finite values")
    ras = np.eye(4)
    ras[:3, 0], ras[:3, 1], ras[:3, 2], ras[:3, 3] = v[0:3], v[3:6], v[6:9], v[9:12]
    return TransformMessage(h.device_name, matrix_ras_to_lps(ras), h.timestamp, metadata)


def _encode_string(m: StringMessage) -> bytes:
    try:
        raw, enc = m.text.encode("ascii"), _ENC_ASCII
    except UnicodeEncodeError:
        raw, enc = m.text.encode("utf-8"), _ENC_UTF8
    if len(raw) > 0xFFFF:
        raise ValueError(f"STRING {m.device_name!r}: text is {len(raw)} bytes, at most 65535")
    return _STRING_HEAD.pack(enc, len(raw)) + raw


def _decode_string(h: Header, content, metadata) -> StringMessage:
    if len(content) < _STRING_HEAD.size:
        raise ContentError(f"STRING {h.device_name!r}: body shorter than 4 bytes")
    enc, length = _STRING_HEAD.unpack_from(content)
    if _STRING_HEAD.size + length > len(content):
        raise ContentError(
            f"STRING {h.device_name!r}: length {length} exceeds the body ({len(content)} bytes)"
        )
    raw = bytes(content[_STRING_HEAD.size : _STRING_HEAD.size + length])
    codec = "latin-1" if enc == 4 else "utf-8"  # 4 = ISO-8859-1; ASCII is a subset of UTF-8
    return StringMessage(h.device_name, raw.decode(codec, errors="replace"), h.timestamp, metadata)


def _encode_status(m: StatusMessage) -> bytes:
    return (
        _STATUS_HEAD.pack(int(m.code), m.subcode, _fixed(m.error_name, 20, "error name"))
        + m.status_string.encode("utf-8")
        + b"\0"
    )


def _decode_status(h: Header, content, metadata) -> StatusMessage:
    if len(content) < _STATUS_HEAD.size:
        raise ContentError(f"STATUS {h.device_name!r}: body is {len(content)} bytes, needs >= 30")
    code, subcode, name = _STATUS_HEAD.unpack_from(content)
    text = _cstr(bytes(content[_STATUS_HEAD.size :]))
    return StatusMessage(h.device_name, code, subcode, _cstr(name), text, h.timestamp, metadata)


def _encode_point(m: PointMessage) -> bytes:
    ras = lps_to_ras(m.points_lps) if len(m.points_lps) else m.points_lps
    group = _fixed(m.group_name, 32, "point group")
    owner = _fixed(m.owner, 20, "point owner")
    parts = []
    for name, p in zip(m.names, ras, strict=True):
        parts.append(
            _POINT_ELEMENT.pack(_fixed(name, 64, "point name"), group, *m.rgba, *p, m.radius, owner)
        )
    return b"".join(parts)


def _decode_point(h: Header, content, metadata) -> PointMessage:
    n, rest = divmod(len(content), _POINT_ELEMENT.size)
    if rest:
        raise ContentError(f"POINT {h.device_name!r}: body is not a multiple of 136 bytes")
    names, pts = [], np.zeros((n, 3))
    group, rgba, radius, owner = "", (255, 255, 255, 255), 0.0, ""
    for i in range(n):
        fields = _POINT_ELEMENT.unpack_from(content, i * _POINT_ELEMENT.size)
        names.append(_cstr(fields[0]))
        group, rgba = _cstr(fields[1]), tuple(fields[2:6])
        pts[i] = fields[6:9]
        radius, owner = fields[9], _cstr(fields[10])
    if not np.all(np.isfinite(pts)):
        raise ContentError(f"POINT {h.device_name!r}: non-finite positions")
    return PointMessage(
        h.device_name,
        ras_to_lps(pts) if n else pts,
        tuple(names),
        h.timestamp,
        metadata,
        group_name=group,
        rgba=rgba,
        radius=radius,
        owner=owner,
    )


def _image_body_parts(m: ImageMessage) -> tuple[bytes, memoryview]:
    g = m.geometry
    px = m.pixels
    le = px.dtype.newbyteorder("<")
    if px.dtype != le or not px.flags.c_contiguous:
        px = np.ascontiguousarray(px, dtype=le)
    scalar = _DTYPE_TO_SCALAR[px.dtype.newbyteorder("=")]
    rows, cols = g.rows, g.columns
    slices = m.num_slices
    sr, sc = g.pixel_spacing
    t = lps_to_ras(g.row_direction) * sc
    s = lps_to_ras(g.column_direction) * sr
    n = lps_to_ras(g.normal) * m.slice_spacing
    p = lps_to_ras(m.centre_lps)
    head = _IMAGE_HEAD.pack(
        1,  # image header version
        1,  # components
        scalar,
        2,  # little endian
        1,  # RAS
        cols,
        rows,
        slices,
        *t,
        *s,
        *n,
        *p,
        0,
        0,
        0,
        cols,
        rows,
        slices,
    )
    return head, memoryview(px).cast("B")


def _decode_image(h: Header, content, metadata) -> ImageMessage:
    name = h.device_name
    if len(content) < _IMAGE_HEAD.size:
        raise ContentError(f"IMAGE {name!r}: body is {len(content)} bytes, needs >= 72")
    f = _IMAGE_HEAD.unpack_from(content)
    _ver, ncomp, scalar, endian, coord = f[0:5]
    size = f[5:8]
    mat = np.array(f[8:20], dtype=np.float64)
    sv_off, sv_size = f[20:23], f[23:26]
    if scalar not in _SCALAR_TO_DTYPE:
        raise ContentError(f"IMAGE {name!r}: unknown scalar type {scalar}")
    if ncomp != 1:
        raise UnsupportedTypeError(f"IMAGE {name!r}: {ncomp} components (navapp reads 1)")
    if endian not in (1, 2):
        raise ContentError(f"IMAGE {name!r}: endian field {endian} (1 big, 2 little)")
    if coord not in (1, 2):
        raise ContentError(f"IMAGE {name!r}: coordinate field {coord} (1 RAS, 2 LPS)")
    if 0 in size or any(o + s > n for o, s, n in zip(sv_off, sv_size, size, strict=True)):
        raise ContentError(f"IMAGE {name!r}: size {size}, sub-volume {sv_off}+{sv_size}")
    dtype = _SCALAR_TO_DTYPE[scalar].newbyteorder(">" if endian == 1 else "<")
    count = sv_size[0] * sv_size[1] * sv_size[2]
    nbytes = count * dtype.itemsize
    if len(content) - _IMAGE_HEAD.size != nbytes:
        raise ContentError(
            f"IMAGE {name!r}: {len(content) - _IMAGE_HEAD.size} pixel bytes for "
            f"{sv_size} x {dtype.itemsize} = {nbytes}"
        )
    flat = np.frombuffer(content, dtype=dtype, count=count, offset=_IMAGE_HEAD.size)
    if dtype.byteorder == ">":
        flat = flat.astype(dtype.newbyteorder("="))
    sub = flat.reshape(sv_size[2], sv_size[1], sv_size[0])
    if tuple(sv_size) == tuple(size):
        vol = sub
    else:
        vol = np.zeros((size[2], size[1], size[0]), dtype=sub.dtype)
        vol[
            sv_off[2] : sv_off[2] + sv_size[2],
            sv_off[1] : sv_off[1] + sv_size[1],
            sv_off[0] : sv_off[0] + sv_size[0],
        ] = sub
    if not np.all(np.isfinite(mat)):
        raise ContentError(f"IMAGE {name!r}: non-finite matrix")
    t, s, n, centre = mat[0:3], mat[3:6], mat[6:9], mat[9:12]
    if coord == 1:
        t, s, n, centre = (ras_to_lps(v) for v in (t, s, n, centre))
    ni, nj, nk = size
    sc, sr, sk = (float(np.linalg.norm(v)) for v in (t, s, n))
    if sc < 1e-9 or sr < 1e-9:
        raise ContentError(f"IMAGE {name!r}: zero pixel spacing in the matrix")
    normal_dir = n / sk if sk > 1e-9 else None
    origin = centre - (ni - 1) / 2.0 * t - (nj - 1) / 2.0 * s
    if nk > 1:
        if normal_dir is None:
            raise ContentError(f"IMAGE {name!r}: volume of {nk} slices with a zero slice axis")
        origin = origin - (nk - 1) / 2.0 * n
        if float(np.dot(np.cross(t, s), n)) < 0:
            # Left-handed grid: store slices so that they run along row x column.
            vol = vol[::-1]
            origin = origin + (nk - 1) * n
    try:
        geometry = PlaneGeometry(origin, t, s, (sr, sc), nj, ni)
    except InputError as exc:
        raise ContentError(f"IMAGE {name!r}: {exc}") from exc
    pixels = vol[0] if nk == 1 else vol
    return ImageMessage(
        name, pixels, geometry, h.timestamp, metadata, slice_spacing=sk if sk > 1e-9 else 1.0
    )


_DECODERS = {
    "TRANSFORM": _decode_transform,
    "STRING": _decode_string,
    "STATUS": _decode_status,
    "IMAGE": _decode_image,
    "POINT": _decode_point,
}
_TYPE_NAMES = {
    TransformMessage: "TRANSFORM",
    StringMessage: "STRING",
    StatusMessage: "STATUS",
    ImageMessage: "IMAGE",
    PointMessage: "POINT",
}


# --------------------------------------------------------------- metadata
def _pack_metadata(metadata) -> tuple[bytes, bytes]:
    entries, data = [], []
    for key, value in metadata.items():
        k = key.encode("utf-8")
        try:
            v, enc = value.encode("ascii"), _ENC_ASCII
        except UnicodeEncodeError:
            v, enc = value.encode("utf-8"), _ENC_UTF8
        if len(k) > 0xFFFF or len(v) > 0xFFFFFFFF:
            raise ValueError(f"metadata key {key!r} or its value is too long")
        entries.append(_META_ENTRY.pack(len(k), enc, len(v)))
        data.append(k + v)
    return struct.pack(">H", len(entries)) + b"".join(entries), b"".join(data)


def _unpack_metadata(h: Header, header_part, data_part) -> dict[str, str]:
    if len(header_part) < 2:
        raise ContentError(f"{h.type_name} {h.device_name!r}: metadata header too short")
    (count,) = struct.unpack_from(">H", header_part)
    if 2 + count * _META_ENTRY.size > len(header_part):
        raise ContentError(f"{h.type_name} {h.device_name!r}: {count} metadata entries overflow")
    out, pos = {}, 0
    for i in range(count):
        ksize, enc, vsize = _META_ENTRY.unpack_from(header_part, 2 + i * _META_ENTRY.size)
        if pos + ksize + vsize > len(data_part):
            raise ContentError(f"{h.type_name} {h.device_name!r}: metadata overflows the body")
        key = bytes(data_part[pos : pos + ksize]).decode("utf-8", errors="replace")
        raw = bytes(data_part[pos + ksize : pos + ksize + vsize])
        out[key] = raw.decode("latin-1" if enc == 4 else "utf-8", errors="replace")
        pos += ksize + vsize
    return out


# ----------------------------------------------------------------- public
def encode_parts(message: Message, *, version: int = 1) -> tuple[bytes, list]:
    """Header bytes and the body as a list of buffers (to send without joining)."""
    try:
        type_name = _TYPE_NAMES[type(message)]
    except KeyError:
        raise TypeError(f"cannot encode {type(message).__name__}") from None
    if version not in (1, 2):
        raise ValueError(f"header version must be 1 or 2, got {version}")
    if isinstance(message, ImageMessage):
        head, px = _image_body_parts(message)
        content = [head, px]
    else:
        encoder = {
            "TRANSFORM": _encode_transform,
            "STRING": _encode_string,
            "STATUS": _encode_status,
            "POINT": _encode_point,
        }[type_name]
        content = [encoder(message)]
    if version == 2:
        meta_head, meta_data = _pack_metadata(message.metadata)
        ext = _EXT_HEADER.pack(_EXT_HEADER.size, len(meta_head), len(meta_data), 0)
        parts = [ext, *content, meta_head, meta_data]
    else:
        parts = content
    size = sum(len(p) if isinstance(p, bytes) else p.nbytes for p in parts)
    crc = 0
    for p in parts:
        crc = crc64(p, crc)
    header = _HEADER.pack(
        version,
        type_name.encode("ascii"),
        message.device_name.encode("utf-8"),
        pack_timestamp(message.timestamp),
        size,
        crc,
    )
    return header, parts


def encode(message: Message, *, version: int = 1) -> bytes:
    """One complete OpenIGTLink message (header version 1 by default, 2 with metadata)."""
    header, parts = encode_parts(message, version=version)
    return b"".join([header, *parts])


def decode_body(header: Header, body) -> Message:
    """Decode the body of a message whose header is already parsed; checks the CRC."""
    if len(body) != header.body_size:
        raise FramingError(
            f"{header.type_name} {header.device_name!r}: body is {len(body)} bytes, "
            f"header says {header.body_size} (truncated?)"
        )
    actual = crc64(body)
    if actual != header.crc:
        raise ChecksumError(
            f"{header.type_name} {header.device_name!r}: CRC-64 {actual:#018x} "
            f"!= header {header.crc:#018x}"
        )
    decoder = _DECODERS.get(header.type_name)
    if decoder is None:
        raise UnsupportedTypeError(
            f"message type {header.type_name!r} ({header.device_name!r}) is not decoded"
        )
    view = memoryview(body).cast("B") if not isinstance(body, bytes) else body
    metadata: dict[str, str] = {}
    if header.version >= 2:
        if len(view) < _EXT_HEADER.size:
            raise ContentError(f"{header.type_name}: version 2 body shorter than its header")
        ext_size, meta_head_size, meta_size, _msg_id = _EXT_HEADER.unpack_from(view)
        end = len(view) - meta_head_size - meta_size
        if ext_size < _EXT_HEADER.size or end < ext_size:
            raise ContentError(
                f"{header.type_name} {header.device_name!r}: extended header sizes "
                f"({ext_size}, {meta_head_size}, {meta_size}) do not fit {len(view)} bytes"
            )
        if meta_head_size:
            metadata = _unpack_metadata(
                header, view[end : end + meta_head_size], view[end + meta_head_size :]
            )
        content = view[ext_size:end]
    else:
        content = view
    try:
        return decoder(header, content, metadata)
    except ProtocolError:
        raise
    except (ValueError, TypeError, struct.error) as exc:
        raise ContentError(f"{header.type_name} {header.device_name!r}: {exc}") from exc


def decode(header_bytes, body_bytes) -> Message:
    """Decode one message from its 58 header bytes and its body; raises :class:`ProtocolError`."""
    return decode_body(decode_header(header_bytes), body_bytes)


def now() -> float:
    """The current time as a message timestamp (seconds since the epoch)."""
    return time.time()
