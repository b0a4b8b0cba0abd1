"""Design of stimulation profiles: the profile that snaps the arch at the lowest amplitude
(``min-threshold``) or releases the most energy per alpha^2 (``max-energy``), for a
boundary condition, a family and the rig's constraints (docs/design.md).

Pieces: :mod:`sim.design.batch` (the shallow theory vectorised over profiles),
:mod:`sim.design.families` (design spaces and constraints), :mod:`sim.design.search`
(global sample + polish), :mod:`sim.design.maps` (threshold/energy maps, phase diagram).
:func:`design` runs the search and re-analyses the optimum with :func:`sim.shallow.analyse`
(and, with ``method="nonlinear"``, with :func:`sim.continuation.analyse`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from labctl.bc import BC
from sim.design.families import FAMILIES, Constraints, make_family
from sim.design.search import OBJECTIVES, SearchResult, search
from sim.shallow import DEFAULT_N_MODES
from sim.theory_result import TheoryResult

__all__ = ["FAMILIES", "OBJECTIVES", "Constraints", "Design", "design"]


@dataclass
class Design:
    """A designed profile. profile: the exact :class:`labctl.profiles.Profile`; params: the
    family's description of it (segments, gamma/l, mode coefficients); result: its
    :class:`TheoryResult` (method as asked); shallow: the shallow result (the search's
    theory); search: the search record; robust: worst-case score over the shifts."""

    objective: str
    family: str
    bc: str
    eps: float
    constraints: Constraints
    profile: Any
    params: dict
    result: TheoryResult
    shallow: TheoryResult
    search: SearchResult
    segments_searched: list[int]

    def to_json(self) -> dict:
        out = self.result.to_json()
        out["design"] = {
            "objective": self.objective, "family": self.family,
            "constraints": {"min_width": self.constraints.min_width, "keepout": self.constraints.keepout,
                            "robust_offset": self.constraints.robust_offset},
            **self.params,
            "score": self.search.value,
            "worst_case_over_offsets": None if self.constraints.robust_offset == 0 else _worst(self),
        }
        if self.result.method != "shallow":
            out["shallow"] = self.shallow.to_json()
        out["search"] = {**self.search.summary(), "segments_searched": self.segments_searched,
                         "polished_scores": [float(v) for v in self.search.polished]}
        return out


def _worst(d: Design) -> float:
    return float(d.search.value if d.objective == "min-threshold" else -d.search.value)


def design(objective: str, bc: BC | str, eps: float, *, family: str = "binary", segments: int = 2,
           constraints: Constraints | None = None, method: str = "shallow", seed: int = 0,
           n_modes: int = DEFAULT_N_MODES, samples: int | None = None, starts: int | None = None) -> Design:
    """Search ``family`` for the optimum of ``objective`` on ``bc`` and analyse it at ``eps``.

    segments: lit segments (binary) or mode curvatures (modes); the binary family is searched
    with 1 .. segments lit segments when a minimum width is set (narrower pieces cannot
    vanish then), else with ``segments`` only (fewer are its degenerate points).
    """
    from sim.shallow import analyse

    bc = BC.parse(bc)
    if objective not in OBJECTIVES:
        raise ValueError(f"unknown objective {objective!r}; expected one of {', '.join(OBJECTIVES)}")
    if int(segments) < 1:
        raise ValueError(f"segments must be >= 1, got {segments}")
    constraints = constraints or Constraints()
    kw = {k: v for k, v in (("samples", samples), ("starts", starts)) if v is not None}
    counts = list(range(1, int(segments) + 1)) if family == "binary" and constraints.min_width > 0 else [int(segments)]
    best = None
    evaluations, seconds = 0, 0.0
    for n in counts:
        try:
            fam = make_family(family, bc, constraints, segments=n, n_modes=n_modes)
        except ValueError:
            if n == counts[0]:
                raise
            break  # more segments do not fit
        res = search(fam, objective, seed=seed, **kw)
        evaluations += res.evaluations
        seconds += res.seconds
        if best is None or res.value < best[1].value - 1e-12 * abs(best[1].value):
            best = (fam, res)
    fam, res = best
    res.evaluations, res.seconds = evaluations, seconds
    profile = fam.profile(res.x, name=f"design-{objective}-{bc.value}")
    shallow = analyse(profile, bc, eps, n_modes=n_modes)
    result = shallow
    if method == "nonlinear":
        from sim.continuation import analyse as nonlinear

        result = nonlinear(profile, bc, eps)
    elif method != "shallow":
        raise ValueError(f"unknown method {method!r}; expected shallow or nonlinear")
    return Design(objective, family, bc.value, float(eps), constraints, profile, fam.describe(res.x), result,
                  shallow, res, counts)


def samples_of(profile, jump_width: float = 1e-7) -> tuple[np.ndarray, np.ndarray]:
    """Samples (s, p) whose linear interpolant is ``profile`` (piecewise linear), with each jump
    replaced by a ramp of ``jump_width`` (a threshold bias of O(width^2), PHYSICS.md section 6):
    the form ``labctl theory --profile-file`` and protocols read."""
    knots, left, right = profile.knots, profile.left, profile.right
    s, p = [], []
    n = left.size
    for j in range(n):
        a = knots[j] + (0.5 * jump_width if j > 0 and left[j] != right[j - 1] else 0.0)
        b = knots[j + 1] - (0.5 * jump_width if j < n - 1 and left[j + 1] != right[j] else 0.0)
        if s and a <= s[-1]:
            a = s[-1]
            s.pop(); p.pop()
        s += [a, b]
        p += [left[j], right[j]]
    s_arr, p_arr = np.asarray(s), np.asarray(p)
    keep = np.concatenate([[True], np.diff(s_arr) > 0])
    return s_arr[keep], p_arr[keep]
