"""navapp.igtl connections on loopback: queues, several clients, listeners, reconnect, watchdog."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest
from link_helpers import wait_until

from navapp.igtl import (
    IgtlClient,
    IgtlServer,
    LinkState,
    NotConnectedError,
    StatusMessage,
    StringMessage,
    TransformMessage,
)

TIMEOUT = 5.0


@pytest.fixture
def server(no_thread_leak):
    srv = IgtlServer(port=0, name="test-server", stale_after_s=None).start()
    yield srv
    srv.stop()


def connect(server: IgtlServer, **kwargs) -> IgtlClient:
    kwargs.setdefault("stale_after_s", None)
    client = IgtlClient(port=server.port, **kwargs)
    assert client.connect(TIMEOUT)
    wait_until(lambda: len(server.clients) >= 1)
    return client


def test_listens_on_loopback_with_ephemeral_port(server):
    assert server.host == "127.0.0.1"
    assert server.port > 0
    assert server._listen.getsockname()[0] == "127.0.0.1"


def test_messages_both_ways(server):
    with IgtlClient(port=server.port, stale_after_s=None) as client:
        assert client.is_connected
        client.send(StringMessage("CMD_000001", "START_UP"))
        got = server.wait_for("CMD_000001", TIMEOUT)
        assert isinstance(got, StringMessage) and got.text == "START_UP"
        wait_until(lambda: server.clients)
        server.send(StatusMessage("CURRENT_STATUS", 1, 0, "START_UP"))
        ack = client.wait_for("CURRENT_STATUS", TIMEOUT)
        assert ack is not None and ack.ok and ack.error_name == "START_UP"


def test_fifo_per_device_nothing_overwritten(server):
    client = connect(server)
    try:
        for i in range(300):
            client.send(StringMessage("SEQ", str(i)))
            client.send(StringMessage("OTHER", str(-i)))
        seq = [server.wait_for("SEQ", TIMEOUT).text for _ in range(300)]
        assert seq == [str(i) for i in range(300)]
        assert server.pending("OTHER") == 300 or wait_until(lambda: server.pending("OTHER") == 300)
        assert server.get_nowait("OTHER").text == "0"
        assert server.clear("OTHER") == 299
        assert server.get_nowait("OTHER") is None
    finally:
        client.close()


def test_wait_for_times_out_with_none(server):
    assert server.wait_for("NOTHING", 0.05) is None
    assert server.get_nowait("NOTHING") is None


def test_wait_for_any_takes_earliest_by_names_or_predicate(server):
    client = connect(server)
    try:
        client.send(StringMessage("B", "1"))
        client.send(StringMessage("A", "2"))
        client.send(StatusMessage("C", 5))
        assert wait_until(lambda: server.pending() == 3)
        assert server.wait_for_any(["A", "B"], TIMEOUT).device_name == "B"
        got = server.wait_for_any(lambda m: isinstance(m, StatusMessage), TIMEOUT)
        assert got.device_name == "C" and got.code == 5
        assert server.wait_for_any(["A"], TIMEOUT).text == "2"
        assert server.wait_for_any(["A", "B"], 0.01) is None
    finally:
        client.close()


def test_blocking_wait_wakes_on_arrival(server):
    client = connect(server)
    try:
        result = {}

        def waiter():
            result["msg"] = server.wait_for("LATE", TIMEOUT)

        t = threading.Thread(target=waiter)
        t.start()
        time.sleep(0.05)
        client.send(StringMessage("LATE", "here"))
        t.join(TIMEOUT)
        assert result["msg"].text == "here"
    finally:
        client.close()


def test_several_clients_at_once_and_addressed_sends(server):
    clients = [connect(server) for _ in range(3)]
    try:
        assert wait_until(lambda: len(server.clients) == 3)
        for i, c in enumerate(clients):
            c.send(StringMessage("HELLO", f"client{i}"))
        texts = sorted(server.wait_for("HELLO", TIMEOUT).text for _ in clients)
        assert texts == ["client0", "client1", "client2"]
        assert server.send(StringMessage("ALL", "x")) == 3
        assert all(c.wait_for("ALL", TIMEOUT).text == "x" for c in clients)
        # address one client: find which peer id is clients[1] by a round trip
        seen = {}
        remove = server.add_listener(lambda m, peer: seen.setdefault(m.text, peer))
        clients[1].send(StringMessage("WHO", "one"))
        server.wait_for("WHO", TIMEOUT)
        remove()
        assert server.send(StringMessage("ONLY", "you"), to=seen["one"]) == 1
        assert clients[1].wait_for("ONLY", TIMEOUT).text == "you"
        assert clients[0].wait_for("ONLY", 0.1) is None
        assert server.wait_for("WHO", 0.0, peer="nobody") is None
        with pytest.raises(NotConnectedError):
            server.send(StringMessage("X", "y"), to="10.0.0.1:1")
    finally:
        for c in clients:
            c.close()


def test_listeners_and_failing_listener(server):
    client = connect(server)
    got = []

    def bad(message, peer):
        raise RuntimeError("listener bug")

    remove_bad = server.add_listener(bad)
    remove = server.add_listener(lambda m, peer: got.append((m.device_name, peer)))
    try:
        client.send(TransformMessage("T1", np.eye(4)))
        assert server.wait_for("T1", TIMEOUT) is not None  # queued as well
        assert wait_until(lambda: len(got) == 1)
        assert got[0][0] == "T1" and got[0][1] in server.clients
        remove()
        remove_bad()
        client.send(TransformMessage("T2", np.eye(4)))
        assert server.wait_for("T2", TIMEOUT) is not None
        assert len(got) == 1
    finally:
        client.close()


def test_thread_safe_sending_from_many_threads(server):
    client = connect(server)
    n_threads, n_each = 4, 150

    def sender(k):
        for i in range(n_each):
            client.send(StringMessage(f"TH{k}", f"{k}:{i}:" + "x" * (i % 50)))

    threads = [threading.Thread(target=sender, args=(k,)) for k in range(n_threads)]
    try:
        for t in threads:
            t.start()
        for t in threads:
            t.join(TIMEOUT * 4)
        for k in range(n_threads):
            seq = [server.wait_for(f"TH{k}", TIMEOUT).text.split(":")[1] for _ in range(n_each)]
            assert seq == [str(i) for i in range(n_each)]
        s = server.stats
        assert s.crc_errors == 0 and s.content_errors == 0 and s.peers_dropped == 0
        assert s.messages_received == n_threads * n_each
    finally:
        client.close()


def test_version2_messages_with_metadata_are_accepted(server):
    client = connect(server, version=2)
    try:
        client.send(StringMessage("META", "hi", metadata={"Unit": "mm"}))
        got = server.wait_for("META", TIMEOUT)
        assert got.text == "hi" and dict(got.metadata) == {"Unit": "mm"}
    finally:
        client.close()


def test_send_when_down_raises(no_thread_leak):
    client = IgtlClient(port=_free_port(), reconnect=False, stale_after_s=None)
    try:
        assert client.connect(1.0) is False
        assert not client.is_connected
        with pytest.raises(NotConnectedError):
            client.send(StringMessage("X", "y"))
        assert isinstance(NotConnectedError("x"), ConnectionError)
    finally:
        client.close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_client_reconnects_with_backoff_after_server_restart(no_thread_leak):
    srv = IgtlServer(port=0, stale_after_s=None).start()
    port = srv.port
    states = []
    client = IgtlClient(port=port, backoff=(0.05, 0.2), stale_after_s=None)
    client.add_state_listener(states.append)
    try:
        assert client.connect(TIMEOUT)
        srv.stop()
        assert wait_until(lambda: not client.is_connected)
        with pytest.raises(NotConnectedError):
            client.send(StringMessage("X", "lost"))
        time.sleep(0.3)  # a few failed attempts
        srv = IgtlServer(port=port, stale_after_s=None).start()
        assert wait_until(lambda: client.is_connected)
        client.send(StringMessage("BACK", "again"))
        assert srv.wait_for("BACK", TIMEOUT).text == "again"
        assert client.stats.connections == 2
        assert LinkState.DISCONNECTED in states and states.count(LinkState.CONNECTED) >= 2
    finally:
        client.close()
        srv.stop()


def test_connect_waits_for_a_late_server(no_thread_leak):
    port = _free_port()
    client = IgtlClient(port=port, backoff=(0.05, 0.1), stale_after_s=None)
    try:
        assert client.connect(0.1) is False  # nobody listening yet; keeps trying
        srv = IgtlServer(port=port, stale_after_s=None).start()
        try:
            assert client.connect(TIMEOUT)
        finally:
            client.close()
            srv.stop()
    finally:
        client.close()


def test_watchdog_reports_stale_and_recovers(no_thread_leak):
    srv = IgtlServer(port=0, stale_after_s=None).start()
    states = []
    client = IgtlClient(port=srv.port, stale_after_s=0.2)
    client.add_state_listener(states.append)
    try:
        assert client.connect(TIMEOUT)
        assert wait_until(lambda: client.is_stale, timeout=3.0)
        assert client.state is LinkState.STALE and client.is_connected
        assert client.last_received_time is None
        wait_until(lambda: srv.clients)
        srv.send(StringMessage("PING", "1"))
        assert wait_until(lambda: client.state is LinkState.CONNECTED)
        assert client.last_received_time is not None
        assert wait_until(lambda: client.is_stale, timeout=3.0)
        assert states[:2] == [LinkState.CONNECTING, LinkState.CONNECTED]
        assert states.count(LinkState.STALE) >= 2
    finally:
        client.close()
        srv.stop()


def test_server_link_state_follows_clients(no_thread_leak):
    srv = IgtlServer(port=0, stale_after_s=0.2).start()
    peers = []
    srv.add_peer_listener(lambda peer, up: peers.append(up))
    try:
        assert srv.state is LinkState.DISCONNECTED
        client = IgtlClient(port=srv.port, stale_after_s=None)
        assert client.connect(TIMEOUT)
        assert wait_until(lambda: srv.state in (LinkState.CONNECTED, LinkState.STALE))
        assert wait_until(lambda: srv.state is LinkState.STALE, timeout=3.0)
        client.send(StringMessage("X", "y"))
        assert wait_until(lambda: srv.state is LinkState.CONNECTED)
        client.close()
        assert wait_until(lambda: srv.state is LinkState.DISCONNECTED)
        assert peers == [True, False]
    finally:
        srv.stop()


def test_stop_is_clean_with_connected_clients_and_waiters(no_thread_leak):
    srv = IgtlServer(port=0).start()
    clients = [IgtlClient(port=srv.port, reconnect=False) for _ in range(3)]
    for c in clients:
        assert c.connect(TIMEOUT)
    assert wait_until(lambda: len(srv.clients) == 3)
    srv.stop()
    assert wait_until(lambda: not any(c.is_connected for c in clients))
    for c in clients:
        c.close()
    srv.stop()  # idempotent


def test_port_in_use_raises(server):
    with pytest.raises(OSError):
        IgtlServer(port=server.port).start()


def test_queue_limit_drops_oldest_and_counts(no_thread_leak, caplog):
    srv = IgtlServer(port=0, stale_after_s=None, max_queued=10).start()
    client = IgtlClient(port=srv.port, stale_after_s=None)
    try:
        assert client.connect(TIMEOUT)
        for i in range(25):
            client.send(StringMessage("Q", str(i)))
        assert wait_until(lambda: srv.stats.messages_received == 25)
        assert srv.pending("Q") == 10
        assert [srv.get_nowait("Q").text for _ in range(10)] == [str(i) for i in range(15, 25)]
        assert srv.stats.queue_overflows == 15
        assert "queue for 'Q' is full" in caplog.text
    finally:
        client.close()
        srv.stop()


def test_close_and_stop_from_listeners_do_not_deadlock(no_thread_leak):
    srv = IgtlServer(port=0, stale_after_s=None).start()
    client = IgtlClient(port=srv.port, stale_after_s=None)
    closed = threading.Event()

    def on_message(message, peer):
        client.close()  # runs on the client's own reader thread
        closed.set()

    client.add_listener(on_message)
    try:
        assert client.connect(TIMEOUT)
        assert wait_until(lambda: srv.clients)
        srv.add_listener(lambda m, peer: srv.stop())
        srv.send(StringMessage("BYE", "now"))
        assert closed.wait(TIMEOUT)
        assert wait_until(lambda: not client.is_connected)
        other = IgtlClient(port=srv.port, stale_after_s=None, reconnect=False)
        assert other.connect(TIMEOUT)
        other.send(StringMessage("STOP", "please"))
        assert wait_until(lambda: srv._accept_thread is None)
        other.close()
    finally:
        client.close()
        srv.stop()


def test_reader_thread_ends_when_its_client_leaves(server):
    before = {t.name for t in threading.enumerate()}
    client = connect(server)
    assert wait_until(lambda: len(threading.enumerate()) >= len(before) + 2)
    readers = [t for t in threading.enumerate() if t.name.startswith("igtl-test-server-127")]
    assert len(readers) == 1
    client.close()
    assert wait_until(lambda: not server.clients)
    readers[0].join(TIMEOUT)
    assert not readers[0].is_alive()  # no thread left behind (pyigtl's spins here)
    assert {t.name for t in threading.enumerate()} == before


def test_server_can_restart_after_stop(no_thread_leak):
    srv = IgtlServer(port=0, stale_after_s=None)
    with srv:
        first = srv.port
        with IgtlClient(port=first, stale_after_s=None) as c:
            c.send(StringMessage("A", "1"))
            assert srv.wait_for("A", TIMEOUT).text == "1"
    with srv:  # starts again (a new ephemeral port, since it was created with 0)
        with IgtlClient(port=srv.port, stale_after_s=None) as c:
            c.send(StringMessage("A", "2"))
            assert srv.wait_for("A", TIMEOUT).text == "2"


def test_connections_beyond_max_clients_are_refused(no_thread_leak):
    srv = IgtlServer(port=0, stale_after_s=None, max_clients=2).start()
    clients = [IgtlClient(port=srv.port, stale_after_s=None, reconnect=False) for _ in range(2)]
    try:
        for c in clients:
            assert c.connect(TIMEOUT)
        assert wait_until(lambda: len(srv.clients) == 2)
        with socket.create_connection(("127.0.0.1", srv.port), timeout=TIMEOUT) as extra:
            assert extra.recv(1) == b""  # closed by the server
        clients[0].send(StringMessage("STILL", "served"))
        assert srv.wait_for("STILL", TIMEOUT).text == "served"
        assert srv.stats.peers_dropped == 1
    finally:
        for c in clients:
            c.close()
        srv.stop()


def test_connect_returns_when_closed_from_another_thread(no_thread_leak):
    """A GUI's Cancel closes the client; the worker blocked in connect() comes back at once."""
    with socket.socket() as probe:  # a port with nobody listening
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    client = IgtlClient(port=port, backoff=(0.5, 0.5), stale_after_s=None)
    outcome = []
    worker = threading.Thread(target=lambda: outcome.append(client.connect(timeout=60.0)))
    worker.start()
    time.sleep(0.2)
    client.close()
    worker.join(10.0)
    assert not worker.is_alive(), "connect() kept waiting after close()"
    assert outcome == [False]


def test_local_disconnect_lets_the_server_read_everything_first(no_thread_leak):
    """Messages sent before disconnect() are all delivered before any sent after the reconnect."""
    server = IgtlServer(port=0, stale_after_s=None).start()
    client = IgtlClient(port=server.port, backoff=(0.05, 0.1), stale_after_s=None)
    try:
        assert client.connect(TIMEOUT)
        for i in range(300):
            client.send(StringMessage("N", str(i)))
        client.disconnect()
        assert client.connect(TIMEOUT)
        client.send(StringMessage("N", "after"))
        got = [server.wait_for("N", TIMEOUT) for _ in range(301)]
        assert [m.text for m in got] == [*map(str, range(300)), "after"]
    finally:
        client.close()
        server.stop()
