"""Stability of elastica equilibria: the second variation under the two end constraints.

At an equilibrium (theta, f, v) the energy's second variation along admissible perturbations
eta (eta = 0 at clamped ends, free at pinned ends) that keep both constraints to first order,

    int cos(theta) eta = 0,    int sin(theta) eta = 0,

is the quadratic form

    d2E[eta] = int eta'^2 - int q eta^2,    q(s) = f cos(theta) - v sin(theta)

(the constraint curvature enters through the multipliers f, v). The equilibrium is stable
when the smallest eigenvalue lambda_min of this form relative to int eta^2 is positive. It
is discretised by the spectral-element Galerkin method on the equilibrium's own LGL mesh
(exact stiffness, LGL-lumped mass and potential), restricted to the constraint complement by
an orthonormal basis, so the test sees every mode, in particular the antisymmetric mode that
goes unstable at the branch point of a symmetric arch (PHYSICS.md section 6), which a
symmetry-preserving solver never sees. lambda_min is in units of 1/L^2 (like f); for the
unstimulated clamped arch at small eps it is f_1 - f_0 = 41.285.

At a fold in alpha (or eps) and at a branch point lambda_min crosses zero; the discrete
Newton matrix of :mod:`sim.elastica` is singular at the same points.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numpy as np
from scipy.linalg import eigh

from labctl.bc import BC

if TYPE_CHECKING:  # pragma: no cover
    from sim.elastica import Equilibrium, Mesh

__all__ = ["Stability", "constrained_eigenpairs", "stability"]


@dataclass(frozen=True)
class Stability:
    """eigenvalues: (k,) smallest eigenvalues of the constrained second variation, 1/L^2,
    ascending. modes: (N, k) the matching perturbations eta at the mesh nodes (rad),
    normalised to int eta^2 = 1. stable: lambda_min > 0.
    """

    eigenvalues: np.ndarray
    modes: np.ndarray

    @property
    def lambda_min(self) -> float:
        return float(self.eigenvalues[0])

    @property
    def stable(self) -> bool:
        return self.lambda_min > 0.0

    @property
    def morse_index(self) -> int:
        """Number of negative eigenvalues among those computed."""
        return int(np.sum(self.eigenvalues < 0.0))


def constrained_eigenpairs(mesh: "Mesh", bc: BC, q: np.ndarray, constraints: Sequence[np.ndarray],
                           count: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Smallest ``count`` eigenpairs of int eta'^2 - int q eta^2 relative to int eta^2, over
    eta with eta = 0 at clamped ends and int c eta = 0 for each c in ``constraints``.

    q and each constraint: (N,) values at the mesh nodes. Returns (values (count,),
    vectors (N, count)) with vectors normalised to int eta^2 = 1.
    """
    bc = BC.parse(bc)
    N = mesh.size
    free = np.ones(N, dtype=bool)
    if bc.left_clamped:
        free[0] = False
    if bc.right_clamped:
        free[-1] = False
    w = mesh.w[free]
    rw = np.sqrt(w)
    H = mesh.stiffness[np.ix_(free, free)] - np.diag(w * np.asarray(q, dtype=float)[free])
    Hs = H / rw[:, None] / rw[None, :]
    cols = []
    for c in constraints:
        u = rw * np.asarray(c, dtype=float)[free]
        for prev in cols:
            u = u - (prev @ u) * prev
        norm = float(np.linalg.norm(u))
        if norm > 1e-10:
            cols.append(u / norm)
    if cols:
        U = np.column_stack(cols)
        basis, _ = np.linalg.qr(U, mode="complete")
        Z = basis[:, len(cols):]
    else:
        Z = np.eye(w.size)
    Hr = Z.T @ Hs @ Z
    Hr = 0.5 * (Hr + Hr.T)
    count = min(count, Hr.shape[0])
    vals, vecs = eigh(Hr, subset_by_index=[0, count - 1], driver="evr", check_finite=False)
    modes = np.zeros((N, count))
    modes[free] = (Z @ vecs) / rw[:, None]
    return vals, modes


def stability(eq: "Equilibrium", count: int = 2) -> Stability:
    """The ``count`` smallest eigenvalues of the constrained second variation at ``eq``."""
    theta = eq.theta
    q = eq.f * np.cos(theta) - eq.v * np.sin(theta)
    vals, modes = constrained_eigenpairs(eq.system.mesh, eq.bc, q, [np.cos(theta), np.sin(theta)], count)
    return Stability(vals, modes)
