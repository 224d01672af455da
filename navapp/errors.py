"""Exceptions shared by every floor.

:class:`InputError` is what bad user input raises (a malformed file, a missing
field, a value out of range). The command line turns it into one clear line and
exit code 2; the GUI shows it in a message box. Its message names what was wrong
(the file, the field) and is meant for a person, not a traceback.
"""

from __future__ import annotations


class NavappError(Exception):
    """Base of navapp's own errors."""


class InputError(NavappError, ValueError):
    """Bad input from a file, a command line or a peer; the message names the culprit."""
