"""navapp.igtl codec: CRC-64, every message type both ways, header v1/v2, malformed input.

Byte-level interoperability is checked three ways: against bytes packed by the
OpenIGTLink reference library (tests/igtl_peers/pack_messages.cxx), by feeding
navapp's bytes to the reference library's unpacker (decode_messages.cxx), and
against pyigtl's packer where it implements the same message.
"""

from __future__ import annotations

import os
import struct
import subprocess

import numpy as np
import pytest
from igtl_peers.peers import build

from navapp.geometry import PlaneGeometry, lps_to_ras, orthonormal_frame
from navapp.igtl.codec import (
    HEADER_SIZE,
    ChecksumError,
    ContentError,
    FramingError,
    ProtocolError,
    UnsupportedTypeError,
    crc64,
    decode,
    decode_header,
    encode,
    pack_timestamp,
    unpack_timestamp,
)
from navapp.igtl.crc import crc64_bytewise, crc64_numpy
from navapp.igtl.messages import (
    ImageMessage,
    PointMessage,
    StatusCode,
    StatusMessage,
    StringMessage,
    TransformMessage,
)


def roundtrip(message, version=1):
    raw = encode(message, version=version)
    return decode(raw[:HEADER_SIZE], raw[HEADER_SIZE:])


def split(stream: bytes):
    """Split a concatenated message stream into (header, body) pairs."""
    out, pos = [], 0
    while pos < len(stream):
        h = decode_header(stream[pos : pos + HEADER_SIZE])
        out.append(
            (
                stream[pos : pos + HEADER_SIZE],
                stream[pos + HEADER_SIZE : pos + HEADER_SIZE + h.body_size],
            )
        )
        pos += HEADER_SIZE + h.body_size
    return out


def oblique_geometry(rows=5, cols=7) -> PlaneGeometry:
    r = orthonormal_frame([0.3, -0.5, 0.8], hint=[1.0, 0.2, 0.0])
    return PlaneGeometry([12.0, -30.5, 47.25], r[:, 0], r[:, 1], (0.8, 0.6), rows, cols)


# ------------------------------------------------------------------- CRC
def test_crc_check_value():
    assert crc64(b"123456789") == 0x6C40DF5F0B497347
    assert crc64_bytewise(b"123456789") == 0x6C40DF5F0B497347
    assert crc64(b"") == 0


@pytest.mark.parametrize("size", [1, 2047, 2048, 4099, 65536 + 7, 131072, 672840, 1_000_003])
def test_fast_crc_equals_bytewise(size):
    data = np.random.default_rng(size).integers(0, 256, size, dtype=np.uint8).tobytes()
    assert crc64(data) == crc64_bytewise(data)
    assert crc64_numpy(data) == crc64_bytewise(data)


def test_crc_matches_crcmod_across_passes():
    crcmod = pytest.importorskip("crcmod")  # pyigtl's CRC (a C extension)
    reference = crcmod.mkCrcFun(0x142F0E1EBA9EA3693, rev=False, initCrc=0, xorOut=0)
    data = np.random.default_rng(7).integers(0, 256, 3 * 2**20 + 5, dtype=np.uint8).tobytes()
    assert crc64_numpy(data) == reference(data)
    assert crc64_numpy(data[: 1_048_576 + 128]) == reference(data[: 1_048_576 + 128])
    assert crc64(data) == reference(data)


def test_crc_continues_across_chunks():
    data = os.urandom(300_000)
    whole = crc64(data)
    assert crc64(data[123_457:], crc64(data[:123_457])) == whole
    assert crc64(memoryview(bytearray(data))) == whole
    assert crc64_numpy(data[123_457:], crc64_numpy(data[:123_457])) == whole


# ------------------------------------------------------------ timestamps
def test_timestamp_fixed_point():
    assert pack_timestamp(0.0) == 0
    assert pack_timestamp(1700000000.5) == (1700000000 << 32) | 0x80000000
    assert unpack_timestamp((1700000000 << 32) | 0x80000000) == 1700000000.5
    t = 1765000000.123456
    assert abs(unpack_timestamp(pack_timestamp(t)) - t) < 1e-6


# ------------------------------------------------------- each type round trip
@pytest.mark.parametrize("version", [1, 2])
def test_transform_roundtrip_lps(version):
    m = np.eye(4)
    m[:3, :3] = orthonormal_frame([0.2, 0.3, 0.9])
    m[:3, 3] = [10.0, -20.0, 30.5]
    got = roundtrip(TransformMessage("TGT_1", m, timestamp=12.25), version)
    assert isinstance(got, TransformMessage)
    assert got.device_name == "TGT_1" and got.timestamp == 12.25
    np.testing.assert_allclose(got.matrix_lps, m, atol=1e-6)


def test_transform_is_ras_on_the_wire():
    m = np.eye(4)
    m[:3, 3] = [1.0, 2.0, 3.0]  # LPS
    raw = encode(TransformMessage("T", m))
    values = struct.unpack(">12f", raw[HEADER_SIZE:])
    assert values[9:] == (-1.0, -2.0, 3.0)


@pytest.mark.parametrize("text", ["START_UP", "", "Grüße, 3D Slicer", "x" * 65535])
def test_string_roundtrip(text):
    got = roundtrip(StringMessage("CMD_0001", text))
    assert isinstance(got, StringMessage) and got.text == text


def test_string_encoding_field():
    ascii_raw = encode(StringMessage("S", "abc"))
    utf8_raw = encode(StringMessage("S", "é"))
    assert struct.unpack(">H", ascii_raw[HEADER_SIZE : HEADER_SIZE + 2])[0] == 3
    assert struct.unpack(">H", utf8_raw[HEADER_SIZE : HEADER_SIZE + 2])[0] == 106
    with pytest.raises(ValueError):
        encode(StringMessage("S", "x" * 65536))


@pytest.mark.parametrize("version", [1, 2])
def test_status_roundtrip(version):
    msg = StatusMessage(
        "CURRENT_STATUS", StatusCode.ACCESS_DENIED, -42, "TARGETING", "refused", 3.5, {"k": "v"}
    )
    got = roundtrip(msg, version)
    assert isinstance(got, StatusMessage)
    assert got.code is StatusCode.ACCESS_DENIED and got.subcode == -42
    assert (got.error_name, got.status_string, got.timestamp) == ("TARGETING", "refused", 3.5)
    assert dict(got.metadata) == ({"k": "v"} if version == 2 else {})


def test_status_body_layout():
    raw = encode(StatusMessage("S", 13, 7, "NOT_READY", "wait"))
    body = raw[HEADER_SIZE:]
    assert struct.unpack(">Hq", body[:10]) == (13, 7)
    assert body[10:30] == b"NOT_READY" + b"\0" * 11
    assert body[30:] == b"wait\0"
    assert len(body) == 30 + 5


def test_status_unknown_code_kept_as_int():
    got = roundtrip(StatusMessage("S", 321))
    assert got.code == 321 and not isinstance(got.code, StatusCode)


def test_status_codes_match_openigtlink():
    assert (StatusCode.OK, StatusCode.UNKNOWN, StatusCode.ACCESS_DENIED) == (1, 0, 5)
    assert (StatusCode.CONFIG_ERROR, StatusCode.NOT_READY, StatusCode.MANUAL_MODE) == (10, 13, 14)
    assert StatusCode.HARDWARE_FAILURE == 18 and StatusCode.SHUT_DOWN == 19


def test_point_roundtrip():
    pts = np.array([[1.0, 2.0, 3.0], [-4.5, 5.5, -6.25]])
    got = roundtrip(PointMessage("Plan", pts, ("target", "entry"), group_name="G", radius=1.5))
    assert isinstance(got, PointMessage)
    np.testing.assert_allclose(got.points_lps, pts)
    assert got.names == ("target", "entry") and got.group_name == "G" and got.radius == 1.5


@pytest.mark.parametrize(
    "dtype", ["int8", "uint8", "int16", "uint16", "int32", "uint32", "float32", "float64"]
)
def test_image_scalar_types(dtype):
    rng = np.random.default_rng(1)
    info = np.iinfo(dtype) if np.dtype(dtype).kind in "iu" else None
    if info is not None:
        px = rng.integers(info.min, info.max, (5, 7), dtype=dtype, endpoint=True)
    else:
        px = rng.normal(size=(5, 7)).astype(dtype)
    got = roundtrip(ImageMessage("IMG", px, oblique_geometry()))
    assert got.pixels.dtype == np.dtype(dtype)
    np.testing.assert_array_equal(got.pixels, px)


def test_image_big_endian_input_is_sent_correctly():
    px = np.arange(35, dtype=">u2").reshape(5, 7)
    got = roundtrip(ImageMessage("IMG", px, oblique_geometry()))
    np.testing.assert_array_equal(got.pixels, np.arange(35).reshape(5, 7))


@pytest.mark.parametrize("version", [1, 2])
def test_image_geometry_roundtrip_oblique(version):
    g = oblique_geometry(6, 9)
    px = np.arange(54, dtype=np.uint16).reshape(6, 9)
    got = roundtrip(
        ImageMessage("IMG", px, g, timestamp=5.0, metadata={"SeriesNumber": "3"}), version
    )
    gg = got.geometry
    assert (gg.rows, gg.columns) == (6, 9)
    np.testing.assert_allclose(gg.origin, g.origin, atol=1e-4)
    np.testing.assert_allclose(gg.row_direction, g.row_direction, atol=1e-6)
    np.testing.assert_allclose(gg.column_direction, g.column_direction, atol=1e-6)
    np.testing.assert_allclose(gg.pixel_spacing, g.pixel_spacing, rtol=1e-6)
    np.testing.assert_array_equal(got.pixels, px)


def test_image_position_is_centre_in_ras():
    g = PlaneGeometry([0.0, 0.0, 0.0], [1, 0, 0], [0, 1, 0], (2.0, 1.0), 3, 5)  # LPS
    raw = encode(ImageMessage("IMG", np.zeros((3, 5), np.uint8), g))
    f = struct.unpack_from(">HBBBB3H12f3H3H", raw, HEADER_SIZE)
    t, s, p = f[8:11], f[11:14], f[17:20]
    assert f[4] == 1  # RAS
    assert f[5:8] == (5, 3, 1)
    np.testing.assert_allclose(t, [-1.0, 0.0, 0.0])  # LPS +x = RAS -x, times column spacing 1
    np.testing.assert_allclose(s, [0.0, -2.0, 0.0])  # row spacing 2
    np.testing.assert_allclose(p, lps_to_ras(g.centre))  # centre (2, 2, 0) LPS
    np.testing.assert_allclose(p, [-2.0, -2.0, 0.0])


def test_image_volume_roundtrip():
    g = oblique_geometry(4, 3)
    px = np.arange(2 * 4 * 3, dtype=np.int16).reshape(2, 4, 3)
    msg = ImageMessage("VOL", px, g, slice_spacing=2.5)
    got = roundtrip(msg)
    assert got.pixels.shape == (2, 4, 3) and got.slice_spacing == pytest.approx(2.5)
    np.testing.assert_array_equal(got.pixels, px)
    np.testing.assert_allclose(got.geometry.origin, g.origin, atol=1e-4)
    np.testing.assert_allclose(got.centre_lps, msg.centre_lps, atol=1e-4)


def test_image_subvolume_is_placed_in_full_grid():
    g = oblique_geometry(4, 6)
    raw = bytearray(encode(ImageMessage("IMG", np.zeros((4, 6), np.uint8), g)))
    body = bytearray(raw[HEADER_SIZE : HEADER_SIZE + 72])
    struct.pack_into(">3H3H", body, 60, 2, 1, 0, 3, 2, 1)  # offset (2,1,0), size (3,2,1)
    body += bytes(range(1, 7))
    header = bytearray(raw[:HEADER_SIZE])
    struct.pack_into(">QQ", header, 42, len(body), crc64(bytes(body)))
    got = decode(bytes(header), bytes(body))
    expected = np.zeros((4, 6), np.uint8)
    expected[1:3, 2:5] = np.arange(1, 7).reshape(2, 3)
    np.testing.assert_array_equal(got.pixels, expected)


def test_v2_metadata_roundtrip_and_layout():
    msg = StringMessage("S", "hi", metadata={"Patient": "Anon", "unicode": "µm"})
    raw = encode(msg, version=2)
    assert struct.unpack(">H", raw[:2])[0] == 2
    ext = struct.unpack(">HHII", raw[HEADER_SIZE : HEADER_SIZE + 12])
    assert ext[0] == 12 and ext[1] == 2 + 2 * 8
    got = decode(raw[:HEADER_SIZE], raw[HEADER_SIZE:])
    assert got.text == "hi" and dict(got.metadata) == {"Patient": "Anon", "unicode": "µm"}
    assert dict(roundtrip(msg, 1).metadata) == {}


# --------------------------------------------------------------- pyigtl
def test_bytes_equal_pyigtl_transform_and_string_v1_v2():
    pyigtl = pytest.importorskip("pyigtl")
    ras = np.eye(4)
    ras[:3, :3] = orthonormal_frame([0.0, 0.6, 0.8])
    ras[:3, 3] = [5.0, 6.0, 7.0]
    lps = np.diag([-1.0, -1.0, 1.0, 1.0]) @ ras @ np.diag([-1.0, -1.0, 1.0, 1.0])
    for version in (1, 2):
        theirs = pyigtl.TransformMessage(ras, device_name="T", timestamp=1234.5)
        theirs.header_version = version
        theirs.metadata = {"a": "b"} if version == 2 else {}
        ours = encode(TransformMessage("T", lps, 1234.5, {"a": "b"}), version=version)
        assert theirs.pack() == ours
    theirs = pyigtl.StringMessage("hello", device_name="S", timestamp=0)
    assert theirs.pack() == encode(StringMessage("S", "hello"))


def test_pyigtl_reads_our_image():
    pyigtl = pytest.importorskip("pyigtl")
    px = np.arange(6 * 9, dtype=np.uint16).reshape(6, 9)
    raw = encode(ImageMessage("IMG", px, oblique_geometry(6, 9)))
    header = pyigtl.MessageBase.parse_header(raw[:HEADER_SIZE])
    msg = pyigtl.MessageBase.create_message(header["message_type"])
    msg.unpack(header, raw[HEADER_SIZE:])
    np.testing.assert_array_equal(np.asarray(msg.image).reshape(6, 9), px)


# ----------------------------------------------------------- malformed
def good_status() -> bytes:
    return encode(StatusMessage("S", 1, 0, "OK", "fine"))


def test_bad_crc_raises_checksum_error():
    raw = bytearray(good_status())
    raw[-2] ^= 0x01
    with pytest.raises(ChecksumError):
        decode(bytes(raw[:HEADER_SIZE]), bytes(raw[HEADER_SIZE:]))


def test_truncated_body_raises():
    raw = good_status()
    with pytest.raises(FramingError):
        decode(raw[:HEADER_SIZE], raw[HEADER_SIZE:-1])


@pytest.mark.parametrize(
    "header",
    [
        b"\xff" * HEADER_SIZE,
        b"\x00\x09" + b"STATUS".ljust(12, b"\0") + b"\0" * 44,  # version 9
        b"\x00\x01" + b"\0" * 12 + b"\0" * 44,  # empty type
        b"\x00\x01" + b"STA\x01US".ljust(12, b"\0") + b"\0" * 44,  # control char
        b"GET / HTTP/1.1\r\nHost: x\r\n\r\n".ljust(HEADER_SIZE, b"\0"),
    ],
)
def test_garbage_header_raises_framing_error(header):
    with pytest.raises(FramingError):
        decode_header(header)


def test_short_header_raises():
    with pytest.raises(FramingError):
        decode_header(b"\x00\x01STATUS")


def rewrap(type_name: str, body: bytes, version: int = 1) -> tuple[bytes, bytes]:
    header = struct.pack(
        ">H12s20sQQQ", version, type_name.encode(), b"dev", 0, len(body), crc64(body)
    )
    return header, body


@pytest.mark.parametrize(
    ("type_name", "body", "version"),
    [
        ("STATUS", b"\x00\x01" + b"\0" * 10, 1),  # shorter than 30 bytes
        ("STRING", struct.pack(">HH", 3, 50) + b"abc", 1),  # length beyond body
        ("TRANSFORM", b"\0" * 20, 1),
        ("TRANSFORM", struct.pack(">12f", *([float("nan")] * 12)), 1),
        ("POINT", b"\0" * 100, 1),
        ("IMAGE", b"\0" * 50, 1),
        ("STATUS", struct.pack(">HHII", 12, 100, 0, 0) + b"\0" * 31, 2),  # sizes overflow
        ("STATUS", struct.pack(">HHII", 3, 0, 0, 0) + b"\0" * 31, 2),  # ext header < 12
    ],
)
def test_malformed_bodies_raise_content_error(type_name, body, version):
    header, body = rewrap(type_name, body, version)
    with pytest.raises(ContentError):
        decode(header, body)


def test_image_pixel_count_mismatch():
    raw = encode(ImageMessage("IMG", np.zeros((4, 6), np.uint16), oblique_geometry(4, 6)))
    header, body = rewrap("IMAGE", raw[HEADER_SIZE:-2])
    with pytest.raises(ContentError, match="pixel bytes"):
        decode(header, body)


def test_unknown_type_is_unsupported_not_garbage():
    header, body = rewrap("GET_CAPABIL", b"")
    with pytest.raises(UnsupportedTypeError):
        decode(header, body)
    assert issubclass(UnsupportedTypeError, ProtocolError)


def test_encode_refuses_bad_messages():
    with pytest.raises(ValueError):
        StringMessage("x" * 21, "too long a device name")
    with pytest.raises(ValueError):
        StatusMessage("S", 1, error_name="e" * 21)
    with pytest.raises(ValueError):
        ImageMessage("I", np.zeros((3, 3), np.int64), oblique_geometry(3, 3))
    with pytest.raises(ValueError):
        ImageMessage("I", np.zeros((4, 3), np.uint8), oblique_geometry(3, 3))
    with pytest.raises(ValueError):
        TransformMessage("T", np.eye(3))


# ------------------------------------------- reference implementation bytes
@pytest.mark.interop
def test_decode_bytes_packed_by_reference_library():
    exe = build("pack_messages.cxx")
    stream = subprocess.run([str(exe)], capture_output=True, timeout=30, check=True).stdout
    msgs = [decode(h, b) for h, b in split(stream)]
    assert [type(m).__name__ for m in msgs] == [
        "TransformMessage",
        "StringMessage",
        "StatusMessage",
        "StatusMessage",
        "ImageMessage",
        "PointMessage",
    ]
    tr, st, ok, err, im, pt = msgs
    assert all(m.timestamp == 1700000000.5 for m in msgs)
    ras = np.array([[0, -1, 0, 12.5], [1, 0, 0, -7.25], [0, 0, 1, 100], [0, 0, 0, 1]], float)
    np.testing.assert_allclose(
        tr.matrix_lps, np.diag([-1, -1, 1, 1]) @ ras @ np.diag([-1, -1, 1, 1])
    )
    assert (st.device_name, st.text) == ("CMD_123456", "TARGETING")
    assert (ok.device_name, ok.code, ok.subcode, ok.error_name) == (
        "CURRENT_STATUS",
        1,
        128,
        "TARGETING",
    )
    assert ok.status_string == "This is a test to send status message."
    assert (err.device_name, err.code, err.subcode) == ("TARGET", StatusCode.CONFIG_ERROR, -7)
    assert (err.error_name, err.status_string) == ("OUT_OF_WORKSPACE", "")
    # IMAGE: 4 x 3 x 2 int16, value i + 10 j + 100 k - 50, i axis RAS +y, j axis RAS -x.
    k, j, i = np.meshgrid(range(2), range(3), range(4), indexing="ij")
    np.testing.assert_array_equal(im.pixels, (i + 10 * j + 100 * k - 50).astype(np.int16))
    np.testing.assert_allclose(im.geometry.row_direction, [0, -1, 0], atol=1e-7)  # RAS +y
    np.testing.assert_allclose(im.geometry.column_direction, [1, 0, 0], atol=1e-7)  # RAS -x
    assert im.geometry.pixel_spacing == (0.75, 0.5) and im.slice_spacing == 2.0
    np.testing.assert_allclose(im.centre_lps, [-10.0, 20.0, 30.0], atol=1e-6)
    np.testing.assert_allclose(pt.points_lps, [[-1.5, 2.5, 3.25], [-2.5, 2.5, 6.5]])
    assert pt.names == ("target", "entry") and pt.owner == "navapp" and pt.rgba == (255, 0, 0, 255)


@pytest.mark.interop
def test_encode_matches_reference_bytes_exactly():
    exe = build("pack_messages.cxx")
    stream = subprocess.run([str(exe)], capture_output=True, timeout=30, check=True).stdout
    for header, body in split(stream):
        msg = decode(header, body)
        if isinstance(msg, ImageMessage | PointMessage):
            continue  # float rounding of derived values may differ; checked by decoding above
        assert encode(msg) == header + body, msg.device_name


def parse_decoder_output(text: str) -> list[dict[str, list[str]]]:
    records: list[dict[str, list[str]]] = []
    for line in text.splitlines():
        key, _, value = line.partition(": ")
        if key == "message":
            records.append({})
        if records:
            records[-1].setdefault(key, []).append(value)
    return records


@pytest.mark.interop
def test_reference_library_decodes_our_messages():
    exe = build("decode_messages.cxx")
    lps = np.eye(4)
    lps[:3, :3] = orthonormal_frame([0.0, 0.6, 0.8])
    lps[:3, 3] = [1.0, 2.0, 3.0]
    g = oblique_geometry(6, 9)
    px = np.arange(54, dtype=np.uint16).reshape(6, 9) * 1000
    fpx = np.linspace(-1.0, 2.0, 54, dtype=np.float32).reshape(6, 9)
    msgs = [
        TransformMessage("TGT_1", lps, timestamp=1700000000.5),
        StringMessage("CMD_1", "MOVE_TO_TARGET"),
        StatusMessage("TARGET", StatusCode.CONFIG_ERROR, -3, "OUT_OF_REACH", "not reachable"),
        ImageMessage("IMG", px, g),
        ImageMessage("FIMG", fpx, g),
        PointMessage("P", [[1.0, 2.0, 3.0]], ("a",)),
    ]
    stream = b"".join(encode(m) for m in msgs)
    out = subprocess.run(
        [str(exe)], input=stream, capture_output=True, timeout=30, check=True
    ).stdout.decode()
    recs = parse_decoder_output(out)
    assert len(recs) == len(msgs)
    assert all(r["crc_ok"] == ["1"] for r in recs)
    tr, st, status, im, fim, pt = recs
    assert tr["timestamp"] == [f"1700000000 {0x80000000}"]
    got = np.array(tr["matrix"][0].split(), float).reshape(4, 4)
    np.testing.assert_allclose(
        got, np.diag([-1, -1, 1, 1]) @ lps @ np.diag([-1, -1, 1, 1]), atol=1e-6
    )
    assert st["string"] == ["MOVE_TO_TARGET"] and st["encoding"] == ["3"]
    assert status["code"] == ["10"] and status["subcode"] == ["-3"]
    assert status["error_name"] == ["OUT_OF_REACH"] and status["status_string"] == ["not reachable"]
    assert im["scalar_type"] == ["5"] and im["size"] == ["9 6 1"] and im["coordinate"] == ["1"]
    np.testing.assert_allclose(
        [float(v) for v in im["spacing"][0].split()][:2], [0.6, 0.8], rtol=1e-6
    )
    normals = np.array(im["normals"][0].split(), float).reshape(3, 3)
    np.testing.assert_allclose(normals[0], lps_to_ras(g.row_direction), atol=1e-6)
    np.testing.assert_allclose(normals[1], lps_to_ras(g.column_direction), atol=1e-6)
    np.testing.assert_allclose(
        np.array(im["origin"][0].split(), float), lps_to_ras(g.centre), atol=1e-4
    )
    flat = px.reshape(-1).astype(float)
    assert float(im["pixel_sum"][0]) == flat.sum()
    assert float(im["pixel_weighted_sum"][0]) == (flat * np.arange(1, 55)).sum()
    assert fim["scalar_type"] == ["10"]
    assert float(fim["pixel_sum"][0]) == pytest.approx(
        float(fpx.astype(np.float64).sum()), rel=1e-6
    )
    assert pt["point"] == ["a -1 -2 3"]


def test_non_ascii_device_name_roundtrip_and_control_chars_refused():
    got = roundtrip(StringMessage("Aiguille-µ", "x"))
    assert got.device_name == "Aiguille-µ"
    with pytest.raises(ValueError):
        StringMessage("bad\nname", "x")
    header = struct.pack(">H12s20sQQQ", 1, b"STRING", b"a\x01b", 0, 0, 0)
    with pytest.raises(FramingError):
        decode_header(header)


def _fuzz_corpus() -> list[bytes]:
    g = oblique_geometry(4, 5)
    return [
        encode(m, version=v)
        for v in (1, 2)
        for m in (
            TransformMessage("T", np.eye(4), metadata={"a": "b"}),
            StringMessage("S", "hello world", metadata={"k": "v"}),
            StatusMessage("ST", 5, -1, "NAME", "text"),
            ImageMessage("I", np.arange(20, dtype=np.int16).reshape(4, 5), g),
            ImageMessage("V", np.arange(40, dtype=np.float32).reshape(2, 4, 5), g),
            PointMessage("P", [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], ("a", "b")),
        )
    ]


def test_fuzzed_bodies_decode_or_raise_protocol_error():
    """Random corruption with a recomputed CRC: a message or a ProtocolError, nothing else."""
    rng = np.random.default_rng(2026)
    outcomes = {"decoded": 0, "refused": 0}
    for raw in _fuzz_corpus():
        for _ in range(150):
            body = bytearray(raw[HEADER_SIZE:])
            for _ in range(int(rng.integers(1, 6))):
                body[int(rng.integers(0, len(body)))] = int(rng.integers(0, 256))
            if rng.random() < 0.3:
                body = body[: int(rng.integers(0, len(body) + 1))]
            header = bytearray(raw[:HEADER_SIZE])
            struct.pack_into(">QQ", header, 42, len(body), crc64(bytes(body)))
            try:
                decode(bytes(header), bytes(body))
                outcomes["decoded"] += 1
            except ProtocolError:
                outcomes["refused"] += 1
    assert outcomes["decoded"] > 0 and outcomes["refused"] > 0


def test_fuzzed_headers_decode_or_raise_framing_error():
    rng = np.random.default_rng(7)
    for raw in _fuzz_corpus():
        for _ in range(100):
            header = bytearray(raw[:HEADER_SIZE])
            for _ in range(int(rng.integers(1, 4))):
                header[int(rng.integers(0, HEADER_SIZE))] = int(rng.integers(0, 256))
            try:
                decode_header(bytes(header))
            except FramingError:
                pass
