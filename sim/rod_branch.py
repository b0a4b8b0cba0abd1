"""The rod of the simulated world: the damped discrete rod (:mod:`sim.rod`) driven by kbar.

:class:`RodDynamics` runs the strip's dynamics in seconds: while the arch snaps (the
quasi-static branch is lost), or all the time (``shape.model: rod``). ~0.16 s of CPU per
bending time at the default dt; discretisation error 1.8e-4 (100 / N)^2 in height and
-4.8e-4 (100 / N)^2 in threshold (docs/rod.md).
"""

from __future__ import annotations

import numpy as np

from labctl.profiles import PiecewiseLinearProfile
from labctl.bc import BC
from sim.shape_state import ShapeState, hermite

__all__ = ["RodDynamics"]


class RodDynamics:
    """The damped discrete rod driven by the world's kbar, in seconds.

    Starts at rest in ``shape`` (any ShapeState) under kbar node values ``v``. Each
    :meth:`advance` ramps kbar linearly to the new values over the step.
    """

    name = "rod"

    def __init__(self, bc: BC | str, eps: float, z: np.ndarray, shape: ShapeState, v: np.ndarray, *,
                 bending_time_s: float, n_segments: int = 100, dt: float = 2e-3, damping=None,
                 grid_points: int = 401, buckled: int | None = None):
        from sim.rod import Rod

        self.bc = BC.parse(bc)
        self.eps = float(eps)
        self.z = np.asarray(z, dtype=float)
        self.t_b = float(bending_time_s)
        self.grid = np.linspace(-0.5, 0.5, int(grid_points))
        self.elapsed_s = 0.0
        kw = dict(dt=dt, damping=damping, imperfection=0.0)
        if buckled is not None:
            self.rod = Rod.buckled(self.bc, self.eps, n_segments, direction=buckled, kbar=self._profile(v), **kw)
        else:
            self.rod = Rod.from_shape(lambda s: shape.theta_at(s), self.bc, self.eps, n_segments=n_segments,
                                      kbar=self._profile(v), **kw)
        self.state = self._shape()

    def _profile(self, v: np.ndarray):
        v = np.asarray(v, dtype=float)
        return PiecewiseLinearProfile(self.z, v[:-1], v[1:], "world-kbar")

    def _shape(self) -> ShapeState:
        rod = self.rod
        sn = rod.s_nodes
        th = rod.theta_nodes
        x, y = rod.positions()
        x = x + 0.5 * (1.0 - self.eps)
        c, s = np.cos(th), np.sin(th)
        gx = hermite(sn, x, c, self.grid)
        gy = hermite(sn, y, s, self.grid)
        gth = np.interp(self.grid, sn, th)
        return ShapeState(self.grid, gth, gx, gy, np.cos(gth), np.sin(gth), rod.f, self.name)

    def advance(self, dt_s: float, v: np.ndarray) -> ShapeState:
        self.rod.advance(dt_s / self.t_b, kbar=self._profile(v))
        self.elapsed_s += dt_s
        self.state = self._shape()
        return self.state

    def settled(self, speed: float) -> bool:
        return self.rod.is_settled(speed)
