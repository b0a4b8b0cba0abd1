"""Euler buckling modes of the shallow arch (PHYSICS.md section 3).

With kbar' = 0 the shallow equation ``theta'' + f theta + v = 0`` with ``<theta> = 0`` and the
boundary conditions of :class:`labctl.bc.BC` has non-trivial solutions theta_i only at the forces
f_i = k_i^2. This module finds the wavenumbers k_i (any number of them, by bracketed root
finding of their transcendental equations), orders the modes by force, normalises them to
``<theta_i^2 / 2> = 1`` and evaluates theta_i, kappa_i = theta_i' and y_i = integral of theta_i
on arrays of s.

Wavenumbers, by boundary condition (x_n is the root of tan x = x in (n pi, n pi + pi/2)):

- CLAMPED: symmetric modes k = 2 n pi (theta odd in s, arch shape y even), antisymmetric modes
  k = 2 x_n (theta even, y odd); they alternate, mode 0 symmetric.
- PINNED: symmetric k = (2n + 1) pi, antisymmetric k = 2 n pi; alternate, mode 0 symmetric.
- MIXED (clamped at s = -1/2, pinned at s = +1/2): one family k = x_n, no symmetry.

Every mode is stored in one form: with phi = k (s - sigma) (sigma = 0, or -1/2 for MIXED),

    kappa_i(s) = P cos phi + Q sin phi
    theta_i(s) = C + (P sin phi - Q cos phi) / k
    y_i(s)     = C (s + 1/2) - (P cos phi + Q sin phi) / k^2 + (P cos phi_L + Q sin phi_L) / k^2

(phi_L = phi at s = -1/2), so that projections (:mod:`sim.shallow_projection`) can integrate
against any mode in closed form.

The protocols' ``mode<i>`` profiles (:mod:`labctl.profiles`) and the controller's mode-0 hold
(``control.hold_mode0``) are made of these modes, so they live in the core; the arch theory
(``sim``) takes them from here.

Sign convention: each mode rises from the left end. The first of theta_i(-1/2),
theta_i'(-1/2) that does not vanish is positive, so y_i > 0 just right of s = -1/2. Mode 0 is
then the *up* arch for every boundary condition (y_0 >= 0, e.g. clamped
theta_0 = -2 sin(2 pi s), y_0 = (1 + cos 2 pi s) / pi, kappa_0 = -4 pi cos 2 pi s < 0 at the
centre). Mode orthogonality: ``<theta_i theta_j> = 2 delta_ij``, ``<kappa_i kappa_j> = 2 f_i
delta_ij``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from labctl.bc import BC
from labctl.profiles import S_MAX, S_MIN, FunctionProfile, PiecewiseLinearProfile, from_steps

SYMMETRIC = "symmetric"  # arch shape y_i even in s (theta_i odd)
ANTISYMMETRIC = "antisymmetric"  # y_i odd in s (theta_i even)
NO_SYMMETRY = "none"  # mixed ends


def tan_roots(n: int) -> np.ndarray:
    """The first ``n`` positive roots x_1 < x_2 < ... of tan x = x, shape (n,), float64.

    x_j lies in (j pi, j pi + pi/2) and is written x_j = j pi + t_j with t_j = arctan(x_j) in
    (0, pi/2). t_j is the root of H(t) = t - arctan(j pi + t), which is increasing and convex on
    the bracket [0, pi/2] (H(0) < 0 < H(pi/2)), so Newton started at the right end of the bracket
    decreases monotonically onto the root and never leaves it. Solving for t_j (not x_j) keeps
    full relative precision in the offset from j pi; x_j is accurate to about one ulp.
    """
    if n < 0:
        raise ValueError(f"number of roots must be >= 0, got {n}")
    j = np.arange(1, n + 1, dtype=float)
    base = j * math.pi
    t = np.full(n, 0.5 * math.pi)
    for _ in range(100):
        x = base + t
        h = t - np.arctan(x)
        step = h * (1.0 + x * x) / (x * x)  # H'(t) = x^2 / (1 + x^2)
        t_new = np.clip(t - step, 0.0, 0.5 * math.pi)
        if np.array_equal(t_new, t):
            break
        t = t_new
    return base + t


def _wavenumbers(bc: BC, n_modes: int) -> tuple[np.ndarray, list[str]]:
    """(k, family) of the first ``n_modes`` modes ordered by force."""
    i = np.arange(n_modes)
    if bc is BC.CLAMPED:
        # sym k = 2 n pi in (2 x_{n-1}, 2 x_n); anti 2 x_n in (2 n pi, 2 (n+1) pi): they alternate
        n_sym = (n_modes + 1) // 2
        n_anti = n_modes // 2
        k = np.empty(n_modes)
        k[0::2] = 2.0 * math.pi * np.arange(1, n_sym + 1)
        k[1::2] = 2.0 * tan_roots(n_anti)
        family = [SYMMETRIC if m % 2 == 0 else ANTISYMMETRIC for m in i]
    elif bc is BC.PINNED:
        k = math.pi * (i + 1.0)
        family = [SYMMETRIC if m % 2 == 0 else ANTISYMMETRIC for m in i]
    elif bc is BC.MIXED:
        k = tan_roots(n_modes)
        family = [NO_SYMMETRY] * n_modes
    else:  # pragma: no cover - BC is a closed enum
        raise ValueError(f"unknown boundary condition {bc!r}")
    return k, family


@dataclass(frozen=True)
class ModeTable:
    """The first ``len(k)`` buckling modes of one boundary condition, ordered by force.

    bc: the boundary condition.
    k: (n,) wavenumbers in 1/L; f: (n,) forces f_i = k_i^2 (F L^2 / B).
    family: per mode, "symmetric", "antisymmetric" (clamped/pinned) or "none" (mixed).
    sigma, P, Q, C: (n,) coefficients of the common form in the module docstring.
    All arrays are read-only float64.
    """

    bc: BC
    k: np.ndarray
    f: np.ndarray
    family: tuple[str, ...]
    sigma: np.ndarray
    P: np.ndarray
    Q: np.ndarray
    C: np.ndarray

    def __len__(self) -> int:
        return int(self.k.size)

    def _phase(self, s: np.ndarray) -> np.ndarray:
        return self.k[:, None] * (s.reshape(1, -1) - self.sigma[:, None])

    def _eval(self, s, which: str) -> np.ndarray:
        s = np.asarray(s, dtype=float)
        phi = self._phase(s)
        c, sn = np.cos(phi), np.sin(phi)
        P, Q, k = self.P[:, None], self.Q[:, None], self.k[:, None]
        if which == "kappa":
            out = P * c + Q * sn
        elif which == "theta":
            out = self.C[:, None] + (P * sn - Q * c) / k
        else:
            phi_l = self.k * (S_MIN - self.sigma)
            at_left = (self.P * np.cos(phi_l) + self.Q * np.sin(phi_l)) / self.k**2
            out = (self.C[:, None] * (s.reshape(1, -1) - S_MIN) - (P * c + Q * sn) / k**2 + at_left[:, None])
        return out.reshape((len(self),) + s.shape)

    def theta(self, s) -> np.ndarray:
        """theta_i(s), shape (n_modes,) + s.shape."""
        return self._eval(s, "theta")

    def kappa(self, s) -> np.ndarray:
        """kappa_i(s) = theta_i'(s) in 1/L, shape (n_modes,) + s.shape."""
        return self._eval(s, "kappa")

    def y(self, s) -> np.ndarray:
        """y_i(s) = integral from -1/2 to s of theta_i, in L, shape (n_modes,) + s.shape."""
        return self._eval(s, "y")

    def truncated(self, n_modes: int) -> "ModeTable":
        """The first ``n_modes`` modes of this table."""
        return mode_table(self.bc, n_modes)


def _build(bc: BC, n_modes: int) -> ModeTable:
    k, family = _wavenumbers(bc, n_modes)
    n = np.arange(n_modes)
    sigma = np.zeros(n_modes)
    P = np.zeros(n_modes)
    Q = np.zeros(n_modes)
    C = np.zeros(n_modes)
    if bc is BC.CLAMPED:
        sym = n % 2 == 0
        m = n[sym] // 2 + 1  # k = 2 m pi
        A = 2.0 * (-1.0) ** m  # theta = A sin(k s): theta'(-1/2) = A k (-1)^m = 2 k > 0
        P[sym] = A * k[sym]
        anti = ~sym
        x = k[anti] / 2.0  # tan x = x; sin x = (-1)^m x / sqrt(1 + x^2), m = index of the root
        m_a = n[anti] // 2 + 1
        sin_half = (-1.0) ** m_a * x / np.sqrt(1.0 + x * x)
        # theta = 2 (cos k s - cos(k/2)) / sin(k/2); cot(k/2) = 2/k from tan(k/2) = k/2
        Q[anti] = -2.0 * k[anti] / sin_half
        C[anti] = -4.0 / k[anti]
    elif bc is BC.PINNED:
        sym = n % 2 == 0
        m_s = n[sym] // 2  # k = (2 m + 1) pi; theta = A sin k s, A = 2 (-1)^(m+1)
        P[sym] = 2.0 * (-1.0) ** (m_s + 1) * k[sym]
        anti = ~sym
        m_a = (n[anti] + 1) // 2  # k = 2 m pi; theta = A cos k s, A = 2 (-1)^m, kappa = -A k sin k s
        Q[anti] = -2.0 * (-1.0) ** m_a * k[anti]
    else:  # MIXED: u = s + 1/2, theta = (2/k)(cos k u - 1) + 2 sin k u (normalised via tan k = k)
        sigma[:] = S_MIN
        P[:] = 2.0 * k
        Q[:] = -2.0
        C[:] = -2.0 / k
    arrays = {"k": k, "f": k * k, "sigma": sigma, "P": P, "Q": Q, "C": C}
    for arr in arrays.values():
        arr.setflags(write=False)
    return ModeTable(bc=bc, family=tuple(family), **arrays)


@functools.lru_cache(maxsize=64)
def _cached_table(bc: BC, n_modes: int) -> ModeTable:
    return _build(bc, n_modes)


def mode_table(bc: BC | str, n_modes: int) -> ModeTable:
    """The first ``n_modes`` (>= 1) modes of ``bc`` ordered by force (cached per (bc, n_modes))."""
    bc = BC.parse(bc)
    n_modes = int(n_modes)
    if n_modes < 1:
        raise ValueError(f"need at least one mode, got n_modes={n_modes}")
    return _cached_table(bc, n_modes)


# -- mode-curvature profiles -------------------------------------------------------------


@dataclass(frozen=True)
class _ModeCurvature:
    """Vectorised s -> scale * (P cos phi + Q sin phi), phi = k (s - sigma)."""

    k: float
    sigma: float
    P: float
    Q: float
    scale: float

    def __call__(self, s):
        phi = self.k * (np.asarray(s, dtype=float) - self.sigma)
        return self.scale * (self.P * np.cos(phi) + self.Q * np.sin(phi))


def _one_mode(bc: BC | str, i: int) -> tuple[ModeTable, int]:
    i = int(i)
    if i < 0:
        raise ValueError(f"mode index must be >= 0, got {i}")
    return mode_table(bc, i + 1), i


def _cos_extremes(k: float, sigma: float, P: float, Q: float) -> tuple[float, float]:
    """Exact (min, max) of P cos phi + Q sin phi = R cos(phi - phi0) over s in [-1/2, 1/2]."""
    R = math.hypot(P, Q)
    phi0 = math.atan2(Q, P)
    lo, hi = k * (S_MIN - sigma), k * (S_MAX - sigma)
    ends = [R * math.cos(lo - phi0), R * math.cos(hi - phi0)]
    vmax = R if math.floor((hi - phi0) / (2 * math.pi)) >= math.ceil((lo - phi0) / (2 * math.pi)) else max(ends)
    vmin = (-R if math.floor((hi - phi0 - math.pi) / (2 * math.pi)) >= math.ceil((lo - phi0 - math.pi) / (2 * math.pi))
            else min(ends))
    return vmin, vmax


def curvature_profile(bc: BC | str, i: int, sign: int = +1, name: str | None = None) -> FunctionProfile:
    """``sign * kappa_i / ptp(kappa_i)``: mode i's curvature, peak-to-peak exactly 1.

    sign = +1 gives the mode's own curvature (it drives the arch towards +theta_i); sign = -1
    the opposing pattern. The peak-to-peak is exact (extrema of a shifted cosine), passed as
    ``ptp_hint``.
    """
    table, i = _one_mode(bc, i)
    if sign not in (+1, -1):
        raise ValueError(f"sign must be +1 or -1, got {sign!r}")
    k, sigma, P, Q = (float(table.k[i]), float(table.sigma[i]), float(table.P[i]), float(table.Q[i]))
    vmin, vmax = _cos_extremes(k, sigma, P, Q)
    ptp = vmax - vmin
    name = name or (f"mode{i}" if sign > 0 else f"-mode{i}")
    return FunctionProfile(_ModeCurvature(k, sigma, P, Q, sign / ptp), name=name, ptp_hint=1.0)


def curvature_zeros(bc: BC | str, i: int) -> np.ndarray:
    """Interior zeros of kappa_i in (-1/2, 1/2), sorted, shape (m,), from the closed form."""
    table, i = _one_mode(bc, i)
    k, sigma, P, Q = (float(table.k[i]), float(table.sigma[i]), float(table.P[i]), float(table.Q[i]))
    phi0 = math.atan2(Q, P)
    lo, hi = k * (S_MIN - sigma), k * (S_MAX - sigma)
    # zeros of cos(phi - phi0): phi = phi0 + pi/2 + m pi
    m = np.arange(math.floor((lo - phi0 - 0.5 * math.pi) / math.pi),
                  math.ceil((hi - phi0 - 0.5 * math.pi) / math.pi) + 1)
    s = sigma + (phi0 + 0.5 * math.pi + m * math.pi) / k
    return np.sort(s[(s > S_MIN + 1e-12) & (s < S_MAX - 1e-12)])


def binary_curvature_profile(bc: BC | str, i: int, sign: int = +1, name: str | None = None) -> PiecewiseLinearProfile:
    """1 where ``sign * kappa_i > 0``, else 0, with the exact zero crossings as edges."""
    if sign not in (+1, -1):
        raise ValueError(f"sign must be +1 or -1, got {sign!r}")
    smooth = curvature_profile(bc, i, sign)
    edges = np.concatenate([[S_MIN], curvature_zeros(bc, i), [S_MAX]])
    values = (smooth(0.5 * (edges[:-1] + edges[1:])) > 0).astype(float)
    name = name or (f"binary-mode{int(i)}" if sign > 0 else f"binary--mode{int(i)}")
    return from_steps(edges, values, name=name)
