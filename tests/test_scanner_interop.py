"""The scanner link and the simulated scanner against OpenIGTLink reference programs.

- the reference ImagerServer streams IMAGE messages to a navapp ScannerLink, which
  turns them into :class:`navapp.sequence.Frame` objects with the right pixels;
- the reference ReceiveClient connects to a navapp SimulatedScanner and decodes its
  IMAGE (size, spacing, scalar type, CRC) and IMAGE_TIMESTAMP messages.

The examples are compiled on the fly (tests/igtl_peers); skipped with the reason when
g++ or the library is missing.
"""

from __future__ import annotations

import re
import time

import numpy as np
import pytest
from igtl_peers.peers import Program, build, free_port, image_dir

from navapp.geometry import PlaneGeometry
from navapp.imaging.volume import Volume
from navapp.scanner import ScannerLink, SimulatedScanner

pytestmark = pytest.mark.interop


def test_reference_imager_server_to_scanner_link(no_thread_leak):
    exe = build("Imager/ImagerServer.cxx")
    port = free_port()
    server = Program([str(exe), str(port), "50", str(image_dir())])
    link = ScannerLink("127.0.0.1", port)
    try:
        deadline = time.monotonic() + 10
        while not link.connect(0.5) and time.monotonic() < deadline:
            pass
        frames = [link.wait_frame(10.0) for _ in range(4)]
    finally:
        link.close()
        server.stop()
    assert all(f is not None for f in frames)
    raws = [
        np.fromfile(image_dir() / f"igtlTestImage{k}.raw", dtype=np.uint8).reshape(256, 256)
        for k in range(1, 5)
    ]
    for i, f in enumerate(frames):
        assert f.pixels.dtype == np.float32 and f.pixels.shape == (256, 256)
        assert isinstance(f.geometry, PlaneGeometry)
        assert f.instance == i + 1 and f.source == "ImagerClient"
        # The server starts at image 1 when it accepts us; frames keep its order.
        assert any(np.array_equal(f.pixels, r.astype(np.float32)) for r in raws)


def test_simulated_scanner_to_reference_receive_client(no_thread_leak):
    exe = build("Receiver/ReceiveClient.cxx")
    k, j, i = np.indices((20, 30, 40), dtype=np.float32)
    volume = Volume(100.0 + i + 2 * j + 3 * k, np.diag([1.0, 1.0, 2.0, 1.0]))
    plane = PlaneGeometry.from_centre(volume.center_lps, [1, 0, 0], [0, 1, 0], (1.5, 0.75), 24, 32)
    with SimulatedScanner(
        volume=volume,
        rate_hz=20.0,
        initial_plane=plane,
        streaming=True,
        image_size=(24, 32),
        pixel_spacing=(1.5, 0.75),
    ) as scanner:
        client = Program([str(exe), "127.0.0.1", str(scanner.port)])
        try:
            assert client.wait_for_output(lambda out: sum("String:" in x for x in out) >= 2)
        finally:
            client.stop()
    out = client.output()
    assert any("Device Name           : IMAGE" in x for x in out)
    assert any(re.search(r"Dimensions\s+: \(32, 24, 1\)", x) for x in out)
    assert any(re.search(r"Spacing\s+: \(0\.75, 1\.5, ", x) for x in out)
    assert any(re.search(r"Scalar Type\s+: 5", x) for x in out)  # uint16
    stamps = [float(x.split("String:")[1]) for x in out if "String:" in x]
    assert all(abs(s - time.time()) < 60 for s in stamps)
    assert not any("CRC" in x and "ERROR" in x for x in out)
