"""Boundary conditions of the arch, shared by every arch model."""

from __future__ import annotations

from labctl.choice import NamedChoice


class BC(NamedChoice):
    """How the strip is held at its two ends, s = -1/2 (left) and s = +1/2 (right).

    CLAMPED: flat clamps at both ends, theta = 0.
    PINNED: pins at both ends, zero moment: theta' = kbar.
    MIXED: flat clamp on the left (s = -1/2), pin on the right (s = +1/2).
    """

    __noun__ = "boundary condition"

    CLAMPED = "clamped"
    PINNED = "pinned"
    MIXED = "mixed"

    @property
    def left_clamped(self) -> bool:
        return self in (BC.CLAMPED, BC.MIXED)

    @property
    def right_clamped(self) -> bool:
        return self is BC.CLAMPED
