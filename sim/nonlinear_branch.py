"""The nonlinear quasi-static branch of the simulated world: the elastica on the world's kbar.

:class:`NonlinearBranch` follows the equilibrium of the inextensible elastica
(:func:`sim.elastica.track`: Newton warm-started from the previous equilibrium, stability by
the constrained second variation) on kbar as the piecewise-linear profile of node values v
(1/L) on fixed knots z. ~1.5 ms per step; error set by its mesh (~1e-9).
"""

from __future__ import annotations

import math

import numpy as np

from labctl.profiles import PiecewiseLinearProfile
from labctl.bc import BC
from sim.shape_state import ShapeState

__all__ = ["NonlinearBranch"]


class NonlinearBranch:
    """Quasi-static elastica on the piecewise-linear kbar (sim.elastica.track per step)."""

    name = "nonlinear"

    def __init__(self, bc: BC | str, eps: float, z: np.ndarray, *, grid_points: int = 401,
                 branch_change: float = 0.3):
        self.bc = BC.parse(bc)
        self.eps = float(eps)
        self.z = np.asarray(z, dtype=float)
        self.branch_change = float(branch_change)
        self.grid = np.linspace(-0.5, 0.5, int(grid_points))
        self.eq = None
        self.state: ShapeState | None = None

    def kbar(self, v: np.ndarray):
        from sim.elastica import Kbar

        v = np.asarray(v, dtype=float)
        return Kbar(PiecewiseLinearProfile(self.z, v[:-1], v[1:], "world-kbar"), 1.0, 0.0)

    def _shape(self, eq) -> ShapeState:
        smp = eq.sample(self.grid)
        x = smp.x + 0.5 * (1.0 - eq.eps)
        return ShapeState(self.grid, smp.theta, x, smp.y, np.cos(smp.theta), np.sin(smp.theta), eq.f, self.name)

    def _accept(self, eq) -> ShapeState:
        self.eq = eq
        self.state = self._shape(eq)
        return self.state

    def start(self, v: np.ndarray, up: bool) -> ShapeState:
        from sim.continuation import follow
        from sim.elastica import NoEquilibrium, equilibrium_basic, make_equilibrium, solve, state_on, system_for
        from sim.elastica_stability import stability

        kb = self.kbar(v)
        base = equilibrium_basic(self.bc, self.eps, up=up)
        try:
            eq = solve(kb, self.bc, self.eps, base)
        except NoEquilibrium:
            eq = None
        if eq is None or (eq.centre_height > 0) != up or stability(eq, 1).lambda_min <= 0:
            system = system_for(kb.with_alpha(0.0), self.bc)
            start = make_equilibrium(system, state_on(system, base), 0.0, self.eps)
            try:
                eq, _ = follow(start, "alpha", 1.0)
            except NoEquilibrium as exc:
                raise ValueError(f"no {'up' if up else 'down'} equilibrium for the initial kbar: {exc}") from None
            if stability(eq, 1).lambda_min <= 0 or (eq.centre_height > 0) != up:
                raise ValueError(f"the arch has no stable {'up' if up else 'down'} state for the initial kbar")
        return self._accept(eq)

    def project_rows(self, vs: np.ndarray) -> None:
        """Nothing to make for a run of steps in advance (the elastica is solved per step)."""
        return None

    def keeps_branch_run(self, vs: np.ndarray, projection: None = None) -> int:
        """0: no step is proven kept without solving it."""
        return 0

    def track(self, v: np.ndarray, row: None = None) -> ShapeState | None:
        """The equilibrium after kbar moved to v, or None when the branch is lost."""
        from sim.elastica import track

        tr = track(self.kbar(v), self.bc, self.eps, self.eq, max_change=self.branch_change)
        if tr.status != "on-branch":
            return None
        return self._accept(tr.equilibrium)

    def track_lazily(self, v: np.ndarray, row: None = None) -> bool:
        """:meth:`track` returning whether the branch was kept."""
        return self.track(v) is not None

    def _from_shape(self, v: np.ndarray, shape: ShapeState, rod_f: float, rod_v: float):
        from sim.elastica import NoEquilibrium, make_equilibrium, system_for
        from sim.elastica_stability import stability

        kb = self.kbar(v)
        system = system_for(kb, self.bc)
        mesh = system.mesh
        N = mesh.size
        x0 = np.zeros(system.n)
        # the moment m = theta' - kbar at the mesh nodes, from the shape's theta
        th = shape.theta_at(mesh.s)
        x0[:N] = mesh.derivative(th) - kb(mesh.s)
        x0[N] = 0.0 if self.bc.left_clamped else th[0]
        x0[N + 1] = rod_f
        x0[N + 2] = rod_v
        try:
            x, its = system.newton(x0, kb.alpha, self.eps, max_iter=30)
        except NoEquilibrium:
            return None
        eq = make_equilibrium(system, x, kb.alpha, self.eps, its)
        if stability(eq, 1).lambda_min <= 0.0:
            return None
        return eq

    def reseed(self, v: np.ndarray, shape: ShapeState, f: float = math.nan,
               vf: float = 0.0) -> tuple[ShapeState, float] | None:
        """The stable equilibrium of v Newton finds from ``shape`` (with the rod's force f and its
        rate vf, if known) and its relative distance from it (None: none)."""
        eq = self._from_shape(v, shape, f if math.isfinite(f) else 4.0 * math.pi ** 2, vf)
        if eq is None:
            return None
        st = self._shape(eq)
        self._pending = eq
        return st, st.distance(shape)

    def adopt(self, v: np.ndarray, shape: ShapeState) -> None:
        """Make the equilibrium :meth:`reseed` found current."""
        self._accept(self._pending)
