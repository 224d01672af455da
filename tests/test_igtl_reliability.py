"""navapp.igtl under bad peers, disconnects and a long image stream (real sockets on loopback).

Every bad-peer case runs while a well-behaved client streams numbered messages on
another connection; the test asserts the bad peer was handled (dropped, or only its
message dropped), that the good stream arrived complete and in order, and that the
server still accepts new clients.
"""

from __future__ import annotations

import logging
import os
import socket
import struct
import threading
import time

import numpy as np
import pytest
from link_helpers import wait_until

from navapp.geometry import PlaneGeometry
from navapp.igtl import (
    IgtlClient,
    IgtlServer,
    ImageMessage,
    NotConnectedError,
    StatusMessage,
    StringMessage,
    encode,
)
from navapp.igtl.codec import HEADER_SIZE, crc64

TIMEOUT = 5.0
GOOD_COUNT = 200


def raw_header(type_name: bytes, body_size: int, crc: int, device=b"BAD") -> bytes:
    return struct.pack(">H12s20sQQQ", 1, type_name, device, 0, body_size, crc)


def peer_closed(sock: socket.socket, timeout: float = TIMEOUT) -> bool:
    """True when the server closed the connection (EOF or reset) within ``timeout``."""
    sock.settimeout(timeout)
    try:
        while True:
            data = sock.recv(65536)
            if not data:
                return True
    except (ConnectionResetError, BrokenPipeError):
        return True
    except TimeoutError:
        return False


def still_open(sock: socket.socket) -> bool:
    sock.settimeout(0.2)
    try:
        return sock.recv(1, socket.MSG_PEEK) != b""
    except TimeoutError:
        return True
    except OSError:
        return False


# --------------------------------------------------------------- bad peers
def send_garbage(sock, server):
    sock.sendall(os.urandom(4096))
    return "dropped"


def send_http(sock, server):
    sock.sendall(b"GET / HTTP/1.1\r\nHost: localhost\r\n\r\n" + b"\0" * 64)
    return "dropped"


def send_huge_body_size(sock, server):
    sock.sendall(raw_header(b"IMAGE", 1 << 40, 0))
    return "dropped"


def send_body_just_over_limit(sock, server):
    sock.sendall(raw_header(b"IMAGE", server.max_body_size + 1, 0))
    return "dropped"


def send_bad_crc(sock, server):
    raw = bytearray(encode(StatusMessage("BAD", 1, 0, "OK", "corrupted")))
    raw[-3] ^= 0xFF
    sock.sendall(bytes(raw))
    # The stream is still framed: a following valid message must get through.
    sock.sendall(encode(StringMessage("BAD_AFTER", "still here")))
    return "message dropped"


def send_malformed_body_with_good_crc(sock, server):
    body = b"\x00\x01short"
    sock.sendall(raw_header(b"STATUS", len(body), crc64(body)) + body)
    sock.sendall(encode(StringMessage("BAD_AFTER", "still here")))
    return "message dropped"


def send_truncated_then_close(sock, server):
    raw = encode(StringMessage("BAD", "x" * 1000))
    sock.sendall(raw[: HEADER_SIZE + 100])
    sock.shutdown(socket.SHUT_WR)
    return "dropped"


def send_truncated_then_stall(sock, server):
    raw = encode(StringMessage("BAD", "x" * 1000))
    sock.sendall(raw[: HEADER_SIZE + 100])
    return "dropped"  # by the read deadline


def send_trickle(sock, server):
    raw = encode(StringMessage("BAD", "slowloris"))
    stop = time.monotonic() + 3 * server.read_timeout_s
    for b in raw:
        if time.monotonic() > stop:
            break
        try:
            sock.send(bytes([b]))
        except OSError:
            break
        time.sleep(0.03)
    return "dropped"


def send_trickled_header(sock, server):
    raw = encode(StringMessage("BAD", "slow header"))
    for b in raw[:40]:
        try:
            sock.send(bytes([b]))
        except OSError:
            break
        time.sleep(0.03)
    return "dropped"


BAD_PEERS = [
    send_garbage,
    send_http,
    send_huge_body_size,
    send_body_just_over_limit,
    send_bad_crc,
    send_malformed_body_with_good_crc,
    send_truncated_then_close,
    send_truncated_then_stall,
    send_trickle,
    send_trickled_header,
]


@pytest.mark.parametrize("bad_peer", BAD_PEERS, ids=lambda f: f.__name__.removeprefix("send_"))
def test_bad_peer_is_handled_and_others_lose_nothing(bad_peer, no_thread_leak, caplog):
    caplog.set_level(logging.WARNING, logger="navapp.igtl")
    server = IgtlServer(
        port=0, read_timeout_s=0.3, max_body_size=1 << 20, stale_after_s=None
    ).start()
    good = IgtlClient(port=server.port, stale_after_s=None)
    try:
        assert good.connect(TIMEOUT)
        errors = []

        def stream():
            try:
                for i in range(GOOD_COUNT):
                    good.send(StringMessage("GOOD", str(i)))
                    time.sleep(0.002)
            except Exception as exc:  # reported below
                errors.append(exc)

        sender = threading.Thread(target=stream)
        sender.start()
        with socket.create_connection(("127.0.0.1", server.port), timeout=TIMEOUT) as bad:
            expected = bad_peer(bad, server)
            if expected == "dropped":
                assert peer_closed(bad), "the server kept a bad peer"
            else:
                after = server.wait_for("BAD_AFTER", TIMEOUT)
                assert after is not None and after.text == "still here"
                assert still_open(bad)
        sender.join(TIMEOUT * 2)
        assert not errors
        received = [server.wait_for("GOOD", TIMEOUT) for _ in range(GOOD_COUNT)]
        assert [m.text for m in received] == [str(i) for i in range(GOOD_COUNT)]
        assert server.get_nowait("BAD") is None  # nothing from the bad peer was delivered
        # The server still serves: a new client gets through, both ways.
        with IgtlClient(port=server.port, stale_after_s=None) as late:
            late.send(StringMessage("LATE", "ok"))
            assert server.wait_for("LATE", TIMEOUT).text == "ok"
        stats = server.stats
        if expected == "dropped":
            assert stats.peers_dropped >= 1
        elif bad_peer is send_bad_crc:
            assert stats.crc_errors == 1
        else:
            assert stats.content_errors == 1
        assert any(r.levelno >= logging.WARNING for r in caplog.records), "nothing was logged"
    finally:
        good.close()
        server.stop()


def test_bad_peer_against_client_side(no_thread_leak):
    """A 'server' that answers garbage: the client drops it and reconnects to a good one."""
    listener = socket.create_server(("127.0.0.1", 0))
    port = listener.getsockname()[1]
    client = IgtlClient(port=port, backoff=(0.05, 0.1), stale_after_s=None)
    try:
        assert client.connect(TIMEOUT)
        conn, _ = listener.accept()
        conn.sendall(os.urandom(512))
        assert peer_closed(conn)
        conn.close()
        conn2, _ = listener.accept()  # the client came back
        conn2.sendall(encode(StringMessage("HELLO", "good now")))
        assert client.wait_for("HELLO", TIMEOUT).text == "good now"
        conn2.close()
        assert client.stats.peers_dropped >= 1
    finally:
        client.close()
        listener.close()


# ------------------------------------------------------ disconnect/reconnect
def test_server_to_client_stream_survives_a_disconnect(no_thread_leak):
    server = IgtlServer(port=0, stale_after_s=None).start()
    client = IgtlClient(port=server.port, backoff=(0.05, 0.2), stale_after_s=None)
    stop = threading.Event()
    sent = []

    def stream():
        i = 0
        while not stop.is_set():
            if server.send(StringMessage("N", str(i))) > 0:
                sent.append(i)
            i += 1
            time.sleep(0.002)

    sender = threading.Thread(target=stream)
    try:
        assert client.connect(TIMEOUT)
        assert wait_until(lambda: server.clients)
        sender.start()
        assert wait_until(lambda: client.pending("N") > 50)
        server.disconnect(server.clients[0])  # mid-stream
        assert wait_until(lambda: not client.is_connected or client.stats.connections == 2)
        assert wait_until(lambda: client.stats.connections == 2)
        first_after = len(sent)
        assert wait_until(lambda: len(sent) > first_after + 50)
        stop.set()
        sender.join(TIMEOUT)
        got = []
        while (m := client.wait_for("N", 0.5)) is not None:
            got.append(int(m.text))
        assert got == sorted(set(got)), "out of order or duplicated"
        assert got[-1] > sent[first_after], "nothing arrived after the reconnection"
        assert set(got) <= set(sent)
        # Everything sent after the reconnection arrived.
        after = [i for i in sent if i > got[0] and sent.index(i) >= first_after + 5]
        assert set(after) <= set(got)
    finally:
        stop.set()
        if sender.is_alive():
            sender.join(TIMEOUT)
        client.close()
        server.stop()


def test_client_to_server_stream_exactly_once_across_reconnect(no_thread_leak):
    server = IgtlServer(port=0, stale_after_s=None).start()
    client = IgtlClient(port=server.port, backoff=(0.05, 0.2), stale_after_s=None)
    n = 400
    try:
        assert client.connect(TIMEOUT)
        i = 0
        dropped_at = None
        while i < n:
            if i == n // 2 and dropped_at is None:
                dropped_at = i
                client.disconnect()  # link lost mid-stream
            try:
                client.send(StringMessage("N", str(i)))
                i += 1
            except NotConnectedError:
                assert client.connect(TIMEOUT)  # wait for the reconnection, then resend
        got = [int(server.wait_for("N", TIMEOUT).text) for _ in range(n)]
        assert got == list(range(n))
        assert server.get_nowait("N") is None
        assert client.stats.connections == 2
    finally:
        client.close()
        server.stop()


# ------------------------------------------------------------ image stream
@pytest.mark.slow
def test_image_stream_20fps_576x584_uint16_for_30s_in_order(no_thread_leak):
    rows, cols, fps, seconds = 584, 576, 20, 30.0
    n_frames = int(fps * seconds)
    geometry = PlaneGeometry([-100.0, -80.0, 20.0], [1, 0, 0], [0, 0, -1], (0.5, 0.5), rows, cols)
    base = np.random.default_rng(4).integers(0, 4096, (rows, cols), dtype=np.uint16)

    def frame(i: int) -> np.ndarray:
        px = np.roll(base, i, axis=1)
        px[0, :4] = (i, i >> 16, 0xABCD, 0)
        return px

    scanner = IgtlServer(port=0, stale_after_s=None, name="scanner").start()
    nav = IgtlClient(port=scanner.port, stale_after_s=None, name="nav")
    errors = []
    try:
        assert nav.connect(TIMEOUT)
        assert wait_until(lambda: scanner.clients)
        received = []

        def receive():
            while len(received) < n_frames:
                m = nav.wait_for("IMAGE", TIMEOUT)
                if m is None:
                    errors.append(f"timed out after {len(received)} frames")
                    return
                i = round(m.timestamp - 1000.0)
                if not np.array_equal(m.pixels, frame(i)):
                    errors.append(f"frame {i}: pixels differ")
                received.append(i)

        rx = threading.Thread(target=receive)
        rx.start()
        t0 = time.monotonic()
        for i in range(n_frames):
            delay = t0 + i / fps - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            assert (
                scanner.send(ImageMessage("IMAGE", frame(i), geometry, timestamp=1000.0 + i)) == 1
            )
        elapsed = time.monotonic() - t0
        rx.join(TIMEOUT * 2)
        assert not errors, errors[:5]
        assert received == list(range(n_frames))
        assert elapsed >= seconds - 1.0 / fps
        assert nav.stats.crc_errors == 0 and nav.stats.queue_overflows == 0
    finally:
        nav.close()
        scanner.stop()
