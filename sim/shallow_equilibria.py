"""Shallow equilibria at given (eps, alpha): every branch, its stability and its shape.

Branches (PHYSICS.md section 3), for kbar = alpha p with alpha > 0:

- regular solutions: the intersections of sqrt(eps)/alpha with g(f). On (-inf, F_0) there is
  exactly one (g rises monotonically from 0 to the first pole); between two consecutive
  excited poles g^2 is convex, so there are two, one (a fold) or none.
- spike solutions at an unexcited mode force f_j: the regular amplitudes at f_j plus
  c_j = +- sqrt(eps - alpha^2 g(f_j)^2) of theta_j, when that is real.
- alpha = 0: Euler's arches +- sqrt(eps) theta_j.

Stability in the shallow theory: the energy's second variation on the constraint
<theta^2/2> = eps is sum_i (f_i - f) dc_i^2 on the plane sum_i c_i dc_i = 0. Its number of
negative directions (the ``index``) is n_below - [dg^2/df < 0] for a regular solution
(n_below = number of modes with f_i < f; the bracket is the bordered-Hessian correction, since
sum c_i^2 / (f_i - f) = (alpha^2 / 2) dg^2/df), and n_below for a spike. Index 0 (stable)
happens only for f < f_0, for f_0 < f < f_1 while g still falls (the opposed state before its
threshold), and for the spike at f_0 of a profile without a mode-0 part.

Shapes are summed as theta = alpha theta0 + sum_i (c_i - alpha a_i) theta_i, with the exact
static solution theta0 (:meth:`sim.shallow_projection.Projection.static_theta`): the modal
remainder converges as N^-3 rather than N^-1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import brentq

from sim.shallow_projection import Projection
from sim.shallow_spectrum import _RTOL, _XTOL, Spectrum

REGULAR = "regular"
SPIKE = "spike"
EULER = "euler"
#: by default equilibria are enumerated for f below the force of this mode index
DEFAULT_MAX_MODE = 3


@dataclass(frozen=True)
class Equilibrium:
    """One shallow equilibrium of kbar = alpha p at end-shortening eps.

    f: compressive force; alpha: stimulation amplitude (1/L); eps: end-shortening.
    c: (n_modes,) mode amplitudes of theta = sum c_i theta_i (<theta^2/2> = sum c_i^2 (+ tail)).
    index: number of unstable directions in the shallow theory (0: stable).
    kind: "regular", "spike" or "euler" (alpha = 0).
    """

    f: float
    alpha: float
    eps: float
    c: np.ndarray
    index: int
    kind: str
    projection: Projection = field(repr=False, compare=False)

    @property
    def stable(self) -> bool:
        return self.index == 0

    @property
    def state(self) -> str:
        """"up" (mode-0 amplitude > 0, y_0 >= 0 is the up arch), "down", or "flat"."""
        c0 = float(self.c[0])
        return "up" if c0 > 0 else "down" if c0 < 0 else "flat"

    def _remainder(self) -> np.ndarray:
        proj = self.projection
        dc = self.c - self.alpha * proj.a
        if self.kind == REGULAR:
            # c_i - alpha a_i = f c_i / f_i exactly on the excited modes, without cancellation
            excited = self.c != 0.0
            dc[excited] = self.f * self.c[excited] / proj.modes.f[excited]
        return dc

    def theta(self, s) -> np.ndarray:
        """Tangent angle theta(s) (rad), shape of s."""
        s = np.asarray(s, dtype=float)
        out = self.alpha * self.projection.static_theta(s)
        return out + np.tensordot(self._remainder(), self.projection.modes.theta(s), axes=1)

    def kappa(self, s) -> np.ndarray:
        """Curvature theta'(s) in 1/L, shape of s (right-continuous at jumps of p)."""
        s = np.asarray(s, dtype=float)
        out = self.alpha * self.projection.static_kappa(s)
        return out + np.tensordot(self._remainder(), self.projection.modes.kappa(s), axes=1)

    def y(self, s) -> np.ndarray:
        """Height y(s) = integral of theta from -1/2 (in L), shape of s."""
        s = np.asarray(s, dtype=float)
        out = self.alpha * self.projection.static_y(s)
        return out + np.tensordot(self._remainder(), self.projection.modes.y(s), axes=1)

    @property
    def centre_height(self) -> float:
        """y(0) in L."""
        return float(self.y(0.0))

    @property
    def energy(self) -> float:
        """E = (1/2) int (theta' - kbar)^2 ds in B/L, including the non-deforming part of kbar.

        Modal part: f^2 sum c_i^2 / f_i (= sum f_i (c_i - alpha a_i)^2 on each branch).
        """
        modes = self.projection.modes
        modal = float(np.sum(modes.f * self._remainder() ** 2))
        return modal + 0.5 * self.alpha**2 * self.projection.perp_norm2


def _index(spec: Spectrum, f: float, slope: float | None, exclude: int | None = None) -> int:
    below = np.flatnonzero(spec.f_modes < f)
    n = int(below.size) - (1 if exclude is not None and exclude in below else 0)
    if slope is not None and slope < 0 and n > 0:
        n -= 1
    return n


def _point(spec: Spectrum, force: float, near: tuple[int, int]) -> tuple[int, float]:
    """(j, r) for a force between poles near[0] and near[1], relative to the nearer one."""
    lo, hi = near
    if hi >= spec.n_poles or abs(force - spec.poles[lo]) <= abs(force - spec.poles[hi]):
        return lo, float(force - spec.poles[lo])
    return hi, float(force - spec.poles[hi])


def _solve_monotone(spec: Spectrum, target: float, f_lo: float, f_hi: float, near: tuple[int, int]):
    """The f in [f_lo, f_hi] with 1/g(f) = target, 1/g monotone there; None if not bracketed."""
    def h(force: float) -> float:
        j, r = _point(spec, force, near)
        return spec.inv_g(j, r) - target

    h_lo, h_hi = h(f_lo), h(f_hi)
    if h_lo == 0.0:
        return _point(spec, f_lo, near)
    if h_hi == 0.0:
        return _point(spec, f_hi, near)
    if h_lo * h_hi > 0:
        return None
    # split at the interval midpoint so each solve is parametrised by the nearer pole
    lo_pole = float(spec.poles[near[0]])
    hi_pole = float(spec.poles[near[1]]) if near[1] < spec.n_poles else math.inf
    mid = 0.5 * (lo_pole + hi_pole)
    if f_lo < mid < f_hi:
        h_mid = h(mid)
        if h_mid == 0.0:
            return _point(spec, mid, near)
        if h_lo * h_mid < 0:
            f_hi, h_hi = mid, h_mid
        else:
            f_lo, h_lo = mid, h_mid
    j, _ = _point(spec, 0.5 * (f_lo + f_hi), near)
    pole = float(spec.poles[j])
    r_lo, r_hi = f_lo - pole, f_hi - pole
    r = brentq(lambda x: spec.inv_g(j, x) - target, r_lo, r_hi, xtol=_XTOL, rtol=_RTOL)
    return j, float(r)


def _regular(spec: Spectrum, eps: float, alpha: float, j: int, r: float, proj: Projection) -> Equilibrium:
    a_out, c = spec.amplitudes(j, r, eps)
    f = spec.force(j, r)
    return Equilibrium(f, alpha, eps, c, _index(spec, f, spec.slope_sign(j, r)), REGULAR, proj)


def equilibria(spec: Spectrum, eps: float, alpha: float, *, max_mode: int = DEFAULT_MAX_MODE) -> list[Equilibrium]:
    """All shallow equilibria with f < f_{max_mode} at (eps, alpha), sorted by f.

    eps > 0; alpha >= 0 (a negative alpha is the same as alpha > 0 with the profile negated).
    """
    if not (eps > 0 and math.isfinite(eps)):
        raise ValueError(f"eps must be positive, got {eps!r}")
    if not (alpha >= 0 and math.isfinite(alpha)):
        raise ValueError(f"alpha must be >= 0 (negate the profile instead), got {alpha!r}")
    proj = spec.projection
    f_modes = spec.f_modes
    top = min(int(max_mode), f_modes.size - 1)
    f_limit = float(f_modes[top])
    out: list[Equilibrium] = []
    if alpha == 0.0 or spec.n_poles == 0:
        for i in range(top):
            for sgn in (+1.0, -1.0):
                c = np.zeros(f_modes.size)
                c[i] = sgn * math.sqrt(eps)
                out.append(Equilibrium(float(f_modes[i]), 0.0, eps, c, i, EULER, proj))
        return out
    target = alpha / math.sqrt(eps)

    below = spec.below_first_pole(target)
    if below is not None and spec.force(*below) < f_limit:
        out.append(_regular(spec, eps, alpha, *below, proj))
    for k in range(spec.n_poles):
        f_k = float(spec.poles[k])
        if f_k >= f_limit:
            break
        upper_is_pole = k + 1 < spec.n_poles and float(spec.poles[k + 1]) <= f_limit
        f_hi = float(spec.poles[k + 1]) if upper_is_pole else f_limit
        near = (k, k + 1)
        if upper_is_pole:
            fold = spec.force(*spec.fold_between(k, f_hi))
        else:
            jl, rl = _point(spec, f_hi, near)
            fold = spec.force(*spec.fold_between(k, f_hi)) if spec.slope_sign(jl, rl) > 0 else None
        pieces = [(f_k, f_hi)] if fold is None else [(f_k, fold), (fold, f_hi)]
        found = set()
        for a, b in pieces:
            pt = _solve_monotone(spec, target, a, b, near)
            if pt is None:
                continue
            if pt[1] == 0.0:  # an excited pole is a solution only at alpha = 0
                continue
            key = round(spec.force(*pt), 12)
            if key in found or spec.force(*pt) >= f_limit:
                continue
            found.add(key)
            out.append(_regular(spec, eps, alpha, *pt, proj))

    for u in np.flatnonzero(~spec.excited):
        f_u = float(f_modes[u])
        if f_u >= f_limit:
            continue
        j, r = spec.locate(f_u)
        inv = spec.inv_g(j, r)
        rest = 1.0 - (target / inv) ** 2 if inv > 0 else -1.0
        if rest <= 0:
            continue
        c_reg = np.zeros(f_modes.size)
        c_reg[spec.index] = alpha * spec.a_poles * spec.poles / ((spec.poles - spec.poles[j]) - r)
        for sgn in (+1.0, -1.0):
            c = c_reg.copy()
            c[u] = sgn * math.sqrt(eps * rest)
            out.append(Equilibrium(f_u, alpha, eps, c, _index(spec, f_u, None, exclude=int(u)), SPIKE, proj))
    out.sort(key=lambda e: (e.f, -float(e.c[0])))
    return out


def equilibrium_at(spec: Spectrum, eps: float, f: float) -> Equilibrium:
    """The regular equilibrium at force f on the spectrum (alpha = sqrt(eps) / g(f)).

    Parametrised by f, as near the poles and folds alpha is not a good parameter. At an excited
    pole this is Euler's arch approached from f > F_j.
    """
    j, r = spec.locate(float(f))
    alpha, c = spec.amplitudes(j, r, eps)
    return Equilibrium(spec.force(j, r), alpha, eps, c, _index(spec, float(f), spec.slope_sign(j, r) if r else None),
                       REGULAR, spec.projection)
