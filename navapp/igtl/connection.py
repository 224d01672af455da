"""OpenIGTLink connections: a multi-client server and a reconnecting client.

Both own their sockets and threads (pyigtl's transport is not used):

- one reader thread per connection; the server has one accept thread; the
  client has one thread that connects, reads, and reconnects with exponential
  backoff. Nothing polls faster than once a second while idle; every thread
  ends on :meth:`IgtlServer.stop` / :meth:`IgtlClient.close`.
- received messages go to per-device FIFO queues (nothing overwritten; a queue
  holds at most ``max_queued`` messages, beyond which the oldest is dropped,
  counted and logged) and to listeners called on the reader thread.
- sending is thread-safe (one lock per connection) with a send deadline.
- every received body's CRC-64 is checked. A peer whose header is garbage,
  whose BODY_SIZE exceeds ``max_body_size``, who closes mid-message or who takes
  longer than ``read_timeout_s`` to deliver a started message (slowloris) is
  dropped and logged; a message with a bad CRC or a malformed body is dropped and
  logged and the connection stays up (the BRP protocol's rule). Other
  connections are not affected.
- a watchdog reports a link STALE when nothing arrived for ``stale_after_s``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import logging
import select
import socket
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from navapp.igtl.codec import (
    HEADER_SIZE,
    ChecksumError,
    ContentError,
    FramingError,
    UnsupportedTypeError,
    decode_body,
    decode_header,
    encode_parts,
)
from navapp.igtl.messages import Message

__all__ = [
    "DEFAULT_MAX_BODY_SIZE",
    "IgtlClient",
    "IgtlServer",
    "LinkState",
    "LinkStats",
    "NotConnectedError",
]

log = logging.getLogger("navapp.igtl")

#: 16 MiB: a 576x584 16-bit frame is 0.64 MiB, a 512x512 16-bit image 0.5 MiB, a
#: 512x512x31 16-bit volume still fits; one such buffer per connection is far
#: below memory, and nothing is allocated before the header has been validated.
DEFAULT_MAX_BODY_SIZE = 16 * 1024 * 1024

_SMALL_SEND = 64 * 1024  # join header and body below this size (one syscall)
_IDLE_POLL_S = 1.0


class NotConnectedError(ConnectionError):
    """Sending on a link that is down (or to a peer that is not connected)."""


class LinkState(enum.Enum):
    """State of a link as its watchdog sees it."""

    DISCONNECTED = "disconnected"
    CONNECTING = "connecting"
    CONNECTED = "connected"
    STALE = "stale"  # connected, but nothing arrived for stale_after_s


@dataclass(frozen=True)
class LinkStats:
    """Counters of an endpoint since it was created (a snapshot)."""

    messages_received: int = 0
    messages_sent: int = 0
    bytes_received: int = 0
    bytes_sent: int = 0
    crc_errors: int = 0
    content_errors: int = 0
    unsupported_messages: int = 0
    queue_overflows: int = 0
    peers_dropped: int = 0
    connections: int = 0


class ListenerList:
    """Callbacks that readers iterate without a lock: adding or removing swaps in a new tuple.

    ``add`` returns a function that removes the callback again. Iterating sees the
    tuple current when iteration began, so a callback may add or remove listeners.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._callbacks: tuple[Callable, ...] = ()

    def add(self, callback: Callable) -> Callable[[], None]:
        with self._lock:
            self._callbacks = (*self._callbacks, callback)

        def remove() -> None:
            with self._lock:
                self._callbacks = tuple(cb for cb in self._callbacks if cb is not callback)

        return remove

    def __iter__(self):
        return iter(self._callbacks)

    def __len__(self) -> int:
        return len(self._callbacks)


class _Stats:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._values = {f.name: 0 for f in dataclasses.fields(LinkStats)}

    def add(self, name: str, amount: int = 1) -> None:
        with self._lock:
            self._values[name] += amount

    def snapshot(self) -> LinkStats:
        with self._lock:
            return LinkStats(**self._values)


# ---------------------------------------------------------------------- inbox
@dataclass(frozen=True)
class _Item:
    seq: int
    message: Message
    peer: str
    received: float  # time.monotonic()


class _Inbox:
    """Per-device FIFO queues with blocking waits."""

    def __init__(self, max_queued: int, stats: _Stats, name: str) -> None:
        self._cond = threading.Condition()
        self._queues: dict[str, deque[_Item]] = {}
        self._seq = 0
        self._max = max_queued
        self._stats = stats
        self._name = name
        self._overflow_logged: set[str] = set()

    def put(self, message: Message, peer: str, received: float) -> None:
        with self._cond:
            q = self._queues.setdefault(message.device_name, deque())
            if len(q) >= self._max:
                q.popleft()
                self._stats.add("queue_overflows")
                if message.device_name not in self._overflow_logged:
                    self._overflow_logged.add(message.device_name)
                    log.warning(
                        "%s: queue for %r is full (%d); dropping its oldest messages",
                        self._name,
                        message.device_name,
                        self._max,
                    )
            elif not q:
                self._overflow_logged.discard(message.device_name)
            self._seq += 1
            q.append(_Item(self._seq, message, peer, received))
            self._cond.notify_all()

    def _take_matching(self, match: Callable[[_Item], bool], names) -> _Item | None:
        best: tuple[str, int, _Item] | None = None
        keys = names if names is not None else list(self._queues)
        for key in keys:
            q = self._queues.get(key)
            if not q:
                continue
            for i, item in enumerate(q):
                if match(item):
                    if best is None or item.seq < best[2].seq:
                        best = (key, i, item)
                    break  # later items of this queue arrived later
        if best is None:
            return None
        key, i, item = best
        del self._queues[key][i]
        return item

    def wait(self, match, names, timeout: float | None) -> _Item | None:
        with self._cond:
            return self._cond.wait_for(lambda: self._take_matching(match, names), timeout)

    def clear(self, device_name: str | None) -> int:
        with self._cond:
            if device_name is None:
                n = sum(len(q) for q in self._queues.values())
                self._queues.clear()
            else:
                q = self._queues.pop(device_name, None)
                n = len(q) if q else 0
            return n

    def pending(self, device_name: str | None) -> int:
        with self._cond:
            if device_name is None:
                return sum(len(q) for q in self._queues.values())
            return len(self._queues.get(device_name, ()))


def _peer_match(peer: str | None) -> Callable[[_Item], bool]:
    if peer is None:
        return lambda item: True
    return lambda item: item.peer == peer


# ----------------------------------------------------------------- endpoint
class _Endpoint:
    """What server and client share: inbox, listeners, stats, watchdog state."""

    def __init__(
        self,
        name: str,
        max_body_size: int,
        read_timeout_s: float,
        send_timeout_s: float,
        stale_after_s: float | None,
        max_queued: int,
    ) -> None:
        if max_body_size <= 0:
            raise ValueError(f"max_body_size must be positive, got {max_body_size}")
        if max_queued <= 0:
            raise ValueError(f"max_queued must be positive, got {max_queued}")
        self.name = name
        self.max_body_size = int(max_body_size)
        self.read_timeout_s = float(read_timeout_s)
        self.send_timeout_s = float(send_timeout_s)
        self.stale_after_s = None if stale_after_s is None else float(stale_after_s)
        self._stats = _Stats()
        self._inbox = _Inbox(max_queued, self._stats, name)
        self._listeners = ListenerList()  # callback(message, peer)
        self._state_listeners = ListenerList()  # callback(state)
        self._state_lock = threading.Lock()
        self._state = LinkState.DISCONNECTED
        self._last_received: float | None = None
        self._last_connect = 0.0

    # -- receiving side, public
    def wait_for(
        self, device_name: str, timeout: float | None = None, *, peer: str | None = None
    ) -> Message | None:
        """Oldest queued message of ``device_name`` (removed), waiting up to ``timeout`` s.

        Returns None on timeout. ``peer`` restricts to messages from that peer id.
        """
        item = self._inbox.wait(_peer_match(peer), [device_name], timeout)
        return None if item is None else item.message

    def wait_for_any(
        self,
        devices: Iterable[str] | Callable[[Message], bool],
        timeout: float | None = None,
    ) -> Message | None:
        """Earliest-arrived queued message among ``devices`` (names, or a predicate on messages)."""
        if callable(devices):
            pred = devices
            item = self._inbox.wait(lambda it: bool(pred(it.message)), None, timeout)
        else:
            item = self._inbox.wait(lambda it: True, list(devices), timeout)
        return None if item is None else item.message

    def get_nowait(self, device_name: str) -> Message | None:
        """Oldest queued message of ``device_name`` (removed), or None at once."""
        item = self._inbox.wait(lambda it: True, [device_name], 0.0)
        return None if item is None else item.message

    def clear(self, device_name: str | None = None) -> int:
        """Drop queued messages (of one device, or all); returns how many."""
        return self._inbox.clear(device_name)

    def pending(self, device_name: str | None = None) -> int:
        """Number of queued messages (of one device, or all)."""
        return self._inbox.pending(device_name)

    def add_listener(self, callback: Callable[[Message, str], None]) -> Callable[[], None]:
        """Call ``callback(message, peer_id)`` on the reader thread for every message.

        The message is queued first, then the listeners are called (so a listener that
        handles a device itself may ``clear`` it). Listeners run on the connection's
        reader thread: keep them short; replying with ``send`` from one is fine.
        Exceptions in a callback are logged. Returns a function that removes the listener.
        """
        return self._listeners.add(callback)

    def add_state_listener(self, callback: Callable[[LinkState], None]) -> Callable[[], None]:
        """Call ``callback(state)`` on every :class:`LinkState` change; returns a remover."""
        return self._state_listeners.add(callback)

    @property
    def stats(self) -> LinkStats:
        """Counters since creation."""
        return self._stats.snapshot()

    @property
    def state(self) -> LinkState:
        """Current link state."""
        return self._state

    @property
    def last_received_time(self) -> float | None:
        """``time.monotonic()`` of the last received message, None before the first."""
        return self._last_received

    @property
    def is_stale(self) -> bool:
        """True when connected but nothing arrived for ``stale_after_s``."""
        return self._state is LinkState.STALE

    # -- internals
    def _set_state(self, state: LinkState) -> None:
        with self._state_lock:
            if state is self._state:
                return
            previous, self._state = self._state, state
            listeners = tuple(self._state_listeners)
        quiet = {LinkState.DISCONNECTED, LinkState.CONNECTING}
        level = logging.DEBUG if {previous, state} <= quiet else logging.INFO
        log.log(level, "%s: link %s", self.name, state.value)
        for cb in listeners:
            try:
                cb(state)
            except Exception:
                log.exception("%s: state listener failed", self.name)

    def _deliver(self, message: Message, peer: str) -> None:
        now = time.monotonic()
        self._last_received = now
        self._inbox.put(message, peer, now)
        for cb in self._listeners:
            try:
                cb(message, peer)
            except Exception:
                log.exception("%s: listener failed on %r", self.name, message.device_name)

    def _activity_ref(self) -> float:
        """Monotonic time from which silence is measured: last message or last connection."""
        return max(self._last_received or 0.0, self._last_connect)

    def _connected_state(self) -> LinkState:
        """CONNECTED or STALE depending on the time since the last message."""
        if self.stale_after_s is None:
            return LinkState.CONNECTED
        if time.monotonic() - self._activity_ref() > self.stale_after_s:
            return LinkState.STALE
        return LinkState.CONNECTED

    def _stale_check_in(self) -> float | None:
        """Seconds until the link would turn STALE (None when disabled or already stale)."""
        if self.stale_after_s is None or self._state is not LinkState.CONNECTED:
            return None
        return self._activity_ref() + self.stale_after_s - time.monotonic()

    def _watch(self) -> None:
        """Called by reader loops on every wake-up: refresh CONNECTED/STALE."""


class _Connection:
    """One TCP connection: a reader loop (run by the caller's thread) and a locked sender."""

    def __init__(self, sock: socket.socket, peer: str, endpoint: _Endpoint) -> None:
        self.sock = sock
        self.peer = peer
        self.endpoint = endpoint
        self._send_lock = threading.Lock()
        self._closing = threading.Event()
        self._ended = threading.Event()
        self._reader_thread: threading.Thread | None = None
        self.alive = True
        sock.setblocking(False)
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._poll = select.poll()
        self._poll.register(sock.fileno(), select.POLLIN | select.POLLPRI)
        self._fd = sock.fileno()

    # -- sending
    def send(self, header: bytes, parts: list) -> None:
        if not self.alive:
            raise NotConnectedError(f"{self.endpoint.name}: {self.peer} is not connected")
        buffers = [header, *parts]
        size = sum(len(b) if isinstance(b, bytes) else b.nbytes for b in buffers)
        if size <= _SMALL_SEND:
            buffers = [b"".join(buffers)]
        deadline = time.monotonic() + self.endpoint.send_timeout_s
        with self._send_lock:
            try:
                for buf in buffers:
                    self._send_all(memoryview(buf).cast("B"), deadline)
            except (OSError, TimeoutError) as exc:
                self.close(f"send failed: {exc}")
                raise NotConnectedError(
                    f"{self.endpoint.name}: sending to {self.peer} failed: {exc}"
                ) from exc
        self.endpoint._stats.add("messages_sent")
        self.endpoint._stats.add("bytes_sent", size)

    def _send_all(self, view: memoryview, deadline: float) -> None:
        poller = None
        while view:
            try:
                n = self.sock.send(view)
                view = view[n:]
                continue
            except BlockingIOError:
                pass
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError("peer does not read (send deadline exceeded)")
            if poller is None:
                poller = select.poll()
                poller.register(self._fd, select.POLLOUT)
            poller.poll(remaining * 1000.0)
            if self._closing.is_set():
                raise OSError("connection closed")

    # -- receiving
    def _recv_exact(self, buf: memoryview, deadline: float | None) -> float | None:
        """Fill ``buf``; returns the message deadline, None on a clean EOF between messages.

        With ``deadline`` None the wait for the first byte is unbounded (an idle link)
        and the deadline starts with it.
        """
        got = 0
        n = len(buf)
        ep = self.endpoint
        while got < n:
            if self._closing.is_set():
                raise _Closed("closing")
            try:
                k = self.sock.recv_into(buf[got:], n - got)
            except BlockingIOError:
                k = -1
            except (ConnectionResetError, OSError) as exc:
                raise _PeerLost(f"connection error: {exc}") from exc
            if k == 0:
                if got == 0 and deadline is None:
                    return None
                raise _PeerLost(f"peer closed the connection mid-message ({got}/{n} bytes)")
            if k > 0:
                if got == 0 and deadline is None:
                    deadline = time.monotonic() + ep.read_timeout_s
                got += k
                continue
            # Nothing to read yet: wait for data, the deadline or the watchdog.
            now = time.monotonic()
            wait = _IDLE_POLL_S
            if deadline is not None:
                remaining = deadline - now
                if remaining <= 0:
                    raise _PeerLost(
                        f"message not complete after {ep.read_timeout_s:.1f} s "
                        f"({got}/{n} bytes): slow or stuck peer"
                    )
                wait = min(wait, remaining)
            stale_in = ep._stale_check_in()
            if stale_in is not None:
                wait = min(wait, max(stale_in, 0.001))
            self._poll.poll(wait * 1000.0)
            ep._watch()
        if deadline is None:  # an empty buffer
            deadline = time.monotonic() + ep.read_timeout_s
        return deadline

    def run(self) -> str:
        """Read messages until the connection ends; returns the reason it ended."""
        ep = self.endpoint
        self._reader_thread = threading.current_thread()
        header_buf = bytearray(HEADER_SIZE)
        header_view = memoryview(header_buf)
        try:
            while True:
                deadline = self._recv_exact(header_view, None)
                if deadline is None:
                    return "peer closed the connection"
                try:
                    header = decode_header(bytes(header_buf))
                except FramingError as exc:
                    ep._stats.add("peers_dropped")
                    log.warning("%s: dropping %s: %s", ep.name, self.peer, exc)
                    return f"garbage: {exc}"
                if header.body_size > ep.max_body_size:
                    ep._stats.add("peers_dropped")
                    log.warning(
                        "%s: dropping %s: %s %r announces a %d-byte body (max %d)",
                        ep.name,
                        self.peer,
                        header.type_name,
                        header.device_name,
                        header.body_size,
                        ep.max_body_size,
                    )
                    return "body too large"
                body = bytearray(header.body_size)
                if header.body_size:
                    self._recv_exact(memoryview(body), deadline)
                ep._stats.add("bytes_received", HEADER_SIZE + header.body_size)
                try:
                    message = decode_body(header, body)
                except ChecksumError as exc:
                    ep._stats.add("crc_errors")
                    log.warning("%s: message from %s dropped: %s", ep.name, self.peer, exc)
                    continue
                except UnsupportedTypeError as exc:
                    ep._stats.add("unsupported_messages")
                    log.debug("%s: %s: %s", ep.name, self.peer, exc)
                    continue
                except ContentError as exc:
                    ep._stats.add("content_errors")
                    log.warning("%s: message from %s dropped: %s", ep.name, self.peer, exc)
                    continue
                ep._stats.add("messages_received")
                ep._deliver(message, self.peer)
                ep._watch()
        except _Closed:
            return "closed locally"
        except _PeerLost as exc:
            if not self._closing.is_set():
                ep._stats.add("peers_dropped")
                log.warning("%s: dropping %s: %s", ep.name, self.peer, exc)
            return str(exc)
        finally:
            self.alive = False
            # Close under the send lock so that no sender is inside send() on this fd.
            locked = self._send_lock.acquire(timeout=self.endpoint.send_timeout_s)
            try:
                with contextlib.suppress(OSError):
                    self.sock.close()
            finally:
                if locked:
                    self._send_lock.release()
                self._ended.set()

    def close_gracefully(self, timeout: float) -> None:
        """End the connection without losing what was sent: FIN, then wait for the peer's.

        Sends stop at once; the peer reads everything sent so far, sees the end of
        the stream and closes, and the reader here then ends on that EOF. So a peer
        has handled every message of this connection before a new one can start
        (order holds across a reconnect). Falls back to :meth:`close` after
        ``timeout`` seconds.
        """
        if self._closing.is_set() or self._ended.is_set():
            return
        self.alive = False
        with self._send_lock, contextlib.suppress(OSError):
            self.sock.shutdown(socket.SHUT_WR)
        if threading.current_thread() is self._reader_thread:
            return  # called from a listener: the reader will see the EOF after returning
        if not self._ended.wait(timeout):
            self.close(f"peer did not close within {timeout:.1f} s of our end of stream")

    def close(self, reason: str = "closed") -> None:
        """Ask the reader loop to end (thread-safe; the reader closes the socket)."""
        if self._closing.is_set():
            return
        self._closing.set()
        self.alive = False
        log.debug("%s: closing %s: %s", self.endpoint.name, self.peer, reason)
        with contextlib.suppress(OSError):
            self.sock.shutdown(socket.SHUT_RDWR)


class _Closed(Exception):
    pass


class _PeerLost(Exception):
    pass


# ------------------------------------------------------------------- server
class IgtlServer(_Endpoint):
    """An OpenIGTLink server serving several clients at once.

    Args:
        host: interface to listen on (loopback unless configured otherwise).
        port: TCP port; 0 picks a free one (see :attr:`port`).
        max_body_size: largest accepted message body in bytes; a peer announcing
            more is dropped.
        read_timeout_s: a started message must be complete within this time.
        send_timeout_s: a send that makes no way for this long drops the peer.
        stale_after_s: the link is STALE when no client sent anything for this long
            (None: never).
        max_queued: per-device queue length before the oldest is dropped.
        max_clients: connections beyond this many are closed at once (each one
            costs a thread).
        version: header version of sent messages (1, or 2 to carry metadata).
        name: used in log lines.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 18944,
        *,
        max_body_size: int = DEFAULT_MAX_BODY_SIZE,
        read_timeout_s: float = 5.0,
        send_timeout_s: float = 5.0,
        stale_after_s: float | None = 2.0,
        max_queued: int = 1000,
        max_clients: int = 32,
        version: int = 1,
        name: str = "server",
    ) -> None:
        super().__init__(
            name, max_body_size, read_timeout_s, send_timeout_s, stale_after_s, max_queued
        )
        self.host = host
        self.max_clients = int(max_clients)
        self._requested_port = int(port)
        self._version = version
        self._listen: socket.socket | None = None
        self._wake_r: socket.socket | None = None
        self._wake_w: socket.socket | None = None
        self._accept_thread: threading.Thread | None = None
        self._conns: dict[str, _Connection] = {}
        self._threads: dict[str, threading.Thread] = {}
        self._conns_lock = threading.Lock()
        self._stopping = threading.Event()
        self._peer_listeners = ListenerList()  # callback(peer_id, connected)

    # -- lifecycle
    def start(self) -> IgtlServer:
        """Bind, listen and start accepting; returns self. Raises OSError if the port is taken."""
        if self._accept_thread is not None:
            return self
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind((self.host, self._requested_port))
            sock.listen(16)
            sock.setblocking(False)
        except OSError:
            sock.close()
            raise
        self._listen = sock
        self._wake_r, self._wake_w = socket.socketpair()
        self._stopping.clear()
        self._accept_thread = threading.Thread(
            target=self._accept_loop, name=f"igtl-{self.name}-accept", daemon=True
        )
        self._accept_thread.start()
        log.info("%s: listening on %s:%d", self.name, self.host, self.port)
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """Close every connection and the listening socket; joins all threads."""
        if self._accept_thread is None:
            return
        self._stopping.set()
        with contextlib.suppress(OSError):
            self._wake_w.send(b"x")
        if self._accept_thread is not threading.current_thread():
            self._accept_thread.join(timeout)
        with self._conns_lock:
            conns = list(self._conns.values())
            threads = list(self._threads.values())
        for c in conns:
            c.close("server stopping")
        for t in threads:
            if t is not threading.current_thread():  # stop() called from a listener
                t.join(timeout)
        for s in (self._listen, self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                s.close()
        self._accept_thread = None
        self._listen = None
        self._set_state(LinkState.DISCONNECTED)
        log.info("%s: stopped", self.name)

    def __enter__(self) -> IgtlServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def port(self) -> int:
        """The bound port (the ephemeral one when constructed with 0)."""
        if self._listen is not None:
            return self._listen.getsockname()[1]
        return self._requested_port

    @property
    def clients(self) -> list[str]:
        """Peer ids ("host:port") of the connected clients, in connection order."""
        with self._conns_lock:
            return [p for p, c in self._conns.items() if c.alive]

    def add_peer_listener(self, callback: Callable[[str, bool], None]) -> Callable[[], None]:
        """Call ``callback(peer_id, connected)`` when a client connects or goes; returns a remover."""
        return self._peer_listeners.add(callback)

    def disconnect(self, peer: str) -> None:
        """Close the connection to one client."""
        with self._conns_lock:
            conn = self._conns.get(peer)
        if conn is not None:
            conn.close("disconnected by the server")

    # -- sending
    def send(self, message: Message, to: str | None = None) -> int:
        """Send to one client (``to``) or to all (None); returns how many got it.

        Raises NotConnectedError when ``to`` names a client that is not connected.
        A client whose send fails is dropped; broadcasting goes on to the others.
        """
        header, parts = encode_parts(message, version=self._version)
        with self._conns_lock:
            if to is None:
                targets = [c for c in self._conns.values() if c.alive]
            else:
                conn = self._conns.get(to)
                if conn is None or not conn.alive:
                    raise NotConnectedError(f"{self.name}: no client {to!r}")
                targets = [conn]
        sent = 0
        for conn in targets:
            try:
                conn.send(header, parts)
                sent += 1
            except NotConnectedError:
                if to is not None:
                    raise
                log.warning(
                    "%s: could not send %r to %s", self.name, message.device_name, conn.peer
                )
        return sent

    # -- internals
    def _accept_loop(self) -> None:
        poller = select.poll()
        poller.register(self._listen.fileno(), select.POLLIN)
        poller.register(self._wake_r.fileno(), select.POLLIN)
        while not self._stopping.is_set():
            events = poller.poll(_IDLE_POLL_S * 1000.0)
            self._watch()
            for fd, _ev in events:
                if fd != self._listen.fileno():
                    continue
                try:
                    sock, addr = self._listen.accept()
                except (BlockingIOError, InterruptedError):
                    continue
                except OSError as exc:
                    if not self._stopping.is_set():
                        log.warning("%s: accept failed: %s", self.name, exc)
                    continue
                if self._stopping.is_set():
                    sock.close()
                    break
                self._add_connection(sock, f"{addr[0]}:{addr[1]}")

    def _add_connection(self, sock: socket.socket, peer: str) -> None:
        with self._conns_lock:
            active = sum(1 for c in self._conns.values() if c.alive)
        if active >= self.max_clients:
            log.warning("%s: refusing %s: already %d clients", self.name, peer, active)
            self._stats.add("peers_dropped")
            with contextlib.suppress(OSError):
                sock.close()
            return
        conn = _Connection(sock, peer, self)
        thread = threading.Thread(
            target=self._reader, args=(conn,), name=f"igtl-{self.name}-{peer}", daemon=True
        )
        with self._conns_lock:
            old = self._conns.pop(peer, None)
            self._threads.pop(peer, None)
            self._conns[peer] = conn
            self._threads[peer] = thread
        if old is not None:
            old.close("replaced")
        self._stats.add("connections")
        self._last_connect = time.monotonic()
        log.info("%s: client %s connected", self.name, peer)
        thread.start()
        self._watch()
        self._notify_peer(peer, True)

    def _reader(self, conn: _Connection) -> None:
        reason = conn.run()
        log.info("%s: client %s disconnected (%s)", self.name, conn.peer, reason)
        with self._conns_lock:
            if self._conns.get(conn.peer) is conn:
                del self._conns[conn.peer]
                self._threads.pop(conn.peer, None)
        self._watch()
        self._notify_peer(conn.peer, False)

    def _notify_peer(self, peer: str, connected: bool) -> None:
        for cb in self._peer_listeners:
            try:
                cb(peer, connected)
            except Exception:
                log.exception("%s: peer listener failed", self.name)

    def _watch(self) -> None:
        if self._stopping.is_set():
            return
        with self._conns_lock:
            any_alive = any(c.alive for c in self._conns.values())
        self._set_state(self._connected_state() if any_alive else LinkState.DISCONNECTED)


# ------------------------------------------------------------------- client
class IgtlClient(_Endpoint):
    """An OpenIGTLink client that reconnects with exponential backoff.

    Args:
        host, port: the server.
        reconnect: keep trying (backoff) after a failed attempt or a lost link.
        backoff: (initial, maximum) seconds between attempts, doubling.
        connect_timeout_s: TCP connect timeout per attempt.
        stale_after_s: STALE when nothing arrived for this long while connected
            (None: never).
        other arguments: as :class:`IgtlServer`.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 18944,
        *,
        reconnect: bool = True,
        backoff: tuple[float, float] = (0.1, 2.0),
        connect_timeout_s: float = 2.0,
        max_body_size: int = DEFAULT_MAX_BODY_SIZE,
        read_timeout_s: float = 5.0,
        send_timeout_s: float = 5.0,
        stale_after_s: float | None = 2.0,
        max_queued: int = 1000,
        version: int = 1,
        name: str | None = None,
    ) -> None:
        super().__init__(
            name or f"client->{host}:{port}",
            max_body_size,
            read_timeout_s,
            send_timeout_s,
            stale_after_s,
            max_queued,
        )
        self.host = host
        self.port = int(port)
        self.reconnect = reconnect
        self.backoff = (float(backoff[0]), float(backoff[1]))
        self.connect_timeout_s = float(connect_timeout_s)
        self._version = version
        self._thread: threading.Thread | None = None
        self._conn: _Connection | None = None
        self._closing = threading.Event()
        self._cond = threading.Condition()
        self._attempts = 0

    @property
    def peer(self) -> str:
        """The server's id as listeners see it ("host:port")."""
        return f"{self.host}:{self.port}"

    # -- lifecycle
    def connect(self, timeout: float | None = 5.0) -> bool:
        """Start connecting (and reconnecting) in the background; wait up to ``timeout`` s.

        Returns True once connected. With ``reconnect=True`` attempts go on after a
        False return until :meth:`close`.
        """
        with self._cond:
            if self._thread is None or not self._thread.is_alive():
                self._closing.clear()
                self._attempts = 0
                self._thread = threading.Thread(
                    target=self._run, name=f"igtl-{self.name}", daemon=True
                )
                self._thread.start()
            self._cond.wait_for(self._connected_or_given_up, timeout)
            return self.is_connected

    def _connected_or_given_up(self) -> bool:
        """True once connected, closed from another thread, or out of attempts."""
        return (
            self.is_connected
            or self._closing.is_set()
            or not self._thread.is_alive()
            or (not self.reconnect and self._attempts >= 1 and self._conn is None)
        )

    def close(self, timeout: float = 5.0) -> None:
        """Disconnect, stop reconnecting and join the thread."""
        self._closing.set()
        with self._cond:
            conn = self._conn
            self._cond.notify_all()
        if conn is not None:
            conn.close("client closing")
        if self._thread is not None:
            if self._thread is not threading.current_thread():  # close() from a listener
                self._thread.join(timeout)
            self._thread = None
        self._set_state(LinkState.DISCONNECTED)

    def __enter__(self) -> IgtlClient:
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def is_connected(self) -> bool:
        """True while a connection is up (CONNECTED or STALE)."""
        conn = self._conn
        return conn is not None and conn.alive

    def disconnect(self, timeout: float = 1.0) -> None:
        """Drop the current connection (it will be re-established if ``reconnect``).

        Graceful: everything sent before is read by the server before the link
        ends (see :meth:`_Connection.close_gracefully`).
        """
        conn = self._conn
        if conn is not None:
            conn.close_gracefully(timeout)

    # -- sending
    def send(self, message: Message) -> None:
        """Send a message (thread-safe). Raises NotConnectedError when the link is down."""
        conn = self._conn
        if conn is None or not conn.alive:
            raise NotConnectedError(f"{self.name}: not connected")
        header, parts = encode_parts(message, version=self._version)
        conn.send(header, parts)

    # -- internals
    def _run(self) -> None:
        delay = self.backoff[0]
        while not self._closing.is_set():
            self._set_state(LinkState.CONNECTING)
            try:
                sock = socket.create_connection(
                    (self.host, self.port), timeout=self.connect_timeout_s
                )
            except OSError as exc:
                with self._cond:
                    self._attempts += 1
                    self._cond.notify_all()
                log.debug("%s: connect failed: %s", self.name, exc)
                self._set_state(LinkState.DISCONNECTED)
                if not self.reconnect:
                    return
                with self._cond:
                    if self._closing.is_set():
                        break
                    self._cond.wait(delay)
                delay = min(delay * 2.0, self.backoff[1])
                continue
            conn = _Connection(sock, self.peer, self)
            with self._cond:
                if self._closing.is_set():
                    sock.close()
                    break
                self._conn = conn
                self._attempts += 1
                self._last_connect = time.monotonic()
                self._cond.notify_all()
            self._stats.add("connections")
            log.info("%s: connected", self.name)
            self._set_state(LinkState.CONNECTED)
            delay = self.backoff[0]
            reason = conn.run()
            with self._cond:
                self._conn = None
                self._cond.notify_all()
            self._set_state(LinkState.DISCONNECTED)
            if self._closing.is_set():
                break
            log.warning("%s: link lost (%s)", self.name, reason)
            if not self.reconnect:
                return
            with self._cond:
                if self._closing.is_set():
                    break
                self._cond.wait(delay)
        self._set_state(LinkState.DISCONNECTED)

    def _watch(self) -> None:
        if self.is_connected and not self._closing.is_set():
            self._set_state(self._connected_state())
