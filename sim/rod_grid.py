"""The discretisation of the inextensible rod shared by its statics and its dynamics.

Non-dimensional throughout (PHYSICS.md): lengths in L, curvature in 1/L, forces in B/L^2,
energies in B/L.

Grid. N segments of length h = 1/N between N+1 nodes at s_j = -1/2 + j h. The generalised
coordinates are the N segment angles theta_k (the tangent angle at the segment midpoints
s_k = -1/2 + (k + 1/2) h), so the rod is inextensible by construction: node positions are
the cumulative sums x_j = x_0 + h sum_{k<j} (cos theta_k, sin theta_k). The two end
conditions (right end at distance 1 - eps on the same height) are the two constraints
g(theta) = h sum_k (cos theta_k, sin theta_k) - (1 - eps, 0) = 0.

Bending energy. Curvature lives on the nodes: kappa_j = (theta_j - theta_{j-1}) / h at the
N-1 interior nodes, weight h. A flat clamp at an end adds the end node with a ghost segment
mirrored through the wall (theta_ghost = -theta_0, so theta = 0 at s = -1/2):
kappa_0 = 2 theta_0 / h with weight h/2 (likewise kappa_N = -2 theta_{N-1} / h). A pin adds
nothing: the end moment kappa - kbar vanishes there, the natural condition theta' = kbar.
Then

    E = sum_j (w_j / 2) (kappa_j - kbar_j)^2 = 1/2 theta.K.theta - b.theta + const,

K tridiagonal and constant, b linear in kbar, and dE/dtheta_k = m_k - m_{k+1} with the
bending moment m_j = kappa_j - kbar_j (m = 0 at a pinned end). This is exactly the bending
energy of the piecewise-linear interpolant of theta through the segment midpoints when
kbar_j is the mean of kbar(s) over node j's cell [s_j - h/2, s_j + h/2] (half cells at the
ends), so :func:`node_kbar` takes those cell means, integrating across a profile's jumps
exactly (Gauss-Legendre on every piece between cell edges and profile breakpoints) rather
than sampling a step. Static shapes converge at second order in h (docs/rod.md).

Mass. Lumped at the nodes, h per interior node (trapezoidal rule for the kinetic energy,
rotary inertia of the cross-section neglected as in Euler-Bernoulli theory); the end nodes
are held fixed for every boundary condition.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from labctl.bc import BC

_GAUSS_X, _GAUSS_W = np.polynomial.legendre.leggauss(5)


@dataclass(frozen=True)
class RodGrid:
    """N segments on s in [-1/2, 1/2] with boundary condition ``bc``."""

    n_segments: int
    bc: BC

    def __post_init__(self) -> None:
        n = self.n_segments
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 4:
            raise ValueError(f"n_segments must be an integer >= 4, got {n!r}")
        object.__setattr__(self, "n_segments", int(n))
        object.__setattr__(self, "bc", BC.parse(self.bc))

    # -- geometry ---------------------------------------------------------------------
    @property
    def h(self) -> float:
        """Segment length, L."""
        return 1.0 / self.n_segments

    @property
    def s_nodes(self) -> np.ndarray:
        """Arc length of the N+1 nodes, shape (N+1,)."""
        return np.linspace(-0.5, 0.5, self.n_segments + 1)

    @property
    def s_segments(self) -> np.ndarray:
        """Arc length of the N segment midpoints (where theta lives), shape (N,)."""
        return -0.5 + (np.arange(self.n_segments) + 0.5) * self.h

    @property
    def node_weights(self) -> np.ndarray:
        """Weight w_j of each node's curvature in the bending energy, shape (N+1,).

        h at interior nodes; h/2 at a clamped end; 0 at a pinned end (no curvature term)."""
        w = np.full(self.n_segments + 1, self.h)
        w[0] = self.h / 2 if self.bc.left_clamped else 0.0
        w[-1] = self.h / 2 if self.bc.right_clamped else 0.0
        return w

    # -- bending operator -------------------------------------------------------------
    def bending_bands(self) -> tuple[np.ndarray, np.ndarray]:
        """(diag, off) of the tridiagonal bending matrix K: diag (N,), off (N-1,) (K[k, k+1])."""
        n, h = self.n_segments, self.h
        diag = np.full(n, 2.0 / h)
        diag[0] = (1.0 + 2.0) / h if self.bc.left_clamped else 1.0 / h
        diag[-1] = (1.0 + 2.0) / h if self.bc.right_clamped else 1.0 / h
        off = np.full(n - 1, -1.0 / h)
        return diag, off

    def bending_matrix(self) -> np.ndarray:
        """Dense K, shape (N, N)."""
        diag, off = self.bending_bands()
        return np.diag(diag) + np.diag(off, 1) + np.diag(off, -1)

    def apply_bending(self, theta: np.ndarray) -> np.ndarray:
        """K @ theta for theta of shape (N,) (or (N, m)), without forming K."""
        diag, off = self.bending_bands()
        out = diag.reshape((-1,) + (1,) * (theta.ndim - 1)) * theta
        off_b = off.reshape((-1,) + (1,) * (theta.ndim - 1))
        out[:-1] += off_b * theta[1:]
        out[1:] += off_b * theta[:-1]
        return out

    def kbar_force(self, kbar_nodes: np.ndarray) -> np.ndarray:
        """b with E = 1/2 theta.K.theta - b.theta + const, shape (N,) from kbar_nodes (N+1,).

        b_k = kbar_k - kbar_{k+1} (terms at pinned end nodes dropped)."""
        kb = np.asarray(kbar_nodes, dtype=float)
        b = np.zeros(self.n_segments)
        # Interior node j sits between segments j-1 and j: h dkappa_j/dtheta_j = +1, /dtheta_{j-1} = -1.
        b[1:] += kb[1:-1]
        b[:-1] -= kb[1:-1]
        if self.bc.left_clamped:
            b[0] += kb[0]
        if self.bc.right_clamped:
            b[-1] -= kb[-1]
        return b

    def curvature(self, theta: np.ndarray, kbar_nodes: np.ndarray) -> np.ndarray:
        """Curvature at the nodes, shape (N+1,); at a pinned end the moment-free value kbar."""
        h = self.h
        kappa = np.empty(self.n_segments + 1)
        kappa[1:-1] = np.diff(theta) / h
        kappa[0] = 2.0 * theta[0] / h if self.bc.left_clamped else kbar_nodes[0]
        kappa[-1] = -2.0 * theta[-1] / h if self.bc.right_clamped else kbar_nodes[-1]
        return kappa

    def bending_energy(self, theta: np.ndarray, kbar_nodes: np.ndarray) -> float:
        """sum_j w_j/2 (kappa_j - kbar_j)^2, B/L (the cell-mean kbar's own variance excluded)."""
        m = self.curvature(theta, kbar_nodes) - kbar_nodes
        return float(0.5 * np.sum(self.node_weights * m * m))

    # -- constraints and positions ------------------------------------------------------
    def end_gap(self, theta: np.ndarray, eps: float) -> np.ndarray:
        """g(theta): right-end position minus its target, shape (2,): (dx, dy) in L."""
        return np.array([self.h * np.sum(np.cos(theta)) - (1.0 - eps), self.h * np.sum(np.sin(theta))])

    def positions(self, theta: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray]:
        """Node positions (x, y), each shape (N+1,), L; left end at (-(1 - eps)/2, 0)."""
        x = np.concatenate([[0.0], np.cumsum(np.cos(theta))]) * self.h - 0.5 * (1.0 - eps)
        y = np.concatenate([[0.0], np.cumsum(np.sin(theta))]) * self.h
        return x, y

    def height_at(self, theta: np.ndarray, s: float = 0.0) -> float:
        """Height y(s) of the centreline above the line of the ends, L (linear along segments)."""
        _, y = self.positions(theta, 0.0)
        return float(np.interp(s, self.s_nodes, y))

    def theta_nodes(self, theta: np.ndarray) -> np.ndarray:
        """Tangent angle at the nodes, shape (N+1,): mean of neighbouring segments inside;
        0 at a clamp; linear extrapolation from the two end segments at a pin."""
        out = np.empty(self.n_segments + 1)
        out[1:-1] = 0.5 * (theta[1:] + theta[:-1])
        out[0] = 0.0 if self.bc.left_clamped else 1.5 * theta[0] - 0.5 * theta[1]
        out[-1] = 0.0 if self.bc.right_clamped else 1.5 * theta[-1] - 0.5 * theta[-2]
        return out

    # -- preferred curvature -----------------------------------------------------------
    def node_kbar(self, kbar: "Callable[[np.ndarray], np.ndarray] | np.ndarray | float",
                  breakpoints: np.ndarray | None = None) -> np.ndarray:
        """Preferred curvature on the nodes (cell means), shape (N+1,), 1/L.

        kbar: a callable kbar(s) on arrays (a :class:`labctl.profiles.Profile`, or
            ``profile.scaled(alpha, base)``, or any vectorised function; its ``breakpoints``
            attribute, if any, is honoured); or an array of shape (N+1,) already on the nodes
            (returned as a copy); or shape (N,), one value per segment, read as piecewise
            constant on the segments; or a scalar (uniform).
        breakpoints: extra points where a callable kbar jumps or kinks (merged with its own).
        """
        n = self.n_segments
        if callable(kbar):
            bp = np.asarray(getattr(kbar, "breakpoints", np.empty(0)), dtype=float).ravel()
            if breakpoints is not None:
                bp = np.concatenate([bp, np.asarray(breakpoints, dtype=float).ravel()])
            return self._cell_means(kbar, bp)
        arr = np.asarray(kbar, dtype=float)
        if arr.ndim == 0:
            if not math.isfinite(float(arr)):
                raise ValueError(f"kbar must be finite, got {float(arr)!r}")
            return np.full(n + 1, float(arr))
        if arr.ndim != 1 or arr.size not in (n, n + 1):
            raise ValueError(
                f"kbar array must have shape ({n + 1},) (nodes) or ({n},) (segments), got {arr.shape}"
            )
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            raise ValueError(f"kbar[{bad[0]}] = {arr[bad[0]]!r} is not finite")
        if arr.size == n + 1:
            return arr.copy()
        out = np.empty(n + 1)
        out[1:-1] = 0.5 * (arr[1:] + arr[:-1])
        out[0], out[-1] = arr[0], arr[-1]
        return out

    def _cell_means(self, func: Callable[[np.ndarray], np.ndarray], breakpoints: np.ndarray) -> np.ndarray:
        h = self.h
        cell_edges = np.concatenate([[-0.5], self.s_segments, [0.5]])  # node j: [edge j, edge j+1]
        bp = breakpoints[(breakpoints > -0.5) & (breakpoints < 0.5)]
        edges = np.union1d(cell_edges, bp)
        a, b = edges[:-1], edges[1:]
        x = 0.5 * (a + b)[:, None] + 0.5 * (b - a)[:, None] * _GAUSS_X[None, :]
        vals = np.asarray(func(x), dtype=float) * np.ones_like(x)
        if not np.all(np.isfinite(vals)):
            raise ValueError("kbar(s) returned a non-finite value")
        piece = 0.5 * (b - a) * (vals @ _GAUSS_W)
        owner = np.searchsorted(cell_edges, a, side="right") - 1
        sums = np.bincount(owner, weights=piece, minlength=self.n_segments + 1)
        widths = np.full(self.n_segments + 1, h)
        widths[0] = widths[-1] = h / 2
        return sums / widths


def antisymmetric_imperfection(s: np.ndarray) -> np.ndarray:
    """Shape of the persistent imperfection in kbar: sin(2 pi s) (antisymmetric, ptp 2).

    It projects on the antisymmetric buckling mode of every boundary condition, so a
    symmetric branch point becomes an (imperfect) fold that the dynamics cannot miss."""
    return np.sin(2.0 * np.pi * np.asarray(s, dtype=float))
