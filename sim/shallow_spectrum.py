"""The compression spectrum g(f) of a projected profile, and the threshold on it.

For kbar = alpha p the shallow equilibria at force f have mode amplitudes
c_i = alpha a_i f_i / (f_i - f), so ``sqrt(eps) / alpha = g(f)`` with

    g(f)^2 = sum_i a_i^2 f_i^2 / (f - f_i)^2  (+ T, see below)

(PHYSICS.md section 3). g has a pole at every excited f_i and is finite at an unexcited one
(a "spike": there any amount of theta_i may be added).

Numerics (PHYSICS.md section 6): a point of the spectrum is held as (j, r), f = F_j + r, F_j
the nearest excited pole. Every quantity is evaluated from the ratios r / (f_i - f), which
are bounded (the ratio for i = j is exactly -1), and the differences F_i - F_j are formed
once, so nothing blows up or cancels at f -> F_j and alpha -> 0 keeps full relative precision
in r. Root finding is bracketed (brentq) in r relative to the nearer pole.

Tail correction: the modes beyond the truncation carry, in the static solution, the exactly
known weight T = S0 - sum_{i<N} a_i^2 (S0 = <theta0^2/2> from the static solution). They are
lumped into one pseudo-mode at the first omitted force f_N, adding T f_N^2 / (f_N - f)^2 to
g^2: the static weight T for |f| << f_N, and no spurious floor as f -> -inf. The remaining
truncation error in g^2 falls as N^-5 instead of N^-3 for profiles with jumps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from labctl.modes import mode_table
from labctl.modes import ANTISYMMETRIC
from sim.shallow_projection import Projection
from sim.theory_result import Transition, snap_transition

#: a mode counts as not excited when sqrt(2 f_i) |a_i| <= EXCITATION_RTOL * sqrt(<p^2>), i.e.
#: it carries less than EXCITATION_RTOL^2 of the profile's mean square
EXCITATION_RTOL = 1e-9

#: root tolerances in the offset r from a pole: relative to |r| (brentq stops at
#: xtol + rtol |r|), so tiny offsets (alpha -> 0, folds next to a pole) keep full precision
_XTOL = 1e-300
_RTOL = 1e-15

FOLD = "fold"  # first minimum of g after f_0: snap through the growing mode (symmetric snap for a symmetric profile)
BRANCH_POINT = "branch-point"  # unexcited mode 1: snap through mode 1 at f_1
FLATTENING = "flattening"  # no mode-0 part: the mode-0 amplitude falls continuously to 0


class Spectrum:
    """g(f), its slope and the modal energy for one :class:`Projection`.

    tail_correction: add the lumped tail (module docstring) to g^2.
    excitation_rtol: the relative size below which a modal amplitude counts as zero.
    Attributes: ``excited`` (n,) bool; ``poles`` (m,) forces of the excited modes; ``tail`` T
    and ``tail_force`` f_N of the lumped tail.
    """

    def __init__(self, projection: Projection, *, tail_correction: bool = True,
                 excitation_rtol: float = EXCITATION_RTOL):
        self.projection = projection
        a = np.asarray(projection.a, dtype=float)
        f = np.asarray(projection.modes.f, dtype=float)
        # share of <p^2> carried by mode i is 2 f_i a_i^2: a mode is excited if that share
        # exceeds excitation_rtol^2 (a measure independent of the other modes)
        share = 2.0 * f * a * a
        self.excited = share > (excitation_rtol**2) * projection.norm2
        self.index = np.flatnonzero(self.excited)  # mode index of each pole
        self.poles = f[self.index]
        self.a_poles = a[self.index]
        self.weights = (self.a_poles * self.poles) ** 2  # a_i^2 f_i^2
        self.tail = max(projection.static_norm2 - float(np.sum(self.a_poles**2)), 0.0) if tail_correction else 0.0
        self.tail_force = float(mode_table(projection.bc, f.size + 1).f[-1])
        self.f_modes = f

    # -- points ------------------------------------------------------------------------------
    @property
    def n_poles(self) -> int:
        return int(self.poles.size)

    def locate(self, f: float) -> tuple[int, float]:
        """(j, r) with f = poles[j] + r, poles[j] the nearest excited pole."""
        if self.n_poles == 0:
            raise ValueError("the profile excites no mode")
        j = int(np.argmin(np.abs(self.poles - f)))
        return j, float(f - self.poles[j])

    def force(self, j: int, r: float) -> float:
        return float(self.poles[j] + r)

    def ratios(self, j: int, r: float) -> np.ndarray:
        """r / (f_i - f) for every excited mode (exactly -1 for i = j), shape (m,)."""
        df = (self.poles - self.poles[j]) - r
        with np.errstate(divide="ignore", invalid="ignore"):
            out = r / df
        out[j] = -1.0
        return out

    def _tail_ratio(self, j: int, r: float) -> float:
        """r / (f_N - f) for the lumped tail."""
        return r / ((self.tail_force - float(self.poles[j])) - r)

    def tail_g2(self, j: int, r: float) -> float:
        """The lumped tail's share of g^2 (per alpha^2): T f_N^2 / (f_N - f)^2."""
        return self.tail * (self.tail_force / ((self.tail_force - float(self.poles[j])) - r)) ** 2

    # -- spectrum ------------------------------------------------------------------------------
    def scaled_g2(self, j: int, r: float) -> float:
        """r^2 g(f)^2, finite everywhere (= a_j^2 f_j^2 at the pole)."""
        q = self.ratios(j, r)
        qt = self._tail_ratio(j, r)
        return float(np.dot(self.weights, q * q)) + self.tail * (self.tail_force * qt) ** 2

    def inv_g(self, j: int, r: float) -> float:
        """1 / g = alpha / sqrt(eps) at f = poles[j] + r; 0 at an excited pole."""
        if r == 0.0:
            return 0.0
        return abs(r) / math.sqrt(self.scaled_g2(j, r))

    def slope_sign(self, j: int, r: float) -> float:
        """A number with the sign of dg^2/df at f = poles[j] + r (r != 0), finite at the poles.

        dg^2/df = 2 sum w_i / (f_i - f)^3 = (2 / r^3) sum w_i (r / (f_i - f))^3 (tail included).
        """
        q = self.ratios(j, r)
        qt = self._tail_ratio(j, r)
        d = float(np.dot(self.weights, q * q * q)) + self.tail * self.tail_force**2 * qt**3
        return d if r > 0 else -d

    def g(self, f) -> np.ndarray:
        """g(f) for an array of forces (inf at an excited pole), shape of f."""
        f = np.asarray(f, dtype=float)
        out = np.empty(f.shape)
        for idx, fv in np.ndenumerate(f):
            j, r = self.locate(float(fv))
            v = self.inv_g(j, r)
            out[idx] = math.inf if v == 0.0 else 1.0 / v
        return out

    def amplitudes(self, j: int, r: float, eps: float, *, sign: float = 1.0) -> tuple[float, np.ndarray]:
        """(alpha, c): the amplitude alpha = sqrt(eps) / g and mode amplitudes c_i of theta at f.

        c has shape (n_modes,) (zero on unexcited modes); sum c_i^2 + alpha^2 tail_g2 = eps. At an
        excited pole (r == 0) alpha = 0 and c_j = -sign(a_j) * sign * sqrt(eps): ``sign`` picks
        the side of the pole (+1: the limit from f > F_j, the branch that opposes a_j).
        """
        q = self.ratios(j, r)
        norm = math.sqrt(self.scaled_g2(j, r))
        alpha = abs(r) * math.sqrt(eps) / norm
        side = math.copysign(1.0, r) if r != 0.0 else math.copysign(1.0, sign)
        c = np.zeros(self.f_modes.size)
        c[self.index] = math.sqrt(eps) * side * self.a_poles * self.poles * q / norm
        return alpha, c

    # -- energy ------------------------------------------------------------------------------
    def energy_per_eps(self, j: int, r: float) -> float:
        """E_modal / eps at f: f^2 sum c_i^2 / f_i over sum c_i^2 (finite at the poles)."""
        return self._scaled_energy(j, r) / self.scaled_g2(j, r)

    def _scaled_energy(self, j: int, r: float) -> float:
        """r^2 E_modal / alpha^2 = f^2 (sum w_i / f_i q_i^2 + T f_N q_N^2)."""
        f = self.force(j, r)
        q2 = self.ratios(j, r) ** 2
        qt = self._tail_ratio(j, r)
        return f * f * (float(np.dot(self.weights / self.poles, q2)) + self.tail * self.tail_force * qt * qt)

    def energy_per_alpha2(self, j: int, r: float) -> float:
        """E_modal / alpha^2 = sum a_i^2 f_i f^2 / (f - f_i)^2 (inf at an excited pole).

        The non-deforming part adds <p_perp^2>/2, the same on every branch.
        """
        if r == 0.0:
            return math.inf
        return self._scaled_energy(j, r) / (r * r)

    # -- roots ---------------------------------------------------------------------------------
    def fold_between(self, j: int, hi_force: float) -> tuple[int, float]:
        """The minimum of g on (poles[j], hi_force), given dg^2/df >= 0 at hi_force.

        hi_force is the next excited pole (poles[j + 1]) or a force where g already rises.
        Returns the point as (pole, r) relative to the nearer pole.
        """
        lo = float(self.poles[j])
        mid = 0.5 * (lo + hi_force)
        if self.slope_sign(j, mid - lo) > 0:
            r = brentq(lambda x: self.slope_sign(j, x) if x > 0 else -1.0, 0.0, mid - lo, xtol=_XTOL, rtol=_RTOL)
            return j, float(r)
        if j + 1 < self.n_poles and hi_force == float(self.poles[j + 1]):
            jj = j + 1
            # relative to the upper pole: slope sign = -D(jj, r) for r < 0; D(jj, 0) = -w < 0
            fn = lambda x: -self.slope_sign(jj, x) if x < 0 else -float(self.weights[jj])  # noqa: E731
            r = brentq(fn, mid - hi_force, 0.0, xtol=_XTOL, rtol=_RTOL)
            return jj, float(r)
        r = brentq(lambda x: self.slope_sign(j, x), mid - lo, hi_force - lo, xtol=_XTOL, rtol=_RTOL)
        return j, float(r)

    def below_first_pole(self, target_inv_g: float) -> tuple[int, float] | None:
        """The point f < poles[0] with 1/g = target (unique: g increases there), or None."""
        if self.n_poles == 0 or target_inv_g <= 0.0:
            return None
        # alpha^2 g^2 = 1 at alpha = target, in r = poles[0] - f > 0: every term falls
        p0 = float(self.poles[0])
        A = np.append(self.weights, self.tail * self.tail_force ** 2) * target_inv_g ** 2
        d = np.append(self.poles - p0, self.tail_force - p0)
        r = left_root(A, d, None, 1.0, None, 0.5 * math.sqrt(float(A[0])), math.inf)
        return None if r is None else (0, -float(r))


def left_root(A: np.ndarray, d: np.ndarray, sgn: np.ndarray | None, eps: float, guess: float | None, r_safe: float,
              r_limit: float) -> float | None:
    """The smallest root r > 0 of G(r) = sum_i A_i / (d_i + sgn_i r)^2 - eps below r_limit.

    This is the spectrum's equation alpha^2 g(f)^2 = eps written in the offset r from a pole F
    (A_i = (alpha a_i f_i)^2, the lumped tail one more term; d_i = |f_i - F|, sgn_i = +1 for
    f = F - r below the poles, -1 for the poles below f = F + r), solved by a Newton climb that
    can be warm-started: :meth:`Spectrum.below_first_pole` and the simulated world's shallow
    branch (:mod:`sim.shallow_branch`, every step from the previous state's r) use it.

    G is convex and, left of its minimum, decreasing on the interval (every term is a convex
    function of r there), so Newton started where G > 0 and G' < 0 climbs monotonically onto
    the left root and never overshoots it; reaching G' >= 0 with G still > 0 means there is
    no root (the minimum of G is above zero: a fold was passed), crossing r_limit that the root
    lies beyond it. r_safe must have G(r_safe) > 0 (A_0 / r_safe^2 >= 4 eps, sgn_0 = +1, d_0 = 0
    does); ``guess`` (the previous state's r) is used instead when G > 0, G' < 0 there, and
    when G <= 0, G' < 0 there (the root moved left) the tangent's zero from it is (convexity
    puts it at or left of the root).
    Returns None when there is no root below r_limit. Linear convergence at an exact fold is
    accepted after 200 iterations. sgn None: every sgn_i = +1.
    """
    # With sgn_i = +-1, d_i + sgn_i r = sgn_i (sgn_i d_i + r): q = 1 / (sd + r) is sgn_i / (d_i + sgn_i r),
    # so G = sum A q^2 and G' = -2 sum sgn_i A_i / (d_i + sgn_i r)^3 = -2 sum A q^3.
    sd = d if sgn is None else d * sgn

    def g_dg(r: float) -> tuple[float, float]:
        q = 1.0 / (sd + r)
        t = A * q
        t *= q
        return float(t.sum()) - eps, -2.0 * float(t @ q)

    r = None
    if guess is not None and 0.0 < guess < r_limit:
        g, dg = g_dg(guess)
        if g > 0.0 and dg < 0.0:
            r = guess
        elif dg < 0.0:
            # G <= 0 right of the root, still left of G's minimum: by convexity the tangent
            # lies below G, so one Newton step lands at or left of the root (G >= 0 there)
            # and the monotone climb starts from it.
            r_left = guess - g / dg
            if 0.0 < r_left < guess:
                g, dg = g_dg(r_left)
                if dg < 0.0:
                    if g <= 0.0:
                        return r_left  # G >= 0 there in exact arithmetic: the root to round-off
                    r = r_left
    if r is None:
        r = r_safe
        if not r < r_limit:
            return None
        g, dg = g_dg(r)
    for _ in range(200):
        if g <= 0.0:
            return r
        if dg >= 0.0:
            return None
        step = -g / dg
        r_new = r + step
        if not r_new < r_limit:
            return None
        if step <= 1e-15 * r_new:
            return r_new
        r = r_new
        g, dg = g_dg(r)
    return r


@dataclass(frozen=True)
class ThresholdPoint:
    """Where the arch, stimulated against its state, loses it (per unit sqrt(eps)).

    f: force at threshold; alpha_per_sqrt_eps: alpha_c / sqrt(eps) = 1 / g(f).
    transition, mechanism: the character (fold -> symmetric snap, branch point -> asymmetric
        snap, flattening -> continuous).
    pole, offset: f = spectrum.poles[pole] + offset (the precise location).
    opposes: the state the stimulation alpha > 0 opposes, "up" (mode 0 amplitude > 0) or
        "down"; None for a continuous transition (both states are equivalent).
    """

    f: float
    alpha_per_sqrt_eps: float
    transition: Transition
    mechanism: str
    pole: int
    offset: float
    opposes: str | None


def find_threshold(spec: Spectrum) -> ThresholdPoint | None:
    """The threshold along the opposing branch (PHYSICS.md section 3), or None if p bends nothing.

    The base state is mode 0 at f_0. Without a mode-0 part the transition is continuous at
    f_0. Otherwise the branch leaves f_0 upwards and the arch is lost at the first of: the
    minimum of g in (f_0, f_1) (a fold), or f_1 itself when mode 1 is not excited and g still
    falls there (a branch point). Beyond f_1 every shallow equilibrium has at least one unstable
    direction, so no later event can come first.
    """
    if spec.n_poles == 0:
        return None
    f = spec.f_modes
    if not spec.excited[0]:
        j, r = spec.locate(float(f[0]))
        return ThresholdPoint(float(f[0]), spec.inv_g(j, r), Transition.CONTINUOUS, FLATTENING, j, r, None)
    opposes = "up" if spec.a_poles[0] < 0 else "down"
    fold = snap_transition(FOLD, is_symmetric(spec))
    if f.size < 2:
        raise ValueError("the threshold needs at least two modes (f_0 and f_1)")
    f1 = float(f[1])
    if spec.excited[1]:
        j, r = spec.fold_between(0, f1)
        return ThresholdPoint(spec.force(j, r), spec.inv_g(j, r), fold, FOLD, j, r, opposes)
    j1, r1 = spec.locate(f1)
    if spec.slope_sign(j1, r1) < 0:
        return ThresholdPoint(f1, spec.inv_g(j1, r1), Transition.ASYMMETRIC_SNAP, BRANCH_POINT, j1, r1, opposes)
    j, r = spec.fold_between(0, f1)
    return ThresholdPoint(spec.force(j, r), spec.inv_g(j, r), fold, FOLD, j, r, opposes)


def is_symmetric(spec: Spectrum) -> bool:
    """Whether the profile is mirror-symmetric as the arch feels it: clamped or pinned ends and
    no antisymmetric mode excited (mixed ends have no mirror symmetry)."""
    family = spec.projection.modes.family
    anti = np.array([fam == ANTISYMMETRIC for fam in family])
    return bool(anti.any() and not np.any(spec.excited & anti))
