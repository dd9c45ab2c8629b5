"""One error family for the numerical core.

Every error subclasses a builtin so callers may catch ``ValueError`` and still get the
precise class; each carries the offending field's name (``field``) so the server can
turn it into a 422 that names the field (python-control's ``control/exception.py`` habit).
"""

from __future__ import annotations


class ControllerError(Exception):
    """Base of every error raised by :mod:`controller`."""

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}")

    def __reduce__(self):  # survive pickling (worker processes) with field and message intact
        return (type(self), (self.field, self.message))


class InputError(ControllerError, ValueError):
    """A value is invalid (NaN, out of range, wrong type)."""


class ShapeError(InputError):
    """An array has the wrong shape or dimension."""


class TimeGridError(InputError):
    """A time vector is not strictly increasing, too short, or not finite."""


class SafetyLimitError(InputError):
    """A request exceeds the robot's safety envelope (force, speed, workspace)."""


class UnknownMethodError(InputError, KeyError):
    """A learner or profile name is not known."""

    def __str__(self) -> str:  # KeyError would quote the message
        return f"{self.field}: {self.message}"


class NumericalError(ControllerError, ArithmeticError):
    """A computation produced a non-finite or ill-conditioned result."""
