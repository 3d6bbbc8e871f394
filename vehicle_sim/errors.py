"""Errors the simulator raises on purpose.

The simulator is a stand-in for real autopilots and must not depend on the ground station, so
it has its own small hierarchy. Each class also inherits the builtin it resembles.
"""

from __future__ import annotations

__all__ = ["SimConfigError", "SimError"]


class SimError(Exception):
    """Base class of every error vehicle_sim raises on purpose."""


class SimConfigError(SimError, ValueError):
    """A simulator option or input file is invalid.

    Attributes
    ----------
    path : str or None
        The offending file, if any.
    line : int or None
        The 1-based line in that file.
    field : str or None
        The option or field name (``--count``, ``lat``).
    value : object
        The offending value.
    """

    def __init__(self, message: str, *, path: str | None = None, line: int | None = None,
                 field: str | None = None, value: object = None) -> None:
        where = ""
        if path:
            where += f"{path}:"
            if line is not None:
                where += f"{line}:"
            where += " "
        if field:
            where += f"{field}: "
        super().__init__(where + message)
        self.path = path
        self.line = line
        self.field = field
        self.value = value
