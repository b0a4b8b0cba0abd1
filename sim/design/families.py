"""Design spaces of stimulation profiles: each maps a point x of the unit cube [0, 1]^dim to
profiles, as a batch for the search (:mod:`sim.design.batch`) and as one exact
:class:`labctl.profiles.Profile` for the final analysis.

Profiles are p(s) in [0, 1] with peak-to-peak 1 (kbar = alpha p, PHYSICS.md section 3). The
rig's constraints (:class:`Constraints`) are built into the maps, so every x is realisable:

- ``keepout`` K: p = 0 within K of each clamp (|s| > 1/2 - K);
- ``min_width`` W: every lit segment and every dark gap between two lit segments is at
  least W long (binary, offset-rect);
- ``robust_offset`` D: the pattern may land shifted by any d in [-D, D]; the search scores
  the worst of ``ROBUST_SHIFTS`` shifts spread over that range (the lit region stays inside
  the keep-out, as the rig never lights it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from labctl import profiles as P
from labctl.bc import BC
from labctl.modes import curvature_profile
from sim.design.batch import ModalBatch, binary_batch, sampled_batch

#: shifts scored for robustness: d = D * linspace(-1, 1, ROBUST_SHIFTS)
ROBUST_SHIFTS = 5
#: lit pieces and dark gaps shorter than this (in L) are dropped / merged in the reported profile
SEGMENT_TOL = 1e-9
#: midpoint cells of the ``modes`` family's sampled profiles (error O(1/n^2) in a_i)
MODES_GRID = 2000


@dataclass(frozen=True)
class Constraints:
    """What the rig imposes (lengths in L): see the module docstring."""

    min_width: float = 0.0
    keepout: float = 0.0
    robust_offset: float = 0.0

    def __post_init__(self) -> None:
        for name in ("min_width", "keepout", "robust_offset"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v < 1.0):
                raise ValueError(f"{name} must be in [0, 1), got {v!r}")
        if self.keepout >= 0.5 or 1.0 - 2.0 * self.keepout <= self.min_width:
            raise ValueError(f"keep-out {self.keepout:g} at each clamp leaves "
                             f"{max(1.0 - 2.0 * self.keepout, 0.0):g} of the strip, nothing to light with a "
                             f"minimum width {self.min_width:g}")
        if self.robust_offset >= 0.5:
            raise ValueError(f"robust offset must be below 0.5, got {self.robust_offset:g}")

    @property
    def lo(self) -> float:
        return -0.5 + self.keepout

    @property
    def hi(self) -> float:
        return 0.5 - self.keepout

    @property
    def shifts(self) -> np.ndarray:
        if self.robust_offset == 0.0:
            return np.zeros(1)
        return self.robust_offset * np.linspace(-1.0, 1.0, ROBUST_SHIFTS)


class BinaryFamily:
    """p = 1 on n lit segments, 0 elsewhere; the 2n edges are the unknowns.

    x in [0, 1]^(2n) -> sorted v = R sort(x), edge_j = lo + v_j + j W (j = 0 .. 2n-1), with
    R = (hi - lo) - (2n - 1) W: consecutive edges are at least W apart and all lie in
    [lo, hi]. Segments may touch the keep-out boundary (or the clamp when K = 0).
    """

    name = "binary"

    def __init__(self, n_segments: int, constraints: Constraints, bc: BC | str, n_modes: int):
        self.n = int(n_segments)
        self.c = constraints
        self.bc = BC.parse(bc)
        self.n_modes = n_modes
        self.dim = 2 * self.n
        self.free = (constraints.hi - constraints.lo) - (2 * self.n - 1) * constraints.min_width
        if self.free <= 0.0:
            raise ValueError(f"{self.n} segments and their gaps of at least {constraints.min_width:g} do not fit "
                             f"in the {constraints.hi - constraints.lo:g} of strip outside the keep-out")

    def edges(self, x: np.ndarray) -> np.ndarray:
        """(B, 2n) sorted edges for x (B, 2n)."""
        x = np.sort(np.clip(x, 0.0, 1.0), axis=1)
        return self.c.lo + self.free * x + self.c.min_width * np.arange(self.dim)

    def canonical(self, x: np.ndarray) -> np.ndarray:
        return np.sort(x, axis=-1)

    def batch(self, x: np.ndarray, shift: float = 0.0) -> ModalBatch:
        e = np.clip(self.edges(x) + shift, self.c.lo, self.c.hi)
        return binary_batch(e[:, 0::2], e[:, 1::2], self.bc, self.n_modes)

    def segments(self, x: np.ndarray) -> list[list[float]]:
        """Lit segments [[a, b], ...]: pieces shorter than SEGMENT_TOL dropped, touching ones merged."""
        e = self.edges(np.asarray(x, dtype=float)[None, :])[0]
        out: list[list[float]] = []
        for a, b in zip(e[0::2], e[1::2]):
            if b - a <= SEGMENT_TOL:
                continue
            if out and a - out[-1][1] <= SEGMENT_TOL:
                out[-1][1] = float(b)
            else:
                out.append([float(a), float(b)])
        return out

    def profile(self, x: np.ndarray, name: str = "designed") -> P.PiecewiseLinearProfile:
        return segments_profile(self.segments(x), name)

    def describe(self, x: np.ndarray) -> dict:
        return {"segments": self.segments(x)}


class OffsetRectFamily:
    """One top-hat of width gamma centred at l (the paper's Fig. 3 design space), clipped to
    the strip outside the keep-out. x = (u_gamma, u_l): gamma = W + (1 - W) u_gamma,
    l = -1/2 + u_l. A top-hat whose clipped width falls below W is infeasible (invalid)."""

    name = "offset-rect"
    dim = 2

    def __init__(self, constraints: Constraints, bc: BC | str, n_modes: int):
        self.c = constraints
        self.bc = BC.parse(bc)
        self.n_modes = n_modes

    def params(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = np.clip(np.atleast_2d(x), 0.0, 1.0)
        return self.c.min_width + (1.0 - self.c.min_width) * x[:, 0], -0.5 + x[:, 1]

    def canonical(self, x: np.ndarray) -> np.ndarray:
        return x

    def batch(self, x: np.ndarray, shift: float = 0.0) -> ModalBatch:
        gamma, l = self.params(x)
        a = np.clip(l - 0.5 * gamma + shift, self.c.lo, self.c.hi)
        b = np.clip(l + 0.5 * gamma + shift, self.c.lo, self.c.hi)
        batch = binary_batch(a[:, None], b[:, None], self.bc, self.n_modes)
        ok = batch.valid & (b - a >= max(self.c.min_width, 1e-12) * (1 - 1e-12))
        return ModalBatch(batch.modes, batch.a, batch.static_norm2, batch.norm2, ok)

    def segments(self, x: np.ndarray) -> list[list[float]]:
        gamma, l = self.params(x)
        a = float(np.clip(l[0] - 0.5 * gamma[0], self.c.lo, self.c.hi))
        b = float(np.clip(l[0] + 0.5 * gamma[0], self.c.lo, self.c.hi))
        return [[a, b]]

    def profile(self, x: np.ndarray, name: str = "designed") -> P.PiecewiseLinearProfile:
        return segments_profile(self.segments(x), name)

    def describe(self, x: np.ndarray) -> dict:
        gamma, l = self.params(x)
        return {"gamma": float(gamma[0]), "l": float(l[0]), "segments": self.segments(x)}


class ModesFamily:
    """p = clip(c + sum_j c_j kappa_j / ptp(kappa_j), 0, 1), zero in the keep-out, then
    normalised to peak-to-peak 1: the first m buckling curvatures of the BC and an offset.
    x in [0, 1]^(m + 1) -> (c, c_0 .. c_{m-1}) = 2 x - 1. Sampled at MODES_GRID midpoints."""

    name = "modes"

    def __init__(self, n_curvatures: int, constraints: Constraints, bc: BC | str, n_modes: int):
        self.m = int(n_curvatures)
        self.c = constraints
        self.bc = BC.parse(bc)
        self.n_modes = n_modes
        self.dim = self.m + 1
        self.curvatures = [curvature_profile(self.bc, j, +1) for j in range(self.m)]
        self.s = -0.5 + (np.arange(MODES_GRID) + 0.5) / MODES_GRID

    def _q(self, x: np.ndarray, s: np.ndarray) -> np.ndarray:
        coef = 2.0 * np.clip(np.atleast_2d(x), 0.0, 1.0) - 1.0
        basis = np.stack([k(s) for k in self.curvatures])  # (m, n)
        return coef[:, :1] + coef[:, 1:] @ basis

    def _p(self, x: np.ndarray, s: np.ndarray, shift: float = 0.0) -> np.ndarray:
        p = np.clip(self._q(x, s - shift), 0.0, 1.0)
        return np.where((s >= self.c.lo) & (s <= self.c.hi), p, 0.0)

    def canonical(self, x: np.ndarray) -> np.ndarray:
        return x

    def batch(self, x: np.ndarray, shift: float = 0.0) -> ModalBatch:
        return sampled_batch(self._p(x, self.s, shift), self.bc, self.n_modes)

    def profile(self, x: np.ndarray, name: str = "designed") -> P.PiecewiseLinearProfile:
        s = np.linspace(-0.5, 0.5, 4001)
        return P.from_samples(s, self._p(x, s)[0], name=name)

    def describe(self, x: np.ndarray) -> dict:
        coef = 2.0 * np.clip(np.asarray(x, dtype=float), 0.0, 1.0) - 1.0
        return {"offset": float(coef[0]), "mode_coefficients": [float(v) for v in coef[1:]]}


def segments_profile(segments, name: str = "designed") -> P.PiecewiseLinearProfile:
    """The binary profile lit on ``segments`` [[a, b], ...] (disjoint, sorted, in [-1/2, 1/2])."""
    terms = []
    for a, b in segments:
        terms += [(a, 1.0), (b, -1.0)]
    return P.from_heavisides(terms, name=name)


FAMILIES = ("binary", "offset-rect", "modes")


def make_family(name: str, bc: BC | str, constraints: Constraints, *, segments: int, n_modes: int):
    """The family called ``name`` (one of FAMILIES); ``segments`` is the number of lit segments
    (binary) or of mode curvatures (modes)."""
    if name == "binary":
        return BinaryFamily(segments, constraints, bc, n_modes)
    if name == "offset-rect":
        return OffsetRectFamily(constraints, bc, n_modes)
    if name == "modes":
        return ModesFamily(segments, constraints, bc, n_modes)
    raise ValueError(f"unknown family {name!r}; expected one of {', '.join(FAMILIES)}")
