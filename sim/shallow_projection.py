"""Projection of a stimulation profile onto the buckling-mode curvatures (PHYSICS.md section 3).

For kbar = alpha p(s) the shallow arch feels p only through its modal components

    p = sum_i a_i kappa_i + p_perp,   a_i = <p kappa_i> / (2 f_i),

where p_perp is the part that does not deform the arch: an affine function for clamped ends
(span{1, s}), a multiple of (1/2 - s) for mixed ends (clamped left, pinned right), and nothing
for pinned ends (there the kappa_i are complete: every part of kbar bends the strip).

Methods, chosen by the profile type:

- :class:`~labctl.profiles.PiecewiseLinearProfile` (binary, piecewise-linear, sampled): closed
  form per piece, written about the piece centre with sinc-type kernels (j0, j1), so neither a
  discontinuity nor a very narrow piece nor a high mode costs accuracy (no differences of
  nearly equal boundary terms).
- :class:`~labctl.profiles.FunctionProfile`: composite Gauss-Legendre, split at the profile's
  breakpoints, panels short enough for the fastest mode.
- arrays ``(s, p)``: their linear interpolant (:func:`labctl.profiles.from_samples`), projected in
  closed form.

The static solution (the arch shape at f = 0), theta0 = sum_i a_i theta_i, is also given in
closed form: theta0' = p - p_perp with the boundary conditions. It makes the modal sums of
:mod:`sim.shallow` converge fast (only the force-dependent remainder is summed over modes).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from labctl.bc import BC
from labctl.modes import ModeTable, mode_table
from labctl.profiles import S_MAX, S_MIN, FunctionProfile, PiecewiseLinearProfile, Profile, from_samples

#: Gauss-Legendre points per panel for smooth profiles, and the largest phase k * length of the
#: fastest mode over one panel: the n-point rule's error for exp(i k s) over a panel is about
#: (k L / 2)^(2n) / (2n)!, below 1e-16 for n = 16 and k L = 8.
SMOOTH_QUAD_POINTS = 16
SMOOTH_PANEL_PHASE = 8.0
#: modes per block when evaluating kappa at quadrature nodes (bounds the temporary arrays)
_MODE_BLOCK = 64
#: panels per unit length at least, for the profile's own variation
SMOOTH_MIN_PANELS = 16
#: points per piece for the polynomial moments of piecewise-linear profiles (exact to degree 5)
PIECEWISE_QUAD_POINTS = 3


def as_profile(obj: Any) -> Profile:
    """A Profile from a Profile, or from samples ``(s, p)`` (two arrays or a (2, n) array)."""
    if isinstance(obj, (PiecewiseLinearProfile, FunctionProfile)):
        return obj
    if isinstance(obj, Profile):
        return obj
    if isinstance(obj, tuple) and len(obj) == 2:
        return from_samples(obj[0], obj[1])
    if isinstance(obj, np.ndarray) and obj.ndim == 2 and obj.shape[0] == 2:
        return from_samples(obj[0], obj[1])
    raise TypeError(f"expected a profile or samples (s, p), got {type(obj).__name__}")


# -- kernels -------------------------------------------------------------------------------


_J1_SERIES = [(-1) ** (n + 1) * 2 * n / math.factorial(2 * n + 1) for n in range(1, 8)]
#: below this x, j1 comes from its series (7 terms: truncation < 1e-20); above it the direct
#: form loses at most 3 eps / x^2 ~ 1e-15 relative to the cancellation in sin x - x cos x
_J1_SERIES_BELOW = 0.5


def _j1_series(x: np.ndarray) -> np.ndarray:
    x2 = x * x
    out = np.zeros_like(x)
    for c in reversed(_J1_SERIES):
        out = out * x2 + c
    return out * x


def _j0_j1(x: np.ndarray, need_j1: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """sin(x)/x and (sin x - x cos x)/x^2 (spherical Bessel j0, j1) for x >= 0, any shape.

    j0 has no cancellation (only x = 0 needs care). j1 = x/3 - x^3/30 + ... is taken from its
    Taylor series below x = 0.5, so the cancellation in sin x - x cos x never costs precision
    (narrow pieces and low modes make x small).
    """
    x = np.asarray(x, dtype=float)
    sx = np.sin(x)
    with np.errstate(divide="ignore", invalid="ignore"):
        j0 = np.where(x == 0.0, 1.0, sx / x)
    if not need_j1:
        return j0, None
    small = x < _J1_SERIES_BELOW
    if np.all(small):
        return j0, _j1_series(x)
    with np.errstate(divide="ignore", invalid="ignore"):
        j1 = (sx - x * np.cos(x)) / (x * x)
    if np.any(small):
        j1[small] = _j1_series(x[small])
    return j0, j1


# -- quadrature --------------------------------------------------------------------------


def _smooth_edges(profile: Profile) -> np.ndarray:
    """-1/2, the profile's breakpoints/knots, +1/2: the intervals on which p is smooth."""
    if isinstance(profile, PiecewiseLinearProfile):
        return np.asarray(profile.knots, dtype=float)
    bp = np.asarray(getattr(profile, "breakpoints", np.empty(0)), dtype=float)
    bp = bp[(bp > S_MIN) & (bp < S_MAX)]
    return np.unique(np.concatenate([[S_MIN], bp, [S_MAX]]))


def _panel_edges(profile: Profile, k_max: float) -> tuple[np.ndarray, int]:
    """Panel edges for Gauss-Legendre quadrature of p times modes up to wavenumber k_max."""
    edges = _smooth_edges(profile)
    if isinstance(profile, PiecewiseLinearProfile):
        return edges, PIECEWISE_QUAD_POINTS
    max_len = min(1.0 / SMOOTH_MIN_PANELS, SMOOTH_PANEL_PHASE / max(k_max, 1.0))
    out = [edges[:1]]
    for a, b in zip(edges[:-1], edges[1:]):
        n = max(1, int(math.ceil((b - a) / max_len)))
        out.append(np.linspace(a, b, n + 1)[1:])
    return np.concatenate(out), SMOOTH_QUAD_POINTS


@functools.lru_cache(maxsize=16)
def _legendre_rule(nq: int) -> tuple[np.ndarray, np.ndarray]:
    """nq-point Gauss-Legendre nodes and weights on [-1, 1] (read-only)."""
    xi, wi = np.polynomial.legendre.leggauss(nq)
    xi.setflags(write=False)
    wi.setflags(write=False)
    return xi, wi


def _gauss(edges: np.ndarray, nq: int) -> tuple[np.ndarray, np.ndarray]:
    """Nodes and weights of an nq-point Gauss-Legendre rule on every panel, flattened."""
    xi, wi = _legendre_rule(nq)
    a, b = edges[:-1, None], edges[1:, None]
    half = 0.5 * (b - a)
    return (0.5 * (a + b) + half * xi).ravel(), (half * wi).ravel()


@dataclass(frozen=True)
class _Cumulative:
    """Exact-to-rounding cumulative moments M0(s) = int p, M1(s) = int t p over [-1/2, s]."""

    profile: Profile
    edges: np.ndarray
    nq: int
    at_edges0: np.ndarray
    at_edges1: np.ndarray

    @classmethod
    def build(cls, profile: Profile, edges: np.ndarray, nq: int) -> "_Cumulative":
        x, w = _gauss(edges, nq)
        px = profile(x) * w
        i0 = px.reshape(-1, nq).sum(axis=1)
        i1 = (px * x).reshape(-1, nq).sum(axis=1)
        return cls(profile, edges, nq, np.concatenate([[0.0], np.cumsum(i0)]), np.concatenate([[0.0], np.cumsum(i1)]))

    def __call__(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = np.asarray(s, dtype=float)
        flat = s.ravel()
        j = np.clip(np.searchsorted(self.edges, flat, side="right") - 1, 0, self.edges.size - 2)
        a = self.edges[j]
        xi, wi = _legendre_rule(self.nq)
        half = 0.5 * (flat - a)
        x = (a + half)[:, None] + half[:, None] * xi
        px = self.profile(x) * (half[:, None] * wi)
        m0 = self.at_edges0[j] + px.sum(axis=1)
        m1 = self.at_edges1[j] + (px * x).sum(axis=1)
        return m0.reshape(s.shape), m1.reshape(s.shape)


# -- projection ----------------------------------------------------------------------------


def _piece_kernels(a: np.ndarray, b: np.ndarray, modes: ModeTable,
                   odd: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """(E, O), each (n_modes, pieces): for q linear on the piece [a, b], of half-width h,
    <kappa_i q> over it is E h (q(a) + q(b)) + O h (q(b) - q(a)) exactly (O None: not asked,
    for piecewise-constant q). Written about the piece centre with the j0, j1 kernels, so
    neither a narrow piece nor a high mode costs precision."""
    c, h = 0.5 * (a + b), 0.5 * (b - a)
    k = modes.k[:, None]
    phi = k * (c[None, :] - modes.sigma[:, None])
    cos_c, sin_c = np.cos(phi), np.sin(phi)
    P, Q = modes.P[:, None], modes.Q[:, None]
    j0, j1 = _j0_j1(k * h[None, :], need_j1=odd)
    even = (P * cos_c + Q * sin_c) * j0
    return even, None if not odd else (Q * cos_c - P * sin_c) * j1


def _piecewise_inner(profile: PiecewiseLinearProfile, modes: ModeTable) -> np.ndarray:
    """<p kappa_i> for every mode, closed form per piece, shape (n_modes,)."""
    a, b = profile.knots[:-1], profile.knots[1:]
    h = 0.5 * (b - a)
    constant = profile.is_piecewise_constant
    even, odd = _piece_kernels(a, b, modes, odd=not constant)
    out = even @ (h * (profile.left + profile.right))
    if constant:
        return out
    return out + odd @ (h * (profile.right - profile.left))


def interpolant_inner(modes: ModeTable, knots: np.ndarray) -> np.ndarray:
    """(n_modes, n) K with K @ v = <p kappa_i> for p the linear interpolant of (knots, v):
    :func:`_piecewise_inner`'s closed form as a linear operator on the node values (knots:
    (n,), -1/2 .. 1/2, strictly increasing). The simulated world projects its kbar, which
    changes shape every step, with it."""
    z = np.asarray(knots, dtype=float)
    a, b = z[:-1], z[1:]
    h = 0.5 * (b - a)
    even, odd = _piece_kernels(a, b, modes)
    out = np.zeros((len(modes), z.size))
    out[:, :-1] += (even - odd) * h
    out[:, 1:] += (even + odd) * h
    return out


def _smooth_inner(profile: Profile, modes: ModeTable) -> np.ndarray:
    edges, nq = _panel_edges(profile, float(modes.k[-1]))
    x, w = _gauss(edges, nq)
    pw = profile(x) * w
    out = np.empty(len(modes))
    for lo in range(0, len(modes), _MODE_BLOCK):
        hi = min(lo + _MODE_BLOCK, len(modes))
        phi = modes.k[lo:hi, None] * (x[None, :] - modes.sigma[lo:hi, None])
        out[lo:hi] = (modes.P[lo:hi, None] * np.cos(phi) + modes.Q[lo:hi, None] * np.sin(phi)) @ pw
    return out


@dataclass(frozen=True)
class Projection:
    """A profile p (normalised to peak-to-peak 1) projected onto the modes of one BC.

    bc, modes: boundary condition and mode table (n = len(modes)).
    profile: the normalised profile; ptp_original: the peak-to-peak of the profile as given
        (the factor divided out; a constant profile is kept as it is, ptp_original = 0).
    a: (n,) modal amplitudes per unit alpha: kbar = alpha p has alpha_i = alpha * a[i].
    perp: coefficients of the non-deforming part: clamped (c0, c1) for c0 + c1 s; mixed (c,)
        for c (1/2 - s); pinned ().
    perp_norm2: <p_perp^2>; norm2: <p^2>.
    static_norm2: S0 = <theta0^2 / 2> = sum over all modes of a_i^2 (exact, not truncated).
    """

    bc: BC
    modes: ModeTable
    profile: Profile
    ptp_original: float
    a: np.ndarray
    perp: tuple[float, ...]
    perp_norm2: float
    norm2: float
    static_norm2: float
    _cumulative: _Cumulative

    @property
    def name(self) -> str:
        return getattr(self.profile, "name", "profile")

    def perp_part(self, s) -> np.ndarray:
        """p_perp(s), the part of p that does not deform the arch; shape of s."""
        s = np.asarray(s, dtype=float)
        if self.bc is BC.CLAMPED:
            return self.perp[0] + self.perp[1] * s
        if self.bc is BC.MIXED:
            return self.perp[0] * (0.5 - s)
        return np.zeros_like(s)

    def static_theta(self, s) -> np.ndarray:
        """theta0(s): the shallow equilibrium at f = 0 per unit alpha (sum_i a_i theta_i), shape of s."""
        return self._static(s)[0]

    def static_y(self, s) -> np.ndarray:
        """y0(s) = integral of theta0 from -1/2 to s, per unit alpha, shape of s."""
        return self._static(s)[1]

    def _static(self, s) -> tuple[np.ndarray, np.ndarray]:
        s = np.asarray(s, dtype=float)
        m0, m1 = self._cumulative(s)
        return static_solution(self.bc, s, m0, s * m0 - m1, self.perp, self._pinned_offset())

    def static_kappa(self, s) -> np.ndarray:
        """theta0'(s) = p(s) - p_perp(s), shape of s."""
        s = np.asarray(s, dtype=float)
        return self.profile(s) - self.perp_part(s)

    def _pinned_offset(self) -> float:
        if self.bc is not BC.PINNED:
            return 0.0
        m0, m1 = self._cumulative(np.array([S_MAX]))
        return -float(0.5 * m0[0] - m1[0])


def static_solution(bc: BC, s: np.ndarray, m0: np.ndarray, m2: np.ndarray,
                    perp: tuple[float, ...] | tuple[np.ndarray, ...],
                    pinned_offset: float | np.ndarray = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(theta0, y0) at arc lengths s: the shallow equilibrium at f = 0 of kbar p and its height
    y0 = int theta0, from p's cumulative integrals at s, m0 = M0(s) = int_{-1/2}^s p and
    m2 = M2(s) = int_{-1/2}^s M0: theta0' = p - p_perp with the boundary conditions, so
    theta0 = M0 - int p_perp (pinned: M0 - <M0>, ``pinned_offset`` = -<M0> = -M2(1/2)).

    perp: p_perp's coefficients as :class:`Projection` holds them (clamped (c0, c1): c0 + c1 s,
    c0 = M0(1/2), c1 = 12 <s p>; mixed (c,): c (1/2 - s), c = 3 M2(1/2); pinned ()).
    m0, m2 have the shape of s, or of s followed by trailing axes (one per kbar column; the
    coefficients then have those trailing axes)."""
    extra = (1,) * (np.ndim(m0) - np.ndim(s))
    s = np.reshape(s, np.shape(s) + extra)
    u = s - S_MIN
    if bc is BC.CLAMPED:
        c0, c1 = perp
        return (m0 - c0 * u - 0.5 * c1 * (s * s - 0.25),
                m2 - 0.5 * c0 * u * u - c1 * ((s ** 3 + 0.125) / 6.0 - u / 8.0))
    if bc is BC.MIXED:
        c = perp[0]
        return m0 - c * (u - 0.5 * u * u), m2 - c * (0.5 * u * u - u ** 3 / 6.0)
    return m0 + pinned_offset, m2 + pinned_offset * u


def perp_coefficients(bc: BC, m0_end, m1_end) -> tuple:
    """p_perp's coefficients (:func:`static_solution`) from <p> = M0(1/2) and <s p> = M1(1/2)
    (floats, or arrays: one per kbar column)."""
    if bc is BC.CLAMPED:
        return (m0_end, 12.0 * m1_end)
    if bc is BC.MIXED:
        return (3.0 * (0.5 * m0_end - m1_end),)
    return ()


class PiecewiseLinearStatic:
    """:func:`static_solution` of the piecewise-linear kbar p with node values v on fixed knots
    z, at fixed points s, in O(n) per kbar: M0 and M2 at the knots by cumulative sums of the
    exact piece integrals, then the exact quadratic / cubic piece from the knot before each
    point; static_solution's terms in p_perp, linear in its coefficients, are tabulated at s
    once. z: (n,) strictly increasing from -1/2 to 1/2; s: (m,) in [-1/2, 1/2].
    ``static(v)``: (2, m) theta0 and y0 for v (n,); (2, m, k) for k columns v (n, k)."""

    def __init__(self, bc: BC | str, z: np.ndarray, s: np.ndarray):
        self.bc = BC.parse(bc)
        z = np.asarray(z, dtype=float)
        s = np.asarray(s, dtype=float)
        n = z.size
        self.h = np.diff(z)
        self.h2 = self.h * self.h
        self.j = np.clip(np.searchsorted(z, s, side="right") - 1, 0, n - 2)
        u = s - z[self.j]
        hj = self.h[self.j]
        # M0(s) = M0_j + u v_j + u^2 / (2 h_j) dv_j,  M2(s) = M2_j + u M0_j + u^2 / 2 v_j + u^3 / (6 h_j) dv_j
        self.u = u
        self.u2_2h = u * u / (2.0 * hj)
        self.u2_2 = 0.5 * u * u
        self.u3_6h = u ** 3 / (6.0 * hj)
        # static_solution - (M0, M2) per unit of M0(1/2) and of M2(1/2), through p_perp
        zero = np.zeros(s.size)
        self.q = np.zeros((2, 2, s.size))
        for k, (m0e, m2e) in enumerate(((1.0, 0.0), (0.0, 1.0))):
            perp = perp_coefficients(self.bc, m0e, 0.5 * m0e - m2e)  # <s p> = M0(1/2) / 2 - M2(1/2)
            self.q[:, k] = np.stack(static_solution(self.bc, s, zero, zero, perp, -m2e))

    def __call__(self, v: np.ndarray) -> np.ndarray:
        v = np.asarray(v, dtype=float)
        trailing = (1,) * (v.ndim - 1)
        h = self.h.reshape(self.h.shape + trailing)
        x = np.zeros((4,) + v.shape)  # M0, M2, v, dv at the knots
        v0, v1 = v[:-1], v[1:]
        np.add.accumulate(0.5 * h * (v0 + v1), axis=0, out=x[0, 1:])  # (np.cumsum, less overhead)
        np.add.accumulate(x[0, :-1] * h + self.h2.reshape(h.shape) * (v0 / 3.0 + v1 / 6.0), axis=0, out=x[1, 1:])
        x[2] = v
        np.subtract(v1, v0, out=x[3, :-1])
        m0_j, m2_j, v_j, dv_j = x.take(self.j, axis=1)  # at the knot before each point
        u, u2_2h, u2_2, u3_6h = (a.reshape(a.shape + trailing) for a in (self.u, self.u2_2h, self.u2_2, self.u3_6h))
        out = np.empty((2,) + m0_j.shape)
        out[0] = m0_j + u * v_j + u2_2h * dv_j  # M0 at the points
        out[1] = m2_j + u * m0_j + u2_2 * v_j + u3_6h * dv_j  # M2 at the points
        q = self.q.reshape(self.q.shape + trailing)
        out += q[:, 0] * x[0, -1]
        out += q[:, 1] * x[1, -1]
        return out


def project(profile: Any, bc: BC | str, n_modes: int, *, normalise: bool = True) -> Projection:
    """Project ``profile`` (a Profile, or samples (s, p)) onto the first ``n_modes`` modes of ``bc``.

    normalise: divide the profile by its peak-to-peak first (PHYSICS.md convention: alpha is
    the peak-to-peak amplitude of kbar). A constant profile is left as it is.
    """
    bc = BC.parse(bc)
    prof = as_profile(profile)
    ptp = float(prof.ptp)
    if normalise and ptp > 0.0:
        prof = prof.normalised()
    modes = mode_table(bc, n_modes)
    if isinstance(prof, PiecewiseLinearProfile):
        inner = _piecewise_inner(prof, modes)
    else:
        inner = _smooth_inner(prof, modes)
    a = inner / (2.0 * modes.f)
    a.setflags(write=False)

    # polynomial moments, the non-deforming part and the static solution
    edges, nq = _panel_edges(prof, float(modes.k[-1]) if not isinstance(prof, PiecewiseLinearProfile) else 1.0)
    cumulative = _Cumulative.build(prof, edges, nq)
    x, w = _gauss(edges, nq)
    px = prof(x)
    mean_p = float(np.sum(px * w))
    mean_sp = float(np.sum(px * x * w))
    norm2 = float(np.sum(px * px * w))
    perp = perp_coefficients(bc, mean_p, mean_sp)
    if bc is BC.CLAMPED:
        perp_norm2 = perp[0] ** 2 + perp[1] ** 2 / 12.0
    elif bc is BC.MIXED:
        perp_norm2 = perp[0] ** 2 / 3.0
    else:
        perp_norm2 = 0.0
    proj = Projection(bc, modes, prof, ptp, a, perp, perp_norm2, norm2, 0.0, cumulative)
    # S0 = <theta0^2 / 2>: theta0 is piecewise quadratic for piecewise-linear p (3 points exact)
    theta0 = proj.static_theta(x)
    static_norm2 = 0.5 * float(np.sum(theta0 * theta0 * w))
    object.__setattr__(proj, "static_norm2", static_norm2)
    return proj
