"""The shallow theory evaluated for many profiles at once (PHYSICS.md section 3).

The design search and the maps ask the threshold and snap energy of thousands of profiles
that differ only in a few parameters. The shallow theory of one profile is a modal sum: the
profile enters only through its modal amplitudes a_i = <p kappa_i> / (2 f_i), its static
norm S0 = <theta0^2 / 2> (for the tail correction) and <p^2>. This module computes those for
a batch of B profiles as (B, M) arrays, and then the threshold and the snap energy of every
row with a fixed number of vectorised bisection steps. It is the same theory as
:class:`sim.shallow.ShallowModel` (same modes, tail correction and excitation test); the
design module re-analyses its optimum with :func:`sim.shallow.analyse`, and the tests compare
the two.

Profiles:

- binary (0/1 on lit intervals [a_m, b_m]): kappa_i = theta_i', so <p kappa_i> =
  sum_m theta_i(b_m) - theta_i(a_m), closed form in the edges. theta0 is piecewise quadratic,
  so S0 is exact with a 3-point Gauss rule per piece.
- sampled on a fixed midpoint grid (any shape, e.g. clipped mode sums): the inner products
  and S0 by the midpoint rule (error O(h^2), h the grid step).

Threshold: with W_i = a_i^2 f_i^2 (plus the lumped tail W_N = T f_N^2 at f_N),
g^2(f) = sum_i W_i / (f - f_i)^2 is convex on (f_0, f_1); the arch opposed by the
stimulation is lost at its minimum (a fold) or at f_1 when mode 1 is not excited and g still
falls there (a branch point); without a mode-0 part the transition is continuous at f_0.
alpha_c / sqrt(eps) = 1 / g. The derivative's root is bracketed in t = (f - f_0) / (f_1 - f_0)
in (0, 1), with f - f_0 and f - f_1 formed from t directly, so nothing cancels near the poles.
Energy released per alpha^2: E(f_c) - E(f_after), E(f) / alpha^2 = f^2 sum W_i / (f_i (f - f_i)^2),
f_after < f_0 the state with the same g (g rises monotonically from 0 to inf on (-inf, f_0)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from labctl.bc import BC
from labctl.modes import ANTISYMMETRIC, ModeTable, mode_table
from sim.shallow import DEFAULT_N_MODES
from sim.shallow_spectrum import EXCITATION_RTOL

#: mechanism codes of :class:`BatchResult`
FOLD, BRANCH_POINT, NO_SNAP, INVALID = 0, 1, 2, 3
MECHANISM_NAMES = ("fold", "branch-point", "none", "invalid")
#: bisection steps before Newton on the slope, Newton steps (quadratic from a bracket of
#: 2^-10), and Newton steps for the state after the snap (monotone, quadratic)
_BISECTIONS = 10
_NEWTON = 12
_AFTER_NEWTON = 14


@dataclass(frozen=True)
class ModalBatch:
    """B profiles projected on the first M modes of one BC.

    a: (B, M) modal amplitudes per unit alpha. static_norm2: (B,) S0 = <theta0^2/2> over all
    modes. norm2: (B,) <p^2>. valid: (B,) False where the profile is degenerate (ptp 0).
    """

    modes: ModeTable
    a: np.ndarray
    static_norm2: np.ndarray
    norm2: np.ndarray
    valid: np.ndarray

    def __len__(self) -> int:
        return int(self.a.shape[0])


@dataclass(frozen=True)
class BatchResult:
    """Threshold and snap energy of every profile of a batch (shapes (B,)).

    threshold: alpha_c / sqrt(eps) (inf for invalid rows). f: force at threshold.
    mechanism: FOLD, BRANCH_POINT, NO_SNAP (continuous) or INVALID. energy_per_alpha2: energy
    released by the snap / alpha^2 in B L (0 without a snap, NaN invalid). symmetric: no
    antisymmetric mode excited (clamped and pinned ends only). opposes_up: a_0 < 0.
    """

    threshold: np.ndarray
    f: np.ndarray
    mechanism: np.ndarray
    energy_per_alpha2: np.ndarray
    symmetric: np.ndarray
    opposes_up: np.ndarray


# -- projections ---------------------------------------------------------------------------


def binary_batch(starts: np.ndarray, ends: np.ndarray, bc: BC | str, n_modes: int = DEFAULT_N_MODES) -> ModalBatch:
    """Binary profiles p = 1 on [starts[b, m], ends[b, m]] (disjoint, within [-1/2, 1/2]), else 0.

    starts, ends: (B, N) arc lengths; empty intervals (ends <= starts) are allowed and ignored.
    A profile lit everywhere or nowhere has peak-to-peak 0 and is marked invalid.
    """
    bc = BC.parse(bc)
    a_s = np.asarray(starts, dtype=float)
    b_s = np.maximum(np.asarray(ends, dtype=float), a_s)
    modes = mode_table(bc, n_modes)
    B, N = a_s.shape
    # <p kappa_i> = sum_m theta_i(b_m) - theta_i(a_m); modes.theta: (M,) + shape
    inner = (modes.theta(b_s) - modes.theta(a_s)).sum(axis=2).T  # (B, M)
    a = inner / (2.0 * modes.f)
    lit = (b_s - a_s).sum(axis=1)
    valid = (lit > 1e-12) & (lit < 1.0 - 1e-12)
    static = _binary_static_norm2(a_s, b_s, bc)
    return ModalBatch(modes, a, static, lit, valid)


def _binary_static_norm2(a_s: np.ndarray, b_s: np.ndarray, bc: BC) -> np.ndarray:
    """S0 = (1/2) int theta0^2 for binary profiles (exact: theta0 is piecewise quadratic)."""
    B, N = a_s.shape
    knots = np.sort(np.concatenate([np.full((B, 1), -0.5), a_s, b_s, np.full((B, 1), 0.5)], axis=1), axis=1)
    xi, wi = np.polynomial.legendre.leggauss(3)
    lo, hi = knots[:, :-1, None], knots[:, 1:, None]
    half = 0.5 * (hi - lo)
    s = (0.5 * (lo + hi) + half * xi).reshape(B, -1)  # (B, P*3)
    w = (half * wi).reshape(B, -1)
    m0 = np.clip(s[:, :, None] - a_s[:, None, :], 0.0, (b_s - a_s)[:, None, :]).sum(axis=2)
    mean_p = (b_s - a_s).sum(axis=1)
    mean_sp = 0.5 * (b_s**2 - a_s**2).sum(axis=1)
    theta0 = _static_theta(s, m0, mean_p, mean_sp, bc)
    return 0.5 * np.sum(theta0 * theta0 * w, axis=1)


def _static_theta(s, m0, mean_p, mean_sp, bc: BC):
    """theta0(s) from M0(s) = int_{-1/2}^s p and the profile's moments <p>, <s p> ((B,) each)."""
    u = s + 0.5
    if bc is BC.CLAMPED:
        c0, c1 = mean_p[:, None], 12.0 * mean_sp[:, None]
        return m0 - c0 * u - 0.5 * c1 * (s * s - 0.25)
    if bc is BC.MIXED:
        c = 3.0 * (0.5 * mean_p - mean_sp)[:, None]
        return m0 - c * (u - 0.5 * u * u)
    # pinned: theta0 = M0 - <M0>, <M0> = int (1/2 - t) p dt
    return m0 - (0.5 * mean_p - mean_sp)[:, None]


def sampled_batch(p: np.ndarray, bc: BC | str, n_modes: int = DEFAULT_N_MODES) -> ModalBatch:
    """Profiles sampled at the midpoints of n equal cells of [-1/2, 1/2]: p (B, n), each row
    normalised to peak-to-peak 1 here (rows of ptp 0 are invalid). Midpoint rule throughout."""
    bc = BC.parse(bc)
    p = np.asarray(p, dtype=float)
    B, n = p.shape
    h = 1.0 / n
    s = -0.5 + h * (np.arange(n) + 0.5)
    ptp = np.ptp(p, axis=1)
    valid = ptp > 1e-12
    p = (p - p.min(axis=1, keepdims=True)) / np.where(valid, ptp, 1.0)[:, None]
    modes = mode_table(bc, n_modes)
    kappa = modes.kappa(s)  # (M, n)
    a = (p @ kappa.T) * h / (2.0 * modes.f)
    m0 = (np.cumsum(p, axis=1) - 0.5 * p) * h  # int_{-1/2}^{s_k} p, midpoint cells
    mean_p = p.sum(axis=1) * h
    mean_sp = (p @ s) * h
    theta0 = _static_theta(s[None, :], m0, mean_p, mean_sp, bc)
    static = 0.5 * np.sum(theta0 * theta0, axis=1) * h
    return ModalBatch(modes, a, static, np.sum(p * p, axis=1) * h, valid)


# -- threshold and energy ------------------------------------------------------------------


def evaluate(batch: ModalBatch, *, tail_correction: bool = True) -> BatchResult:
    """Threshold and snap energy of every row of ``batch`` (see the module docstring)."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return _evaluate(batch, tail_correction)


def _evaluate(batch: ModalBatch, tail_correction: bool) -> BatchResult:
    modes = batch.modes
    a = batch.a
    B, M = a.shape
    f = modes.f
    excited = 2.0 * f * a * a > (EXCITATION_RTOL**2) * batch.norm2[:, None]
    w = np.where(excited, (a * f) ** 2, 0.0)
    tail_f = float(mode_table(modes.bc, M + 1).f[-1])
    if tail_correction:
        tail = np.maximum(batch.static_norm2 - np.sum(np.where(excited, a * a, 0.0), axis=1), 0.0)
    else:
        tail = np.zeros(B)
    W = np.concatenate([w, (tail * tail_f**2)[:, None]], axis=1)  # (B, M + 1)
    F = np.concatenate([f, [tail_f]])
    f0, f1 = float(f[0]), float(f[1])
    span = f1 - f0
    # f - F_i at f = f0 + t span, formed without cancellation for i = 0, 1
    base = f0 - F
    base[0], base[1] = 0.0, -span

    def gaps(t):  # t (B,) -> (B, M+1), with unexcited entries at a harmless 1
        d = base[None, :] + t[:, None] * span
        d[:, 0] = t * span
        d[:, 1] = (t - 1.0) * span
        return np.where(W > 0.0, d, 1.0)

    def slope(t):  # dg^2/df / 2 = -sum W / d^3, and its derivative 3 sum W / d^4
        d = gaps(t)
        q = W / (d * d * d)
        return -np.sum(q, axis=1), 3.0 * np.sum(q / d, axis=1)

    has0 = W[:, 0] > 0.0
    lo = np.zeros(B)
    hi = np.ones(B)
    branch = (~excited[:, 1]) & has0
    if np.any(branch):
        branch &= slope(np.ones(B))[0] < 0.0
    # bisection to a bracket of 2^-_BISECTIONS, then Newton kept inside the bracket (the slope
    # rises monotonically: g^2 is convex between the poles)
    for _ in range(_BISECTIONS):
        mid = 0.5 * (lo + hi)
        up = slope(mid)[0] > 0.0
        hi = np.where(up, mid, hi)
        lo = np.where(up, lo, mid)
    t = 0.5 * (lo + hi)
    for _ in range(_NEWTON):
        sl, curv = slope(t)
        up = sl > 0.0
        hi = np.where(up, t, hi)
        lo = np.where(up, lo, t)
        step = t - sl / (curv * span)
        t = np.where((step > lo) & (step < hi), step, 0.5 * (lo + hi))
    t = np.where(branch, 1.0, t)
    t = np.where(has0, t, 0.0)  # no mode-0 part: continuous at f_0
    d = gaps(t)
    g2 = np.sum(W / (d * d), axis=1)
    threshold = 1.0 / np.sqrt(g2)
    f_c = f0 + t * span
    e_c = f_c**2 * np.sum(W / F / (d * d), axis=1)

    # the state after the snap: f < f_0 with the same g^2; f - F_i = -(u + F_i - f_0), u > 0
    w0 = np.where(has0, W[:, 0], 1.0)
    # g^2(u) - g^2_c is decreasing and convex in u: Newton from the left (g^2 > g^2_c there,
    # since g^2 >= W_0 / u^2) rises monotonically onto the root
    u = 0.5 * np.sqrt(w0 / g2)
    shift = F - f0
    for _ in range(_AFTER_NEWTON):
        dd = u[:, None] + shift[None, :]
        q = W / (dd * dd)
        u = u + (np.sum(q, axis=1) - g2) / (2.0 * np.sum(q / dd, axis=1))
    dd = u[:, None] + shift[None, :]
    f_after = f0 - u
    e_after = f_after**2 * np.sum(W / F / (dd * dd), axis=1)

    mechanism = np.where(~has0, NO_SNAP, np.where(branch, BRANCH_POINT, FOLD))
    energy = np.where(has0, e_c - e_after, 0.0)
    valid = batch.valid & (np.sum(W, axis=1) > 0.0)
    mechanism = np.where(valid, mechanism, INVALID)
    threshold = np.where(valid, threshold, np.inf)
    energy = np.where(valid, energy, np.nan)
    anti = np.array([fam == ANTISYMMETRIC for fam in modes.family])
    symmetric = (modes.bc is not BC.MIXED) & ~np.any(excited[:, anti], axis=1)
    return BatchResult(threshold, f_c, mechanism, energy, symmetric, a[:, 0] < 0.0)
