"""navapp.igtl: OpenIGTLink messages (LPS), wire codec (RAS on the wire), connections.

- :mod:`navapp.igtl.messages`: frozen message dataclasses and :class:`StatusCode`.
- :mod:`navapp.igtl.codec`: ``encode`` / ``decode``, CRC-64, :class:`ProtocolError`.
- :mod:`navapp.igtl.connection`: :class:`IgtlServer`, :class:`IgtlClient`, :class:`LinkState`.
- :mod:`navapp.igtl.link`: :class:`ClientLink`, the base of the robot and scanner links.
"""

from navapp.igtl.codec import ProtocolError, crc64, decode, encode
from navapp.igtl.connection import (
    IgtlClient,
    IgtlServer,
    LinkState,
    LinkStats,
    NotConnectedError,
)
from navapp.igtl.messages import (
    ImageMessage,
    Message,
    PointMessage,
    StatusCode,
    StatusMessage,
    StringMessage,
    TransformMessage,
)

__all__ = [
    "IgtlClient",
    "IgtlServer",
    "ImageMessage",
    "LinkState",
    "LinkStats",
    "Message",
    "NotConnectedError",
    "PointMessage",
    "ProtocolError",
    "StatusCode",
    "StatusMessage",
    "StringMessage",
    "TransformMessage",
    "crc64",
    "decode",
    "encode",
]
