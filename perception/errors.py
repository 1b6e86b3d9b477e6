"""The one exception hierarchy of Wreath.

Every error that a user can cause (a bad file, a bad parameter, a corrupt
priors store, a scan with nothing in it) is a :class:`WreathError`.  The
``wreath`` command maps these to exit status 2 and one line on stderr; any
other exception is an internal error (exit status 1).

Examples
--------
>>> from perception.errors import ScanFormatError, WreathError
>>> issubclass(ScanFormatError, WreathError)
True
"""
from __future__ import annotations

__all__ = [
    "WreathError",
    "ScanFormatError",
    "IntrinsicsError",
    "ParameterError",
    "PriorStoreError",
    "NoObjectFound",
    "GroupAxiomError",
]


class WreathError(Exception):
    """Base class of every error Wreath raises on purpose.

    The message is a single line that names the offending file or parameter
    and says what is wrong with it.
    """

    def __init__(self, message: str):
        # One line, always: the CLI prints ``str(err)`` as is.
        super().__init__(" ".join(str(message).split()))


class ScanFormatError(WreathError):
    """A scan file is missing, truncated, corrupt or of the wrong kind."""


class IntrinsicsError(WreathError):
    """Camera intrinsics are missing, malformed or do not fit the image."""


class ParameterError(WreathError, ValueError):
    """A parameter is outside its allowed range."""


class PriorStoreError(WreathError):
    """The priors store is corrupt, foreign or cannot be written."""


class NoObjectFound(WreathError):
    """A scan holds nothing that could be segmented into an object."""


class GroupAxiomError(WreathError):
    """A set of transformations does not satisfy the group axioms."""
