"""What the navigation-side links (``navapp.robot.link.RobotLink``,
``navapp.scanner.ScannerLink``) share: the life cycle of their :class:`IgtlClient`,
and waiting for a named answer. Listener lists are
:class:`navapp.igtl.connection.ListenerList`.

A subclass sets ``self._client`` (an :class:`IgtlClient`) and defines
``_log(kind, text)`` (its own log entries, e.g. ``"info"``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Self

from navapp.igtl.connection import IgtlClient, LinkState
from navapp.igtl.messages import Message

__all__ = ["ClientLink", "seconds_left"]


def seconds_left(deadline: float) -> float:
    """Seconds left before a ``time.monotonic()`` deadline (never negative)."""
    return max(0.0, deadline - time.monotonic())


class ClientLink:
    """Base of a link that talks to one OpenIGTLink server through ``self._client``."""

    _client: IgtlClient

    def _log(self, kind: str, text: str) -> None:
        raise NotImplementedError

    # ----------------------------------------------------------------- life
    def connect(self, timeout: float | None = 5.0) -> bool:
        """Connect (the client keeps reconnecting in the background); True once connected."""
        ok = self._client.connect(timeout)
        self._log("info", f"connect to {self._client.peer}: {'ok' if ok else 'no answer'}")
        return ok

    def close(self) -> None:
        """Disconnect (joins the client's thread)."""
        self._client.close()
        self._log("info", "disconnected")

    def __enter__(self) -> Self:
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def client(self) -> IgtlClient:
        return self._client

    @property
    def is_connected(self) -> bool:
        return self._client.is_connected

    @property
    def link_state(self) -> LinkState:
        return self._client.state

    def add_state_listener(self, callback: Callable[[LinkState], None]) -> Callable[[], None]:
        """``callback(LinkState)`` when the connection state changes; returns a remover."""
        return self._client.add_state_listener(callback)

    # -------------------------------------------------------------- answers
    def _wait(
        self,
        device: str,
        timeout: float,
        accept: Callable[[Message], bool] = lambda m: True,
    ) -> Message | None:
        """Wait up to ``timeout`` s for a message named ``device`` that ``accept`` takes
        (others of that name are skipped and logged). The queue of a per-request
        ``ACK_<id>`` is emptied once the answer came."""
        deadline = time.monotonic() + timeout
        while True:
            msg = self._client.wait_for(device, seconds_left(deadline))
            if msg is None:
                return None
            if accept(msg):
                if device.startswith("ACK_"):
                    self._client.clear(device)  # forget the per-id queue
                return msg
            self._log("info", f"ignored a {type(msg).__name__} named {device}")
