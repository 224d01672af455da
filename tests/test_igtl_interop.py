"""Interoperability with the OpenIGTLink reference implementation (C++ library 1.11 examples).

Both directions on loopback:
- the reference ImagerClient, TrackerClient, StringClient and StatusClient send to a
  navapp IgtlServer, which must receive the images, matrices, strings and status
  codes those programs send (read from their sources and from what they print);
- a navapp IgtlClient sends TRANSFORM, IMAGE, STRING and STATUS to the reference
  ReceiveServer (and a navapp IgtlServer to ReceiveClient), and the test parses
  what it prints;
- the reference TrackerServer and ImagerServer stream to a navapp IgtlClient.

The examples are compiled once per test session into a temporary folder; the
tests skip with the reason when g++ or the library is missing.
"""

from __future__ import annotations

import re
import time

import numpy as np
import pytest
from igtl_peers.peers import Program, build, free_port, image_dir

from navapp.geometry import PlaneGeometry, lps_to_ras, matrix_lps_to_ras, orthonormal_frame
from navapp.igtl import (
    IgtlClient,
    IgtlServer,
    ImageMessage,
    StatusCode,
    StatusMessage,
    StringMessage,
    TransformMessage,
)

pytestmark = pytest.mark.interop

TIMEOUT = 10.0


@pytest.fixture
def server(no_thread_leak):
    srv = IgtlServer(port=0, name="navapp", stale_after_s=None).start()
    yield srv
    srv.stop()


def parse_printed_matrices(lines: list[str]) -> list[np.ndarray]:
    """igtl::PrintMatrix blocks: '=============', four 'a, b, c, d' rows, '============='."""
    mats, rows = [], []
    for line in lines:
        if line.startswith("====="):
            if len(rows) == 4:
                mats.append(np.array(rows))
            rows = []
            continue
        parts = line.split(",")
        if len(parts) == 4:
            try:
                rows.append([float(p) for p in parts])
            except ValueError:
                rows = []
    return mats


# --------------------------------------------- reference clients -> navapp
def test_reference_imager_client_images(server):
    exe = build("Imager/ImagerClient.cxx")
    peer = Program([str(exe), "127.0.0.1", str(server.port), "200", str(image_dir())])
    try:
        images = [server.wait_for("ImagerClient", TIMEOUT) for _ in range(100)]
    finally:
        peer.stop()
    assert all(isinstance(m, ImageMessage) for m in images)
    raws = [
        np.fromfile(image_dir() / f"igtlTestImage{k}.raw", dtype=np.uint8).reshape(256, 256)
        for k in range(1, 6)
    ]
    for i, m in enumerate(images):
        assert m.pixels.dtype == np.uint8 and m.pixels.shape == (256, 256)
        np.testing.assert_array_equal(m.pixels, raws[i % 5], err_msg=f"image {i}")
    g = images[0].geometry
    # The example's matrix: i axis RAS +x, j axis RAS -y, position 0; spacing 1, 1, 5.
    np.testing.assert_allclose(g.row_direction, [-1.0, 0.0, 0.0], atol=1e-7)  # RAS +x in LPS
    np.testing.assert_allclose(g.column_direction, [0.0, 1.0, 0.0], atol=1e-7)  # RAS -y in LPS
    assert g.pixel_spacing == (1.0, 1.0)
    assert images[0].slice_spacing == 5.0
    np.testing.assert_allclose(images[0].centre_lps, [0.0, 0.0, 0.0], atol=1e-9)
    assert server.stats.crc_errors == 0 and server.stats.peers_dropped == 0


def test_reference_tracker_client_matrices(server):
    exe = build("Tracker/TrackerClient.cxx")
    peer = Program([str(exe), "127.0.0.1", str(server.port), "100"])
    try:
        received = [server.wait_for("Tracker", TIMEOUT) for _ in range(10)]
        assert peer.wait_for_output(lambda lines: len(parse_printed_matrices(lines)) >= 10)
    finally:
        peer.stop()
    printed = parse_printed_matrices(peer.output())[:10]
    assert all(isinstance(m, TransformMessage) for m in received)
    for i, (msg, ras) in enumerate(zip(received, printed, strict=True)):
        np.testing.assert_allclose(
            matrix_lps_to_ras(msg.matrix_lps), ras, atol=1e-4, err_msg=f"matrix {i}"
        )
        assert msg.timestamp > 1.0e9  # the example stamps every message with the time
    # The example's path: position (50 cos phi, 50 sin phi, 50 cos phi), phi += 0.2.
    for i, msg in enumerate(received):
        phi = 0.2 * i
        expected = [50 * np.cos(phi), 50 * np.sin(phi), 50 * np.cos(phi)]
        np.testing.assert_allclose(lps_to_ras(msg.matrix_lps[:3, 3]), expected, atol=1e-3)


def test_reference_string_client_strings(server):
    exe = build("String/StringClient.cxx")
    peer = Program([str(exe), "127.0.0.1", str(server.port), "100"])
    try:
        got = [server.wait_for("StringMessage", TIMEOUT) for _ in range(7)]
    finally:
        peer.stop()
    expected = ["OpenIGTLink", "Network", "Communication", "Protocol", "Image Guided Therapy"]
    assert [m.text for m in got] == [expected[i % 5] for i in range(7)]


def test_reference_status_client_status(server):
    exe = build("Status/StatusClient.cxx")
    peer = Program([str(exe), "127.0.0.1", str(server.port)])
    try:
        got = [server.wait_for("Device", TIMEOUT) for _ in range(2)]  # one a second
    finally:
        peer.stop()
    for m in got:
        assert isinstance(m, StatusMessage)
        assert m.code is StatusCode.OK and m.subcode == 128
        assert m.error_name == "OK!"
        assert m.status_string == "This is a test to send status message."


def test_several_reference_clients_at_once(server):
    tracker = Program(
        [str(build("Tracker/TrackerClient.cxx")), "127.0.0.1", str(server.port), "50"]
    )
    strings = Program([str(build("String/StringClient.cxx")), "127.0.0.1", str(server.port), "50"])
    try:
        assert all(server.wait_for("Tracker", TIMEOUT) is not None for _ in range(10))
        assert [server.wait_for("StringMessage", TIMEOUT).text for _ in range(3)] == [
            "OpenIGTLink",
            "Network",
            "Communication",
        ]
        assert len(server.clients) == 2
    finally:
        tracker.stop()
        strings.stop()


# --------------------------------------------- navapp -> reference server
LPS_POSE = np.eye(4)
LPS_POSE[:3, :3] = orthonormal_frame([0.0, 0.6, 0.8], hint=[1.0, 0.0, 0.0])
LPS_POSE[:3, 3] = [11.5, -22.25, 33.0]


def messages_for_receiver() -> list:
    geometry = PlaneGeometry([5.0, 6.0, 7.0], [1, 0, 0], [0, 0, -1], (0.8, 0.6), 48, 64)
    pixels = np.arange(48 * 64, dtype=np.uint16).reshape(48, 64)
    return [
        TransformMessage("TGT_000001", LPS_POSE, timestamp=1700000000.25),
        ImageMessage("IMAGE", pixels, geometry),
        StringMessage("CMD_000001", "START_SEQUENCE"),
        StatusMessage("TARGET", StatusCode.CONFIG_ERROR, -5, "OUT_OF_REACH", "not reachable"),
    ]


def receiver_done(lines: list[str]) -> bool:
    return any("Status    :" in ln for ln in lines) and len(parse_printed_matrices(lines)) >= 1


def check_receiver_output(out: list[str]) -> None:
    """What Receiver/ReceiveServer.cxx and ReceiveClient.cxx print for messages_for_receiver()."""
    text = "\n".join(out)
    # TRANSFORM: printed as RAS, the matrix navapp holds in LPS.
    (printed,) = parse_printed_matrices(out)
    np.testing.assert_allclose(printed, matrix_lps_to_ras(LPS_POSE), atol=1e-5)
    assert "Time stamp: 1700000000.250000000" in text
    # IMAGE
    assert "Device Name           : IMAGE" in text
    assert "Scalar Type           : 5" in text
    assert "Dimensions            : (64, 48, 1)" in text
    m = re.search(r"Spacing\s+: \(([^)]*)\)", text)
    np.testing.assert_allclose(
        [float(v) for v in m.group(1).split(",")], [0.6, 0.8, 1.0], rtol=1e-6
    )
    assert "Sub-Volume dimensions : (64, 48, 1)" in text
    assert "Sub-Volume offset     : (0, 0, 0)" in text
    # STRING
    assert "Encoding: 3; String: START_SEQUENCE" in text
    # STATUS
    assert " Code      : 10" in text
    assert " SubCode   : -5" in text
    assert " Error Name: OUT_OF_REACH" in text
    assert " Status    : not reachable" in text


def test_navapp_client_to_reference_receive_server(no_thread_leak):
    exe = build("Receiver/ReceiveServer.cxx")
    port = free_port()
    peer = Program([str(exe), str(port)])
    client = IgtlClient(port=port, backoff=(0.05, 0.2), stale_after_s=None)
    try:
        assert client.connect(TIMEOUT)
        for message in messages_for_receiver():
            client.send(message)
        assert peer.wait_for_output(receiver_done)
    finally:
        client.close()
        peer.stop()
    check_receiver_output(peer.output())


def test_navapp_server_to_reference_receive_client(server):
    exe = build("Receiver/ReceiveClient.cxx")
    peer = Program([str(exe), "127.0.0.1", str(server.port)])
    try:
        deadline = time.monotonic() + TIMEOUT
        while not server.clients and time.monotonic() < deadline:
            time.sleep(0.01)
        for message in messages_for_receiver():
            assert server.send(message) == 1
        assert peer.wait_for_output(receiver_done)
    finally:
        peer.stop()
    check_receiver_output(peer.output())


# --------------------------------------------- reference servers -> navapp
def test_reference_tracker_server_to_navapp_client(no_thread_leak):
    exe = build("Tracker/TrackerServer.cxx")
    port = free_port()
    peer = Program([str(exe), str(port), "100"])
    client = IgtlClient(port=port, backoff=(0.05, 0.2), stale_after_s=None)
    try:
        assert client.connect(TIMEOUT)
        received = [client.wait_for("Tracker", TIMEOUT) for _ in range(5)]
        assert peer.wait_for_output(lambda lines: len(parse_printed_matrices(lines)) >= 5)
    finally:
        client.close()
        peer.stop()
    printed = parse_printed_matrices(peer.output())[:5]
    for msg, ras in zip(received, printed, strict=True):
        np.testing.assert_allclose(matrix_lps_to_ras(msg.matrix_lps), ras, atol=1e-4)


def test_reference_imager_server_to_navapp_client(no_thread_leak):
    exe = build("Imager/ImagerServer.cxx")
    port = free_port()
    peer = Program([str(exe), str(port), "100", str(image_dir())])
    client = IgtlClient(port=port, backoff=(0.05, 0.2), stale_after_s=None)
    try:
        assert client.connect(TIMEOUT)
        images = [client.wait_for("ImagerClient", TIMEOUT) for _ in range(5)]
    finally:
        client.close()
        peer.stop()
    raws = [
        np.fromfile(image_dir() / f"igtlTestImage{k}.raw", dtype=np.uint8).reshape(256, 256)
        for k in range(1, 6)
    ]
    for i, m in enumerate(images):
        np.testing.assert_array_equal(m.pixels, raws[i % 5])
