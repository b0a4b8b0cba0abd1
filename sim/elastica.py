"""Equilibria of the inextensible elastica with a preferred curvature (PHYSICS.md section 2).

Problem (lengths in L, curvature in 1/L, forces f = F L^2 / B, energy in B / L)::

    minimise E = 1/2 int (theta' - kbar)^2 ds   over s in [-1/2, 1/2]
    subject to <sin theta> = 0,  <1 - cos theta> = eps,  and the end conditions of ``bc``.

Written in the moment m = theta' - kbar, which is continuous even where kbar jumps:

    theta' = m + kbar(s),      m' = -f sin theta - v cos theta,

clamped end theta = 0, pinned end m = 0 (i.e. theta' = kbar). f, v are the horizontal and
vertical clamp forces (the Lagrange multipliers of the two constraints).

Method: spectral-element Picard (integral) collocation with Newton
----------------------------------------------------------------
The strip is cut into elements whose edges include every jump of kbar (mandatory), every
other breakpoint of the profile when there are few of them, and s = 0 (so the centre height
is a node). Each element carries Legendre-Gauss-Lobatto (LGL) nodes; neighbouring elements
share their edge node. The unknowns are the moment at the nodes, theta(-1/2), f and v.
theta is never differentiated: it is the exact integral

    theta(s) = theta(-1/2) + int_{-1/2}^s m + K(s),     K(s) = int_{-1/2}^s kbar  (exact),

and the moment equation is imposed in integrated form, m(s) - m(-1/2) + int (f sin + v cos) = 0,
with the spectral integration matrix of each element. The two constraints use the LGL
quadrature. Why this discretisation:

- Jumps and kinks of kbar enter only through K, which is integrated exactly (piecewise
  quadratic for piecewise-linear profiles), so a step is never smoothed; with the jumps on
  element edges, m is smooth inside every element and the error falls exponentially with the
  number of nodes (1e-12 on the Euler elastica with ~60 nodes; see docs/solvers.md).
- The integral form is well conditioned (a second-kind operator: I + Q diag Q), unlike
  spectral differentiation whose condition number grows as N^4, so Newton converges in 2-4
  iterations from a neighbouring state and the dense system (N + 3 unknowns, N ~ 60-120) costs
  well under a millisecond per iteration. A warm-started equilibrium takes ~1 ms.
- The same LGL nodes carry the Galerkin (spectral-element) discretisation of the second
  variation used for stability (``sim.elastica_stability``), so stability and equilibria are
  computed on one mesh with one accuracy.
- SciPy's ``solve_bvp`` was considered: 4th-order collocation with an adaptive mesh, a
  discontinuous right-hand side at every jump of kbar, and Python-level overhead of tens of
  milliseconds per solve; it misses both the accuracy (1e-6 on the elastica table needs a fine
  mesh) and the speed target (a few ms per warm-started equilibrium).

Profiles with many kinks but no jumps (e.g. a kbar sampled at 100 stations and linearly
interpolated) do not get an element edge at every kink (``MeshSpec.max_kinks``); their kinks
are still integrated exactly in K, and the remaining error is third order in the element size.

Public API: :class:`Kbar`, :class:`MeshSpec`, :func:`solve`, :func:`track`,
:func:`equilibrium_basic`, :func:`natural_state`, :class:`Equilibrium`, :class:`NoEquilibrium`;
:class:`EquilibriumSystem` and :func:`system_for` are the discrete equations that
:mod:`sim.continuation` continues. Thresholds and ``analyse``: :mod:`sim.continuation`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import NamedTuple

import numpy as np

from labctl.errors import LabctlError
from labctl.bc import BC
from labctl.profiles import S_MAX, S_MIN, PiecewiseLinearProfile, Profile

__all__ = [
    "Equilibrium",
    "EquilibriumSystem",
    "Kbar",
    "Mesh",
    "MeshSpec",
    "NoEquilibrium",
    "Sample",
    "Tracked",
    "build_mesh",
    "equilibrium_basic",
    "flipped",
    "make_equilibrium",
    "natural_state",
    "profile_integral",
    "solve",
    "state_on",
    "system_for",
    "track",
]


class NoEquilibrium(LabctlError):
    """Newton found no equilibrium near the starting state (diverged or did not converge).

    Near a warm start this means the branch was lost: the previous state no longer exists
    (a fold was passed) and the arch snaps.
    """


# -- the preferred curvature ------------------------------------------------------------


@dataclass(frozen=True)
class Kbar:
    """Preferred curvature kbar(s) = base + alpha * profile(s), in 1/L.

    profile: any :class:`labctl.profiles.Profile` (None for a uniform kbar = base).
    alpha: amplitude multiplying the profile (1/L when the profile is normalised).
    base: uniform part, 1/L (does nothing for clamped ends).
    """

    profile: Profile | None = None
    alpha: float = 0.0
    base: float = 0.0

    def __post_init__(self) -> None:
        for name in ("alpha", "base"):
            value = getattr(self, name)
            if not math.isfinite(float(value)):
                raise ValueError(f"kbar {name} must be finite, got {value!r}")
            object.__setattr__(self, name, float(value))

    def __call__(self, s: np.ndarray | float) -> np.ndarray:
        """kbar at arc lengths s (any shape), 1/L."""
        s = np.asarray(s, dtype=float)
        out = np.full(s.shape, self.base)
        if self.profile is not None and self.alpha != 0.0:
            out = out + self.alpha * self.profile(s)
        return out

    def integral(self, s: np.ndarray | float) -> np.ndarray:
        """K(s) = int_{-1/2}^s kbar, exact for piecewise-linear profiles (radians)."""
        s = np.asarray(s, dtype=float)
        out = self.base * (s - S_MIN)
        if self.profile is not None and self.alpha != 0.0:
            out = out + self.alpha * profile_integral(self.profile, s)
        return out

    def with_alpha(self, alpha: float) -> "Kbar":
        return replace(self, alpha=float(alpha))


def profile_integral(profile: Profile, s: np.ndarray | float) -> np.ndarray:
    """P(s) = int_{-1/2}^s p(t) dt for s in [-1/2, 1/2] (any shape).

    Exact (piecewise quadratic) for :class:`PiecewiseLinearProfile`; for any other profile,
    24-point Gauss-Legendre on sub-intervals of length <= 1/16 between its breakpoints
    (machine precision for profiles smooth between breakpoints on that scale).
    """
    s = np.asarray(s, dtype=float)
    if isinstance(profile, PiecewiseLinearProfile):
        knots, left, right = profile.knots, profile.left, profile.right
        widths = np.diff(knots)
        cum = np.concatenate([[0.0], np.cumsum(0.5 * (left + right) * widths)])
        i = np.clip(np.searchsorted(knots, s, side="right") - 1, 0, left.size - 1)
        t = s - knots[i]
        slope = (right - left) / widths
        return cum[i] + left[i] * t + 0.5 * slope[i] * t * t
    edges = _subdivide(np.concatenate([[S_MIN], np.asarray(profile.breakpoints, float), [S_MAX]]), 1 / 16)
    xg, wg = np.polynomial.legendre.leggauss(24)
    a, b = edges[:-1], edges[1:]
    pts = 0.5 * (a + b)[:, None] + 0.5 * (b - a)[:, None] * xg
    whole = 0.5 * (b - a) * (profile(pts) @ wg)
    cum = np.concatenate([[0.0], np.cumsum(whole)])
    flat = s.ravel()
    i = np.clip(np.searchsorted(edges, flat, side="right") - 1, 0, a.size - 1)
    lo = edges[i]
    part_pts = 0.5 * (lo + flat)[:, None] + 0.5 * (flat - lo)[:, None] * xg
    part = 0.5 * (flat - lo) * (profile(part_pts) @ wg)
    return (cum[i] + part).reshape(s.shape)


def _subdivide(edges: np.ndarray, h_max: float) -> np.ndarray:
    """Edges refined so that no interval is longer than h_max (equal parts per interval)."""
    out = [edges[0]]
    for a, b in zip(edges[:-1], edges[1:]):
        k = max(1, int(math.ceil((b - a) / h_max - 1e-9)))
        out.extend(a + (b - a) * np.arange(1, k + 1) / k)
    return np.asarray(out)


# -- the mesh -------------------------------------------------------------------------


@dataclass(frozen=True)
class MeshSpec:
    """Resolution of the spectral-element mesh.

    nodes_per_element: LGL nodes on an element of full length ``max_element_length``;
        shorter elements get proportionally fewer, but at least ``min_nodes``.
    max_element_length: longest element, in L.
    max_kinks: slope breaks of a piecewise-linear profile are element edges only when there
        are at most this many (jumps always are).
    """

    nodes_per_element: int = 16
    max_element_length: float = 0.25
    min_nodes: int = 6
    max_kinks: int = 16

    def __post_init__(self) -> None:
        if not (3 <= self.min_nodes <= self.nodes_per_element <= 60):
            raise ValueError(f"need 3 <= min_nodes <= nodes_per_element <= 60, got {self}")
        if not (0.0 < self.max_element_length <= 1.0):
            raise ValueError(f"max_element_length must be in (0, 1], got {self.max_element_length!r}")


@lru_cache(maxsize=64)
def _lgl(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """n Legendre-Gauss-Lobatto nodes on [-1, 1]: (x, w, D, Qint, bary).

    D: differentiation matrix; Qint[j, k]: weight of value k in int_{-1}^{x_j};
    bary: barycentric interpolation weights.
    """
    leg = np.polynomial.legendre
    deg = n - 1
    pn = leg.Legendre.basis(deg)
    x = np.concatenate([[-1.0], np.sort(pn.deriv().roots().real), [1.0]])
    # polish the interior nodes (roots of P'_deg) by Newton on the Legendre series
    for _ in range(3):
        d1 = pn.deriv(1)(x[1:-1])
        d2 = pn.deriv(2)(x[1:-1])
        x[1:-1] -= d1 / d2
    pvals = pn(x)
    w = 2.0 / (deg * (deg + 1) * pvals**2)
    D = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            if i != j:
                D[i, j] = pvals[i] / (pvals[j] * (x[i] - x[j]))
    D[0, 0] = -deg * (deg + 1) / 4.0
    D[-1, -1] = deg * (deg + 1) / 4.0
    V = leg.legvander(x, deg)  # V[j, k] = P_k(x_j)
    W = np.empty((n, n))
    W[:, 0] = x + 1.0
    Vx = leg.legvander(x, deg + 1)
    for k in range(1, n):
        W[:, k] = (Vx[:, k + 1] - Vx[:, k - 1]) / (2 * k + 1)
    Qint = np.linalg.solve(V.T, W.T).T  # W V^-1
    diff = x[:, None] - x[None, :]
    np.fill_diagonal(diff, 1.0)
    bary = 1.0 / np.prod(diff, axis=1)
    return x, w, D, Qint, bary


@dataclass(frozen=True, eq=False)
class Mesh:
    """Spectral-element mesh on [-1/2, 1/2].

    edges: (E+1,) element edges; counts: (E,) LGL nodes per element; s: (N,) node arc
    lengths (edge nodes shared); w: (N,) quadrature weights (sum 1); Q: (N, N) cumulative
    integration, (Q @ g)[j] = int_{-1/2}^{s_j} g; stiffness: (N, N) int eta' xi' (Galerkin);
    element_nodes: global node indices of each element; centre: index of the node s = 0.
    """

    edges: np.ndarray
    counts: np.ndarray
    s: np.ndarray
    w: np.ndarray
    Q: np.ndarray
    stiffness: np.ndarray
    element_nodes: tuple[np.ndarray, ...]
    centre: int

    @property
    def size(self) -> int:
        return int(self.s.size)

    def interpolate(self, values: np.ndarray, s: np.ndarray | float) -> np.ndarray:
        """Values given at the nodes (shape (..., N)) evaluated at s (any shape) by the
        element-wise polynomial interpolant. Returns shape (..., *s.shape)."""
        values = np.asarray(values, dtype=float)
        s = np.asarray(s, dtype=float)
        flat = s.ravel()
        out = np.empty(values.shape[:-1] + (flat.size,))
        elem = np.clip(np.searchsorted(self.edges, flat, side="right") - 1, 0, self.counts.size - 1)
        for e in np.unique(elem):
            sel = np.flatnonzero(elem == e)
            x, _, _, _, bary = _lgl(int(self.counts[e]))
            a, b = self.edges[e], self.edges[e + 1]
            xq = (2.0 * flat[sel] - (a + b)) / (b - a)
            diff = xq[:, None] - x[None, :]
            exact = np.abs(diff) < 1e-14
            diff[exact] = 1.0
            lag = bary / diff
            lag /= lag.sum(axis=1, keepdims=True)
            rows = exact.any(axis=1)
            lag[rows] = exact[rows].astype(float)
            out[..., sel] = values[..., self.element_nodes[e]] @ lag.T
        return out.reshape(values.shape[:-1] + s.shape)

    def derivative(self, values: np.ndarray) -> np.ndarray:
        """d/ds of node values (N,) by element-wise differentiation (edge nodes averaged)."""
        out = np.zeros(self.size)
        hits = np.zeros(self.size)
        for e, idx in enumerate(self.element_nodes):
            _, _, D, _, _ = _lgl(int(self.counts[e]))
            h = self.edges[e + 1] - self.edges[e]
            out[idx] += (2.0 / h) * (D @ values[idx])
            hits[idx] += 1.0
        return out / hits


def mesh_edges(profile: Profile | None, spec: MeshSpec) -> np.ndarray:
    """Element edges for a profile: its jumps, its few breakpoints, 0 and the ends."""
    pts = [S_MIN, 0.0, S_MAX]
    if profile is not None:
        if isinstance(profile, PiecewiseLinearProfile):
            pts.extend(profile.jumps.tolist())
            kinks = np.setdiff1d(profile.breakpoints, profile.jumps)
            if kinks.size <= spec.max_kinks:
                pts.extend(kinks.tolist())
        else:
            pts.extend(np.asarray(profile.breakpoints, dtype=float).tolist())
    pts = np.unique(np.clip(np.asarray(pts, dtype=float), S_MIN, S_MAX))
    keep = np.concatenate([[True], np.diff(pts) > 1e-10])
    pts = pts[keep]
    pts[-1] = S_MAX
    return _subdivide(pts, spec.max_element_length)


@lru_cache(maxsize=32)
def _build_mesh(edges: tuple[float, ...], spec: MeshSpec) -> Mesh:
    edges_arr = np.asarray(edges)
    lengths = np.diff(edges_arr)
    counts = np.clip(np.round(spec.nodes_per_element * lengths / spec.max_element_length).astype(int),
                     spec.min_nodes, spec.nodes_per_element)
    n_total = 1 + int(np.sum(counts - 1))
    s = np.empty(n_total)
    w = np.zeros(n_total)
    Q = np.zeros((n_total, n_total))
    A = np.zeros((n_total, n_total))
    element_nodes = []
    start = 0
    cum_row = np.zeros(n_total)  # integral weights over all previous elements
    for e, (a, b) in enumerate(zip(edges_arr[:-1], edges_arr[1:])):
        n = int(counts[e])
        x, we, D, Qint, _ = _lgl(n)
        h = b - a
        idx = np.arange(start, start + n)
        element_nodes.append(idx)
        s[idx] = 0.5 * (a + b) + 0.5 * h * x
        w[idx] += 0.5 * h * we
        Q[idx] = cum_row
        Q[np.ix_(idx, idx)] += 0.5 * h * Qint
        A[np.ix_(idx, idx)] += (2.0 / h) * (D.T * we) @ D
        cum_row = Q[idx[-1]].copy()
        start += n - 1
    s[0], s[-1] = S_MIN, S_MAX
    centre = int(np.argmin(np.abs(s)))
    for arr in (edges_arr, counts, s, w, Q, A):
        arr.setflags(write=False)
    return Mesh(edges_arr, counts, s, w, Q, A, tuple(element_nodes), centre)


def build_mesh(profile: Profile | None, spec: MeshSpec | None = None) -> Mesh:
    """The (cached) mesh for a profile at the given resolution."""
    spec = spec or MeshSpec()
    return _build_mesh(tuple(mesh_edges(profile, spec).tolist()), spec)


# -- the discrete system ----------------------------------------------------------------


class EquilibriumSystem:
    """The discrete equilibrium equations for one (mesh, bc, profile, base).

    Unknown vector x (N + 3,): x[:N] = m at the nodes, x[N] = theta(-1/2), x[N+1] = f,
    x[N+2] = v. ``alpha`` (the profile amplitude) and ``eps`` are parameters, so the same
    system serves natural solves and continuation in alpha or eps. With ``fixed_force`` the
    unknown x[N+1] is eps instead and f is held at the given value (the natural state).
    """

    def __init__(self, mesh: Mesh, bc: BC, profile: Profile | None, base: float = 0.0):
        self.mesh = mesh
        self.bc = BC.parse(bc)
        self.profile = profile
        self.base = float(base)
        s = mesh.s
        self.P = np.zeros(mesh.size) if profile is None else profile_integral(profile, s)
        self.K0 = self.base * (s - S_MIN)
        self.n = mesh.size + 3

    def kbar(self, alpha: float) -> Kbar:
        return Kbar(self.profile, alpha, self.base)

    def theta(self, x: np.ndarray, alpha: float) -> np.ndarray:
        N = self.mesh.size
        return x[N] + self.mesh.Q @ x[:N] + self.K(alpha)

    def K(self, alpha: float) -> np.ndarray:
        """K = int kbar at the nodes for amplitude alpha, (N,) rad."""
        return self.K0 + alpha * self.P

    def evaluate(self, x: np.ndarray, alpha: float, eps: float, *, fixed_force: float | None = None,
                 jacobian: bool = True, K: np.ndarray | None = None):
        """Residual R (n,) and, if asked, J = dR/dx (n, n), dR/dalpha (n,), dR/deps (n,).

        K: (N,) the kbar integral at the nodes, overriding base + alpha * profile (then
        dR/dalpha is still for the profile direction P).
        """
        mesh = self.mesh
        N = mesh.size
        Q, w = mesh.Q, mesh.w
        m = x[:N]
        if fixed_force is None:
            f, eps_v = x[N + 1], eps
        else:
            f, eps_v = fixed_force, x[N + 1]
        v = x[N + 2]
        theta = x[N] + Q @ m + (self.K(alpha) if K is None else K)
        sn, cs = np.sin(theta), np.cos(theta)
        half = np.sin(0.5 * theta)
        g = f * sn + v * cs
        Qg = Q @ g
        R = np.empty(self.n)
        R[: N - 1] = m[1:] - m[0] + Qg[1:]
        R[N - 1] = x[N] if self.bc.left_clamped else m[0]
        R[N] = theta[-1] if self.bc.right_clamped else m[-1]
        R[N + 1] = w @ sn
        R[N + 2] = 2.0 * (w @ (half * half)) - eps_v
        if not jacobian:
            return R, theta
        gp = f * cs - v * sn
        QG = Q * gp  # Q diag(gp)
        J = np.zeros((self.n, self.n))
        Jm = QG @ Q
        J[: N - 1, :N] = Jm[1:]
        J[np.arange(N - 1), np.arange(1, N)] += 1.0
        J[: N - 1, 0] -= 1.0
        J[: N - 1, N] = (Q @ gp)[1:]
        if fixed_force is None:
            J[: N - 1, N + 1] = (Q @ sn)[1:]
        J[: N - 1, N + 2] = (Q @ cs)[1:]
        if self.bc.left_clamped:
            J[N - 1, N] = 1.0
        else:
            J[N - 1, 0] = 1.0
        if self.bc.right_clamped:
            J[N, :N] = Q[-1]
            J[N, N] = 1.0
        else:
            J[N, N - 1] = 1.0
        wc, ws = w * cs, w * sn
        J[N + 1, :N] = wc @ Q
        J[N + 1, N] = wc.sum()
        J[N + 2, :N] = ws @ Q
        J[N + 2, N] = ws.sum()
        if fixed_force is not None:
            J[N + 2, N + 1] = -1.0
        F_alpha = self._k_derivative(QG, wc, ws, self.P)
        F_eps = np.zeros(self.n)
        if fixed_force is None:
            F_eps[N + 2] = -1.0
        return R, J, F_alpha, F_eps

    def _k_derivative(self, QG: np.ndarray, wc: np.ndarray, ws: np.ndarray, dK: np.ndarray) -> np.ndarray:
        """dR/dK applied to a change dK (N,) of the kbar integral."""
        N = self.mesh.size
        out = np.empty(self.n)
        out[: N - 1] = (QG @ dK)[1:]
        out[N - 1] = 0.0
        out[N] = dK[-1] if self.bc.right_clamped else 0.0
        out[N + 1] = wc @ dK
        out[N + 2] = ws @ dK
        return out

    def predict(self, x: np.ndarray, K_old: np.ndarray, eps_old: float, alpha: float, eps: float) -> np.ndarray:
        """First-order (tangent) predictor: the state for (alpha, eps) from an equilibrium x
        of the problem with kbar integral K_old and end shortening eps_old.

        Linearising at the old equilibrium keeps the prediction in the old state's symmetry
        class (a plain warm start would shift theta by a constant and excite the asymmetric
        mode, which matters near a branch point).
        """
        N = self.mesh.size
        R, J, _, F_eps = self.evaluate(x, alpha, eps_old, K=K_old)
        theta = x[N] + self.mesh.Q @ x[:N] + K_old
        cs, sn = np.cos(theta), np.sin(theta)
        gp = x[N + 1] * cs - x[N + 2] * sn
        dR = self._k_derivative(self.mesh.Q * gp, self.mesh.w * cs, self.mesh.w * sn, self.K(alpha) - K_old)
        dR += F_eps * (eps - eps_old)
        dK_max = float(np.max(np.abs(self.K(alpha) - K_old))) + abs(eps - eps_old) / math.sqrt(max(eps, 1e-12))
        try:
            dx = np.linalg.solve(J, -(dR + R))
            dtheta = float(np.max(np.abs(dx[N] + self.mesh.Q @ dx[:N])))
        except np.linalg.LinAlgError:
            dtheta = math.inf
        if not (math.isfinite(dtheta) and dtheta <= 20.0 * dK_max + 1e-12):
            # Amplified far beyond the forcing change: the old state is at (or within round-off
            # of) a fold or branch point. Predict in the regular directions only.
            dx = self._truncated_step(J, dR + R, x, theta, eps_old, rcond=1e-6)
            dtheta = float(np.max(np.abs(dx[N] + self.mesh.Q @ dx[:N])))
        return x + dx if math.isfinite(dtheta) and dtheta < 0.3 else x

    # -- scales used by convergence tests and arclength norms -----------------------------
    def unknown_scale(self, x: np.ndarray, eps: float) -> np.ndarray:
        N = self.mesh.size
        sm = max(float(np.max(np.abs(x[:N]))), math.sqrt(max(eps, 1e-12)), 1e-8)
        sf = max(1.0, abs(float(x[N + 1])))
        out = np.full(self.n, sm)
        out[N] = max(math.sqrt(max(eps, 1e-12)), abs(float(x[N])), 1e-8)
        out[N + 1] = sf
        out[N + 2] = sf
        return out

    def residual_scale(self, x: np.ndarray, theta: np.ndarray, eps: float) -> np.ndarray:
        N = self.mesh.size
        sm = max(float(np.max(np.abs(x[:N]))), math.sqrt(max(eps, 1e-12)), 1e-8)
        st = max(float(np.max(np.abs(theta))), math.sqrt(max(eps, 1e-12)), 1e-8)
        out = np.full(self.n, sm)
        out[N - 1] = st if self.bc.left_clamped else sm
        out[N] = st if self.bc.right_clamped else sm
        out[N + 1] = st
        out[N + 2] = max(eps, 0.5 * st * st)
        return out

    def newton(self, x0: np.ndarray, alpha: float, eps: float, *, fixed_force: float | None = None,
               tol: float = 1e-11, max_iter: int = 40, max_dtheta: float = 0.6) -> tuple[np.ndarray, int]:
        """Newton from x0 at fixed (alpha, eps). Returns (x, iterations) or raises NoEquilibrium.

        Converged when the scaled update is below ``tol`` or the scaled residual is at
        round-off (2e-13); the second test accepts the linearly converging iterates at an
        exact fold, where the equilibrium is only defined to ~sqrt(round-off). At an exact
        branch point the residual stalls at a floor (round-off amplified along the null
        direction); the best iterate is then accepted if its scaled residual is below 1e-9. Updates that
        would turn theta by more than ``max_dtheta`` rad are shortened (damping far from a
        solution, never near one).
        """
        x = np.array(x0, dtype=float)
        N = self.mesh.size
        eps_guess = eps if fixed_force is None else max(float(x[N + 1]), 1e-8)
        last_rnorm = math.inf
        growth = 0
        best_rnorm, best_x, best_it = math.inf, x.copy(), 0
        for it in range(1, max_iter + 1):
            R, J, _, _ = self.evaluate(x, alpha, eps, fixed_force=fixed_force)
            theta = x[N] + self.mesh.Q @ x[:N] + self.K(alpha)
            rnorm = float(np.max(np.abs(R) / self.residual_scale(x, theta, eps_guess)))
            if not math.isfinite(rnorm):
                raise NoEquilibrium(f"Newton produced a non-finite residual at iteration {it}")
            if rnorm < 2e-13:
                return x, it - 1
            if rnorm < best_rnorm:
                best_rnorm, best_x, best_it = rnorm, x.copy(), it - 1
            elif best_rnorm < 1e-9 and rnorm > 10.0 * best_rnorm:
                # round-off floor of a singular point (exact branch point): further steps only
                # amplify round-off along the null direction
                return best_x, best_it
            growth = growth + 1 if rnorm > 10.0 * last_rnorm else 0
            if growth >= 3:
                raise NoEquilibrium(f"Newton diverged (scaled residual {rnorm:.3g} at iteration {it})")
            last_rnorm = min(last_rnorm, rnorm)
            try:
                dx = np.linalg.solve(J, -R)
            except np.linalg.LinAlgError:
                raise NoEquilibrium(f"singular Newton matrix at iteration {it}") from None
            dtheta = float(np.max(np.abs(dx[N] + self.mesh.Q @ dx[:N])))
            if dtheta > max_dtheta and rnorm < 1e-5:
                # A huge update from a tiny residual: the matrix is singular to round-off (an
                # exact branch point). Take the truncated-SVD step instead, which leaves the
                # undetermined (null) direction alone.
                dx = self._truncated_step(J, R, x, theta, eps_guess)
                dtheta = float(np.max(np.abs(dx[N] + self.mesh.Q @ dx[:N])))
            damped = dtheta > max_dtheta
            if damped:
                dx *= max_dtheta / dtheta
            x += dx
            if fixed_force is not None:
                eps_guess = max(float(x[N + 1]), 1e-8)
            step = float(np.max(np.abs(dx) / self.unknown_scale(x, eps_guess)))
            if not math.isfinite(step):
                raise NoEquilibrium(f"Newton produced a non-finite update at iteration {it}")
            if step < tol and not damped:
                return x, it
        if best_rnorm < 1e-10:
            return best_x, best_it
        raise NoEquilibrium(f"Newton did not converge in {max_iter} iterations (scaled residual {last_rnorm:.3g})")

    def _truncated_step(self, J: np.ndarray, R: np.ndarray, x: np.ndarray, theta: np.ndarray, eps: float,
                        rcond: float = 1e-10) -> np.ndarray:
        """Least-squares Newton step of the scaled system, singular values below ``rcond``
        times the largest discarded."""
        us = self.unknown_scale(x, eps)
        rs = self.residual_scale(x, theta, eps)
        Js = J * us[None, :] / rs[:, None]
        y, *_ = np.linalg.lstsq(Js, -R / rs, rcond=rcond)
        return us * y


_SYSTEMS: list[tuple[object, float, BC, Mesh, EquilibriumSystem]] = []


def system_for(kbar: Kbar, bc: BC, spec: MeshSpec | None = None, mesh: Mesh | None = None) -> EquilibriumSystem:
    """The (cached) discrete system for kbar's profile and base on its mesh."""
    bc = BC.parse(bc)
    mesh = mesh or build_mesh(kbar.profile, spec)
    for prof, base, b, msh, sysm in _SYSTEMS:
        if prof is kbar.profile and base == kbar.base and b is bc and msh is mesh:
            return sysm
    sysm = EquilibriumSystem(mesh, bc, kbar.profile, kbar.base)
    _SYSTEMS.insert(0, (kbar.profile, kbar.base, bc, mesh, sysm))
    del _SYSTEMS[8:]
    return sysm


# -- equilibria -------------------------------------------------------------------------


class Sample(NamedTuple):
    """Shape quantities at arbitrary arc lengths (arrays shaped like the query s).

    theta: tangent angle, rad. m: moment theta' - kbar, 1/L. kappa: curvature theta', 1/L
    (right limit at a jump of kbar). x, y: position, L (clamps at x = -/+(1 - eps)/2, y = 0).
    """

    theta: np.ndarray
    m: np.ndarray
    kappa: np.ndarray
    x: np.ndarray
    y: np.ndarray


@dataclass(frozen=True, eq=False)
class Equilibrium:
    """One equilibrium of the elastica.

    s: (N,) node arc lengths in [-1/2, 1/2]; theta (rad), m (1/L), x, y (L): at the nodes.
    f, v: horizontal (compressive > 0) and vertical clamp forces, F L^2 / B.
    energy: 1/2 int m^2, B / L. centre_height: y(0), L (> 0 for the up state).
    kbar: the preferred curvature it was solved for; eps the end shortening.
    iterations: Newton iterations used.
    """

    bc: BC
    eps: float
    kbar: Kbar
    s: np.ndarray
    theta: np.ndarray
    m: np.ndarray
    x: np.ndarray
    y: np.ndarray
    f: float
    v: float
    energy: float
    centre_height: float
    iterations: int
    system: EquilibriumSystem = field(repr=False)
    state: np.ndarray = field(repr=False)

    @property
    def alpha(self) -> float:
        return self.kbar.alpha

    @property
    def clamp_moment_left(self) -> float:
        """m(-1/2), 1/L (B/L in dimensional terms: the moment the left clamp applies)."""
        return float(self.m[0])

    def sample(self, s: np.ndarray | float) -> Sample:
        """theta, m, kappa, x, y at arc lengths s (any shape), spectrally interpolated;
        the kbar part of theta is added exactly."""
        s = np.asarray(s, dtype=float)
        mesh = self.system.mesh
        K_nodes = self.kbar.integral(self.s)
        smooth = np.vstack([self.theta - K_nodes, self.m, self.x, self.y])
        vals = mesh.interpolate(smooth, s)
        theta = vals[0] + self.kbar.integral(s)
        m = vals[1]
        return Sample(theta, m, m + self.kbar(s), vals[2], vals[3])

    def distance(self, other: "Equilibrium") -> float:
        """RMS difference of theta between two equilibria, rad (on this one's nodes)."""
        other_theta = other.sample(self.s).theta if other.system.mesh is not self.system.mesh else other.theta
        d = self.theta - other_theta
        return float(math.sqrt(self.system.mesh.w @ (d * d)))


def make_equilibrium(system: EquilibriumSystem, x: np.ndarray, alpha: float, eps: float,
                     iterations: int = 0, fixed_force: float | None = None) -> Equilibrium:
    """Equilibrium object for a converged state vector of ``system``."""
    mesh = system.mesh
    N = mesh.size
    x = np.array(x, dtype=float)
    if fixed_force is not None:
        eps = float(x[N + 1])
        x[N + 1] = fixed_force
    theta = system.theta(x, alpha)
    m = x[:N].copy()
    y = mesh.Q @ np.sin(theta)
    xs = -(1.0 - eps) / 2.0 + mesh.Q @ np.cos(theta)
    energy = 0.5 * float(mesh.w @ (m * m))
    for arr in (theta, m, y, xs, x):
        arr.setflags(write=False)
    return Equilibrium(
        bc=system.bc, eps=float(eps), kbar=system.kbar(alpha), s=mesh.s, theta=theta, m=m, x=xs, y=y,
        f=float(x[N + 1]), v=float(x[N + 2]), energy=energy, centre_height=float(y[mesh.centre]),
        iterations=int(iterations), system=system, state=x,
    )


def _as_kbar(kbar: Kbar | Profile | float | None) -> Kbar:
    if kbar is None:
        return Kbar()
    if isinstance(kbar, Kbar):
        return kbar
    if isinstance(kbar, (int, float)):
        return Kbar(None, 0.0, float(kbar))
    if isinstance(kbar, Profile):
        return Kbar(kbar, 1.0, 0.0)
    raise TypeError(f"kbar must be a Kbar, a Profile or a number, got {type(kbar).__name__}")


def _check_eps(eps: float) -> float:
    eps = float(eps)
    if not (0.0 < eps < 1.0) or not math.isfinite(eps):
        raise ValueError(f"eps (end shortening / L) must be in (0, 1), got {eps!r}")
    return eps


def state_on(system: EquilibriumSystem, guess: Equilibrium) -> np.ndarray:
    """A guess equilibrium's state vector transferred to ``system`` (its m and theta(-1/2)
    kept: the shape follows a small change of kbar through K)."""
    if guess.system.mesh is system.mesh:
        return np.array(guess.state, dtype=float)
    N = system.mesh.size
    x = np.empty(system.n)
    x[:N] = guess.sample(system.mesh.s).m
    x[N:] = guess.state[-3:]
    return x


def solve(kbar: Kbar | Profile | float | None, bc: BC | str, eps: float, guess: Equilibrium | None = None, *,
          tol: float = 1e-11, mesh: MeshSpec | None = None, max_iter: int = 40) -> Equilibrium:
    """The equilibrium nearest the guess for preferred curvature ``kbar`` at end shortening eps.

    kbar: a :class:`Kbar` (profile, alpha, base), a Profile (taken as kbar itself, alpha 1) or a
        number (uniform kbar), 1/L.
    guess: a previous equilibrium (any mesh, any kbar) to start Newton from. Without it, the
        basic up state (kbar = 0) is used as the start, which is right for small kbar only.
    tol: Newton tolerance on the scaled update (the discretisation error is set by ``mesh``).
    Raises :class:`NoEquilibrium` when Newton does not converge from the guess: for a warm
    start this means the branch the guess was on no longer exists (the arch snaps).
    """
    kb = _as_kbar(kbar)
    bc = BC.parse(bc)
    eps = _check_eps(eps)
    system = system_for(kb, bc, mesh)
    if guess is None:
        guess = equilibrium_basic(bc, eps, up=True, mesh=mesh)
    xg = state_on(system, guess)
    K_old = guess.kbar.integral(system.mesh.s)
    x0 = xg
    if guess.eps != eps or not np.array_equal(K_old, system.K(kb.alpha)):
        x0 = system.predict(xg, K_old, guess.eps, kb.alpha, eps)
    try:
        x, its = system.newton(x0, kb.alpha, eps, tol=tol, max_iter=max_iter)
    except NoEquilibrium as first:
        found = _solve_from_singular_guess(system, xg, K_old, guess.eps, kb.alpha, eps, tol)
        if found is None:
            raise first
        x, its = found
    return make_equilibrium(system, x, kb.alpha, eps, its)


def _solve_from_singular_guess(system: EquilibriumSystem, xg: np.ndarray, K_old: np.ndarray, eps_old: float,
                               alpha: float, eps: float, tol: float) -> tuple[np.ndarray, int] | None:
    """Fallback when Newton fails from a guess that sits on (or within round-off of) a fold.

    There the Newton matrix is singular, so the first step is undefined, although on the
    stable side of the fold the wanted equilibrium lies a distance ~sqrt(|change|) away along
    the null vector phi. Newton is restarted from guess +- s phi for a few s; of the
    equilibria found, the stable one nearest the guess is returned (None if none is found or
    the guess is not near-singular).
    """
    from sim.elastica_stability import constrained_eigenpairs

    N = system.mesh.size
    _, J, _, _ = system.evaluate(xg, alpha, eps_old, K=K_old)
    us = system.unknown_scale(xg, eps_old)
    theta = xg[N] + system.mesh.Q @ xg[:N] + K_old
    rs = system.residual_scale(xg, theta, eps_old)
    _, sv, vt = np.linalg.svd(J * us[None, :] / rs[:, None])
    if sv[-1] > 1e-7 * sv[0]:
        return None
    phi = us * vt[-1]
    phi /= max(float(np.max(np.abs(phi[N] + system.mesh.Q @ phi[:N]))), 1e-300)  # unit turn of theta
    amp = math.sqrt(max(eps, 1e-12))
    candidates = []
    for s in (1e-3, 3e-3, 1e-2, 3e-2, 1e-1):
        for sign in (+1.0, -1.0):
            try:
                x, its = system.newton(xg + sign * s * amp * phi, alpha, eps, tol=tol, max_iter=20)
            except NoEquilibrium:
                continue
            th = system.theta(x, alpha)
            q = x[N + 1] * np.cos(th) - x[N + 2] * np.sin(th)
            lam = float(constrained_eigenpairs(system.mesh, system.bc, q, [np.cos(th), np.sin(th)], 1)[0][0])
            dist = float(np.max(np.abs(x[: N + 1] - xg[: N + 1])))
            candidates.append((lam <= 0.0, dist, x, its))
        if any(not c[0] for c in candidates):
            break
    if not candidates:
        return None
    _, _, x, its = min(candidates, key=lambda c: (c[0], c[1]))
    return x, its


def _buckling_mode(mesh: Mesh, bc: BC) -> tuple[float, np.ndarray]:
    """Lowest Euler load f_0 and its mode theta_0 (unit <theta^2>) of the flat strip."""
    from sim.elastica_stability import constrained_eigenpairs

    q = np.zeros(mesh.size)
    vals, vecs = constrained_eigenpairs(mesh, bc, q, [np.ones(mesh.size)], count=1)
    mode = vecs[:, 0]
    mode = mode / math.sqrt(mesh.w @ (mode * mode))
    return float(vals[0]), mode


def equilibrium_basic(bc: BC | str, eps: float, up: bool = True, *, mesh: MeshSpec | None = None,
                      tol: float = 1e-11) -> Equilibrium:
    """The unstimulated (kbar = 0) arch in its lowest buckling mode, up (y(0) > 0) or down.

    Newton starts from the Euler mode scaled to eps; above eps = 0.05 it is reached by a short
    continuation in eps from 0.02 (the basic branch has no fold in eps).
    """
    bc = BC.parse(bc)
    eps = _check_eps(eps)
    kb = Kbar()
    system = system_for(kb, bc, mesh)
    msh = system.mesh
    f0, mode = _buckling_mode(msh, bc)
    sign = 1.0 if (msh.Q @ mode)[msh.centre] > 0 else -1.0
    ladder = ([eps] if eps <= 0.05
              else list(np.geomspace(0.02, eps, int(math.ceil(math.log(eps / 0.02) / math.log(1.6))) + 1)))
    e0 = ladder[0]
    theta = sign * math.sqrt(2.0 * e0) * mode
    x = np.zeros(system.n)
    x[: msh.size] = msh.derivative(theta)
    if not bc.left_clamped:
        x[0] = 0.0
    if not bc.right_clamped:
        x[msh.size - 1] = 0.0
    x[msh.size] = 0.0 if bc.left_clamped else theta[0]
    x[msh.size + 1] = f0
    x[msh.size + 2] = 0.0
    its = 0
    for e in ladder:
        x, its = system.newton(x, 0.0, e, tol=tol)
    eq = make_equilibrium(system, x, 0.0, eps, its)
    return eq if up else flipped(eq)


def flipped(eq: Equilibrium) -> Equilibrium:
    """The mirror image theta -> -theta of an equilibrium, for kbar -> -kbar (up <-> down)."""
    system = system_for(Kbar(eq.kbar.profile, 0.0, -eq.kbar.base), eq.bc, mesh=eq.system.mesh)
    x = -np.array(eq.state)
    N = system.mesh.size
    x[N + 1] = eq.state[N + 1]  # f is even, v odd, m and theta odd
    return make_equilibrium(system, x, -eq.kbar.alpha, eq.eps, eq.iterations)


def natural_state(kbar: Kbar | Profile | float, bc: BC | str, *, force: float = 0.0, guess: Equilibrium | None = None,
                  mesh: MeshSpec | None = None, tol: float = 1e-11) -> Equilibrium:
    """The equilibrium with horizontal force ``force`` (default 0: the stress-free
    fabrication state of a strip whose natural curvature is kbar); its ``eps`` is the end
    shortening this takes (eps_fab for force 0).

    Starts from the flat strip (or ``guess``) and, if Newton does not converge directly,
    ramps the amplitude in 8 then 32 equal steps (this state has no fold in alpha).
    """
    kb = _as_kbar(kbar)
    bc = BC.parse(bc)
    system = system_for(kb, bc, mesh)
    N = system.mesh.size
    if guess is not None:
        x0 = state_on(system, guess)
        x0[N + 1] = guess.eps
    else:
        x0 = np.zeros(system.n)
        x0[N + 1] = 1e-6
    last: Exception | None = None
    for ramp in (1, 8, 32):
        x = x0.copy()
        try:
            for k in range(1, ramp + 1):
                x, its = system.newton(x, kb.alpha * k / ramp, 0.0, fixed_force=force, tol=tol)
            eq = make_equilibrium(system, x, kb.alpha, 0.0, its, fixed_force=force)
            if not (0.0 < eq.eps < 1.0):
                raise NoEquilibrium(f"natural state has end shortening {eq.eps:.4g} outside (0, 1)")
            return eq
        except NoEquilibrium as exc:
            last = exc
    raise NoEquilibrium(f"no equilibrium with f = {force:g} for this kbar: {last}")


# -- tracking a slowly changing kbar (the simulator's per-step call) ----------------------


class Tracked(NamedTuple):
    """Result of :func:`track`.

    status: "on-branch" (converged near the previous state and stable), "unstable" (converged
        near it but the constrained Hessian has a negative eigenvalue: the state exists but the
        arch will leave it, e.g. a symmetric arch past its branch point), or "lost" (Newton
        failed from the previous state, or converged to a state whose theta differs from the
        previous one by more than ``max_change`` of the previous state's RMS theta: the branch
        ended at a fold and the arch snaps).
    equilibrium: the new state (None when lost). lambda_min: smallest eigenvalue of the
        constrained second variation, 1/L^2 (NaN when not computed). change: RMS theta
        change relative to the previous state's RMS theta (NaN when Newton failed).
    """

    status: str
    equilibrium: Equilibrium | None
    lambda_min: float
    change: float


def track(kbar: Kbar | Profile | float, bc: BC | str, eps: float, previous: Equilibrium, *,
          max_change: float = 0.3, check_stability: bool = True, mesh: MeshSpec | None = None) -> Tracked:
    """Follow the previous equilibrium to a slightly changed kbar (and/or eps).

    This is the simulator's per-step call (about 1 ms with the stability check on the default
    mesh). A snap shows up as status "lost" (fold passed: no nearby equilibrium) or "unstable"
    (branch point passed: the symmetric state still exists but is unstable).
    """
    try:
        eq = solve(kbar, bc, eps, previous, mesh=mesh, max_iter=25)
    except NoEquilibrium:
        return Tracked("lost", None, math.nan, math.nan)
    w = previous.system.mesh.w
    size = max(math.sqrt(float(w @ (previous.theta * previous.theta))), math.sqrt(2.0 * previous.eps) * 1e-3)
    change = eq.distance(previous) / size
    if change > max_change:
        return Tracked("lost", None, math.nan, change)
    lam = math.nan
    if check_stability:
        from sim.elastica_stability import stability

        lam = stability(eq).lambda_min
        if lam < 0.0:
            return Tracked("unstable", eq, lam, change)
    return Tracked("on-branch", eq, lam, change)
