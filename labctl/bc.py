"""Boundary conditions of the arch, shared by every arch model."""

from __future__ import annotations

import enum


class BC(str, enum.Enum):
    """How the strip is held at its two ends, s = -1/2 (left) and s = +1/2 (right).

    CLAMPED: flat clamps at both ends, theta = 0.
    PINNED: pins at both ends, zero moment: theta' = kbar.
    MIXED: flat clamp on the left (s = -1/2), pin on the right (s = +1/2).
    """

    CLAMPED = "clamped"
    PINNED = "pinned"
    MIXED = "mixed"

    @classmethod
    def parse(cls, value: "str | BC") -> "BC":
        """BC from its name (case-insensitive); ValueError naming the choices otherwise."""
        if isinstance(value, BC):
            return value
        try:
            return cls(str(value).strip().lower())
        except ValueError:
            choices = ", ".join(b.value for b in cls)
            raise ValueError(f"unknown boundary condition {value!r}; expected one of {choices}") from None

    @property
    def left_clamped(self) -> bool:
        return self in (BC.CLAMPED, BC.MIXED)

    @property
    def right_clamped(self) -> bool:
        return self is BC.CLAMPED
