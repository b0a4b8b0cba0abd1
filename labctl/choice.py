"""Named choices of a configuration: a str enum read from its name."""

from __future__ import annotations

import enum

__all__ = ["NamedChoice"]


class NamedChoice(str, enum.Enum):
    """A str enum whose members are read from their names, case-insensitive, by :meth:`parse`.
    A subclass names what its members are in ``__noun__`` (for the error message).

    >>> class Colour(NamedChoice):
    ...     __noun__ = "colour"
    ...     RED = "red"
    >>> Colour.parse(" Red ")
    <Colour.RED: 'red'>
    >>> Colour.parse("blue")
    Traceback (most recent call last):
    ValueError: unknown colour 'blue'; expected one of red
    """

    @classmethod
    def parse(cls, value):
        """The member named ``value`` (or ``value`` itself when it is one); ValueError naming
        the choices otherwise."""
        if isinstance(value, cls):
            return value
        try:
            return cls(str(value).strip().lower())
        except ValueError:
            choices = ", ".join(m.value for m in cls)
            raise ValueError(f"unknown {cls.__noun__} {value!r}; expected one of {choices}") from None
