"""Frozen dataclasses built on the tracker's per-frame path without their ``__init__``.

A frozen dataclass's ``__init__`` stores each field through ``object.__setattr__``
(one call per field) and runs ``__post_init__``'s checks. The tracker makes half a
dozen such values per frame from fields it has just computed and already knows to be
valid, so those are written straight into the new instance's ``__dict__``: the same
fields and values, the instance still frozen for everyone else. Each class's ``_of``
(or ``of``) constructor goes through :func:`build_frozen`; a test per class checks it
equals the dataclass constructor.
"""

from __future__ import annotations

from typing import TypeVar

__all__ = ["build_frozen"]

T = TypeVar("T")


def build_frozen(cls: type[T], **fields) -> T:
    """An instance of the frozen dataclass ``cls`` holding ``fields`` (every field, by
    name, already valid), made without calling ``__init__`` or ``__post_init__``."""
    obj = object.__new__(cls)
    obj.__dict__.update(fields)
    return obj
