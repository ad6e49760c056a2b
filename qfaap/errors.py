"""Exceptions that carry a one-line, user-facing message.

The CLI prints ``error: <message>`` for these and exits with status 2, so every
message names the offending file or value.
"""

import reprlib

_SHORT = reprlib.Repr()
_SHORT.maxlevel, _SHORT.maxstring, _SHORT.maxother, _SHORT.maxlong = 3, 60, 60, 40


def short_repr(value: object) -> str:
    """``repr(value)`` cut short, for a message: a value read from a file can be a structure of shared
    references (YAML aliases, a pickle's memo) whose full repr would never end."""
    return _SHORT.repr(value)


class QfaapError(Exception):
    """Base class for errors caused by user input (files, values, configs)."""


class ConfigError(QfaapError, ValueError):
    """A config file or flag is invalid."""


class DatasetError(QfaapError, ValueError):
    """A dataset root, image or label file is missing or malformed."""


class CheckpointError(QfaapError, ValueError):
    """A checkpoint file is missing, truncated or of the wrong format."""


class AttackError(QfaapError, ValueError):
    """An argument of an attack (AQP, PQGD) or of a mask generator is invalid."""
