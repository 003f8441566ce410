"""The user-error class (a light module: importing it imports nothing else).

Example:
    >>> issubclass(UserError, ValueError), issubclass(MissingFileError, FileNotFoundError)
    (True, True)
"""

from __future__ import annotations

__all__ = ["UserError", "MissingFileError"]


class UserError(ValueError):
    """A mistake in what the user gave (a value, a name, a file, a folder), not a bug: its message names the
    problem and the fix, and the ``reirl`` CLI prints it as one line (exit status 1). A ``ValueError``, so
    code that catches those keeps working."""


class MissingFileError(UserError, FileNotFoundError):
    """A file or folder the user named does not exist (also a ``FileNotFoundError``)."""
