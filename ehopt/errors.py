"""Exceptions raised by ehopt.

Every error meant for a user is one line that names what was wrong, the value that was given
and what was expected, so the command line can print it as is (exit code 2) without a traceback.
"""

from __future__ import annotations


class EhoptError(Exception):
    """Base class of all ehopt errors."""


class InputError(EhoptError, ValueError):
    """A value given by the user (a field, a file, an option) is not acceptable.

    Parameters
    ----------
    field : str
        Name of the offending field, option or file, as the user wrote it.
    value : object
        The value that was given.
    expected : str
        What would have been accepted (range, unit, valid choices).
    """

    def __init__(self, field: str, value: object, expected: str):
        self.field = field
        self.value = value
        self.expected = expected
        super().__init__(f"{field}: got {_short(value)}, expected {expected}")


class SimulationError(EhoptError):
    """A simulation could not continue (state not finite, pressure outside its physical range)."""


class CompileError(EhoptError):
    """Generated C code could not be compiled or loaded."""


def _short(value: object, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."
