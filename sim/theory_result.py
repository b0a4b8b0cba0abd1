"""The result of a threshold analysis, shared by every arch-theory method.

``labctl theory --json`` prints :meth:`TheoryResult.to_json`; the shallow and the nonlinear
methods both return this type, so their output has the same shape (keys may be added, never
renamed).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Any


class Transition(str, enum.Enum):
    """How the arch leaves its state at threshold."""

    ASYMMETRIC_SNAP = "asymmetric-snap"  # branch point: snap through the antisymmetric mode
    SYMMETRIC_SNAP = "symmetric-snap"  # fold: snap through the growing symmetric mode
    CONTINUOUS = "continuous"  # no snap: the arch moves over continuously
    NONE = "none"  # the profile cannot move the arch off its state (e.g. it does not deform it)


@dataclass(frozen=True)
class Threshold:
    """Where the stimulated arch loses its state.

    alpha: peak-to-peak kbar amplitude at threshold, 1/L (> 0; the stimulation opposes the
        current state, PHYSICS.md section 3).
    alpha_per_sqrt_eps: alpha / sqrt(eps).
    f: non-dimensional compressive force F L^2 / B at threshold.
    transition: the character of the transition.
    """

    alpha: float
    alpha_per_sqrt_eps: float
    f: float
    transition: Transition


@dataclass(frozen=True)
class TheoryResult:
    """Threshold, snap energy and passive ratio for one (profile, bc, eps, method).

    energy_release_per_alpha2, energy_release_per_eps: energy released by the snap, in B/L,
        divided by alpha^2 and by eps (0 for a continuous transition).
    passive_ratio: eps_th / eps_fab of the passive arch with this profile (NaN if undefined).
    extras: further method-specific figures (added to the JSON under their own keys).
    """

    bc: str
    eps: float
    method: str
    profile: str
    threshold: Threshold | None
    energy_release_per_alpha2: float
    energy_release_per_eps: float
    passive_ratio: float
    extras: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The documented JSON shape of ``labctl theory --json`` (NaN/inf become null)."""
        th = self.threshold
        out: dict[str, Any] = {
            "bc": self.bc,
            "eps": self.eps,
            "method": self.method,
            "profile": self.profile,
            # No threshold keeps the same keys: nulls and transition "none".
            "threshold": {
                "alpha": None if th is None else _num(th.alpha),
                "alpha_per_sqrt_eps": None if th is None else _num(th.alpha_per_sqrt_eps),
                "f": None if th is None else _num(th.f),
                "transition": Transition.NONE.value if th is None else th.transition.value,
            },
            "energy_release": {
                "per_alpha2": _num(self.energy_release_per_alpha2),
                "per_eps": _num(self.energy_release_per_eps),
            },
            "passive": {"eps_threshold_over_eps_fab": _num(self.passive_ratio)},
        }
        for key, value in self.extras.items():
            out.setdefault(key, value)
        return out


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None
